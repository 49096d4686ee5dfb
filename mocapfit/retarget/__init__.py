"""mocapfit.retarget.retargeter: TODO one line."""

from mocapfit.faces import lazy_names

# The names other packages import from this one, each loaded from its module when first
# asked for (so importing one module of the family does not import the rest).
__getattr__ = lazy_names(__name__, {
    "Measure": "report",
    "RetargetOptions": "options",
    "RetargetResult": "retargeter",
    "TRANSITION_MARGIN_SECONDS": "report",
    "clip_rows": "report",
    "constraint_rows": "report",
    "rest_pose": "retargeter",
    "retarget": "retargeter",
    "retarget_report": "report",
    "stitch_metrics": "report",
    "transition_row": "report",
})
