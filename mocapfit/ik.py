"""Inverse kinematics per constrained frame, vectorised over frames (ALGORITHM.md §6).

For each frame, all its constraints are solved together, starting from the current
pose and staying near it (the paper's eq. 4, ``sum_i w_i |v_i|^2``):

1. **Torso** (root translation, root and spine rotations, anything not inside a
   constrained limb): damped least squares on rotation-vector increments, weighted by
   the per-joint weights, on two kinds of residual: the error of constrained points
   that are on no limb (e.g. the head), and each constrained limb's *reach deficit* (how
   far its target lies beyond the limb's length from the limb's root), so the torso
   moves only as much as the limbs need.
2. **Limbs** (hip–knee–ankle, shoulder–elbow–wrist, found from the hierarchy): the
   closed-form two-bone solve — the knee angle by the law of cosines, bending the same
   way as the source (never backwards), then the shortest swing of the upper bone and
   the swivel about the root→target axis that keeps the knee nearest where it was.
   Unreachable targets give the straight limb pointing at the target.
3. **Distal** points on a limb below its primary point (toe while the ankle is placed)
   and orientations of limb joints: DLS on, or direct setting of, the joints below the
   knee.

The three steps repeat until every constraint of the frame is met or no longer
improves. Frames with the same set of constrained points are solved as one batch.
"""

import re
from dataclasses import dataclass

import numpy as np

from . import quat
from .constraints import merge_duplicates
from .fk import _chain, world_rotations
from .limits import enforce

_HINGE_NAME = re.compile(
    r"(fore_?arm|low_?arm|lower_?arm|elbow|knee|shin|calf|low_?leg|lower_?leg|^(l|r|left|right)[_ .]?leg$)",
    re.IGNORECASE,
)


# -- the hierarchy ---------------------------------------------------------------------
def _descendants(skel, j):
    """(J,) bool: j and every joint below it."""
    mask = np.zeros(skel.num_joints, dtype=bool)
    mask[j] = True
    for k in range(j + 1, skel.num_joints):
        if mask[skel.parents[k]]:
            mask[k] = True
    return mask


def rotation_chain(skel, point):
    """Joints whose rotation moves ``point`` (a column of the world points), root first."""
    J = skel.num_joints
    if point < J:
        return skel.chain(point)[:-1]
    return skel.chain(int(skel.end_site_parents[point - J]))


def find_limbs(skel):
    """Two-bone limbs ``(upper, mid, end)`` (joint indices) of the skeleton.

    From :mod:`mocapfit.body` where it knows both legs and both arms: per limb the knee
    (elbow) as ``mid``, its parent as ``upper`` and the first joint below it at a
    distinct position as ``end``. Otherwise (a partial body, a tail, a chain of
    anonymous joints) ``_limbs_from_hierarchy``."""
    from .body import body_of

    body = body_of(skel)
    zero = np.linalg.norm(skel.offsets, axis=1) < 1e-9
    found = []
    for side in ("L", "R"):
        for lb in (body.leg(side), body.arm(side)):
            if lb is None:
                break
            m = lb[1]
            end = m
            while True:
                kids = [c for c in skel.children(end) if c in skel.chain(lb[2])]
                if not kids:
                    break
                end = kids[0]
                if not zero[end]:
                    break
            if end != m and not zero[m]:
                found.append((int(skel.parents[m]), m, end))
    if len(found) == 4:
        return sorted(found, key=lambda lb: lb[1])
    return _limbs_from_hierarchy(skel)


