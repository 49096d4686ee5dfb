"""BVH channel layout and Euler angles: a motion's rotations as the Euler triples of
each joint's rotation channels, and back.

Layout: a joint's ``Skeleton.channels`` list its position channels (``Xposition``...)
and rotation channels (``Zrotation``...) in file order; the rotation channels' axes
read left to right are the intrinsic Euler order (``"ZYX"``: R = Rz·Ry·Rx). Channel
values ``(F, C)`` list the joints' channels either in depth-first file order (what
``channel_values`` returns and a BVH file holds) or joint by joint in skeleton index
order (what ``build_motion`` reads). Angles are in degrees.

Euler conversion (``from_euler``, ``to_euler``) is closed form for the six Tait-Bryan
orders, without scipy (imported only for proper Euler orders and rows at gimbal lock):
writing a BVH file never imports it. ``to_euler`` picks, of the equivalent triples,
the one nearest the source's own (``Motion.euler_hint``) or else one continuous over
frames.
"""

import warnings

import numpy as np

from mocapfit import quat
from mocapfit.motion import Motion

CHANNEL_NAMES = {
    name.lower(): name
    for name in ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
}


# ------------------------------------------------------------------ Euler angles
def _rotation():
    """scipy's ``Rotation``, imported on first use: it costs about 0.35 s, which every
    command (even ``--help``) would otherwise pay at start-up."""
    from scipy.spatial.transform import Rotation

    return Rotation


# sin/cos of whole degrees, tabulated: a half-angle is split into whole degrees (table)
# and a remainder of at most half a degree (short Taylor series, error < 1e-18), which
# is several times cheaper than numpy's sin and cos and as accurate (~1e-16).
_SPAN = 1080  # whole half-angle degrees tabulated, -_SPAN .. _SPAN
_SIN_DEG = np.sin(np.arange(-_SPAN, _SPAN + 1) * (np.pi / 180.0))
_COS_DEG = np.cos(np.arange(-_SPAN, _SPAN + 1) * (np.pi / 180.0))
_CHUNK = 8192  # rotations per pass: temporaries stay in cache (and out of fresh pages)


def _half_sincos(angles_deg):
    """``sin`` and ``cos`` of half of each angle (degrees), same shape as the input."""
    h = angles_deg * 0.5
    if h.size and not (-_SPAN <= h.min() and h.max() <= _SPAN):
        h = np.remainder(h, 360.0)  # only for angles past +-2160 degrees
    n = np.rint(h)
    x = h - n
    x *= np.pi / 180.0  # |x| <= pi/360
    x2 = x * x
    sx = x2 * (1.0 / 120.0)  # sin x = x + x x2 (-1/6 + x2/120)
    sx -= 1.0 / 6.0
    sx *= x2
    sx *= x
    sx += x
    cx = x2 * (-1.0 / 720.0)  # cos x = 1 + x2 (-1/2 + x2 (1/24 - x2/720))
    cx += 1.0 / 24.0
    cx *= x2
    cx -= 0.5
    cx *= x2
    cx += 1.0
    n += _SPAN
    k = n.astype(np.intp)
    sn, cn = np.take(_SIN_DEG, k), np.take(_COS_DEG, k)  # (take: a third faster than indexing)
    s = sn * cx
    s += cn * sx
    cx *= cn
    sx *= sn
    cx -= sx
    return s, cx


