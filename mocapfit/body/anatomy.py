"""How the body's roles are found: names first (:func:`mocapfit.body.naming.name_roles`), then
topology and rest geometry (the pelvis where two leg-like chains and a torso branch, the
chest where two arm-like chains do, thigh and shin the two longest consecutive bones of
a leg ...), then a pose for sides no name gives; :mod:`mocapfit.body` describes the
roles and the method. :func:`find_roles` gives a :class:`mocapfit.body.model.Body`'s
fields.

Small loops over joints (a skeleton has tens); "points" are joints ``0..J-1`` then End
Sites ``J..J+E-1``; rest lengths in file units.
"""

import numpy as np

from mocapfit import quat
from mocapfit.fk import world_positions

from .naming import ARM, LEG, SIDED, SIDES, name_roles
from .topology import subtree_points


# -- topology ---------------------------------------------------------------------------
class _Tree:
    """Children, tips and rest bone lengths of a skeleton (small: loops over joints)."""

    def __init__(self, skel):
        self.skel = skel
        J = self.J = skel.num_joints
        self.kids = [[] for _ in range(J)]
        for j in range(1, J):
            self.kids[int(skel.parents[j])].append(j)
        self.ends = [[] for _ in range(J)]
        for e, p in enumerate(skel.end_site_parents):
            self.ends[int(p)].append(J + e)
        self.length = np.linalg.norm(skel.offsets, axis=1)
        self.end_length = np.linalg.norm(skel.end_site_offsets, axis=1)
        scale = max(float(self.length.sum()), 1e-12)
        self.eps = 1e-4 * scale / max(J, 1)
        # tips: End Sites and childless joints without one, per subtree.
        self.tips = np.zeros(J, dtype=int)
        self.reach = np.zeros(J)  # longest summed bone length down to a tip
        # nxt: the next point of each joint's main line (-1: none); line_joints: the kept
        # joints on main_path(j), so a query per joint stays linear in depth overall.
        self.nxt = np.full(J, -1, dtype=int)
        self.line_joints = np.zeros(J, dtype=int)
        for j in range(J - 1, -1, -1):
            own = len(self.ends[j]) + (1 if not self.kids[j] and not self.ends[j] else 0)
            self.tips[j] = own + sum(self.tips[c] for c in self.kids[j])
            opts = [(self.length[k] + self.reach[k], k) for k in self.kids[j]]
            opts += [(self.end_length[e - J], e) for e in self.ends[j]]
            if opts:
                self.reach[j], self.nxt[j] = max(opts)
            below = self.nxt[j]
            self.line_joints[j] = int(self.length[j] > self.eps) + (self.line_joints[below] if 0 <= below < J else 0)
        self.depths = skel.depths()

    def bone(self, p):
        """Rest length of the bone ending at point p (a joint or End Site column)."""
        return self.length[p] if p < self.J else self.end_length[p - self.J]

    def main_path(self, c):
        """Points from joint c down its longest line to a tip (End Site last if any)."""
        out = [c]
        while c < self.J and self.nxt[c] >= 0:
            c = int(self.nxt[c])
            out.append(c)
        return out

    def kept(self, path):
        """The points of a path at distinct rest positions (zero-length joints dropped:
        CMU's LHipJoint sits at the hips)."""
        return [p for p in path if self.bone(p) > self.eps]

    def depth(self, j):
        return int(self.depths[j])


def _within(skel, j):
    """(J,) bool: joint j and every joint below it."""
    inside = np.zeros(skel.num_joints, dtype=bool)
    inside[[p for p in subtree_points(skel, j) if p < skel.num_joints]] = True
    return inside


def _lca(skel, a, b):
    ca, cb = skel.chain(a), set(skel.chain(b))
    common = [j for j in ca if j in cb]
    return common[-1] if common else 0


