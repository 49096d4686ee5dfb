"""Where feet meet the floor: foot contacts detected in a clip, plants made into
constraints (a stitch's junctions, a retarget's carried plants and floor), and the
ground-plane alignment of two poses (docs/algorithm.md §7.3, §7.5, §8)."""

from mocapfit import lazy_names

# The names other packages import from this one, each loaded from its module when first
# asked for (so importing one module of the family does not import the rest).
__getattr__ = lazy_names(__name__, {
    "Contact": "contacts",
    "DEFAULTS": "contacts",
    "DOMINANT": "plants",
    "FLOOR_TOLERANCE": "plants",
    "GroundTransform": "align",
    "WHOLE_FRAME_SLACK": "contacts",
    "contact_mask": "contacts",
    "detect_contacts": "contacts",
    "drop_short_runs": "plants",
    "floor_constraints": "plants",
    "foot_anchors": "plants",
    "foot_groups": "plants",
    "foot_points": "contacts",
    "merge_junction_plants": "plants",
    "min_plant_frames": "contacts",
    "nudge_for_plants": "plants",
    "pairwise_alignment": "align",
    "runs": "contacts",
    "source_plant_constraints": "plants",
    "switch_frame": "plants",
    "transform_from": "align",
    "window_mask": "plants",
})