def from_euler(angles_deg, order):
    """Intrinsic Euler angles ``(..., 3)`` in degrees, axes as in ``order`` (e.g. "ZYX",
    meaning R = Rz·Ry·Rx as BVH channels list them) -> quaternions ``(..., 4)``.

    Equals scipy's ``Rotation.from_euler(order.upper(), ..., degrees=True)`` within
    1e-15 (a test checks it) at a fraction of its cost, which matters when a BVH parse
    converts 10^5 rotations: the closed-form product of the three axis quaternions,
    with the half-angle sines and cosines from ``_half_sincos``.
    """
    a = np.asarray(angles_deg, dtype=float)
    lead = a.shape[:-1]
    if sorted(order.upper()) != ["X", "Y", "Z"]:  # proper Euler (e.g. "ZXZ"): not BVH's
        return _rotation().from_euler(order.upper(), a.reshape(-1, 3), degrees=True).as_quat().reshape(lead + (4,))
    # (rows, n, 3) without copying a strided input (e.g. BVH channel columns); chunks of rows.
    rows = a.reshape((-1,) + a.shape[-2:]) if a.ndim >= 3 else a.reshape(-1, 1, 3)
    out = np.empty(rows.shape[:2] + (4,))
    i, j, k = ("XYZ".index(axis) for axis in order.upper())
    sigma = 1.0 if (j - i) % 3 == 1 else -1.0  # e_i x e_j = sigma e_k
    step = max(1, _CHUNK // max(rows.shape[1], 1))
    for r0 in range(0, len(rows), step):
        # Axis-major and contiguous: every step below runs on flat arrays in cache.
        s, c = _half_sincos(np.ascontiguousarray(np.moveaxis(rows[r0:r0 + step], -1, 0)).reshape(3, -1))
        s1, s2, s3 = s
        c1, c2, c3 = c
        # q_i q_j = w0 + xa e_i + xb e_j + xc e_k, then times q_k = c3 + s3 e_k
        w0, xa, xb, xc = c1 * c2, s1 * c2, c1 * s2, s1 * s2
        if sigma < 0:
            xc *= -1.0
        o = out[r0:r0 + step].reshape(-1, 4)
        ss3 = s3 if sigma > 0 else -s3  # (sigma * s3, exactly: once, not per use)
        o[:, i] = c3 * xa + ss3 * xb
        o[:, j] = c3 * xb - ss3 * xa
        o[:, k] = c3 * xc + w0 * s3
        o[:, 3] = w0 * c3 - xc * s3
    return out.reshape(lead + (4,))


def _other_branch(e):
    """The second Tait-Bryan triple of the same rotation: (a+180, 180-b, c+180)."""
    o = e + np.array([180.0, 0.0, 180.0])
    o[..., 1] = 180.0 - e[..., 1]
    return o


def _nearest(canon, ref):
    """Of the triples equivalent to ``canon`` (two branches, each angle modulo 360),
    the one nearest ``ref`` (same shape)."""
    c0 = canon + 360.0 * np.round((ref - canon) / 360.0)
    other = _other_branch(canon)
    c1 = other + 360.0 * np.round((ref - other) / 360.0)
    d0 = np.abs(c0 - ref).sum(axis=-1, keepdims=True)
    d1 = np.abs(c1 - ref).sum(axis=-1, keepdims=True)
    return np.where(d1 < d0 - 1e-9, c1, c0)


def _continuous(canon):
    """Euler triples ``(F, ..., 3)`` made continuous over axis 0: the branch toggles
    where the other branch is nearer the previous frame, then angles are unwrapped."""
    if len(canon) < 2:
        return canon.copy()
    other = _other_branch(canon)

    def wrapdist(a, b):
        d = (a - b + 180.0) % 360.0 - 180.0
        return np.abs(d).sum(axis=-1)

    keep = wrapdist(canon[1:], canon[:-1])
    toggle = wrapdist(canon[1:], other[:-1]) < keep - 1e-9
    # The branch of frame f, relative to canonical, is the parity of the toggles so far.
    branch = np.concatenate([np.zeros_like(toggle[:1]), np.cumsum(toggle, axis=0) % 2 == 1])
    chosen = np.where(branch[..., None], other, canon)
    steps = np.round(np.diff(chosen, axis=0) / 360.0)
    chosen[1:] -= 360.0 * np.cumsum(steps, axis=0)
    return chosen


def _canonical_euler(q, order):
    """Unit quaternions ``(N, 4)`` -> intrinsic Euler angles ``(N, 3)`` in degrees for the
    axis order ``order`` (e.g. "ZYX": R = Rz·Ry·Rx), the triple scipy's ``as_euler``
    returns (first and last angle in (-180, 180], middle in [-90, 90]).

    For the six Tait-Bryan orders (every BVH order) this is closed form from the
    rotation matrix, without scipy (whose import costs more than writing a clip): with
    i, j, k the axes and s = +1 for a cyclic order, -1 otherwise, the middle angle is
    atan2(s·R_ik, hypot(R_ii, R_ij)) (accurate near ±90°, unlike asin), the first
    atan2(-s·R_jk, R_kk) and the last atan2(-s·R_ij, R_ii): within 1e-11 degrees of scipy's.
    Rows within 0.006° of gimbal lock (cos of the middle angle < 1e-4: the first and
    last angles lose digits there, and their split is a convention) and proper Euler
    orders ("ZXZ") are left to scipy."""
    if sorted(order) != ["X", "Y", "Z"]:
        return _scipy_euler(q, order)
    i, j, k = ("XYZ".index(axis) for axis in order)
    s = 1.0 if (j - i) % 3 == 1 else -1.0
    m = quat.to_matrix(q)
    cos_mid = np.hypot(m[:, i, i], m[:, i, j])
    out = np.degrees(np.stack([np.arctan2(-s * m[:, j, k], m[:, k, k]),
                               np.arctan2(s * m[:, i, k], cos_mid),
                               np.arctan2(-s * m[:, i, j], m[:, i, i])], axis=-1))
    locked = cos_mid < 1e-4
    if locked.any():
        out[locked] = _scipy_euler(q[locked], order)
    return out


def _scipy_euler(q, order):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal-lock warning: the triple is still valid
        return _rotation().from_quat(q).as_euler(order, degrees=True)


def to_euler(q, order, hint_deg=None):
    """Quaternions ``(F, ..., 4)`` -> intrinsic Euler angles ``(F, ..., 3)`` in degrees.

    Rows (axis 0, frames) are chosen continuous over frames: no +-180 flips, angles
    unwrapped past +-180 where the motion goes there; the first row is scipy's
    canonical triple. Where ``hint_deg`` (same shape, NaN = no hint) is given, the
    triple nearest the hint is taken instead, and rows without one continue from the
    row before them. This is how a BVH read keeps its source's exact channel values.
    """
    q = np.asarray(q, dtype=float)
    lead = q.shape[:-1]
    canon = _canonical_euler(q.reshape(-1, 4), order.upper()).reshape(lead + (3,))
    if canon.ndim == 1:
        return canon if hint_deg is None else _nearest(canon, np.asarray(hint_deg, float))
    if hint_deg is None:
        return _continuous(canon)
    hint = np.asarray(hint_deg, dtype=float)
    have = ~np.isnan(hint).any(axis=-1)
    if have.all():  # every row its hint's nearest: no continuity pass to make
        return _nearest(canon, hint)
    out = np.where(have[..., None], _nearest(canon, np.where(have[..., None], hint, canon)), _continuous(canon))
    # Re-anchor each run of unhinted frames (per trailing index) on the frame before it.
    flat_have = have.reshape(len(have), -1)
    flat_out = out.reshape(len(out), -1, 3)
    for col in np.flatnonzero(~flat_have.all(axis=0)):
        h = flat_have[:, col]
        starts = np.flatnonzero(~h & np.concatenate([[True], h[:-1]]))
        for s in starts:
            if s == 0:
                continue
            e = s + np.argmax(h[s:]) if h[s:].any() else len(h)
            run = flat_out[s:e, col]
            first = _nearest(run[0], flat_out[s - 1, col])
            if np.abs((first - run[0] + 180.0) % 360.0 - 180.0).max() > 1e-6:
                run = _other_branch(run)
            run = run + 360.0 * np.round((first - run[0]) / 360.0)
            flat_out[s:e, col] = run
    return flat_out.reshape(out.shape)


# ----------------------------------------------------------------- channel layout
def build_motion(skel, values, frame_time):
    """The Motion of channel values ``values (F, C)`` (columns joint by joint in skeleton
    index order, each joint's channels in its own order; lengths in file units, angles
    in degrees) on ``skel``, with ``frame_time`` (Fraction, seconds). Position channels
    replace a joint's offset; the rotation channels become its rotations and, as read,
    its ``euler_hint`` (NaN for a joint without rotation channels)."""
    F, J = values.shape[0], skel.num_joints
    translations = np.empty((F, J, 3))
    translations[:] = skel.offsets
    rot_cols = np.zeros((J, 3), dtype=np.intp)
    orders = [""] * J
    col = 0
    for j, chans in enumerate(skel.channels):
        pos = [i for i, c in enumerate(chans) if c.endswith("position")]
        rot = [i for i, c in enumerate(chans) if c.endswith("rotation")]
        if pos:
            translations[:, j, ["XYZ".index(chans[i][0]) for i in pos]] = values[:, [col + i for i in pos]]
        if rot:
            rot_cols[j] = [col + i for i in rot]
            orders[j] = "".join(chans[i][0] for i in rot)
        col += len(chans)
    # The hint is the rotation channels as read, in channel order; from_euler reads the
    # same array. On the usual layout (rotations in one run of columns) it is a view.
    first = rot_cols[0, 0]
    if all(orders) and np.array_equal(rot_cols.ravel(), np.arange(first, first + 3 * J)):
        hint = values[:, first:first + 3 * J].reshape(F, J, 3)
    else:
        hint = np.full((F, J, 3), np.nan)
        have = [j for j in range(J) if orders[j]]
        hint[:, have] = values[:, rot_cols[have]]
    groups = {}
    for j, order in enumerate(orders):
        if order:
            groups.setdefault(order, []).append(j)
    if len(groups) == 1 and all(orders):
        rotations = from_euler(hint, orders[0])
    else:
        rotations = quat.identity((F, J))
        for order, joints in groups.items():
            rotations[:, joints] = from_euler(hint[:, joints], order)
    return Motion(skel, translations, rotations, frame_time, euler_hint=hint)


def channel_values(motion, exact_hints=False):
    """(F, C) BVH channel values of a motion (lengths in its units, angles in degrees),
    joints in depth-first file order, Euler triples as ``to_euler`` picks them (nearest
    ``euler_hint`` where there is one).

    exact_hints: the source's own numbers where they agree: the hint itself wherever
    ``to_euler``'s triple lies within 1e-9 (relative) of it, as the USD writer stores
    them. Where the hint gives the rotation (``from_euler`` of it within 1e-13 of the
    quaternion, as for every motion the BVH reader makes) away from gimbal lock,
    ``to_euler``'s triple lies within 1e-10 degrees of it, so the hint is taken without
    computing it. (A BVH file prints ``to_euler``'s own digits: its writer keeps them.)

    Returns the values and the joint indices in the order they are written.
    """
    skel = motion.skeleton
    order = dfs_order(skel)
    F = motion.num_frames
    cols = []
    euler = {}
    groups = {}
    for j in order:
        rot = "".join(c[0] for c in skel.channels[j] if c.endswith("rotation"))
        if rot:
            groups.setdefault(rot, []).append(j)
    for rot, joints in groups.items():
        e = _euler(motion, joints, rot, exact_hints)
        for k, j in enumerate(joints):
            euler[j] = e[:, k]
    for j in order:
        ri = 0
        for c in skel.channels[j]:
            axis = "XYZ".index(c[0])
            if c.endswith("position"):
                cols.append(motion.translations[:, j, axis])
            else:
                cols.append(euler[j][:, ri])
                ri += 1
    values = np.stack(cols, axis=1) if cols else np.zeros((F, 0))
    return values, order


# Frames per block of the Euler conversion when every frame has a hint.
_EULER_BLOCK = 8192


def _euler(motion, joints, order, exact_hints=False):
    """Euler angles ``(F, len(joints), 3)`` in degrees of ``joints`` (one rotation
    order), as ``to_euler`` chooses them. Where every frame has a hint (a motion
    the reader made), each frame's triple depends on that frame alone, so frames go a
    block at a time and the conversion's temporaries stay a block's (about 5x a
    block's rotations; at once they peaked at 2.6x the whole result); otherwise at
    once (unhinted frames continue from the frames before them). ``exact_hints``: see
    ``channel_values``; where every hint is taken the result is the hints' columns
    themselves (a view where the joints are one run of columns, else a copy)."""
    F = motion.num_frames
    hint = motion.euler_hint
    if list(joints) == list(range(joints[0], joints[0] + len(joints))):
        joints = slice(joints[0], joints[0] + len(joints))  # (views, not copies: e.g. one order for all joints)
    blocks = [(f0, min(f0 + _EULER_BLOCK, F)) for f0 in range(0, F, _EULER_BLOCK)]
    if hint is None or any(np.isnan(hint[f0:f1, joints]).any() for f0, f1 in blocks):
        if hint is None:
            return to_euler(motion.rotations[:, joints], order)
        h = hint[:, joints]
        out = to_euler(motion.rotations[:, joints], order, h)
        return _snapped(out, h) if exact_hints else out
    out = None  # (made at the first block whose hints are not all taken: until then they are the result)
    for f0, f1 in blocks:
        q, h = motion.rotations[f0:f1, joints], hint[f0:f1, joints]
        given = _hint_gives(q, h, order) if exact_hints else None
        if out is None:
            if given is not None and given.all():
                continue
            out = np.empty((F, h.shape[1], 3))
            out[:f0] = hint[:f0, joints]
        if given is None:
            out[f0:f1] = to_euler(q, order, h)
            continue
        out[f0:f1] = h
        if not given.all():
            out[f0:f1][~given] = _snapped(to_euler(q[~given], order, h[~given]), h[~given])
    # (the hints' columns where they give every rotation, maybe a view: the caller copies them)
    return hint[:, joints] if out is None else out


def _snapped(euler, hint):
    """``euler`` with each angle that lies within 1e-9 (relative, at least absolute) of
    its ``hint`` replaced by the hint (NaN: no hint)."""
    same = np.abs(euler - hint) <= 1e-9 * np.maximum(1.0, np.abs(hint))  # False where NaN
    return np.where(same, hint, euler)


# Away from gimbal lock (|cos| of the middle angle above this), the closed-form Euler
# angles of a rotation are good to about 1e-16 / cos rad: 6e-12 degrees here.
_HINT_COS_MIN = 1e-3


def _hint_gives(q, hint, order):
    """``(...)`` bool: whether the Euler triple ``hint (..., 3)`` (degrees) gives the unit
    quaternion ``q (..., 4)`` (either sign) within 1e-13 (Euclidean), away from gimbal lock: there
    ``to_euler(q, order, hint)`` is the hint to within 1e-10 degrees."""
    if sorted(order.upper()) != ["X", "Y", "Z"]:
        return np.zeros(q.shape[:-1], dtype=bool)
    made = from_euler(hint, order)
    # Equal bit for bit (what the reader made): distance 0. Only the others are measured,
    # so that a clip's worth of differences (a fresh array, page faults) is not made.
    same = made == q
    # (a reduction over an axis of 4 costs ten times one over the whole array)
    near = np.ones(same.shape[:-1], dtype=bool) if same.all() else same.all(axis=-1)
    for sign in (-1.0, 1.0):  # (distances to q, then to -q for the rows still unmatched)
        if near.all():
            break
        d = made[~near] + sign * q[~near]
        # (squared distances by einsum: a reduction over the last axis of 4 costs several times more)
        near[~near] = np.einsum("...i,...i->...", d, d) <= 1e-26
    middle = hint[..., 1]
    # |cos| of a middle angle within 89.9 degrees is above 1.7e-3: cosines only of the others
    away = np.abs(middle) < 89.9
    away[~away] = np.abs(np.cos(np.radians(middle[~away]))) > _HINT_COS_MIN
    return near & away


def dfs_order(skel):
    """Joint indices in depth-first pre-order, children in index order."""
    kids = joint_children(skel)
    out, stack = [], [0]
    while stack:
        j = stack.pop()
        out.append(j)
        stack.extend(reversed(kids[j]))
    return out


def joint_children(skel):
    """Per joint, its children in index order."""
    kids = [[] for _ in range(skel.num_joints)]
    for j, p in enumerate(skel.parents[1:].tolist(), 1):
        kids[p].append(j)
    return kids
