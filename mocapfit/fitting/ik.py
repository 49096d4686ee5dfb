"""Inverse kinematics per constrained frame, vectorised over frames (docs/algorithm.md §6).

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
improves. Frames are solved as one batch over the union of their constrained points,
each frame with its own rows, unknowns and steps (``_Roles``), so that a batch gives every
frame the pose it would get alone.
"""

from dataclasses import dataclass, replace

import numpy as np

from mocapfit import quat
from mocapfit.body import descendants, find_limbs, limb_of_point, point_chains, rotation_chain
from mocapfit.fk import ancestors, world_rotations, world_transforms

from .constraints import merge_duplicates
from .limits import enforce
from .twobone import solve_limb, unit

# A limb's reach counts as this fraction short of its length: the torso then brings a
# target into reach with a margin the two-bone solve needs at full stretch.
REACH_SLACK = 1e-3
# A DLS frame is done when its residual is below this fraction of the tolerance.
DLS_DONE_FRACTION = 0.25
# DLS steps are bounded: rotations by this many radians, the root by this fraction of
# the body length.
MAX_ROTATION_STEP = 0.5
MAX_ROOT_STEP_OF_LENGTH = 0.25
BATCH_FRAMES = 2048

# -- small batched helpers -------------------------------------------------------------
def _skew_apply(v, m):
    """Columns ``(m e_k) x v`` for k=0..2 as a (..., 3, 3) matrix: d(point)/d(rotvec)."""
    # (m e_k) x v = -v x (m e_k) = -skew(v) m
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    sk = np.zeros(v.shape + (3,), dtype=v.dtype)
    sk[..., 0, 1], sk[..., 0, 2] = -vz, vy
    sk[..., 1, 0], sk[..., 1, 2] = vz, -vx
    sk[..., 2, 0], sk[..., 2, 1] = -vy, vx
    return -sk @ m


class _State:
    """Local pose of a batch of G frames and its world transforms (recomputed lazily).
    joints: None, or the joints whose world transforms the solve reads (``fk.ancestors``
    of its constrained points): only theirs are computed, the others are NaN."""

    def __init__(self, skel, translations, rotations, joints=None):
        self.skel = skel
        self.T = np.array(translations, dtype=float)
        self.R = np.array(rotations, dtype=float)
        self.joints = joints
        self._world = None
        self._quats = None
        self._quats_of = {}

    def rows(self, idx):
        """A state of the frames ``idx`` only (copies of their poses), with the rows of
        the world transforms cached so far (FK is per frame: the same bits)."""
        st = _State(self.skel, self.T[idx], self.R[idx], self.joints)
        if self._world is not None:
            st._world = tuple(a[idx] for a in self._world)
        if self._quats is not None:
            st._quats = self._quats[idx]
        st._quats_of = {k: q[idx] for k, q in self._quats_of.items()}
        return st

    def touch_rows(self, idx, part):
        """Frames ``idx`` changed to the poses of ``part`` (a ``rows(idx)`` state): their
        world transforms taken from ``part``'s cache where both have one (the others'
        stay), else all forgotten."""
        world = self._world
        self.touch()
        if world is not None and part._world is not None:
            for a, b in zip(world, part._world):
                a[idx] = b
            self._world = world

    def touch(self):
        """Forget the cached world transforms (after ``T`` or ``R`` changed)."""
        self._world = None
        self._quats = None
        self._quats_of = {}

    def world(self):
        """``(points (B, P, 3), joint positions (B, J, 3), joint matrices (B, J, 3, 3))``
        in world space (P: joints, then End Sites), cached until ``touch``."""
        if self._world is None:
            wp, wm = world_transforms(self.skel, self.T, self.R, self.joints)
            par = self.skel.end_site_parents
            if len(par):
                ends = wp[:, par] + np.einsum("feab,eb->fea", wm[:, par], self.skel.end_site_offsets)
                pts = np.concatenate([wp, ends], axis=1)
            else:
                pts = wp
            self._world = (pts, wp, wm)
        return self._world

    def world_quats(self, upto=None):
        """(B, J, 4) world joint rotations, quaternions (x, y, z, w), cached until
        ``touch``. upto: None, or the joints whose rotations are read: only their chains
        are composed (the others NaN; the same bits for these), unless all are cached."""
        if self._quats is None and upto is not None:
            want = {int(j) for j in upto}
            for chains, q in self._quats_of.items():  # any composed so far that has them
                if want <= chains:
                    return q
            anc = ancestors(self.skel.parents, sorted(want))
            q = self._quats_of[frozenset(int(j) for j in anc)] = world_rotations(self.skel.parents, self.R, anc)
            return q
        if self._quats is None:
            self._quats = world_rotations(self.skel.parents, self.R, self.joints)
        return self._quats


