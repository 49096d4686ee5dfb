"""Foot plants as constraints: the one home of what stitch and retarget make of the plants
``contacts`` detects.

Two uses, one vocabulary (point columns of ``world_positions(include_end_sites=True)``,
frames 0-based with exclusive ends, positions in file units):

- **Junctions** (``stitch``): the sources' plant masks composed across a blend window
  (``window_mask``), A's and B's plants of a foot merged or released as a whole
  (``merge_junction_plants``, ``drop_short_runs``) and B's ground transform nudged so
  feet planted at the same frames of the junction land on one spot
  (``nudge_for_plants``); what the plants touching a junction become as constraints is
  ``holds``'s.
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

from mocapfit.body import body_height, point_joint
from mocapfit.fitting import Constraint
from mocapfit.fk import world_points_and_rotations

from .align import GroundTransform
from .contacts import runs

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

def switch_frame(start, beta):
    """The first output frame of a blend window starting at ``start`` where B dominates
    (B's weight ``beta (n,)`` at least ``DOMINANT``); ``start`` for a cut."""
    return start + (int(np.argmax(np.asarray(beta) >= DOMINANT)) if len(beta) else 0)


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


def merge_junction_plants(mask, src_feet, windows, beta, gap, merge_distance, group=None, release=None):
    """The output plant mask around the junctions, so that every foot has one spot.

    mask (F, K) bool: plants from the sources (inside a window: ``window_mask``);
    src_feet (F, K, 3): the shown source's foot positions (file units); windows:
    [(out_start, out_end)] blend windows; beta: per window, B's blend weights ``(n_w,)``;
    gap: frames of slack around a window; merge_distance: file units; group (K,): the
    foot of each point (``foot_groups``; default: every point on its own); release: None,
    or a function of the distance between A's and B's spots (file units) giving the
    frames a released foot needs to cross it (at least ``gap`` are used).

    The decision is made per foot, for all its points (ankle, toe, toe tip) together,
    because the foot is rigid. Where A's plants of a foot and B's meet at a window (runs
    within ``gap`` frames of it, through the dominance switch or on either side of it),
    the foot merges when every point planted on both sides has its A spot (at its last A
    frame) and its B spot (at its first B frame) within ``merge_distance``: gaps of at
    most ``gap`` frames between a point's A and B runs are filled. Otherwise the foot is
    released: every run of it through the switch is cut for ``gap`` frames around the
    switch (or as many as ``release`` says it needs to get across without a jerk), so the foot steps from A's spot to B's and never holds A's point at one spot
    and B's point at another in the same frames (A's other runs end before the switch,
    B's begin at it or later). Returns the new ``(F, K)`` bool mask."""
    F, K = mask.shape
    group = np.arange(K) if group is None else np.asarray(group)
    out = mask.copy()
    for w, (s, e) in enumerate(windows):
        n = e - s
        c = switch_frame(s, beta[w])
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
                # As long as the foot needs to cross, but inside the window: the plants on
                # either side must still touch it to be held.
                r = gap if release is None else max(gap, min(int(release(max(d))), n - 2))
                out[max(0, c - r // 2 - 1):min(F, c + (r + 1) // 2), through] = False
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


def nudge_for_plants(transforms, frames, masks, positions, feet, up, gap=0):
    """B's ground transform shifted so that feet planted at the junction in both clips
    land on the same spot.

    transforms: (T, TA), B's ground transform and A's; frames: (i, j, n), A's and B's
    first blend frames and the blend frames; masks: (mask_a (Fa, K), mask_b (Fb, K)), the
    clips' plant masks of the points ``feet (K,)``; positions: (pos_a (Fa, P, 3), pos_b
    (Fb, P, 3)), the clips' own world positions (file units).
    Where feet are planted in both clips at the same frames of the junction (A's frame
    ``i + p`` and B's ``j + p`` for p in ``[-gap, n + gap)``), B moves on the floor by the
    mean difference of those planted points (so a clip joined to itself at the same frame
    is not moved). Otherwise, for every foot point with a plant of A touching A's blend
    frames (within ``gap`` frames) and a plant of B touching B's, the difference of the
    two plants' mean positions, averaged. Returns a GroundTransform."""
    (T, TA), (i, j, n), (mask_a, mask_b), (pos_a, pos_b) = transforms, frames, masks, positions
    p = np.arange(-gap, max(n, 1) + gap)
    p = p[(i + p >= 0) & (i + p < len(mask_a)) & (j + p >= 0) & (j + p < len(mask_b))]
    both = mask_a[i + p] & mask_b[j + p]  # (len(p), K)
    if both.any():
        r, k = np.nonzero(both)
        pts = np.asarray(feet)[k]
        diffs = TA.apply_points(pos_a[i + p[r], pts]) - T.apply_points(pos_b[j + p[r], pts])
    else:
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
    if not len(diffs):
        return T
    d = np.mean(diffs, axis=0)
    d[up] = 0.0
    return GroundTransform(T.theta, T.offset + d, T.up)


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


def floor_constraints(fitted, constraints, spos, feet, floors, scale, up, anchors):
    """``constraints`` with the ankles lifted (new constraints, or raised existing ones)
    wherever a target foot point sinks below the floor more than the source's lowest
    foot point does at that frame (scaled), by more than ``FLOOR_TOLERANCE`` of the body
    height.

    fitted: the fitted target motion; spos (F, Ps, 3): source world positions (source
    units); feet: (sfeet, tfeet), the foot point columns of each; floors: (floor_s,
    floor_t), the floor levels (each side's units); scale: target units per source unit;
    anchors: ``foot_anchors``. Returns (constraints, number changed)."""
    (sfeet, tfeet), (floor_s, floor_t) = feet, floors
    tpos, trot = world_points_and_rotations(fitted.skeleton, fitted.translations, fitted.rotations)
    allowed = floor_t + scale * np.minimum(spos[:, sfeet, up].min(axis=1) - floor_s, 0.0)  # (F,)
    tol = FLOOR_TOLERANCE * body_height(fitted, tpos, up)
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