def _limb_points(tree, path):
    """(upper, mid, low, rest): the two longest consecutive bones along the kept points
    of ``path`` (its first point excluded as a bone start) -- hip/knee/ankle or
    shoulder/elbow/wrist -- and the kept points below ``low``. None if too short."""
    kept = tree.kept(path[1:])
    joints = [p for p in kept if p < tree.J]
    if len(joints) < 3:
        return None
    best, pick = -1.0, None
    for i in range(len(kept) - 2):
        b, c = kept[i + 1], kept[i + 2]
        if c >= tree.J:
            break
        s = tree.bone(b) + tree.bone(c)
        if s > best + 1e-12:
            best, pick = s, i
    if pick is None:
        return None
    return kept[pick], kept[pick + 1], kept[pick + 2], kept[pick + 3:]


def _three(tree, top, branch, named, end):
    """(upper, mid, low) joints of a limb hanging from ``top`` by child ``branch``: the
    ``named`` ones where names say, else the two longest consecutive bones along the
    path through ``end`` (a named joint deep in the limb, or None: the branch's main
    line) down to its tip."""
    skel = tree.skel
    if end is not None:
        chain = skel.chain(end)
        path = [top] + chain[chain.index(branch):]
    else:
        path = [top] + tree.main_path(branch)
    if path[-1] < tree.J:  # continue down to the tip
        path = path + tree.main_path(path[-1])[1:]
    geo = _limb_points(tree, path)
    geo = (None, None, None) if geo is None else geo[:3]
    return tuple(g if n is None else n for n, g in zip(named, geo))


def _leg_like(tree, c):
    return tree.tips[c] <= 3 and tree.line_joints[c] >= 3


def _pick_pair(tree, cands):
    """The two candidate branches most alike in reach (legs, arms), longest first."""
    if len(cands) <= 2:
        return list(cands)
    best, pair = None, None
    for i in range(len(cands)):
        for k in range(i + 1, len(cands)):
            a, b = tree.reach[cands[i]], tree.reach[cands[k]]
            score = abs(a - b) / max(a, b, 1e-12) - 1e-3 * (a + b) / max(tree.reach.max(), 1e-12)
            if best is None or score < best:
                best, pair = score, [cands[i], cands[k]]
    return pair


def _find_pelvis(tree):
    """(pelvis, [leg branch, leg branch], torso branch or None) from topology alone."""
    order = sorted(range(tree.J), key=tree.depth)
    fallback = None
    for j in order:
        legs = [c for c in tree.kids[j] if _leg_like(tree, c)]
        if len(legs) < 2:
            continue
        legs = _pick_pair(tree, legs)
        torso = [c for c in tree.kids[j] if c not in legs and tree.tips[c] >= 3]
        if torso:
            return j, legs, max(torso, key=lambda c: tree.tips[c])
        if fallback is None:
            fallback = (j, legs, None)
    return fallback or (None, [], None)


def _branch_of(skel, ancestor, j):
    """The child of ``ancestor`` whose subtree holds ``j`` (None if j is not below)."""
    chain = skel.chain(j)
    if ancestor not in chain or chain[-1] == ancestor:
        return None
    return chain[chain.index(ancestor) + 1]



# -- finding ----------------------------------------------------------------------------
def find_roles(skeleton, pose=None):
    """The fields of a :class:`mocapfit.body.model.Body` for ``skeleton``, as a dict:
    ``roles`` ({role: joint} and {(side, role): joint or, for "toe_tip", point}),
    ``chains`` ({"spine": joints, "neck": joints}, root side first), ``joint_roles`` (per
    joint ``(side, role, index)`` or None), ``helpers`` (joints above the pelvis, root
    first), ``sides_from`` ("names", "geometry", "order" or None) and ``notes``.

    pose: optional ``(P, 3)`` world positions of one frame (all points, file units),
    for sides that neither names nor the rest pose settle."""
    skel = skeleton
    tree = _Tree(skel)
    named = name_roles(skel)
    roles, chains, notes = {}, {}, []
    leg_branch, torso, sides_from = _pelvis_and_legs(tree, named, roles)
    pel = roles.get("pelvis")
    helpers = tuple(skel.chain(pel)[:-1]) if pel is not None else ()
    for s, c in leg_branch.items():
        if c is not None:
            _leg(tree, named, roles, s, c, pel)

    in_legs = np.zeros(tree.J, dtype=bool)
    for c in leg_branch.values():
        if c is not None:
            in_legs |= _within(skel, c)
    chest, arm_branch = _chest_and_arms(tree, named, pel, torso, in_legs)
    if chest is not None and pel is not None and chest in skel.chain(chest) and pel in skel.chain(chest):
        chains["spine"] = tuple(skel.chain(chest)[skel.chain(chest).index(pel) + 1:])
    else:
        chains["spine"] = tuple(j for j, r in enumerate(named) if r and r[1] == "spine" and r[0] is None)
    for s, c in arm_branch.items():
        if c is not None:
            _arm(tree, named, roles, s, c, chest)
    _head_and_neck(tree, named, roles, chains, chest, arm_branch, in_legs, notes)

    if sides_from == "order":
        resolved = _sides_by_geometry(skel, roles, pose)
        if resolved is not None:
            roles = resolved[0]
            sides_from = "geometry"
    body_roles = _joint_roles(skel, named, roles, chains, helpers)
    return dict(roles={k: (None if v is None else int(v)) for k, v in roles.items()},
                chains={k: tuple(int(j) for j in v) for k, v in chains.items()}, joint_roles=body_roles,
                helpers=tuple(int(h) for h in helpers), sides_from=sides_from, notes=tuple(notes))