# -- the problem of one batch ----------------------------------------------------------
@dataclass
class Settings:
    """Solver settings. tolerance: position error (file units) counted as met;
    orientation_tolerance: radians; length: a body length scale (file units) that makes
    orientation residuals comparable to positions and bounds steps; joint_weights:
    (J+1,) slot 0 root translation, 1+j joint j (larger = moves less, inf = fixed), or
    (G, J+1) one row per frame of the batch solved (``frames`` gives a batch's rows)."""

    tolerance: float
    length: float
    orientation_tolerance: float = np.radians(0.05)
    joint_weights: np.ndarray = None
    limits: object = None
    outer_iterations: int = 8
    dls_iterations: int = 6

    def frames(self, rows):
        """These settings for the frames ``rows`` of the batch (per-frame weights sliced)."""
        jw = self.joint_weights
        if jw is None or np.ndim(jw) == 1:
            return self
        return replace(self, joint_weights=np.asarray(jw)[rows])


def _rows_point(state, k_points, targets, weights, params, root_t, chains):
    """Residual (G, 3K) and Jacobian (G, 3K, n) of point position constraints on the
    points ``k_points`` (K,): targets (G, K, 3), weights (G, K), unknowns the rotations of
    ``params`` (and the root translation if ``root_t``); chains: {point: joints that move
    it}."""
    pts, wp, wm = state.world()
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


def _dls(state, params, root_t, build, settings, source_R, columns=None, frames=None):
    """A few damped-least-squares steps on rotation vectors of ``params`` (and the root
    translation if ``root_t``); ``build(state)`` returns residual (G, m), Jacobian
    (G, m, n) and the number of residual rows each frame really has (G,) (rows of an
    absent constraint are zero and do not count). columns: None or (G, n) bool, the
    unknowns each frame may move (the others stay fixed for that frame); frames: None or
    (G,) bool, the frames that take part. Each frame's step is the one it would take
    solved alone. Returns the last residual norm (G,)."""
    skel = state.skel
    G = state.T.shape[0]
    n = 3 * len(params) + (3 if root_t else 0)
    jw = np.atleast_2d(settings.joint_weights)  # (1, J+1): every frame's, or (G, J+1): one row per frame
    cols = [1 + int(j) for j in params] + ([0] if root_t else [])
    winv = np.repeat(1.0 / jw[:, cols], 3, axis=1)  # (1 or G, n): each unknown's three components
    winv = np.broadcast_to(winv, (G, n)) if columns is None else np.where(columns, winv, 0.0)
    runs = np.any(winv > 0, axis=1)
    if frames is not None:
        runs &= frames
    if n == 0 or not runs.any():
        r, _, _ = build(state)
        return quat.norm(r)
    best = None
    for _ in range(settings.dls_iterations):
        r, Jc, rows = build(state)
        res = quat.norm(r.reshape(r.shape[0], -1, 3)).max(axis=-1) if r.shape[1] else np.zeros(len(r))
        best = res
        active = runs & (res > DLS_DONE_FRACTION * settings.tolerance)
        if not active.any():
            break
        JW = Jc * winv[:, None, :]
        A = JW @ np.swapaxes(Jc, 1, 2)
        m = A.shape[-1]
        lam = 1e-6 * np.trace(A, axis1=1, axis2=2) / np.maximum(rows, 1) + 1e-12 * settings.length ** 2
        A = A + lam[:, None, None] * np.eye(m)
        y = np.linalg.solve(A, r[..., None])[..., 0]
        delta = np.einsum("gmn,gm->gn", JW, y)
        delta[~active] = 0.0
        # Bound each step (MAX_ROTATION_STEP, MAX_ROOT_STEP_OF_LENGTH): big steps overshoot.
        rot = delta[:, :3 * len(params)].reshape(len(delta), -1, 3)
        big = np.max(quat.norm(rot), axis=-1, initial=0.0) / MAX_ROTATION_STEP
        if root_t:
            big = np.maximum(big, quat.norm(delta[:, -3:]) / (MAX_ROOT_STEP_OF_LENGTH * settings.length))
        delta *= (1.0 / np.maximum(big, 1.0))[:, None]
        for col, j in enumerate(params):
            state.R[active, j] = quat.normalize(quat.mul(state.R[active, j], quat.exp(delta[active, 3 * col:3 * col + 3])))
        if root_t:
            state.T[active, 0] += delta[active, -3:]
        if settings.limits is not None:
            src = None if source_R is None else source_R[active]
            state.R[active] = enforce(skel, state.R[active], settings.limits, src)
        state.touch()
    return best


