"""The method: cubic B-spline displacement maps fitted level by level to what the IK
needs at the constrained frames (Lee & Shin 1999; docs/algorithm.md §2-§6), the
constraints and limits it meets, the blend weights, the measures, and the limits a
result is checked against."""

from mocapfit import lazy_names

# The names other packages import from this one, each loaded from its module when first
# asked for (so importing one module of the family does not import the rest).
__getattr__ = lazy_names(__name__, {
    "Constraint": "constraints",
    "ConstraintSet": "constraints",
    "FitOptions": "fitter",
    "FitResult": "fitter",
    "MEASURE_FRAMES": "fitter",
    "confine": "blend",
    "constraints_from_spec": "constraints:from_spec",
    "crossfade": "blend",
    "default_coarsest_spacing": "warp",
    "default_levels": "warp",
    "default_tolerance": "fitter",
    "fit": "fitter",
    "fit_violations": "violations",
    "foot_sliding": "metrics",
    "joint_accelerations": "metrics",
    "joint_accelerations_at": "metrics",
    "limits_from_spec": "limits:from_spec",
    "read_spec": "constraints",
    "retarget_violations": "violations",
    "smootherstep": "blend",
    "source_peak": "violations",
    "stitch_violations": "violations",
})
