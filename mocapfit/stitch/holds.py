"""Holds at the junctions of a stitch: the plants touching a transition window made into
constraints for the fitter (``junction_constraints``), the other half of what ``plants``
does for a stitch (it composes the masks: which plants there are).

A held foot follows its sources' own path: A's where only A plants it, B's where only B
does, and for one plant across the junction both paths moved onto one common spot (the
turn and shift that maps A's planted foot onto B's, split at the plant's mean blend
weight) and blended, so a still foot stays still, a creeping one creeps, and where the
sources agree the targets are the initial motion itself (no warp). A hold that the
other clip's dominance cuts lets go over the frames the foot needs (``_hold_tails``).

Points are columns of ``world_positions(include_end_sites=True)``; frames are output
frames, 0-based, ends exclusive; positions in file units; quaternions (x, y, z, w).
"""

import numpy as np

from mocapfit import quat
from mocapfit.body import point_chains, point_joint, point_names, point_offset, point_owner
from mocapfit.fitting import Constraint, smootherstep
from mocapfit.fk import world_points_and_rotations, world_rotations
from mocapfit.ground import foot_groups, runs, switch_frame

from .results import ContactRow
from .steps import step_path

# A hold's eased release stops this long (seconds) before the foot's next plant: the
# warp's time to bring the foot from the blend to where that hold begins.
BRIDGE_SECONDS = 0.05


def _held_runs(plant_runs, in_win, group):
    """(R,) bool per run ``(q, start, end)``: held where it touches a window frame
    (``in_win (F,)`` bool), and so is every run of the same foot (``group (K,)``) that
    overlaps a held one in time (transitively): one rigid foot gets one set of targets."""
    hold = [bool(in_win[s:e].any()) for q, s, e in plant_runs]
    changed = True
    while changed:
        changed = False
        for a, (qa, sa, ea) in enumerate(plant_runs):
            if hold[a]:
                continue
            for b, (qb, sb, eb) in enumerate(plant_runs):
                if hold[b] and group[qa] == group[qb] and sa < eb and sb < ea:
                    hold[a] = changed = True
                    break
    return hold