def _limbs_from_hierarchy(skel):
    """Two-bone limbs ``(upper, mid, end)`` from names and structure alone.

    ``mid`` is a knee or elbow: a joint named like one (ForeArm, LowArm, Knee, Shin,
    Leg, ...) with a nonzero bone from its parent; else, structurally, the second of the
    joints with distinct positions along an unbranched chain hanging off a branching
    joint (so zero-length joints such as CMU's LHipJoint/LeftShoulder are skipped).
    ``upper`` is the joint above it at a distinct position, ``end`` the first joint below
    it at a distinct position."""
    J = skel.num_joints
    zero = np.linalg.norm(skel.offsets, axis=1) < 1e-9
    nchild = np.bincount(skel.parents[1:], minlength=J)
    limbs = []

    def first_below(m):
        k = m
        while True:
            kids = skel.children(k)
            if not kids:
                return None
            k = max(kids, key=lambda c: np.linalg.norm(skel.offsets[c]))
            if not zero[k]:
                return k

    def above(m):
        # The joint whose rotation swings the upper bone (it sits at the bone's root).
        return int(skel.parents[m])

    for m in range(1, J):
        if _HINGE_NAME.search(skel.names[m]) and not zero[m] and not re.search("up", skel.names[m], re.I):
            end = first_below(m)
            if end is not None:
                limbs.append((above(m), m, end))
    named = {m for _, m, _ in limbs}
    # Structural rule for chains without a named hinge.
    for start in range(1, J):
        if nchild[skel.parents[start]] < 2 and skel.parents[start] != 0:
            continue
        chain, k = [], start
        while True:
            if not zero[k]:
                chain.append(k)
            kids = skel.children(k)
            if len(kids) != 1 or len(chain) >= 3:
                break
            k = kids[0]
        if len(chain) >= 3 and chain[1] not in named and not any(chain[1] in (u, e) for u, _, e in limbs):
            limbs.append((chain[0], chain[1], chain[2]))
    return limbs


def limb_of_point(skel, point, limbs=None):
    """The limb ``(upper, mid, end)`` whose two-bone solve can place ``point``, or None:
    ``mid`` must turn the point and ``end`` must be on its chain (the point is then
    rigid in ``mid``'s frame when the joints below ``mid`` keep their local rotations)."""
    limbs = find_limbs(skel) if limbs is None else limbs
    J = skel.num_joints
    owner_chain = skel.chain(point) if point < J else skel.chain(int(skel.end_site_parents[point - J]))
    best = None
    for lb in limbs:
        u, m, e = lb
        if m in owner_chain and e in owner_chain and (point >= J or point != m) and m != point:
            if best is None or m > best[1]:
                best = lb
    return best


# -- small batched helpers -------------------------------------------------------------
def _skew_apply(v, m):
    """Columns ``(m e_k) x v`` for k=0..2 as a (..., 3, 3) matrix: d(point)/d(rotvec)."""
    # (m e_k) x v = -v x (m e_k) = -skew(v) m
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    z = np.zeros_like(vx)
    sk = np.stack([np.stack([z, -vz, vy], -1), np.stack([vz, z, -vx], -1), np.stack([-vy, vx, z], -1)], -2)
    return -sk @ m


def _unit(v, eps=1e-12):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps), n[..., 0]


