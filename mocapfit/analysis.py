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
