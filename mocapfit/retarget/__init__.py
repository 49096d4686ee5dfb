"""Carrying a motion onto a differently built and named skeleton (the rotation
transfer, proportions, plants via the fitter), its options, and the reports of
stitched and retargeted motions (docs/algorithm.md §9-§10)."""

from mocapfit import lazy_names

# The names other packages import from this one, each loaded from its module when first
# asked for (so importing one module of the family does not import the rest).
__getattr__ = lazy_names(__name__, {
    "Measure": "report",
    "RetargetOptions": "options",
    "RetargetResult": "retargeter",
    "constraint_rows": "report",
    "peak_over": "report",
    "rest_pose": "retargeter",
    "retarget": "retargeter",
    "retarget_report": "report",
    "stitch_metrics": "report",
    "transition_margin": "report",
    "widened_windows": "report",
})
