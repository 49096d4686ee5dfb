"""Foot plants as constraints: the one home of what stitch and retarget make of the plants
``contacts`` detects.

Two uses, one vocabulary (point columns of ``world_positions(include_end_sites=True)``,
frames 0-based with exclusive ends, positions in file units):

- **Junctions** (``stitch``): the sources' plant masks composed across a blend window
  (``window_mask``), A's and B's plants of a foot merged or released as a whole
  (``merge_junction_plants``, ``drop_short_runs``), B's ground transform nudged so
  feet planted across the junction land on one spot (``nudge_for_plants``), and the
  plants touching a junction held at one rigid foot pose each, their neighbours pinned
  (``junction_constraints``).
- **Carried plants** (``retarget``): a source plant becomes per-frame goals on the
  target's ankle that follow the source's own (scaled) movement within the plant
  (``source_plant_constraints``), plus lifts where a target foot sinks below the floor
  (``floor_constraints``).

The two kinds of constraint differ on purpose: a junction has two captured spots of a
foot that must become one, a retarget has one captured plant to copy. They share the
foot's structure (``joints_above``, ``foot_groups``, ``foot_anchors``) and the runs of a
mask (``contacts.runs``).
"""

import numpy as np

from . import quat
from .align import GroundTransform
from .analysis import body_height
from .constraints import Constraint
from .contacts import runs
from .topology import point_joint, point_offset, point_owner

# A target foot point deeper below the floor than the source's by more than this fraction
# of body height gets a lift (the fitter's default tolerance: 0.05 %).
FLOOR_TOLERANCE = 5e-4
# Inside a blend window the source with at least this weight is the one shown (dominant).
DOMINANT = 0.5
# Guards a division by a scale factor that could be zero.
_TINY = 1e-12


# -- the foot's structure -----------------------------------------------------------

def joints_above(skeleton, point):
    """The joints at and above ``point`` (a joint or End Site column): its own joint (an
    End Site's parent) first, then each parent up to the root. Returns a list of ints."""
    out = []
    j = point_joint(skeleton, point)
    while j >= 0:
        out.append(j)
        j = int(skeleton.parents[j])
    return out


def foot_groups(feet, skeleton):
    """(K,) int group id per foot point of ``feet (K,)``: points on one foot (ankle, toe,
    toe tip: each an ancestor of the next) share the id (index into ``feet``) of the
    topmost of them."""
    fset = {int(p): k for k, p in enumerate(feet)}
    group = np.arange(len(feet))
    for k, p in enumerate(feet):
        tops = [j for j in joints_above(skeleton, p) if j in fset and j != p]
        if tops:
            group[k] = fset[tops[-1]]
    return group


def foot_anchors(skeleton, points, essential):
    """{foot point column: its anchor joint}: the essential foot (ankle) joint at or
    above each of ``points`` (toes, toe tips and heel End Sites hang from it); points
    with none are left out. essential: ``JointMap.essential()`` (target side)."""
    feet = {essential[(side, "ankle")][1] for side in ("L", "R")}
    out = {}
    for q in points:
        j = next((j for j in joints_above(skeleton, q) if j in feet), None)
        if j is not None:
            out[int(q)] = j
    return out


def _mapped_ancestor(skeleton, p, pmap):
    """The nearest joint at or above point ``p`` (a joint or End Site column) that has a
    target counterpart in ``pmap`` ({source point: target point}), or None."""
    return next((j for j in joints_above(skeleton, p) if j in pmap), None)


def _anchor_constraint(a, f, x, rotations):
    """A constraint holding joint ``a`` at frame ``f`` at ``x (3,)`` with its world
    orientation ``rotations (F, J, 4)[f, a]`` (the unfitted motion's)."""
    return Constraint(point=int(a), frame=int(f), position=np.array(x), orientation=rotations[f, a].copy())


# -- junctions: masks ------------------------------------------------------------------

