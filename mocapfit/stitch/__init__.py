"""Transitions between clips: the stitch (the search, the alignment, the crossfade,
the holds and steps of the plants at the junctions, flights, the other blends) and
its options (docs/algorithm.md §7)."""

from mocapfit import lazy_names

# The names other packages import from this one, each loaded from its module when first
# asked for (so importing one module of the family does not import the rest).
__getattr__ = lazy_names(__name__, {
    "Alignment": "results",
    "ClipRow": "results",
    "ContactRow": "results",
    "MATCH_VELOCITY_SECONDS": "transitions",
    "METHODS": "options",
    "OutputSegment": "results",
    "StitchOptions": "options",
    "StitchResult": "stitcher",
    "Transition": "results",
    "TransitionMeasures": "results",
    "match_window_frames": "stitcher",
    "same_rig": "stitcher",
    "stitch": "stitcher",
})