def _errors(state, points, targets, orients, chains=None):
    """Position errors (G, K) (0 where no position) and orientation errors (G, K) radians."""
    pts, _, _ = state.world()
    pos_err = np.where(np.isnan(targets[..., 0]), 0.0, quat.norm(np.nan_to_num(targets) - pts[:, points]))
    ori_err = np.zeros_like(pos_err)
    if not np.all(np.isnan(orients)):
        J = state.skel.num_joints
        Wq = state.world_quats([p for p in points if p < J])
        for i, p in enumerate(points):
            if p < J and not np.all(np.isnan(orients[:, i, 0])):
                ori_err[:, i] = np.nan_to_num(quat.angle_between(Wq[:, p], orients[:, i]))
    return pos_err, ori_err


@dataclass
class _Roles:
    """What each of a batch's G frames solves, from the points it constrains, so that
    batching frames with different constraint sets changes no frame's solution: every
    per-frame array (leading axis G) says which rows, unknowns and steps are that frame's.
    K = len(points) columns (the union of the batch's points), L = len(limbs)."""

    points: list             # K point indices
    pos: np.ndarray          # (G, K) bool: a position target
    ori: np.ndarray          # (G, K) bool: an orientation target
    limbs: list              # (upper, mid, end) of every limb some frame constrains
    candidates: list         # per limb: its constrained columns, shortest chain first
    primary: np.ndarray      # (G, L) int: the column the frame's limb solve places, -1 none
    free: list               # columns of points on no limb
    ori_torso: np.ndarray    # (G, K) bool: an orientation the torso DLS meets
    ori_limb: np.ndarray     # (G, K) bool: an orientation set directly (a joint in a limb)
    torso: list              # joints the torso DLS moves in some frame
    root_t: bool             # some frame moves the root translation
    torso_columns: np.ndarray  # (G, n) bool: the frame's torso unknowns (last 3: root translation)
    secondaries: list        # (limb l, column, params, columns (G, 3 len(params)) bool, frames (G,) bool)
    nested: bool             # a limb lies inside another (their order then matters)

    def take(self, idx):
        """The roles of frames ``idx`` only."""
        return replace(self, pos=self.pos[idx], ori=self.ori[idx], primary=self.primary[idx],
                       ori_torso=self.ori_torso[idx], ori_limb=self.ori_limb[idx],
                       torso_columns=self.torso_columns[idx],
                       secondaries=[(l, i, ps, cols[idx], fr[idx]) for l, i, ps, cols, fr in self.secondaries])

    def limb_order(self):
        """``(l, frames)`` pairs in the order each frame solves its limbs (docs/algorithm.md §6:
        in the order of its first constrained column); any order when no limb is nested."""
        active = self.primary >= 0
        if not self.nested:
            return [(l, active[:, l]) for l in range(len(self.limbs))]
        K = len(self.points)
        first = np.stack([np.where(self.pos[:, c], np.asarray(c), K).min(axis=1, initial=K) for c in self.candidates], 1)
        order = np.argsort(first, axis=1, kind="stable")
        return [(l, active[:, l] & (order[:, r] == l)) for r in range(len(self.limbs)) for l in range(len(self.limbs))]


