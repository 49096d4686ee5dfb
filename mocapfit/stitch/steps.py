"""A step between two holds of one foot at a junction.

Where A's and B's plants of a foot meet at a junction too far apart to merge, the stitch
releases the foot around the dominance switch (``plants.merge_junction_plants``). Both
sources hold the foot planted through those frames, each at its own spot, so the
initial motion (the blend) drags it along the floor from A's spot to B's and stops it
dead at B's hold. A viewer sees a foot slide. Here the foot steps instead: from the last
pose of the hold before the gap to the first of the hold after it, its top point moves
with a C² smootherstep (velocity and acceleration zero at both holds, so nothing snaps),
rises and lands with a C² bump of ``STEP_LIFT`` times the distance its points cross, and its
orientation turns with the same easing; the points below the top one follow the bones.
"""

import numpy as np

from mocapfit import quat
from mocapfit.fitting import smootherstep

# The foot's clearance over a step, as a fraction of the distance it crosses (a walking
# step of 40 % of body height lifts the foot about 8 %).
STEP_LIFT = 0.2


def step_path(P0, Q0, P1, Q1, frames, up, rigid):
    """The foot's path over the ``frames (T,)`` strictly between two holds, from the
    last held pose ``P0 (C, 3)``, ``Q0 (C, 4)`` (positions of its points, file units, and
    world rotations, xyzw) to the first of the next hold ``P1``, ``Q1``. up: the vertical
    axis index; rigid: ``(P (T, C, 3), Q (T, C, 4), s (T,)) -> P``, the points below the
    top one put back on the bones (``holds._rigid_chain`` bound to the motion's frames).
    Returns (P (T, C, 3), Q (T, C, 4))."""
    T = len(frames)
    u = np.arange(1, T + 1) / (T + 1)  # 0 at the last held frame, 1 at the next hold's first
    s = smootherstep(u)
    P = P0[None] + s[:, None, None] * (P1 - P0)[None]
    ground = np.delete(np.arange(3), up)
    # (the mean over the foot's points: a foot turning about its ankle lifts less than
    # its toe tip travels)
    reach = float(np.linalg.norm((P1 - P0)[:, ground], axis=-1).mean())
    # 64 u³(1−u)³: 1 at mid-step, its velocity and acceleration zero at both holds.
    P[..., up] += STEP_LIFT * reach * 64.0 * (u * (1.0 - u))[:, None] ** 3
    Q = quat.slerp(np.broadcast_to(Q0, (T,) + Q0.shape), np.broadcast_to(quat.align(Q1, Q0), (T,) + Q1.shape),
                   np.broadcast_to(s[:, None], (T, Q0.shape[0])))
    return rigid(P, Q, s), Q
