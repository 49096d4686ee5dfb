"""Facts estimated from a motion's body: up axis, body height and floor level.

All three come from the body's own joints (:mod:`mocapfit.body`), never from the extent
of every joint, which a helper bone (a static root at the origin while the body walks
metres away) or a T-pose's arm span would stretch:

* up: the axis of the median feet→head direction (head above the midpoint of the
  ankles) over the frames;
* height: the median, over the standing frames (trunk within 35° of vertical, pelvis at
  least 0.8 leg lengths above the feet), of the head top's height above the lowest foot
  point; the head top is the head's End Site (or child) where the rig has one, else the
  head joint plus ``bodymodel.HEAD_TOP_PER_LEG`` leg lengths;
* floor: the 1st percentile over frames of the lowest foot point.

Skeletons without a recognisable body (a chain of bones, a prop) fall back on the
extent of all their points.
"""

import numpy as np

from mocapfit.units import GUESSES, UNITS

from .model import body_of

AXES = "XYZ"
UPRIGHT_COS = np.cos(np.radians(35.0))
STANDING_PELVIS = 0.8  # pelvis height above the feet, in leg lengths, to count as standing


def _positions(motion, positions):
    """``positions`` ``(F, J+E, 3)`` world positions with End Sites (file units), computed
    from ``motion`` when None."""
    return motion.world_positions(include_end_sites=True) if positions is None else positions


def _body(motion):
    """The motion's ``Body``, or None without a head, a foot or a pelvis to measure by."""
    b = body_of(motion.skeleton)
    if b.head is None or not b.foot_points() or b.pelvis is None:
        return None
    return b


def up_vector(motion, positions=None):
    """The median unit feet→head direction ``(3,)`` over the frames, or None when the
    skeleton has no recognisable head and feet."""
    b = _body(motion)
    if b is None:
        return None
    pos = _positions(motion, positions)
    ankles = [b.get("ankle", s) for s in ("L", "R")]
    d = pos[:, b.head] - pos[:, ankles].mean(axis=1)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    ok = n[:, 0] > 0
    if not ok.any():
        return None
    v = np.median(d[ok] / n[ok], axis=0)
    return v / (np.linalg.norm(v) or 1.0)


def up_axis_index(motion, positions=None):
    """Index (0, 1, 2) of the vertical axis: the motion's own ``up_axis`` when known,
    else the axis of the body's feet→head direction; for a skeleton without a body, the
    axis along which the points' extent is largest in most frames."""
    if motion.up_axis:
        return AXES.index(motion.up_axis.upper())
    pos = _positions(motion, positions)
    v = up_vector(motion, pos)
    if v is not None:
        return int(np.argmax(np.abs(v)))
    pts = pos[:, body_of(motion.skeleton).body_points()]
    extent = pts.max(axis=1) - pts.min(axis=1)  # (F, 3)
    return int(np.argmax(np.median(extent, axis=0)))


def _sign(motion, pos, up):
    """+1 if the head is above the feet along +up in most frames, -1 if below."""
    v = up_vector(motion, pos)
    return -1.0 if v is not None and v[up] < 0 else 1.0


def _context(motion, positions, up):
    """(body, positions, up index, sign of up) or None without a body."""
    b = _body(motion)
    if b is None:
        return None
    pos = _positions(motion, positions)
    up = up_axis_index(motion, pos) if up is None else up
    return b, pos, up, _sign(motion, pos, up)


def head_and_feet_heights(motion, positions=None, up=None):
    """Per frame ``(F,)`` the head top's height, the lowest foot point's height and the
    pelvis height along the (signed) up axis, or None without a body."""
    ctx = _context(motion, positions, up)
    if ctx is None:
        return None
    b, pos, up, sgn = ctx
    top, lift = b.head_top()
    top_h = sgn * pos[:, top, up] + (lift or 0.0)
    feet_h = (sgn * pos[:, b.foot_points(), up]).min(axis=1)
    pelvis_h = sgn * pos[:, b.pelvis, up]
    return top_h, feet_h, pelvis_h


def standing_frames(motion, positions=None, up=None):
    """(F,) bool: frames where the body stands (trunk within 35° of vertical, pelvis at
    least 0.8 leg lengths above the lowest foot point); None without a body."""
    ctx = _context(motion, positions, up)
    if ctx is None:
        return None
    b, pos, up, sgn = ctx
    trunk = pos[:, b.head] - pos[:, b.pelvis]
    n = np.linalg.norm(trunk, axis=-1)
    upright = sgn * trunk[:, up] >= UPRIGHT_COS * n
    _, feet_h, pelvis_h = head_and_feet_heights(motion, pos, up)
    legs = b.leg_length()
    extended = pelvis_h - feet_h >= STANDING_PELVIS * legs if legs > 0 else np.ones(len(n), dtype=bool)
    return upright & extended


def body_height(motion, positions=None, up=None):
    """The body's height (file units): median over standing frames (all frames if none
    stands) of the head top above the lowest foot point; without a body, the median
    over frames of the vertical extent of all points."""
    pos = _positions(motion, positions)
    up = up_axis_index(motion, pos) if up is None else up
    hf = head_and_feet_heights(motion, pos, up)
    if hf is None:
        h = pos[..., up].max(axis=1) - pos[..., up].min(axis=1)
        return float(np.median(h))
    top_h, feet_h, _ = hf
    h = top_h - feet_h
    stand = standing_frames(motion, pos, up)
    return float(np.median(h[stand] if stand.any() else h))


def rest_height(skeleton):
    """The body's height (file units) in its rest pose, from the bones alone: the head top
    above the lowest foot point along the feet→head direction of that pose; None without
    a recognisable head, feet and pelvis. Unlike ``body_height`` it does not depend on
    which frames a clip holds (a measure for decisions that must not change where a
    clip is cut), and a rest pose stands straighter than a walk: a few % taller."""
    from mocapfit.motion import Motion  # the motion model sits above the body model

    b = body_of(skeleton)
    if b.head is None or not b.foot_points() or b.pelvis is None:
        return None
    pos = Motion.rest(skeleton).world_positions(include_end_sites=True)[0]
    feet = b.foot_points()
    ankles = [a for a in (b.get("ankle", s) for s in ("L", "R")) if a is not None]
    up = pos[b.head] - pos[ankles].mean(axis=0)
    n = np.linalg.norm(up)
    if not n > 0:
        return None
    up = up / n
    top, lift = b.head_top()
    height = float(pos[top] @ up - (pos[feet] @ up).min()) + (lift or 0.0)
    return height if height > 0 else None


def floor_level(motion, positions=None, up=None):
    """Height of the floor along the up axis (file units): the 1st percentile over
    frames of the lowest foot point (so a calibration frame or a jump does not set
    it); without feet, of the lowest point."""
    pos = _positions(motion, positions)
    up = up_axis_index(motion, pos) if up is None else up
    b = body_of(motion.skeleton)
    pts = b.foot_points() or list(range(pos.shape[1]))
    return float(np.percentile(pos[:, pts, up].min(axis=1), 1.0))


def guess_meters_per_unit(height):
    """(metres per unit, unit name) under which a body ``height`` file units tall is a
    person between 1.0 and 2.3 m, trying cm, m, inches, CMU's 1/0.45 in, mm in that
    order; centimetres when none fits. For files that carry no units (BVH)."""
    for name in GUESSES:
        mpu = UNITS[name]
        if 1.0 <= height * mpu <= 2.3:
            return mpu, name
    return 0.01, "cm"