def _roles(skel, points, pos, ori, limbs, chains):
    """The ``_Roles`` of a batch. pos, ori: (G, K) bool; chains: {point: joints that
    move it}. The position constraint nearest a limb's root is its primary (placed by the
    two-bone solve), the others on the limb are secondaries (DLS below the mid joint)."""
    J = skel.num_joints
    G, K = pos.shape
    owner = [limb_of_point(skel, p, limbs) if pos[:, i].any() else None for i, p in enumerate(points)]
    used = list(dict.fromkeys(lb for lb in owner if lb is not None))
    candidates = [sorted((i for i in range(K) if owner[i] == lb), key=lambda i: len(chains[points[i]]))
                  for lb in used]
    primary = np.full((G, len(used)), -1)
    for l, cands in enumerate(candidates):
        for i in reversed(cands):
            primary[pos[:, i], l] = i
    limb_mask = np.zeros((G, J), dtype=bool)
    for l, lb in enumerate(used):
        limb_mask |= (primary[:, l] >= 0)[:, None] & descendants(skel, lb[0])
    free = [i for i in range(K) if owner[i] is None and pos[:, i].any()]
    # End Sites (points >= J) carry no orientation: only joints can be "in a limb" here.
    in_limb = np.zeros((G, K), dtype=bool)
    joint_cols = [i for i, p in enumerate(points) if p < J]
    in_limb[:, joint_cols] = limb_mask[:, [points[i] for i in joint_cols]]
    ori_torso, ori_limb = ori & ~in_limb, ori & in_limb
    joint_sets = np.zeros((G, J), dtype=bool)
    for i, p in enumerate(points):
        moves = np.isin(np.arange(J), list(chains[p]))
        if i in free:
            joint_sets |= pos[:, i, None] & moves
        joint_sets |= ori_torso[:, i, None] & (moves | (np.arange(J) == p))
    for l, lb in enumerate(used):
        joint_sets |= (primary[:, l] >= 0)[:, None] & np.isin(np.arange(J), skel.chain(lb[0])[:-1])
    joint_sets &= ~limb_mask
    torso = [int(j) for j in np.flatnonzero(joint_sets.any(axis=0))]
    moves_root = pos[:, free].any(axis=1) | (primary >= 0).any(axis=1)
    root_t = bool(moves_root.any())
    torso_columns = np.repeat(joint_sets[:, torso], 3, axis=1)
    if root_t:
        torso_columns = np.concatenate([torso_columns, np.repeat(moves_root[:, None], 3, axis=1)], axis=1)
    secondaries = []
    for l, (lb, cands) in enumerate(zip(used, candidates)):
        below = descendants(skel, lb[1])
        for i in sorted(cands):
            chain = [j for j in rotation_chain(skel, points[i]) if below[j] and j != lb[1]]
            allowed = {c: [j not in chains[points[c]] for j in chain] for c in cands if c != i}
            params = [j for k, j in enumerate(chain) if any(a[k] for a in allowed.values())]
            if not params:
                continue
            cols = np.zeros((G, len(params)), dtype=bool)
            for c, a in allowed.items():
                cols[primary[:, l] == c] = [a[chain.index(j)] for j in params]
            frames = pos[:, i] & (primary[:, l] != i) & cols.any(axis=1)
            secondaries.append((l, i, params, np.repeat(cols, 3, axis=1), frames))
    nested = any(descendants(skel, a[0])[b[0]] for a in used for b in used if a != b)
    return _Roles(points, pos, ori, used, candidates, primary, free, ori_torso, ori_limb, torso, root_t,
                  torso_columns, secondaries, nested)


