"""The closed-form two-bone IK of one limb, vectorised over frames (docs/algorithm.md §6.3, the
IK's step 2): the mid joint's angle by the law of cosines, bending the way the limb
already bends (or its hinge's way), then the shortest swing of the upper bone and the
swivel about the root->target axis that keeps the mid joint nearest where it was.
``state`` is the IK's batch state (``ik``'s: ``T``, ``R``, ``world()``, ``world_quats()``,
``touch()``, ``rows(idx)``, ``touch_rows(idx, part)``)."""

import numpy as np

from mocapfit import quat

# A limb bent by less than this (sine of the angle) counts as straight: its bend plane
# comes from the hinge axis instead.
STRAIGHT_SINE = 1e-3


def unit(v, eps=1e-12):
    """``(v / |v|, |v|)`` for vectors ``v (..., 3)``: unit vectors (..., 3) and lengths (...,);
    a vector shorter than ``eps`` is divided by ``eps``, not by zero."""
    n = quat.norm(v, keepdims=True)
    return v / np.maximum(n, eps), n[..., 0]


def _arc(u, v):
    """Shortest-arc quaternions (..., 4) turning directions u to v (unit or not)."""
    u, _ = unit(u)
    v, _ = unit(v)
    c = np.sum(u * v, axis=-1)
    axis = quat.cross(u, v)
    # Antiparallel: any axis across u.
    alt = quat.cross(u, np.where(np.abs(u[..., :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    axis = np.where((quat.norm(axis) < 1e-9)[..., None] & (c < 0)[..., None], alt, axis)
    axis, s = unit(axis)
    ang = np.arctan2(quat.norm(quat.cross(u, v)), c)
    ang = np.where(s < 1e-12, np.where(c < 0, np.pi, 0.0), ang)
    return quat.exp(axis * ang[..., None])


def solve_limb(state, limb, point, target, hinge_axis=None, passes=2, frames=None):
    """Closed-form two-bone IK of ``limb = (upper, mid, end)`` placing ``point`` at
    ``target (G, 3)`` in every frame of ``state`` (modified in place), or only in the
    frames where ``frames (G,) bool`` is set.

    hinge_axis: (3,) the bend axis in ``upper``'s frame (see ``limits.Hinge``), which
    fixes the bending side where the current limb is straight or bent backwards.
    Unreachable targets leave the limb straight and pointing at the target."""
    todo = np.ones(state.T.shape[0], dtype=bool) if frames is None else np.asarray(frames, dtype=bool).copy()
    target = np.asarray(target, dtype=float)
    for _ in range(passes):  # a second pass only for frames the first left off target
        idx = np.flatnonzero(todo)
        if not len(idx):
            break
        part = state.rows(idx) if len(idx) < len(todo) else state
        met = _two_bone_pass(part, limb, point, target[idx], hinge_axis)
        if part is not state:
            state.R[idx] = part.R
            state.touch_rows(idx, part)
        todo[idx[met]] = False
    return state


def _two_bone_pass(state, limb, point, t, hinge_axis):
    """One closed-form pass of ``solve_limb`` over every frame of ``state``, targets
    ``t (G, 3)``; returns (G,) bool, the frames whose point is now on target (or as near
    as the limb reaches)."""
    skel = state.skel
    u, m, _ = limb
    pu, pm = skel.parents[u], skel.parents[m]
    pts, wp, _ = state.world()
    Wq = state.world_quats([m])  # the chain down to the mid joint: u, pm, pu are on it
    a, b, c = wp[:, u], wp[:, m], pts[:, point]
    u1, L1 = unit(b - a)
    u2, L2 = unit(c - b)
    D = quat.norm(t - a)
    lo = np.abs(L1 - L2)
    d = np.clip(D, lo, L1 + L2)
    cos_beta = np.clip((L1 ** 2 + L2 ** 2 - d ** 2) / np.maximum(2 * L1 * L2, 1e-300), -1.0, 1.0)
    phi_target = np.pi - np.arccos(cos_beta)
    n_cur, s = unit(quat.cross(u1, u2))
    if hinge_axis is not None:
        n_ref = quat.rotate(Wq[:, u], np.asarray(hinge_axis, dtype=float))
    else:
        # Any axis across the upper bone for a straight limb with no known hinge.
        n_ref = quat.cross(u1, np.where(np.abs(u1[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 0, 1.0]]))
    n_ref = n_ref - np.sum(n_ref * u1, axis=-1, keepdims=True) * u1
    n_ref, _ = unit(n_ref)
    use_cur = s > STRAIGHT_SINE
    if hinge_axis is not None:
        use_cur &= np.sum(n_cur * n_ref, axis=-1) > 0
    n = np.where(use_cur[:, None], n_cur, n_ref)
    phi_cur = np.arctan2(np.sum(quat.cross(u1, u2) * n, axis=-1), np.sum(u1 * u2, axis=-1))
    knee = quat.exp((phi_target - phi_cur)[:, None] * n)
    c1 = b + quat.rotate(knee, c - b)
    swing = _arc(c1 - a, t - a)
    # Swivel about the root->target axis: keep the knee nearest its current place.
    k, _ = unit(t - a)
    b1 = quat.rotate(swing, b - a)
    p1 = b1 - np.sum(b1 * k, axis=-1, keepdims=True) * k
    p0 = (b - a) - np.sum((b - a) * k, axis=-1, keepdims=True) * k
    ok = (quat.norm(p1) > 1e-9 * (L1 + 1e-300)) & (quat.norm(p0) > 1e-9 * (L1 + 1e-300))
    psi = np.where(ok, np.arctan2(np.sum(k * quat.cross(p1, p0), axis=-1), np.sum(p1 * p0, axis=-1)), 0.0)
    turn = quat.mul(quat.exp(psi[:, None] * k), swing)
    Wm_new = quat.mul(knee, Wq[:, m])
    Wu_new = quat.mul(turn, Wq[:, u])
    # Local rotations: mid's parent frame turns with the upper joint when pm == u.
    if pm == u:
        state.R[:, m] = quat.normalize(quat.mul(quat.conj(Wq[:, u]), Wm_new))
    else:
        state.R[:, m] = quat.normalize(quat.mul(quat.conj(Wq[:, pm]), Wm_new))
    par_q = quat.identity((len(a),)) if pu < 0 else Wq[:, pu]
    state.R[:, u] = quat.normalize(quat.mul(quat.conj(par_q), Wu_new))
    state.touch()
    pts, _, _ = state.world()
    return quat.norm(pts[:, point] - t) <= 1e-12 * (L1 + L2 + 1.0) + np.maximum(D - (L1 + L2), 0)
