"""Facts estimated from a motion: up axis and body height."""

import numpy as np

AXES = "XYZ"


def up_axis_index(motion, positions=None):
    """Index (0, 1, 2) of the vertical axis: the motion's own ``up_axis`` when known,
    else the axis along which the body's extent is largest in most frames (people are
    taller than they are wide or deep, except in a T-pose, which is one frame)."""
    if motion.up_axis:
        return AXES.index(motion.up_axis.upper())
    pos = motion.world_positions(include_end_sites=True) if positions is None else positions
    extent = pos.max(axis=1) - pos.min(axis=1)  # (F, 3)
    return int(np.argmax(np.median(extent, axis=0)))


def body_height(motion, positions=None, up=None):
    """Median over frames of the vertical extent of all joints and End Sites (file units)."""
    pos = motion.world_positions(include_end_sites=True) if positions is None else positions
    up = up_axis_index(motion, pos) if up is None else up
    h = pos[..., up].max(axis=1) - pos[..., up].min(axis=1)
    return float(np.median(h))


# Candidate file units (metres per unit) when a file states none, most common first.
_UNIT_GUESSES = (("cm", 0.01), ("m", 1.0), ("in", 0.0254), ("cmu", 0.0254 / 0.45), ("mm", 0.001))


def guess_meters_per_unit(height):
    """(metres per unit, unit name) under which a body ``height`` file units tall is a
    person between 1.0 and 2.3 m, trying cm, m, inches, CMU's 1/0.45 in, mm in that
    order; centimetres when none fits. For files that carry no units (BVH)."""
    for name, mpu in _UNIT_GUESSES:
        if 1.0 <= height * mpu <= 2.3:
            return mpu, name
    return 0.01, "cm"