def _roles_cached(skel, points, pos, ori, limbs, chains):
    """``_roles``, the last few kept: a fit's levels solve the same frames' constraints
    again (the record is read, never changed)."""
    key = (id(skel), tuple(points), pos.shape, pos.tobytes(), ori.tobytes(), tuple(limbs))
    hit = _ROLES.get(key)
    if hit is not None and hit[0] is skel:
        return hit[1]
    roles = _roles(skel, points, pos, ori, limbs, chains)
    if len(_ROLES) >= ROLES_KEPT:
        _ROLES.pop(next(iter(_ROLES)))
    _ROLES[key] = (skel, roles)
    return roles


ROLES_KEPT = 8
_ROLES = {}


def _torso_rows(st, roles, goal, settings):
    """Residual (G, m), Jacobian (G, m, n) and real row counts (G,) of the torso DLS:
    free points' errors, each limb's reach deficit, torso orientations (goal: the
    filled ``Goal``)."""
    skel = st.skel
    targets, orients, weights, chains = goal.targets, goal.orients, goal.weights, goal.chains
    pts, wp, wm = st.world()
    G = st.T.shape[0]
    points, torso, root_t = roles.points, roles.torso, roles.root_t
    n = 3 * len(torso) + (3 if root_t else 0)
    blocks_r, blocks_j = [], []
    rows = np.zeros(G)
    if roles.free:
        w = np.where(roles.pos[:, roles.free], weights[:, roles.free], 0.0)
        r, Jc = _rows_point(st, [points[i] for i in roles.free], targets[:, roles.free], w, torso, root_t, chains)
        blocks_r.append(r)
        blocks_j.append(Jc)
        rows += 3 * roles.pos[:, roles.free].sum(axis=1)
    g = np.arange(G)
    for l, (u, m, _) in enumerate(roles.limbs):
        col = roles.primary[:, l]
        on = col >= 0
        col = np.maximum(col, 0)
        a = wp[:, u]
        end = pts[g, np.asarray(points)[col]]
        reach = (quat.norm(wp[:, m] - a) + quat.norm(end - wp[:, m])) * (1 - REACH_SLACK)
        dvec = targets[g, col] - a
        uhat, dist = unit(dvec)
        over = on & (dist > reach)
        ratio = np.where(over, reach / np.maximum(dist, 1e-300), 1.0)
        w = np.where(on, weights[g, col], 0.0)[:, None]
        r = np.where(over[:, None], w * dvec * (1 - ratio[:, None]), 0.0)
        drdd = (1 - ratio)[:, None, None] * np.eye(3) + ratio[:, None, None] * uhat[:, :, None] * uhat[:, None, :]
        drdd = np.where(over[:, None, None], drdd, 0.0) * w[..., None]
        Jc = np.zeros((G, 3, n))
        above = set(skel.chain(u)[:-1])
        for c, j in enumerate(torso):
            if j in above:
                Jc[:, :, 3 * c:3 * c + 3] = drdd @ _skew_apply(a - wp[:, j], wm[:, j])
        if root_t:
            Jc[:, :, -3:] = drdd
        blocks_r.append(r)
        blocks_j.append(Jc)
        rows += 3 * on
    ori_cols = [i for i in range(len(points)) if roles.ori_torso[:, i].any()]
    if ori_cols:
        Wq = st.world_quats([points[i] for i in ori_cols])
        for i in ori_cols:
            p = points[i]
            w = np.where(roles.ori_torso[:, i], weights[:, i], 0.0)[:, None] * settings.length
            r = w * quat.log(quat.mul(orients[:, i], quat.conj(Wq[:, p])))
            Jc = np.zeros((G, 3, n))
            for c, j in enumerate(torso):
                if j in chains[p] or j == p:
                    Jc[:, :, 3 * c:3 * c + 3] = w[..., None] * wm[:, j]
            blocks_r.append(r)
            blocks_j.append(Jc)
            rows += 3 * roles.ori_torso[:, i]
    if not blocks_r:
        return np.zeros((G, 0)), np.zeros((G, 0, n)), rows
    return np.concatenate(blocks_r, axis=1), np.concatenate(blocks_j, axis=1), rows