def junction_constraints(m0, out_mask, feet, junctions, sides, pin, up, release):
    """Constraints for the fitter on the initial motion ``m0``'s timeline.

    out_mask (F, K) bool: the output plant mask of the points ``feet (K,)``; junctions:
    the stitch's ``Junction`` records (``window``, ``a``, ``b``, ``beta``); sides: per
    junction the (A, B) segments (``aligned``, ``aligned_positions``, ``mask``); pin:
    frames; up: vertical axis index; release: a function of a distance (file units)
    giving the frames a foot needs to cover it without a jerk (``_hold_tails``).

    Plants (runs of ``out_mask``) that touch a transition window (or a cut) are held, and
    so is every plant of the same foot that overlaps a held one. A held foot follows its
    sources' own path (``_source_foot_path``): A's where only A plants it, B's where only B
    does, and where one plant spans the junction both sources' paths moved onto one
    common spot and blended, so a still foot stays still, a creeping one creeps as the
    sources do, and where the sources agree the targets are the initial motion itself
    (no warp). Other plants within ``pin`` frames of the held ones are pinned at the
    initial motion's own pose. Between two holds of a foot released at the junction
    (both sources plant it there, each at its own spot) the foot steps from one to the
    other (``_released_steps``). Every point and joint of a constrained foot is
    constrained together (one rigid foot). Returns (constraints sorted by (frame, point),
    contact report rows, ``results.ContactRow``s)."""
    F = m0.num_frames
    skel = m0.skeleton
    windows = [jn.window for jn in junctions]
    in_win = np.zeros(F, dtype=bool)
    for s, e in windows:
        in_win[max(0, s - 1):min(F, e + 1)] = True
    plant_runs = []
    for q in range(len(feet)):
        starts, ends = runs(out_mask[:, q])
        plant_runs += [(q, int(s), int(e)) for s, e in zip(starts, ends)]
    group = foot_groups(feet, skel)
    hold = _held_runs(plant_runs, in_win, group)
    held = [r for r, h in zip(plant_runs, hold) if h]
    others = [r for r, h in zip(plant_runs, hold) if not h]
    pinned = []
    if held:
        zone_lo = min(s for _, s, _ in held) - pin
        zone_hi = max(e for _, _, e in held) + pin
        pinned = [(q, s, e) for q, s, e in others if e > zone_lo and s < zone_hi]
    J = skel.num_joints
    names = point_names(skel)
    cons, rows = [], []
    held_frames = np.zeros((F, len(feet)), dtype=bool)
    for g in sorted(set(int(x) for x in group)):
        ks = [k for k in range(len(feet)) if group[k] == g]
        pts = [int(feet[k]) for k in ks]
        members = [n for n, (q, s, e) in enumerate(held) if group[q] == g]
        paths = []
        for comp in _overlap_components(members, held):
            frames = np.unique(np.concatenate([np.arange(held[n][1], held[n][2]) for n in comp]))
            w = _nearest_window(windows, frames)
            P, Q = _source_foot_path(frames, [held[n] for n in comp], ks, pts, junctions[w], *sides[w], up)
            held_frames[frames[:, None], np.asarray(ks)[None]] = True
            cons += _pose_constraints(frames, pts, P, Q, J)
            paths.append((frames, P, Q))
            tails = _hold_tails(m0, out_mask, [held[n] for n in comp], (ks, pts), (junctions[w], *sides[w]),
                                release)
            for t_frames, t_P, t_Q in tails:
                held_frames[t_frames[:, None], np.asarray(ks)[None]] = True
                cons += _pose_constraints(t_frames, pts, t_P, t_Q, J)
            for n in comp:
                q, s, e = held[n]
                mid = frames.searchsorted((s + e - 1) // 2)
                rows.append(ContactRow(int(feet[q]), s, e, tuple(P[mid, ks.index(q)].tolist()), "held",
                                       names[int(feet[q])]))
        for frames, P, Q in _released_steps(m0, paths, ks, pts, junctions, sides, up, held_frames):
            held_frames[frames[:, None], np.asarray(ks)[None]] = True
            cons += _pose_constraints(frames, pts, P, Q, J)
            rows += [ContactRow(p, int(frames[0]), int(frames[-1]) + 1, None, "step", names[p]) for p in pts]
    for q, s, e in pinned:
        rows.append(ContactRow(int(feet[q]), s, e, None, "pinned", names[int(feet[q])]))
    cons += _pinned_constraints(m0, pinned, feet, group, held_frames)
    cons.sort(key=lambda c: (c.frame, c.point))
    rows.sort(key=lambda r: (r.start, r.point))
    return cons, rows


def _hold_tails(m0, out_mask, comp, foot, junction, release):
    """Constraints that let a foot out of (or into) a hold smoothly where the hold ends (or
    begins) only because the other clip takes over: A's plant cut at the dominance switch
    while B's foot is in the air, B's starting there while A's is. There the initial
    motion's free foot (the blend) is not where the hold's source puts it, and a warp that
    meets the hold and then lets go would snap the foot in a frame (a knee whipping: 2.2x
    the sources' peak on the CMU 131 start-walk-stop into the 02 run). On the free side,
    over the frames ``release(distance)`` says the foot needs to cover the distance
    between the source's foot and the blend's (up to the foot's next plant in ``out_mask
    (F, K)``), the targets move from the source's foot (A's before the switch, B's from it
    on) to the initial motion's own with a C² smootherstep, so the foot's velocity stays
    continuous. m0: the initial motion; foot: (ks, pts), the
    feet indices and points of the foot; junction: (jn, A, B), the junction and its two
    segments. Returns a list of
    (frames, P (T, C, 3), Q (T, C, 4))."""
    (ks, pts), (jn, A, B) = foot, junction
    ws = jn.window[0]
    c = switch_frame(ws, jn.beta)
    F = m0.num_frames
    start, end = min(s for _, s, _ in comp), max(e for _, _, e in comp)
    out = []
    for leaving, edge in ((True, end), (False, start)):
        # Only a hold the other clip's dominance cuts: A's ending at the switch, B's
        # starting there (a plant that ends or starts as its source lifts or lands has
        # the source's own, smooth, release; its free side may hold another plant's tail).
        cut = (edge == c and all(e <= c for _, _, e in comp) and _planted(A, jn.a + c - ws, ks)) if leaving else \
              (edge == c and all(s >= c for _, s, _ in comp) and _planted(B, jn.b + c - 1 - ws, ks))
        if not cut or not 0 < edge < F:
            continue
        side = out_mask[edge:, ks].any(axis=1) if leaving else out_mask[:edge, ks].any(axis=1)[::-1]
        limit = int(np.argmax(side)) if side.any() else len(side)
        if limit < 2:
            continue
        frames = np.arange(edge, edge + limit) if leaving else np.arange(edge - limit, edge)
        seg, base = (A, jn.a) if (edge <= c if leaving else edge < c) else (B, jn.b)
        src = np.clip(base + frames - ws, 0, seg.aligned.num_frames - 1)
        P, Q = _foot_pose(seg.aligned, src, pts, seg.aligned_positions)
        P0, Q0 = _foot_pose(m0, frames, pts)
        # As long as the foot needs to cover the most the blend strays from the source;
        # where another plant of the foot bounds the free frames, leaving the warp
        # ``BRIDGE_SECONDS`` of them to bring the foot to where that hold begins.
        bridge = max(2, int(round(BRIDGE_SECONDS / float(m0.frame_time))))
        room = len(frames) - bridge if (leaving and side.any()) else len(frames)
        E = int(min(room, max(2, release(float(np.linalg.norm(P0 - P, axis=-1).max())))))
        if E < 2:
            continue
        rows = slice(0, E) if leaving else slice(len(frames) - E, len(frames))
        keep, P, Q, P0, Q0 = frames[rows], P[rows], Q[rows], P0[rows], Q0[rows]
        u = np.arange(1, E + 1) / E if leaving else 1.0 - np.arange(E) / E
        s = smootherstep(u)  # 0 at the hold, 1 where the foot follows the blend
        P = P + s[:, None, None] * (P0 - P)
        Q = quat.slerp(Q, quat.align(Q0, Q), np.broadcast_to(s[:, None], Q.shape[:2]))
        # The points below the top one from the eased rotations: the bones keep their lengths.
        out.append((keep, _rigid_chain(P, Q, pts, m0, keep, m0, keep, s), Q))
    return out


def _released_steps(m0, paths, ks, pts, junctions, sides, up, held_frames):
    """Steps (``steps.step_path``) across the gaps between consecutive holds of one foot
    where the foot was released at a junction: every gap frame is planted in its
    dominant source (A's before the switch, B's from it on), each source holding the
    foot at its own spot, and no other constraint holds it there. paths: the foot's holds
    [(frames, P, Q)]; the others as in :func:`junction_constraints`. Returns a list of
    (frames, P (T, C, 3), Q (T, C, 4))."""
    windows = [jn.window for jn in junctions]
    out = []
    paths = sorted(paths, key=lambda p: p[0][0])
    for (f0, P0, Q0), (f1, P1, Q1) in zip(paths, paths[1:]):
        gap = np.arange(f0[-1] + 1, f1[0])
        if not len(gap) or held_frames[gap[:, None], np.asarray(ks)[None]].any():
            continue
        w = _nearest_window(windows, gap)
        jn, (A, B) = junctions[w], sides[w]
        ws, c = jn.window[0], switch_frame(jn.window[0], jn.beta)
        if not all(_planted(A, jn.a + t - ws, ks) if t < c else _planted(B, jn.b + t - ws, ks) for t in gap.tolist()):
            continue  # the foot swings in its source: the source's own step

        def rigid(P, Q, s, gap=gap):
            return _rigid_chain(P, Q, pts, m0, gap, m0, gap, s)

        out.append((gap,) + step_path(P0[-1], Q0[-1], P1[0], Q1[0], gap, up, rigid))
    return out


def _planted(seg, frame, ks):
    """True where the segment plants any of the foot columns ``ks`` at its ``frame``."""
    return 0 <= frame < len(seg.mask) and bool(seg.mask[frame, ks].any())


def _pinned_constraints(m0, pinned, feet, group, held_frames):
    """The initial motion's own pose of every point and joint of a foot at the frames
    where one of its points is pinned (``pinned`` [(k, start, end)]) and none is held
    (``held_frames (F, K)`` bool): constraints it already meets, so the warp keeps them.
    m0: the initial motion."""
    F, J = m0.num_frames, m0.skeleton.num_joints
    pin_at = np.zeros((F, len(feet)), dtype=bool)
    for q, s, e in pinned:
        foot = group == group[q]
        pin_at[s:e, foot] |= ~held_frames[s:e][:, foot].any(axis=1, keepdims=True)
    frames = np.flatnonzero(pin_at.any(axis=1))
    if not len(frames):
        return []
    pos, wq = _world_pose(m0, frames, feet)
    out = []
    for r, k in zip(*np.nonzero(pin_at[frames])):
        p = int(feet[k])
        out.append(Constraint(p, int(frames[r]), pos[r, p].copy(), wq[r, p].copy() if p < J else None))
    return out


def _overlap_components(members, held):
    """The plants ``members`` (indices into ``held`` [(q, start, end)]) split into
    components overlapping in time, each sorted by start. Sorts ``members`` in place."""
    members.sort(key=lambda n: held[n][1])
    comp, end = [], -1
    comps = []
    for n in members:
        q, s, e = held[n]
        if comp and s >= end:
            comps.append(comp)
            comp, end = [], -1
        comp.append(n)
        end = max(end, e)
    if comp:
        comps.append(comp)
    return comps


def _nearest_window(windows, frames):
    """Index of the window of ``windows`` [(out_start, out_end)] nearest to ``frames``
    (sorted output frames): a held plant belongs to the junction it touches."""
    lo, hi = int(frames[0]), int(frames[-1])
    return int(np.argmin([max(s - hi, lo - max(e, s + 1) + 1, 0) for s, e in windows]))


def _yaw(angle, up):
    """(..., 4) quaternions turning by ``angle`` (radians, any shape) about axis ``up``."""
    v = np.zeros(np.shape(angle) + (3,))
    v[..., up] = angle
    return quat.exp(v)


def _ground_fit(xa, xb, up):
    """The rigid ground motion (a turn about the vertical, then a shift) that best maps
    points ``xa (N, 3)`` onto ``xb (N, 3)`` (file units): (theta radians, A's centroid
    (3,), B's centroid (3,)), so that ``xb ≈ R(theta)(xa − ca) + cb``."""
    ca, cb = xa.mean(axis=0), xb.mean(axis=0)
    a, b = np.delete(xa - ca, up, axis=1), np.delete(xb - cb, up, axis=1)
    # The turn about the vertical: the sign of the 2D cross product depends on which
    # two axes remain, in cyclic order after ``up``.
    if up == 1:
        a, b = a[:, ::-1], b[:, ::-1]
    cross = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    dot = float(np.sum(a * b))
    theta = float(np.arctan2(cross, dot)) if (cross or dot) else 0.0
    return theta, ca, cb


def _source_foot_path(frames, comp, ks, pts, jn, A, B, up):
    """A held foot's path at output ``frames`` (sorted): positions ``(T, C, 3)`` of its
    points ``pts`` (file units) and world rotations ``(T, C, 4)`` (identity for End Sites).

    comp: the held plants [(k, start, end)] (``k`` an index into the feet) of one rigid
    foot, overlapping in time; ks: the feet indices of ``pts``; jn: the junction they touch,
    between segments A and B. The sources' own frames of an output frame t are
    ``a + t − window start`` in A and ``b + t − window start`` in B (clamped to the clips).
    Plants that all end before the junction's dominance switch follow A's foot, those that
    all start at it or later B's. A foot planted across the switch is one plant: the
    ground motion D (turn and shift) that maps A's planted foot onto B's over the frames
    both plant it is split at λ, the plant's mean B weight, A's path moved by D^λ and B's by
    D^(λ−1) onto one common spot, then blended with the window's weights. Where the
    sources agree (D the identity), that is the initial motion's own foot."""
    ws, n = jn.window[0], jn.frames
    beta = np.concatenate([[0.0], jn.beta, [1.0]]) if n else np.array([0.0, 1.0])
    fa = np.clip(jn.a + frames - ws, 0, A.aligned.num_frames - 1)
    fb = np.clip(jn.b + frames - ws, 0, B.aligned.num_frames - 1)
    bt = beta[np.clip(frames - ws + 1, 0, len(beta) - 1)]
    c = switch_frame(ws, jn.beta)
    if all(e <= c for _, _, e in comp):
        return _foot_pose(A.aligned, fa, pts, A.aligned_positions)
    if all(s >= c for _, s, _ in comp):
        return _foot_pose(B.aligned, fb, pts, B.aligned_positions)
    # Each source's own plant of this foot at the switch: its path within it, held at
    # its ends beyond it (A's foot lifts before the plant ends in the output, B's lands
    # after it starts; other plants of the clip, a step later, are another spot).
    ext_a = _plant_extent(A.mask[:, ks], int(jn.a + c - 1 - ws), before=True)
    ext_b = _plant_extent(B.mask[:, ks], int(jn.b + c - ws), before=False)
    if ext_a is None or ext_b is None:
        seg, f = (A, fa) if ext_b is None else (B, fb)
        return _foot_pose(seg.aligned, f, pts, seg.aligned_positions)
    ra_, rb_ = jn.a + frames - ws, jn.b + frames - ws  # unclamped: frames before a clip's start are outside
    ca_, cb_ = np.clip(ra_, *ext_a), np.clip(rb_, *ext_b)
    PA, QA = _foot_pose(A.aligned, ca_, pts, A.aligned_positions)
    PB, QB = _foot_pose(B.aligned, cb_, pts, B.aligned_positions)
    in_a, in_b = ra_ == ca_, rb_ == cb_  # (T,): frames inside each source's own plant
    both = in_a & in_b
    if both.any():
        xa, xb = PA[both].reshape(-1, 3), PB[both].reshape(-1, 3)
    else:
        # Planted in turn (the gap between them filled): A's last planted pose, B's first.
        xa, xb = PA[np.flatnonzero(in_a)[-1] if in_a.any() else -1], PB[np.flatnonzero(in_b)[0] if in_b.any() else 0]
    theta, ca, cb = _ground_fit(xa, xb, up)
    lam = float(bt.mean())
    common = ca + lam * (cb - ca)
    ra, rb = _yaw(lam * theta, up), _yaw((lam - 1.0) * theta, up)
    pa = quat.rotate(ra, PA - ca) + common
    pb = quat.rotate(rb, PB - cb) + common
    P = pa * (1.0 - bt)[:, None, None] + pb * bt[:, None, None]
    Q = quat.slerp(quat.mul(ra, QA), quat.mul(rb, QB), np.broadcast_to(bt[:, None], QA.shape[:2]))
    return _rigid_chain(P, Q, pts, A.aligned, ca_, B.aligned, cb_, bt), Q


def _plant_extent(mask, frame, before):
    """(first, last) frames of the run of ``mask (F, C)``'s any-column plant (a foot
    planted by any of its points) holding ``frame``, else the nearest one on the side
    given (``before``: the last ending at or before it; else the first starting at or
    after it); None where there is none."""
    starts, ends = runs(mask.any(axis=1))
    if not len(starts):
        return None
    inside = np.flatnonzero((starts <= frame) & (frame < ends))
    if len(inside):
        k = int(inside[0])
    elif before:
        k = np.flatnonzero(ends <= frame)
        if not len(k):
            return None
        k = int(k[-1])
    else:
        k = np.flatnonzero(starts >= frame)
        if not len(k):
            return None
        k = int(k[0])
    return int(starts[k]), int(ends[k]) - 1


def _rigid_chain(P, Q, pts, ma, fa, mb, fb, bt):
    """Foot positions ``P (T, C, 3)`` made consistent with the bones: each point whose
    owner joint is among ``pts`` sits at the owner's position plus the owner's blended
    world rotation ``Q (T, C, 4)`` applied to its local offset (A's and B's local
    translations at frames ``fa``/``fb`` blended with B weights ``bt (T,)``; an End Site's
    rest offset), top-down; the topmost point keeps its blended position. Linear blends
    of two foot shapes (toes bent differently) would otherwise ask for bone lengths the
    foot does not have."""
    skel = ma.skeleton
    J = skel.num_joints
    P = P.copy()
    depth = [len(skel.chain(point_joint(skel, p))) + (p >= J) for p in pts]
    for i in sorted(range(len(pts)), key=lambda i: depth[i]):
        p = pts[i]
        owner = point_owner(skel, p)
        if owner not in pts:
            continue
        io = pts.index(owner)
        if p < J:
            off = ma.translations[fa, p] * (1.0 - bt)[:, None] + mb.translations[fb, p] * bt[:, None]
        else:
            off = np.broadcast_to(point_offset(skel, p), (len(bt), 3))
        P[:, i] = P[:, io] + quat.rotate(Q[:, io], off)
    return P


def _foot_pose(motion, frames, pts, positions=None):
    """The foot of ``motion`` at its ``frames``: positions ``(T, C, 3)`` of points ``pts``
    (from ``positions``, its world positions with End Sites (F, P, 3), file units, when
    given) and world rotations ``(T, C, 4)`` of their joints (identity for End Sites)."""
    J = motion.skeleton.num_joints
    pos, wq = _world_pose(motion, frames, pts, positions is None)
    P = (pos if positions is None else positions[frames])[:, pts]
    Q = wq[:, [p if p < J else 0 for p in pts]].copy()
    Q[:, [i for i, p in enumerate(pts) if p >= J]] = quat.identity()
    return P, Q


def _world_pose(motion, frames, points, positions=True):
    """World positions with End Sites ``(T, P, 3)`` (with ``positions``, else None) and
    world rotations ``(T, J, 4)`` of ``motion`` at ``frames``, computed for the joints of
    ``points`` and every joint above them alone (NaN at the others): what a foot's pose
    reads, forward kinematics of the chains only."""
    skel = motion.skeleton
    chains = point_chains(skel, points)
    sub = np.take(motion.translations, frames, axis=0), np.take(motion.rotations, frames, axis=0)
    if positions:
        return world_points_and_rotations(skel, *sub, chains)
    return None, world_rotations(skel.parents, sub[1], chains)


def _pose_constraints(frames, pts, P, Q, J):
    """A position constraint per point of ``pts`` and an orientation constraint per joint
    among them at every one of ``frames`` from the foot path ``P (T, C, 3)``,
    ``Q (T, C, 4)``."""
    out = []
    for r, t in enumerate(frames.tolist()):
        for i, p in enumerate(pts):
            out.append(Constraint(p, t, np.array(P[r, i], dtype=float),
                                  np.array(Q[r, i], dtype=float) if p < J else None))
    return out