def _first(named, side, role, within=None):
    """The first joint whose name says ``(side, role)`` (among the (J,) bool ``within``
    if given), or None."""
    for j, r in enumerate(named):
        if r and r[0] == side and r[1] == role and (within is None or within[j]):
            return j
    return None


def _named_side(skel, named, c):
    """The one side ("L"/"R") the names in joint c's subtree give, else None."""
    ss = {named[j][0] for j in subtree_points(skel, c) if j < skel.num_joints and named[j] and named[j][0]}
    return ss.pop() if len(ss) == 1 else None


def _pelvis_and_legs(tree, named, roles):
    """(leg branch per side, torso branch or None, sides_from), setting
    ``roles["pelvis"]``. Hips named on both sides: the pelvis is the deepest joint named
    like it at or above their common ancestor; else the topology's (:func:`_find_pelvis`),
    the legs' sides from any sided name on them, else in the order found."""
    skel = tree.skel
    hips_named = {s: _first(named, s, "hip") for s in SIDES}
    if all(v is not None for v in hips_named.values()):
        lca = _lca(skel, hips_named["L"], hips_named["R"])
        pel = lca
        for j in skel.chain(lca):  # the deepest joint named like the pelvis at or above it
            if named[j] and named[j][1] == "pelvis" and named[j][0] is None:
                pel = j
        roles["pelvis"] = pel
        return {s: _branch_of(skel, lca, hips_named[s]) for s in SIDES}, None, "names"
    pel, legs, torso = _find_pelvis(tree)
    if pel is None:
        return {}, torso, None
    # Names may still say which leg is which (a side on any joint of the branch).
    roles["pelvis"] = pel
    side_of = {c: _named_side(skel, named, c) for c in legs}
    side_of = {c: s for c, s in side_of.items() if s is not None}
    if len(legs) == 2 and len(set(side_of.values())) == 2:
        return {side_of[c]: c for c in legs}, torso, "names"
    if len(legs) == 2:
        return {"L": legs[0], "R": legs[1]}, torso, "order"
    return {}, torso, None


def _leg(tree, named, roles, s, c, pel):
    """Set the hip, knee, ankle, toe and toe tip of side ``s``, the leg hanging from the
    pelvis ``pel`` by its child ``c``."""
    J = tree.J
    inside = _within(tree.skel, c)
    names_here = {r: _first(named, s, r, inside) for r in ("hip", "knee", "ankle", "toe")}
    hip, knee, ankle = _three(tree, pel, c, [names_here[r] for r in LEG],
                              names_here["toe"] or names_here["ankle"])
    roles[(s, "hip")], roles[(s, "knee")], roles[(s, "ankle")] = hip, knee, ankle
    if ankle is not None:
        toe = names_here["toe"]
        below = tree.kept(tree.main_path(ankle)[1:])
        if toe is None:
            toe = next((p for p in below if p < J), None)
        roles[(s, "toe")] = toe
        tip_from = toe if toe is not None else ankle
        tail = tree.kept(tree.main_path(tip_from)[1:])
        roles[(s, "toe_tip")] = tail[-1] if tail else (None if toe is None else toe)
    # A toe tip that is the toe itself (no End Site below): no separate tip.
    if roles.get((s, "toe_tip")) is not None and roles[(s, "toe_tip")] == roles.get((s, "toe")):
        roles[(s, "toe_tip")] = None