def _iterate(state, roles, goal, settings, source_rotations, hinges):
    """One round of docs/algorithm.md §6 on every frame of ``state``: the torso DLS, each
    limb's two-bone solve, limb orientations, the secondaries, joint limits. goal: the
    batch's filled ``Goal`` for these frames."""
    skel = state.skel
    points = roles.points
    targets, orients, weights = goal.targets, goal.orients, goal.weights
    if roles.torso or roles.root_t:
        _dls(state, roles.torso, roles.root_t,
             lambda st: _torso_rows(st, roles, goal, settings),
             settings, source_rotations, columns=roles.torso_columns, frames=roles.torso_columns.any(axis=1))
    order = roles.limb_order()
    for l, frames in order:
        lb = roles.limbs[l]
        for i in roles.candidates[l]:
            placed = frames & (roles.primary[:, l] == i)
            if placed.any():
                solve_limb(state, lb, points[i], targets[:, i], hinges.get(lb), frames=placed)
    for i in sorted(np.flatnonzero(roles.ori_limb.any(axis=0)), key=lambda i: points[i]):
        on = roles.ori_limb[:, i]
        p = points[i]
        par = skel.parents[p]
        Wq = state.world_quats([max(par, 0)])
        pq = quat.identity((len(Wq),)) if par < 0 else Wq[:, par]
        state.R[on, p] = quat.normalize(quat.mul(quat.conj(pq[on]), orients[on, i]))
        state.touch()
    for l, frames in order:
        for sl, i, params, cols, sec_frames in roles.secondaries:
            if sl == l and (sec_frames & frames).any():
                w = np.where(roles.pos[:, [i]], weights[:, [i]], 0.0)
                _dls(state, params, False,
                     lambda st, i=i, params=params, w=w: (*_rows_point(
                         st, [points[i]], goal.targets[:, [i]], w, params, False, goal.chains),
                         3.0 * roles.pos[:, i]),
                     settings, source_rotations, columns=cols, frames=sec_frames & frames)
    if settings.limits is not None:
        state.R = enforce(skel, state.R, settings.limits, source_rotations)
        state.touch()


@dataclass(frozen=True)
class Goal:
    """What a batch of G frames is asked, over the constrained points ``points`` (K,),
    the union of what the frames constrain: targets (G, K, 3) world positions (NaN rows:
    no position), orients (G, K, 4) world quaternions (NaN rows: none), weights (G, K).
    The solver's rounds read it filled (absent targets zero, identity quaternions) with
    ``chains``, the joints that move each point."""

    points: list
    targets: np.ndarray
    orients: np.ndarray
    weights: np.ndarray
    chains: dict = None

    def take(self, idx):
        """The frames ``idx`` only."""
        return replace(self, targets=self.targets[idx], orients=self.orients[idx], weights=self.weights[idx])


def solve_batch(skel, translations, rotations, goal, settings, source_rotations=None, limbs=None, hinges=None):
    """IK for G frames over the constrained points of ``goal`` (a ``Goal``): each frame
    is solved as it would be alone.

    translations (G, J, 3), rotations (G, J, 4): the current poses (start and
    reference). Returns (translations, rotations, position errors (G, K), orientation
    errors (G, K))."""
    limbs = find_limbs(skel) if limbs is None else limbs
    hinges = {} if hinges is None else hinges
    points = [int(p) for p in goal.points]
    targets, orients = goal.targets, goal.orients
    pos = ~np.isnan(targets[:, :, 0])
    ori = ~np.isnan(orients[:, :, 0])
    chains = {p: set(rotation_chain(skel, p)) for p in points}
    roles = _roles_cached(skel, points, pos, ori, limbs, chains)
    filled = replace(goal, targets=np.where(pos[..., None], targets, 0.0),
                     orients=np.where(ori[..., None], orients, quat.identity(ori.shape)), chains=chains)
    T = np.array(translations, dtype=float)
    R = np.array(rotations, dtype=float)
    L = settings.length
    # The world transforms the solve reads: the chains of its points (End Sites' joints).
    joints = point_chains(skel, points)
    prev = _State(skel, T, R, joints)  # the last state solved and its frames (its FK reused)
    prev_idx = np.arange(len(T))
    pos_err, ori_err = _errors(prev, points, targets, orients)
    best_score = np.maximum(pos_err.max(axis=1, initial=0), ori_err.max(axis=1, initial=0) * L)
    best = [T.copy(), R.copy(), pos_err, ori_err]
    live = np.ones(len(T), dtype=bool)  # every frame takes at least one round
    for _ in range(settings.outer_iterations):
        idx = np.flatnonzero(live)
        if not len(idx):
            break
        # The frames still live are some of the last round's (``live`` only shrinks), at
        # their poses there.
        state = prev.rows(np.searchsorted(prev_idx, idx))
        src = None if source_rotations is None else source_rotations[idx]
        _iterate(state, roles.take(idx), filled.take(idx), settings.frames(idx), src, hinges)
        T[idx], R[idx] = state.T, state.R
        pe, oe = _errors(state, points, targets[idx], orients[idx])
        score = np.maximum(pe.max(axis=1, initial=0), oe.max(axis=1, initial=0) * L)
        better = score < best_score[idx]
        for b, new in zip(best, (state.T, state.R, pe, oe)):
            b[idx[better]] = new[better]
        best_score[idx] = np.minimum(score, best_score[idx])
        live[idx] = ~((best[2][idx] <= settings.tolerance) & (best[3][idx] <= settings.orientation_tolerance)).all(axis=1)
        prev, prev_idx = state, idx
    return tuple(best)