def window_mask(mask_a, mask_b, b_dominant):
    """The plant mask ``(n, K)`` bool inside a blend window from A's and B's ``(n, K)``
    masks there: both's plants, and each one's where it dominates (``b_dominant (n, 1)``
    bool: B's blend weight at least ``DOMINANT``)."""
    return (mask_a & mask_b) | (mask_a & ~b_dominant) | (mask_b & b_dominant)


def _side_runs(mask, qs, lo, hi, c):
    """For the points ``qs``: A's last run (starting before frame ``c``) and B's first
    run (ending after ``c``) of ``mask (F, K)`` within frames ``[lo, hi)``, as two dicts
    {q: (start, end)} (output frames)."""
    a_side, b_side = {}, {}
    for q in qs:
        starts, ends = runs(mask[lo:hi, q])
        starts, ends = starts + lo, ends + lo
        a_runs = [(r0, r1) for r0, r1 in zip(starts, ends) if r0 < c]
        b_runs = [(r0, r1) for r0, r1 in zip(starts, ends) if r1 > c]
        if a_runs:
            a_side[q] = a_runs[-1]
        if b_runs:
            b_side[q] = b_runs[0]
    return a_side, b_side


def merge_junction_plants(mask, src_feet, windows, beta, gap, merge_distance, group=None):
    """The output plant mask around the junctions, so that every foot has one spot.

    mask (F, K) bool: plants from the sources (inside a window: ``window_mask``);
    src_feet (F, K, 3): the shown source's foot positions (file units); windows:
    [(out_start, out_end)] blend windows; beta: per window, B's blend weights ``(n_w,)``;
    gap: frames of slack around a window; merge_distance: file units; group (K,): the
    foot of each point (``foot_groups``; default: every point on its own).

    The decision is made per foot, for all its points (ankle, toe, toe tip) together,
    because the foot is rigid. Where A's plants of a foot and B's meet at a window (runs
    within ``gap`` frames of it, through the dominance switch or on either side of it),
    the foot merges when every point planted on both sides has its A spot (at its last A
    frame) and its B spot (at its first B frame) within ``merge_distance``: gaps of at
    most ``gap`` frames between a point's A and B runs are filled. Otherwise the foot is
    released: every run of it through the switch is cut for ``gap`` frames around the
    switch, so the foot steps from A's spot to B's and never holds A's point at one spot
    and B's point at another in the same frames (A's other runs end before the switch,
    B's begin at it or later). Returns the new ``(F, K)`` bool mask."""
    F, K = mask.shape
    group = np.arange(K) if group is None else np.asarray(group)
    out = mask.copy()
    for w, (s, e) in enumerate(windows):
        n = e - s
        c = s + (int(np.argmax(beta[w] >= DOMINANT)) if n else 0)  # first B-dominant frame
        lo, hi = max(0, s - gap), min(F, e + gap)
        for g in np.unique(group):
            qs = [int(q) for q in np.flatnonzero(group == g)]
            a_side, b_side = _side_runs(out, qs, lo, hi, c)
            both = [q for q in qs if q in a_side and q in b_side]
            if not both:
                continue
            # A's spot of a point: at its last A-planted frame (before the switch); B's:
            # at its first B-planted frame (from the switch on).
            d = [np.linalg.norm(src_feet[min(a_side[q][1], c) - 1, q] - src_feet[max(b_side[q][0], c), q])
                 for q in both]
            if max(d) > merge_distance:
                # Only a run through the switch holds A's and B's spots in the same
                # frames (other A runs end before the switch, B runs start after it).
                through = [q for q in a_side if a_side[q] == b_side.get(q)]
                out[max(0, c - gap // 2 - 1):min(F, c + (gap + 1) // 2), through] = False
                continue
            for q in both:
                (a0, a1), (b0, b1) = a_side[q], b_side[q]
                if (a0, a1) != (b0, b1) and b0 - a1 <= gap:
                    out[a1:b0, q] = True
    return out


def drop_short_runs(mask, windows, min_len, gap):
    """``mask (F, K)`` bool without the runs shorter than ``min_len`` frames that touch
    a window of ``windows`` [(out_start, out_end)] widened by ``gap`` frames (elsewhere
    the detector already dropped them)."""
    out = mask.copy()
    F = len(mask)
    near = np.zeros(F, dtype=bool)
    for s, e in windows:
        near[max(0, s - gap):min(F, max(e, s + 1) + gap)] = True
    for q in range(mask.shape[1]):
        for s, e in zip(*runs(mask[:, q])):
            if e - s < min_len and near[s:e].any():
                out[s:e, q] = False
    return out


def nudge_for_plants(T, TA, i, j, n, mask_a, mask_b, pos_a, pos_b, feet, up, gap=0):
    """B's ground transform ``T`` shifted so that feet planted at the junction in both
    clips land on the same spot.

    TA: A's ground transform; i, j: A's and B's first blend frames; n: blend frames;
    mask_a (Fa, K), mask_b (Fb, K): the clips' plant masks of the points ``feet (K,)``;
    pos_a (Fa, P, 3), pos_b (Fb, P, 3): the clips' own world positions (file units).
    For every foot point with a plant of A touching A's blend frames ``[i, i+n)`` (within
    ``gap`` frames) and a plant of B touching B's ``[j, j+n)``, the difference of the two
    plants' mean positions; B moves on the floor by the mean of those differences.
    Returns a GroundTransform."""
    diffs = []
    for q in range(len(feet)):
        sa, ea = runs(mask_a[:, q])
        sb, eb = runs(mask_b[:, q])
        ta = [(s, e) for s, e in zip(sa, ea) if s < i + max(n, 1) + gap and e > i - gap]
        tb = [(s, e) for s, e in zip(sb, eb) if s < j + max(n, 1) + gap and e > j - gap]
        if not ta or not tb:
            continue
        (a0, a1), (b0, b1) = ta[-1], tb[0]  # A's last and B's first plant there
        pa = TA.apply_points(pos_a[a0:a1, feet[q]].mean(axis=0))
        pb = T.apply_points(pos_b[b0:b1, feet[q]].mean(axis=0))
        diffs.append(pa - pb)
    if not diffs:
        return T
    d = np.mean(diffs, axis=0)
    d[up] = 0.0
    return GroundTransform(T.theta, T.offset + d, T.up)


# -- junctions: constraints ------------------------------------------------------------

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


def junction_constraints(m0, out_mask, feet, windows, pin, merge_distance=np.inf, source_feet=None):
    """Constraints for the fitter on the initial motion ``m0``'s timeline.

    out_mask (F, K) bool: the output plant mask of the points ``feet (K,)``; windows:
    [(out_start, out_end)] transitions (a cut: out_start == out_end); pin: frames;
    merge_distance: file units; source_feet (F, K, 3): the shown source's foot positions
    (file units), for judging whether a plant strays (inside a blend window the initial
    motion's feet slide by the blend itself).

    Plants (runs of ``out_mask``) that touch a transition window (or a cut) are held at
    one world point each (see ``rigid_targets``). Other plants within ``pin`` frames of
    those are pinned frame by frame at the initial motion's own positions. Returns
    (constraints, contact report rows {"point", "start", "end", "position", "kind"})."""
    F = m0.num_frames
    pos = m0.world_positions(include_end_sites=True)
    in_win = np.zeros(F, dtype=bool)
    for s, e in windows:
        in_win[max(0, s - 1):min(F, e + 1)] = True
    plant_runs = []
    for q in range(len(feet)):
        starts, ends = runs(out_mask[:, q])
        plant_runs += [(q, int(s), int(e)) for s, e in zip(starts, ends)]
    group = foot_groups(feet, m0.skeleton)
    hold = _held_runs(plant_runs, in_win, group)
    held = [r for r, h in zip(plant_runs, hold) if h]
    others = [r for r, h in zip(plant_runs, hold) if not h]
    rows = []
    targets, refs = rigid_targets(held, pos[:, feet], feet, m0.skeleton, merge_distance, source_feet)
    for (q, s, e), target in zip(held, targets):
        rows.append({"point": int(feet[q]), "start": s, "end": e, "position": target.tolist(), "kind": "held"})
    pinned = []
    if held:
        zone_lo = min(s for _, s, _ in held) - pin
        zone_hi = max(e for _, _, e in held) + pin
        pinned = [(q, s, e) for q, s, e in others if e > zone_lo and s < zone_hi]
        for q, s, e in pinned:
            rows.append({"point": int(feet[q]), "start": s, "end": e, "position": None, "kind": "pinned"})
    cons = foot_constraints(m0, pos, feet, group, held, targets, refs, pinned)
    rows.sort(key=lambda r: (r["start"], r["point"]))
    return cons, rows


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


def _reference_frame(comp, held, num_frames):
    """The middle one of the frames where most plants of ``comp`` are planted: holding
    the foot there departs least from the captured (slightly drifting) plant, so the leg
    stays within reach at both ends."""
    count = np.zeros(num_frames, dtype=int)
    for n in comp:
        count[held[n][1]:held[n][2]] += 1
    best = np.flatnonzero(count == count.max())
    return int(best[len(best) // 2])


def _strays(comp, held, r, stray_pos, merge_distance):
    """(keep, split): the plants of ``comp`` that stay with reference frame ``r`` and
    those that stray from it, judged on ``stray_pos (F, K, 3)`` (file units): a point
    drifting by more than ``merge_distance`` during its plant, or whose spot (at its own
    frame nearest ``r``) is that far from its position at ``r`` (the foot pivoted between
    this plant and the reference). If every plant strays, the longest keeps ``r``."""
    keep, split = [], []
    for n in comp:
        q, s, e = held[n]
        own = min(max(r, s), e - 1)
        far = max(np.linalg.norm(stray_pos[s:e, q] - stray_pos[own, q], axis=-1).max(),
                  np.linalg.norm(stray_pos[own, q] - stray_pos[r, q])) > merge_distance
        (split if far and len(comp) > 1 else keep).append(n)
    if not keep:
        longest = max(comp, key=lambda n: held[n][2] - held[n][1])
        keep, split = [longest], [n for n in comp if n != longest]
    return keep, split


def rigid_targets(held, foot_pos, feet, skeleton, merge_distance=np.inf, stray_pos=None):
    """One world target (3,) and one reference frame per held plant ``(q, start, end)``
    (``q`` an index into ``feet (K,)``), consistent with one rigid foot.

    The points of a foot whose plants overlap in time all take their positions at one
    reference frame, the middle one of the frames where most of them are planted. A plant
    not planted at that frame takes its position at its own frame nearest to it.
    ``foot_pos (F, K, 3)`` (file units). A plant strays from its component's spot when its
    point drifts by more than ``merge_distance`` during the plant, or when its spot lies
    farther than that from where the foot's pose at the reference frame puts the point
    (the foot pivoted in between, e.g. about the heel, then planted its toe elsewhere): a
    straying plant gets its own reference, as holding it at the component's would pose
    the foot as at the reference while the point sits at its own spot. This is judged on
    ``stray_pos (F, K, 3)`` (default ``foot_pos``): the captured feet, not the
    crossfade's, whose planted feet slide through a blend window. Returns (targets,
    reference frames), lists parallel to ``held``."""
    group = foot_groups(feet, skeleton)
    sp = foot_pos if stray_pos is None else stray_pos
    out = [None] * len(held)
    refs = [None] * len(held)
    by_group = {}
    for n, (q, s, e) in enumerate(held):
        by_group.setdefault(int(group[q]), []).append(n)
    for members in by_group.values():
        comps = _overlap_components(members, held)
        while comps:
            comp = comps.pop(0)
            r = _reference_frame(comp, held, len(foot_pos))
            keep, split = _strays(comp, held, r, sp, merge_distance)
            for n in keep:
                q, s, e = held[n]
                out[n] = foot_pos[min(max(r, s), e - 1), q].copy()
                refs[n] = r
            # Plants that stray from this spot (the foot pivoted or stepped while
            # another of its points stayed down) get their own reference each.
            comps = [[n] for n in split] + comps
    return out, refs


def _nearest_flat(col, t):
    """The frame nearest ``t`` where ``col (F,)`` bool is True; None if there is none."""
    idx = np.flatnonzero(col)
    if len(idx) == 0:
        return None
    return int(idx[np.argmin(np.abs(idx - t))])


def _foot_chain(skel, feet, group, g):
    """Foot ``g``'s points top-down: (chain, pts, direct, offs): the indices into
    ``feet``, their point columns, whether they form a parent-child chain of joints
    (ending in a joint or an End Site), and each point's offset (3,) from its owner."""
    J = skel.num_joints
    ks = [k for k in range(len(feet)) if group[k] == g]
    chain = sorted(ks, key=lambda k: len(skel.chain(point_joint(skel, feet[k]))) + (feet[k] >= J))
    pts = [int(feet[k]) for k in chain]
    direct = (all(point_owner(skel, pts[i + 1]) == pts[i] for i in range(len(pts) - 1))
              and all(p < J for p in pts[:-1]))
    offs = [point_offset(skel, p) for p in pts]
    return chain, pts, direct, offs


def _foot_schedule(F, chain, held, targets, refs, pinned):
    """Per frame, for the foot's points ``chain``: held_at (F, C) bool, their targets
    (F, C, 3) (NaN where not held), the reference frame (F,) (-1: none) and pin_at (F,)
    bool (some point pinned, none held)."""
    held_at = np.zeros((F, len(chain)), dtype=bool)
    tgt = np.full((F, len(chain), 3), np.nan)
    ref = np.full(F, -1)
    for (q, s, e), x, r in zip(held, targets, refs):
        if q in chain:
            i = chain.index(q)
            held_at[s:e, i] = True
            tgt[s:e, i] = x
            ref[s:e] = r
    pin_at = np.zeros(F, dtype=bool)
    for q, s, e in pinned:
        if q in chain:
            pin_at[s:e] = True
    pin_at &= ~held_at.any(axis=1)
    return held_at, tgt, ref, pin_at


def _flat_segments(held_at):
    """flat (F, C) bool: segment i lies on the floor at t (a held point at or below its
    joint and one strictly below it), from ``held_at (F, C)`` bool."""
    C = held_at.shape[1]
    first_held = np.where(held_at.any(axis=1), np.argmax(held_at, axis=1), C)
    below = np.zeros_like(held_at)
    for i in range(C):
        below[:, i] = held_at[:, i + 1:].any(axis=1)
    return (first_held[:, None] <= np.arange(C)[None]) & below


def _rigid_foot_pose(t, held_at, tgt, ref, flat, wq, pts, offs, J):
    """The foot's pose at frame ``t``: positions P (C, 3) (file units) and world rotations
    Q (list of (4,)) of its joints. The highest held point sits on its target; a segment
    with a held point below its joint keeps its orientation at the reference frame (flat
    on the floor); the others keep the captured rotation since the nearest flat frame,
    applied to that frame's reference orientation (``wq (F, J, 4)``: the initial motion's
    world rotations)."""
    H = np.flatnonzero(held_at[t])
    h = int(H[0])
    r = int(ref[t])
    Q = []
    for i in range(len(pts)):
        if pts[i] >= J:
            continue
        if i >= h and (H > i).any():
            # Flat on the floor (a held point lies below the joint): as at the
            # reference frame.
            Q.append(wq[r, pts[i]])
            continue
        # Rolling (heel strike, heel off): the captured rotation since the nearest flat
        # frame, applied to the reference orientation, so the orientation is continuous
        # where the foot stops or starts rolling.
        f = _nearest_flat(flat[:, i], t)
        if f is None:
            Q.append(wq[t, pts[i]])
        else:
            delta = quat.mul(quat.conj(wq[f, pts[i]]), wq[t, pts[i]])
            Q.append(quat.normalize(quat.mul(wq[int(ref[f]), pts[i]], delta)))
    P = np.empty((len(pts), 3))
    P[h] = tgt[t, h]
    for i in range(h, len(pts) - 1):
        P[i + 1] = P[i] + quat.rotate(Q[i], offs[i + 1])
    for i in range(h - 1, -1, -1):
        P[i] = P[i + 1] - quat.rotate(Q[i], offs[i + 1])
    return P, Q


def foot_constraints(m0, pos, feet, group, held, targets, refs, pinned):
    """Per-frame constraints that pose each constrained foot rigidly.

    m0: the initial motion; pos (F, P, 3): its world positions (file units); feet (K,):
    foot point columns; group (K,): ``foot_groups``; held: [(q, start, end)] with one
    target (3,) and reference frame each (``rigid_targets``); pinned: [(q, start, end)].

    For every frame where some point of a foot is held or pinned, every point of that
    foot gets a position constraint and every joint of it an orientation constraint, all
    from one rigid foot pose (``_rigid_foot_pose``), so the targets never disagree with
    the bone lengths. Pinned frames take the initial motion's own pose (already met).
    A foot whose points are not a parent-child chain falls back to position-only
    constraints of the planted points. Returns the constraints sorted by (frame, point)."""
    skel = m0.skeleton
    J = skel.num_joints
    F = m0.num_frames
    _, wq = m0.fk()
    cons = []
    for g in sorted(set(int(x) for x in group)):
        chain, pts, direct, offs = _foot_chain(skel, feet, group, g)
        held_at, tgt, ref, pin_at = _foot_schedule(F, chain, held, targets, refs, pinned)
        flat = _flat_segments(held_at)
        for t in np.flatnonzero(held_at.any(axis=1) | pin_at):
            if pin_at[t]:
                P = pos[t, pts]
                Q = [wq[t, p] for p in pts[:-1]] + ([wq[t, pts[-1]]] if pts[-1] < J else [])
            elif not direct:
                for i in np.flatnonzero(held_at[t]):
                    cons.append(Constraint(pts[i], int(t), tgt[t, i].copy()))
                continue
            else:
                P, Q = _rigid_foot_pose(t, held_at, tgt, ref, flat, wq, pts, offs, J)
            for i, p in enumerate(pts):
                ori = Q[i] if (i < len(Q) and p < J) else None
                cons.append(Constraint(p, int(t), np.array(P[i], dtype=float),
                                       None if ori is None else np.array(ori, dtype=float)))
    cons.sort(key=lambda c: (c.frame, c.point))
    return cons


# -- carried plants (retarget) ---------------------------------------------------------

def source_plant_constraints(contacts, pmap, spos, tpos, trot, scale, anchors, source_skeleton):
    """Per-frame constraints on the target's feet for the source's plants.

    contacts: the source's Contacts; pmap: {source point: target point}; spos (F, Ps, 3),
    tpos (F, Pt, 3): source and (unfitted) target world positions (each in its file
    units); trot (F, Jt, 4): the target's world rotations; scale: target units per
    source unit; anchors: ``foot_anchors`` of the target points.

    For a plant of source point p over frames [a, b), the target point q = pmap[p]
    should be at its own mean position over the plant plus the source's scaled movement
    within it: ``x(f) = mean(T_q) + scale · (S_p(f) − mean(S_p))`` (world, target units),
    so a clip on its own skeleton gets constraints it already meets. That goal is
    carried to the foot's anchor joint (the ankle, through the foot's rigid shape at that
    frame) as a position plus the ankle's world orientation of the unfitted motion, one
    constraint per ankle and frame (the ankle's own plant first, then toes): the foot
    keeps the source's roll while the leg reaches for it. A source point the target
    lacks (a toe, on Eyes Japan's toeless feet) is carried as a virtual point: the
    source's vector from its nearest mapped joint, scaled, fixed to that joint. Returns
    the constraints sorted by (frame, joint).
    """
    goals = {}  # (anchor, frame) -> (priority, position)
    for c in contacts:
        frames = np.arange(c.start, c.end)
        p = int(c.point)
        q = pmap.get(p)
        if q is not None and q in anchors:
            a = anchors[q]
            tq = tpos[frames, q]
            prio = 0 if q == a else 1
        else:
            # A source point the target lacks (a toe on a toeless target): a virtual
            # point, the source's vector from its nearest mapped joint, scaled.
            sa = _mapped_ancestor(source_skeleton, p, pmap)
            if sa is None or pmap[sa] not in anchors:
                continue
            a = anchors[pmap[sa]]
            tq = tpos[frames, pmap[sa]] + scale * (spos[frames, p] - spos[frames, sa])
            prio = 2
        sp = spos[frames, p]
        x = tq.mean(axis=0) + scale * (sp - sp.mean(axis=0))
        xa = x - (tq - tpos[frames, a])
        for f, xf in zip(frames.tolist(), xa):
            old = goals.get((a, f))
            if old is None or prio < old[0]:
                goals[(a, f)] = (prio, xf)
    return [_anchor_constraint(a, f, x, trot)
            for (a, f), (_, x) in sorted(goals.items(), key=lambda kv: (kv[0][1], kv[0][0]))]


def floor_constraints(fitted, constraints, spos, sfeet, tfeet, floor_s, floor_t, scale, up, anchors,
                      tolerance=None):
    """``constraints`` with the ankles lifted (new constraints, or raised existing ones)
    wherever a target foot point sinks below the floor more than the source's lowest
    foot point does at that frame (scaled).

    fitted: the fitted target motion; spos (F, Ps, 3): source world positions (source
    units); sfeet, tfeet: foot point columns of each; floor_s, floor_t: floor levels
    (each side's units); scale: target units per source unit; anchors: ``foot_anchors``;
    tolerance: target units (default ``FLOOR_TOLERANCE`` of the body height). Returns
    (constraints, number changed)."""
    tpos = fitted.world_positions(include_end_sites=True)
    _, trot = fitted.fk()
    allowed = floor_t + scale * np.minimum(spos[:, sfeet, up].min(axis=1) - floor_s, 0.0)  # (F,)
    tol = FLOOR_TOLERANCE * body_height(fitted, tpos, up) if tolerance is None else tolerance
    # Frames where the source itself is below its floor (CMU's T-pose frame 0 stands
    # on straight legs at the walk's hip height) are the source's business: no lift.
    on_floor = spos[:, sfeet, up].min(axis=1) >= floor_s - tol / max(scale, _TINY)
    lift = {}
    for q in tfeet:
        if q not in anchors:
            continue
        depth = np.where(on_floor, allowed - tpos[:, q, up], 0.0)
        for f in np.flatnonzero(depth > tol).tolist():
            key = (anchors[q], f)
            lift[key] = max(lift.get(key, 0.0), float(depth[f]))
    if not lift:
        return constraints, 0
    out = []
    for c in constraints:
        key = (c.point, c.frame)
        if key in lift and c.position is not None:
            x = np.array(c.position, dtype=float)
            x[up] += lift.pop(key)
            c = Constraint(c.point, c.frame, x, c.orientation, c.weight)
        out.append(c)
    for (a, f), d in lift.items():
        x = tpos[f, a].copy()
        x[up] += d
        out.append(_anchor_constraint(a, f, x, trot))
    changed = sum(1 for c0, c1 in zip(constraints, out) if c0 is not c1) + len(lift)
    return out, changed