def _chest_and_arms(tree, named, pel, torso, in_legs):
    """(chest, arm branch per side): where the arms branch off the torso. Arms named on
    both sides: their common ancestor; else up the torso (``torso``, else the pelvis's
    non-leg child with most tips; ``in_legs`` (J,) bool) to the first joint with three
    children or more, two of them arm-like."""
    skel = tree.skel
    arm_named = {s: _first(named, s, "shoulder") or _first(named, s, "clavicle") or _first(named, s, "elbow")
                 for s in SIDES}
    chest, arm_branch = None, {}
    if pel is not None and all(v is not None for v in arm_named.values()):
        chest = _lca(skel, arm_named["L"], arm_named["R"])
        for s in SIDES:
            arm_branch[s] = _branch_of(skel, chest, arm_named[s])
    elif pel is not None:
        start = torso
        if start is None:
            rest = [c for c in tree.kids[pel] if not in_legs[c]]
            start = max(rest, key=lambda c: tree.tips[c]) if rest else None
        j = start
        while j is not None:
            arms = [c for c in tree.kids[j] if tree.line_joints[c] >= 3]
            if len(arms) >= 2 and len(tree.kids[j]) >= 3:
                # Three arm-like branches (a long neck chain): the pair most alike are arms.
                arms = _pick_pair(tree, arms)
                chest = j
                arm_branch = {"L": arms[0], "R": arms[1]}
                # Sides of the arms: from any sided name, else from the legs below (later).
                sided = {c: _named_side(skel, named, c) for c in arms}
                sided = {c: s for c, s in sided.items() if s is not None}
                if len(set(sided.values())) == 2:
                    arm_branch = {sided[c]: c for c in arms}
                break
            kids = [c for c in tree.kids[j]]
            j = max(kids, key=lambda c: tree.tips[c]) if kids else None
    return chest, arm_branch


def _arm(tree, named, roles, s, c, chest):
    """Set the clavicle, shoulder, elbow and wrist of side ``s``, the arm hanging from
    the chest by its child ``c``."""
    inside = _within(tree.skel, c)
    names_here = {r: _first(named, s, r, inside) for r in ("clavicle", "shoulder", "elbow", "wrist")}
    sh, el, wr = _three(tree, chest, c, [names_here[r] for r in ARM], names_here["wrist"] or names_here["elbow"])
    roles[(s, "shoulder")], roles[(s, "elbow")], roles[(s, "wrist")] = sh, el, wr
    clav = names_here["clavicle"]
    if clav is None and sh is not None:
        above = [j for j in tree.skel.chain(sh)[:-1] if inside[j]]  # CMU's LeftShoulder: zero length
        clav = above[0] if above else None
    roles[(s, "clavicle")] = clav


def _head_and_neck(tree, named, roles, chains, chest, arm_branch, in_legs, notes):
    """Set ``roles["head"]`` (named, else the end of the chest's remaining branch with
    most tips) and ``chains["neck"]`` (the joints between chest and head, else the
    joints named like the neck)."""
    skel, J = tree.skel, tree.J
    head = next((j for j, r in enumerate(named) if r and r[1] == "head" and r[0] is None), None)
    if chest is not None:
        neck_kids = [c for c in tree.kids[chest] if c not in arm_branch.values()
                     and not in_legs[c] and c not in skel.chain(chest)]
        if head is None and neck_kids:
            c = max(neck_kids, key=lambda k: tree.tips[k] * 1e6 + tree.reach[k])
            joints = [p for p in tree.kept(tree.main_path(c)) if p < J]
            head = joints[-1] if joints else c
            notes.append("head from the hierarchy")
    if head is not None:
        roles["head"] = head
        if chest is not None and chest in skel.chain(head):
            chains["neck"] = tuple(skel.chain(head)[skel.chain(head).index(chest) + 1:-1])
        else:
            chains["neck"] = tuple(j for j, r in enumerate(named) if r and r[1] == "neck")
    else:
        chains["neck"] = tuple(j for j, r in enumerate(named) if r and r[1] == "neck")