def _arc(u, v):
    """Shortest-arc quaternions (..., 4) turning directions u to v (unit or not)."""
    u, _ = _unit(u)
    v, _ = _unit(v)
    c = np.sum(u * v, axis=-1)
    axis = np.cross(u, v)
    # Antiparallel: any axis across u.
    alt = np.cross(u, np.where(np.abs(u[..., :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    axis = np.where((np.linalg.norm(axis, axis=-1) < 1e-9)[..., None] & (c < 0)[..., None], alt, axis)
    axis, s = _unit(axis)
    ang = np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), c)
    ang = np.where(s < 1e-12, np.where(c < 0, np.pi, 0.0), ang)
    return quat.exp(axis * ang[..., None])


class _State:
    """Local pose of a batch of G frames and its world transforms (recomputed lazily)."""

    def __init__(self, skel, translations, rotations):
        self.skel = skel
        self.T = np.array(translations, dtype=float)
        self.R = np.array(rotations, dtype=float)
        self._world = None

    def touch(self):
        self._world = None

    def world(self):
        if self._world is None:
            wp, wm = _chain(self.skel.parents, self.T, self.R)
            par = self.skel.end_site_parents
            if len(par):
                ends = wp[:, par] + np.einsum("feab,eb->fea", wm[:, par], self.skel.end_site_offsets)
                pts = np.concatenate([wp, ends], axis=1)
            else:
                pts = wp
            self._world = (pts, wp, wm)
        return self._world

    def world_quats(self):
        return world_rotations(self.skel.parents, self.R)


# -- the problem of one batch ----------------------------------------------------------
@dataclass
class Settings:
    """Solver settings. tolerance: position error (file units) counted as met;
    orientation_tolerance: radians; length: a body length scale (file units) that makes
    orientation residuals comparable to positions and bounds steps; joint_weights:
    (J+1,) slot 0 root translation, 1+j joint j (larger = moves less, inf = fixed)."""

    tolerance: float
    length: float
    orientation_tolerance: float = np.radians(0.05)
    joint_weights: np.ndarray = None
    limits: object = None
    outer_iterations: int = 8
    dls_iterations: int = 6


def _rows_point(state, k_points, targets, weights, params, root_t, pts, wp, wm, skel, chains):
    """Residual (G, 3K) and Jacobian (G, 3K, n) of point position constraints."""
    G = state.T.shape[0]
    K = len(k_points)
    n = 3 * len(params) + (3 if root_t else 0)
    r = np.zeros((G, 3 * K))
    Jc = np.zeros((G, 3 * K, n))
    for i, p in enumerate(k_points):
        w = weights[:, i, None]
        r[:, 3 * i:3 * i + 3] = w * (targets[:, i] - pts[:, p])
        for col, j in enumerate(params):
            if j in chains[p]:
                Jc[:, 3 * i:3 * i + 3, 3 * col:3 * col + 3] = w[..., None] * _skew_apply(pts[:, p] - wp[:, j], wm[:, j])
        if root_t:
            Jc[:, 3 * i:3 * i + 3, -3:] = w[..., None] * np.eye(3)
    return r, Jc


def _dls(state, params, root_t, build, settings, source_R):
    """A few damped-least-squares steps on rotation vectors of ``params`` (and the root
    translation if ``root_t``); ``build(state)`` returns residual (G, m) and Jacobian
    (G, m, n). Returns the last residual norm (G,)."""
    skel = state.skel
    n = 3 * len(params) + (3 if root_t else 0)
    jw = settings.joint_weights
    winv = np.concatenate([np.repeat(1.0 / jw[1 + np.asarray(params, dtype=int)], 3) if params else np.zeros(0),
                           np.repeat(1.0 / jw[0], 3) if root_t else np.zeros(0)])
    if n == 0 or not np.any(winv > 0):
        r, _ = build(state)
        return np.linalg.norm(r, axis=-1)
    best = None
    for _ in range(settings.dls_iterations):
        r, Jc = build(state)
        res = np.linalg.norm(r.reshape(r.shape[0], -1, 3), axis=-1).max(axis=-1) if r.shape[1] else np.zeros(len(r))
        best = res
        active = res > 0.25 * settings.tolerance
        if not active.any():
            break
        JW = Jc * winv[None, None, :]
        A = JW @ np.swapaxes(Jc, 1, 2)
        m = A.shape[-1]
        lam = 1e-6 * np.trace(A, axis1=1, axis2=2) / m + 1e-12 * settings.length ** 2
        A = A + lam[:, None, None] * np.eye(m)
        y = np.linalg.solve(A, r[..., None])[..., 0]
        delta = np.einsum("gmn,gm->gn", JW, y)
        delta[~active] = 0.0
        # Bound each step: rotations by 0.5 rad, translation by a quarter body length.
        rot = delta[:, :3 * len(params)].reshape(len(delta), -1, 3)
        big = np.max(np.linalg.norm(rot, axis=-1), axis=-1, initial=0.0) / 0.5
        if root_t:
            big = np.maximum(big, np.linalg.norm(delta[:, -3:], axis=-1) / (0.25 * settings.length))
        delta *= (1.0 / np.maximum(big, 1.0))[:, None]
        for col, j in enumerate(params):
            state.R[:, j] = quat.normalize(quat.mul(state.R[:, j], quat.exp(delta[:, 3 * col:3 * col + 3])))
        if root_t:
            state.T[:, 0] += delta[:, -3:]
        if settings.limits is not None:
            state.R = enforce(skel, state.R, settings.limits, source_R)
        state.touch()
    return best


def solve_limb(state, limb, point, target, hinge_axis=None, passes=2):
    """Closed-form two-bone IK of ``limb = (upper, mid, end)`` placing ``point`` at
    ``target (G, 3)`` in every frame of ``state`` (modified in place).

    hinge_axis: (3,) the bend axis in ``upper``'s frame (see ``limits.Hinge``), which
    fixes the bending side where the current limb is straight or bent backwards.
    Unreachable targets leave the limb straight and pointing at the target."""
    skel = state.skel
    u, m, _ = limb
    pu, pm = skel.parents[u], skel.parents[m]
    for _ in range(passes):
        pts, wp, _ = state.world()
        Wq = state.world_quats()
        a, b, c = wp[:, u], wp[:, m], pts[:, point]
        t = np.asarray(target, dtype=float)
        u1, L1 = _unit(b - a)
        u2, L2 = _unit(c - b)
        D = np.linalg.norm(t - a, axis=-1)
        lo = np.abs(L1 - L2)
        d = np.clip(D, lo, L1 + L2)
        cos_beta = np.clip((L1 ** 2 + L2 ** 2 - d ** 2) / np.maximum(2 * L1 * L2, 1e-300), -1.0, 1.0)
        phi_target = np.pi - np.arccos(cos_beta)
        n_cur, s = _unit(np.cross(u1, u2))
        if hinge_axis is not None:
            n_ref = quat.rotate(Wq[:, u], np.asarray(hinge_axis, dtype=float))
        else:
            # Any axis across the upper bone for a straight limb with no known hinge.
            n_ref = np.cross(u1, np.where(np.abs(u1[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 0, 1.0]]))
        n_ref = n_ref - np.sum(n_ref * u1, axis=-1, keepdims=True) * u1
        n_ref, _ = _unit(n_ref)
        use_cur = s > 1e-3
        if hinge_axis is not None:
            use_cur &= np.sum(n_cur * n_ref, axis=-1) > 0
        n = np.where(use_cur[:, None], n_cur, n_ref)
        phi_cur = np.arctan2(np.sum(np.cross(u1, u2) * n, axis=-1), np.sum(u1 * u2, axis=-1))
        knee = quat.exp((phi_target - phi_cur)[:, None] * n)
        c1 = b + quat.rotate(knee, c - b)
        swing = _arc(c1 - a, t - a)
        # Swivel about the root->target axis: keep the knee nearest its current place.
        k, _ = _unit(t - a)
        b1 = quat.rotate(swing, b - a)
        p1 = b1 - np.sum(b1 * k, axis=-1, keepdims=True) * k
        p0 = (b - a) - np.sum((b - a) * k, axis=-1, keepdims=True) * k
        ok = (np.linalg.norm(p1, axis=-1) > 1e-9 * (L1 + 1e-300)) & (np.linalg.norm(p0, axis=-1) > 1e-9 * (L1 + 1e-300))
        psi = np.where(ok, np.arctan2(np.sum(k * np.cross(p1, p0), axis=-1), np.sum(p1 * p0, axis=-1)), 0.0)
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
        if np.all(np.linalg.norm(pts[:, point] - t, axis=-1) <= 1e-12 * (L1 + L2 + 1.0) + np.maximum(D - (L1 + L2), 0)):
            break
    return state


def _errors(state, points, targets, orients, chains=None):
    """Position errors (G, K) (0 where no position) and orientation errors (G, K) radians."""
    pts, _, _ = state.world()
    pos_err = np.where(np.isnan(targets[..., 0]), 0.0, np.linalg.norm(np.nan_to_num(targets) - pts[:, points], axis=-1))
    ori_err = np.zeros_like(pos_err)
    if not np.all(np.isnan(orients)):
        Wq = state.world_quats()
        J = state.skel.num_joints
        for i, p in enumerate(points):
            if p < J and not np.all(np.isnan(orients[:, i, 0])):
                ori_err[:, i] = np.nan_to_num(quat.angle_between(Wq[:, p], orients[:, i]))
    return pos_err, ori_err


def solve_batch(skel, translations, rotations, points, targets, orients, weights, settings,
                source_rotations=None, limbs=None, hinges=None):
    """IK for G frames sharing the constrained points ``points`` (K,).

    translations (G, J, 3), rotations (G, J, 4): the current poses (start and
    reference). targets (G, K, 3) world positions (NaN rows: no position);
    orients (G, K, 4) world quaternions (NaN rows: none); weights (G, K).
    Returns (translations, rotations, position errors (G, K), orientation errors (G, K))."""
    J = skel.num_joints
    limbs = find_limbs(skel) if limbs is None else limbs
    hinges = {} if hinges is None else hinges
    state = _State(skel, translations, rotations)
    points = [int(p) for p in points]
    has_pos = ~np.isnan(targets[:, :, 0]).all(axis=0)
    has_ori = ~np.isnan(orients[:, :, 0]).all(axis=0)
    chains = {p: set(rotation_chain(skel, p)) for p in points}
    # Limb assignment: the position constraint nearest the limb's root is its primary.
    by_limb = {}
    for i, p in enumerate(points):
        if has_pos[i]:
            lb = limb_of_point(skel, p, limbs)
            if lb is not None:
                by_limb.setdefault(lb, []).append(i)
    primaries = {lb: min(ks, key=lambda i: len(chains[points[i]])) for lb, ks in by_limb.items()}
    limb_mask = np.zeros(J, dtype=bool)
    for lb in by_limb:
        limb_mask |= _descendants(skel, lb[0])
    free_pos = [i for i, p in enumerate(points) if has_pos[i] and limb_of_point(skel, p, limbs) is None]
    ori_torso = [i for i, p in enumerate(points) if has_ori[i] and not limb_mask[p]]
    ori_limb = sorted((i for i, p in enumerate(points) if has_ori[i] and limb_mask[p]), key=lambda i: points[i])
    secondaries = [(lb, i) for lb, ks in by_limb.items() for i in ks if i != primaries[lb]]
    torso = sorted({j for i in free_pos for j in chains[points[i]]}
                   | {j for i in ori_torso for j in chains[points[i]] | {points[i]}}
                   | {j for lb in by_limb for j in skel.chain(lb[0])[:-1]})
    torso = [j for j in torso if not limb_mask[j]]
    root_t = bool(free_pos or by_limb)
    jointchains = {j: set(skel.chain(j)[:-1]) for j in {lb[0] for lb in by_limb}}
    L = settings.length
    reach_slack = 1e-3

    def torso_rows(st):
        pts, wp, wm = st.world()
        G = st.T.shape[0]
        blocks_r, blocks_j = [], []
        if free_pos:
            r, Jc = _rows_point(st, [points[i] for i in free_pos], targets[:, free_pos], weights[:, free_pos],
                                torso, root_t, pts, wp, wm, skel, chains)
            blocks_r.append(r)
            blocks_j.append(Jc)
        n = 3 * len(torso) + (3 if root_t else 0)
        for lb, i in primaries.items():
            u, m, _ = lb
            a = wp[:, u]
            reach = (np.linalg.norm(wp[:, m] - a, axis=-1) + np.linalg.norm(pts[:, points[i]] - wp[:, m], axis=-1)) * (1 - reach_slack)
            dvec = targets[:, i] - a
            uhat, dist = _unit(dvec)
            over = dist > reach
            ratio = np.where(over, reach / np.maximum(dist, 1e-300), 1.0)
            w = weights[:, i, None]
            r = np.where(over[:, None], w * dvec * (1 - ratio[:, None]), 0.0)
            drdd = (1 - ratio)[:, None, None] * np.eye(3) + ratio[:, None, None] * uhat[:, :, None] * uhat[:, None, :]
            drdd = np.where(over[:, None, None], drdd, 0.0) * w[..., None]
            Jc = np.zeros((G, 3, n))
            for col, j in enumerate(torso):
                if j in jointchains[u]:
                    Jc[:, :, 3 * col:3 * col + 3] = drdd @ _skew_apply(a - wp[:, j], wm[:, j])
            if root_t:
                Jc[:, :, -3:] = drdd
            blocks_r.append(r)
            blocks_j.append(Jc)
        if ori_torso:
            Wq = st.world_quats()
            for i in ori_torso:
                p = points[i]
                w = weights[:, i, None] * L
                r = w * quat.log(quat.mul(orients[:, i], quat.conj(Wq[:, p])))
                Jc = np.zeros((G, 3, n))
                for col, j in enumerate(torso):
                    if j in chains[p] or j == p:
                        Jc[:, :, 3 * col:3 * col + 3] = w[..., None] * wm[:, j]
                blocks_r.append(r)
                blocks_j.append(Jc)
        if not blocks_r:
            return np.zeros((G, 0)), np.zeros((G, 0, n))
        return np.concatenate(blocks_r, axis=1), np.concatenate(blocks_j, axis=1)

    pos_err, ori_err = _errors(state, points, targets, orients)
    best = (state.T.copy(), state.R.copy(), pos_err, ori_err)
    best_score = np.maximum(pos_err.max(axis=1, initial=0), ori_err.max(axis=1, initial=0) * L)
    for _ in range(settings.outer_iterations):
        if (torso or root_t) and (free_pos or primaries or ori_torso):
            _dls(state, torso, root_t, torso_rows, settings, source_rotations)
        for lb, i in primaries.items():
            solve_limb(state, lb, points[i], targets[:, i], hinges.get(lb))
        if ori_limb:
            Wq = state.world_quats()
            for i in ori_limb:
                p = points[i]
                par = skel.parents[p]
                pq = quat.identity((len(Wq),)) if par < 0 else Wq[:, par]
                state.R[:, p] = quat.normalize(quat.mul(quat.conj(pq), orients[:, i]))
                Wq = state.world_quats()
            state.touch()
        for lb, i in secondaries:
            p = points[i]
            below = _descendants(skel, lb[1])
            params = [j for j in rotation_chain(skel, p) if below[j] and j != lb[1]
                      and j not in chains[points[primaries[lb]]]]
            if params:
                _dls(state, params, False,
                     lambda st, i=i, params=params: _rows_point(st, [points[i]], targets[:, [i]], weights[:, [i]],
                                                                params, False, *st.world(), skel, chains),
                     settings, source_rotations)
        if settings.limits is not None:
            state.R = enforce(skel, state.R, settings.limits, source_rotations)
            state.touch()
        pos_err, ori_err = _errors(state, points, targets, orients)
        score = np.maximum(pos_err.max(axis=1, initial=0), ori_err.max(axis=1, initial=0) * L)
        better = score < best_score
        best[0][better] = state.T[better]
        best[1][better] = state.R[better]
        best[2][better] = pos_err[better]
        best[3][better] = ori_err[better]
        best_score = np.minimum(score, best_score)
        if np.all((best[2] <= settings.tolerance) & (best[3] <= settings.orientation_tolerance)):
            break
    T, R, pe, oe = best
    return T, R, pe, oe


def solve(motion, frame_constraints, settings, source_rotations=None, hinges=None):
    """IK for a list of frames.

    motion: the current poses, one per entry of ``frame_constraints`` (a list, same
    length, of lists of ``Constraint``). source_rotations: (G, J, 4) reference poses for
    joint limits measured from the source. Frames with the same constrained points are
    solved together. Returns (translations (G, J, 3), rotations (G, J, 4), per-frame
    lists of (position error, orientation error) per constraint)."""
    skel = motion.skeleton
    limbs = find_limbs(skel)
    if hinges is None and settings.limits is not None:
        hinges = {(h.upper, h.mid, h.end): h.axis for h in settings.limits.hinges}
    T = motion.translations.copy()
    R = motion.rotations.copy()
    errs = [None] * len(frame_constraints)
    # Several constraints on one point at one frame: one target, their weighted mean.
    frame_constraints = [merge_duplicates(cs) for cs in frame_constraints]
    groups = {}
    for g, cs in enumerate(frame_constraints):
        sig = tuple((c.point, c.position is not None, c.orientation is not None) for c in cs)
        groups.setdefault(sig, []).append(g)
    for sig, rows in groups.items():
        rows = np.asarray(rows)
        pts = sorted({p for p, _, _ in sig})
        K = len(pts)
        tg = np.full((len(rows), K, 3), np.nan)
        oq = np.full((len(rows), K, 4), np.nan)
        wt = np.ones((len(rows), K))
        slot = {p: i for i, p in enumerate(pts)}
        for r, g in enumerate(rows):
            for c in frame_constraints[g]:
                i = slot[c.point]
                wt[r, i] = c.weight
                if c.position is not None:
                    tg[r, i] = c.position
                if c.orientation is not None:
                    oq[r, i] = quat.normalize(np.asarray(c.orientation, dtype=float))
        src = None if source_rotations is None else source_rotations[rows]
        Tg, Rg, pe, oe = solve_batch(skel, T[rows], R[rows], pts, tg, oq, wt, settings, src, limbs, hinges)
        T[rows] = Tg
        R[rows] = Rg
        for r, g in enumerate(rows):
            errs[g] = {p: (pe[r, slot[p]], oe[r, slot[p]]) for p in pts}
    return T, R, errs