def solve(motion, frame_constraints, settings, source_rotations=None, hinges=None, errors=True):
    """IK for a list of frames.

    motion: the current poses, one per entry of ``frame_constraints`` (a list, same
    length, of lists of ``Constraint``). source_rotations: (G, J, 4) reference poses for
    joint limits measured from the source. The frames are solved together in batches of
    at most ``BATCH_FRAMES`` over the union of their constrained points, each frame as it
    would be alone (``_Roles``). Returns (translations (G, J, 3), rotations (G, J, 4),
    per-frame dicts {point: (position error, orientation error)}, or None when not
    ``errors``)."""
    skel = motion.skeleton
    limbs = find_limbs(skel)
    if hinges is None and settings.limits is not None:
        hinges = settings.limits.hinge_table()
    T = motion.translations.copy()
    R = motion.rotations.copy()
    errs = [None] * len(frame_constraints)
    # Several constraints on one point at one frame: one target, their weighted mean.
    frame_constraints = [merge_duplicates(cs) for cs in frame_constraints]
    for start in range(0, len(frame_constraints), BATCH_FRAMES):
        rows = np.arange(start, min(start + BATCH_FRAMES, len(frame_constraints)))
        pts = sorted({c.point for g in rows for c in frame_constraints[g]})
        K = len(pts)
        tg = np.full((len(rows), K, 3), np.nan)
        oq = np.full((len(rows), K, 4), np.nan)
        wt = np.ones((len(rows), K))
        slot = {p: i for i, p in enumerate(pts)}
        # One fancy-indexed write per field (one constraint per point and frame here).
        cs = [(r, slot[c.point], c) for r, g in enumerate(rows) for c in frame_constraints[g]]
        if cs:
            wt[[r for r, _, _ in cs], [i for _, i, _ in cs]] = [c.weight for _, _, c in cs]
        at = [(r, i, c.position) for r, i, c in cs if c.position is not None]
        if at:
            tg[[r for r, _, _ in at], [i for _, i, _ in at]] = np.array([p for _, _, p in at], dtype=float)
        at = [(r, i, c.orientation) for r, i, c in cs if c.orientation is not None]
        if at:
            oq[[r for r, _, _ in at], [i for _, i, _ in at]] = quat.normalize(
                np.array([q for _, _, q in at], dtype=float))
        src = None if source_rotations is None else source_rotations[rows]
        Tg, Rg, pe, oe = solve_batch(skel, T[rows], R[rows], Goal(pts, tg, oq, wt), settings.frames(rows), src,
                                     limbs, hinges)
        T[rows] = Tg
        R[rows] = Rg
        if errors:
            for r, g in enumerate(rows):
                errs[g] = {c.point: (pe[r, slot[c.point]], oe[r, slot[c.point]]) for c in frame_constraints[g]}
    return T, R, errs if errors else None