def _sides_by_geometry(skel, roles, pose):
    """Roles with "L"/"R" swapped where a pose shows the first-found leg is the right
    one: left = up × forward, up from the ankles to the head (else the pelvis) and
    forward the way the toes point. Rest pose first, then ``pose``. Returns (roles,
    swapped) or None when no pose settles it. pose: ``(P, 3)`` world positions or None."""
    rest = world_positions(skel, skel.offsets[None], quat.identity((1, skel.num_joints)), True)[0]
    for P in ([rest] + ([np.asarray(pose, dtype=float)] if pose is not None else [])):
        verdict = _left_sign(P, roles)
        if verdict is None:
            continue
        out = dict(roles)
        if verdict < 0:
            for r in SIDED:
                out[("L", r)], out[("R", r)] = roles.get(("R", r)), roles.get(("L", r))
        # Arms: the one whose shoulder is nearer the left hip is left.
        sl, sr = out.get(("L", "shoulder")), out.get(("R", "shoulder"))
        hl, hr = out.get(("L", "hip")), out.get(("R", "hip"))
        if None not in (sl, sr, hl, hr):
            lat = P[hl] - P[hr]
            if (P[sl] - P[sr]) @ lat < 0:
                for r in ("clavicle", "shoulder", "elbow", "wrist"):
                    out[("L", r)], out[("R", r)] = out.get(("R", r)), out.get(("L", r))
        return out, verdict < 0
    return None


def _left_sign(P, roles):
    """+1 if the "L" leg is on the left in pose P (points (N, 3)), -1 if on the right,
    None if the pose does not say (no up or forward direction)."""
    la, ra = roles.get(("L", "ankle")), roles.get(("R", "ankle"))
    lh, rh = roles.get(("L", "hip")), roles.get(("R", "hip"))
    if None in (la, ra, lh, rh):
        return None
    top = roles.get("head") if roles.get("head") is not None else roles.get("pelvis")
    up = P[top] - 0.5 * (P[la] + P[ra])
    n = np.linalg.norm(up)
    if n < 1e-9:
        return None
    up = up / n
    fwd = np.zeros(3)
    for s, a in (("L", la), ("R", ra)):
        tip = roles.get((s, "toe_tip")) or roles.get((s, "toe"))
        if tip is not None:
            fwd += P[tip] - P[a]
    fwd -= (fwd @ up) * up
    if np.linalg.norm(fwd) < 1e-6 * n:
        return None
    lat = P[lh] - P[rh]
    s = float(np.cross(up, fwd) @ lat)
    if abs(s) < 1e-9 * n * n:
        return None
    return 1 if s > 0 else -1


def _joint_roles(skel, named, roles, chains, helpers):
    """Per joint (side, role, index): the named roles, completed with the roles the
    structure found (unnamed joints only), helpers and pelvis side bones excluded."""
    out = [None if r is None else list(r) for r in named]
    pel = roles.get("pelvis")
    for h in helpers:
        if out[h] is not None and out[h][1] == "pelvis":
            out[h] = None  # a helper named like the pelvis is not it
    if pel is not None:
        out[pel] = [None, "pelvis", 0]
    for j, r in enumerate(out):
        if r and r[1] == "pelvis" and j != pel:
            out[j] = None
    for key, j in roles.items():
        if not isinstance(key, tuple) or j is None or j >= skel.num_joints:
            continue
        side, role = key
        if out[j] is None or out[j][1] != role or out[j][0] != side:
            if out[j] is None or out[j][1] in ("pelvis", "spine"):
                out[j] = [side, role, 0]
    for name in ("spine", "neck"):
        for i, j in enumerate(chains.get(name, ())):
            # Rigify names its neck and head "spine.004" ... "spine.006".
            if out[j] is None or (name == "neck" and out[j][1] == "spine"):
                out[j] = [None, name, i]
    h = roles.get("head")
    if h is not None and (out[h] is None or out[h][1] in ("spine", "neck")):
        out[h] = [None, "head", 0]
    return tuple(None if r is None else tuple(r) for r in out)

