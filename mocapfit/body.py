"""What each joint of a skeleton is: the one place every command asks (contacts, stitch,
fit, retarget, analysis, render, IK).

Roles
-----
``pelvis`` (the travelling joint, where the legs meet; it need not be the file's root),
``spine`` (the chain above the pelvis up to the chest, where the arms branch), ``neck``
(chain), ``head``, and per side ``"L"``/``"R"``: ``hip``, ``knee``, ``ankle``, ``toe``,
``toe_tip``, ``clavicle``, ``shoulder``, ``elbow``, ``wrist``. ``toe_tip`` is a *point*
(a joint, or an End Site column ``J + e`` of ``world_positions(include_end_sites=True)``);
every other role is a joint index.

How they are found
------------------
1. Names, across the conventions in common use: CMU MotionBuilder (``LeftUpLeg``,
   ``LHipJoint``), cgspeed / 3ds Max (``LeftHip``, ``lowerback``) and Biped
   (``Bip01 L Thigh``), Mixamo (``mixamorig:LeftForeArm``), the Unreal mannequin
   (``pelvis``, ``thigh_l``, ``calf_l``, ``ball_l``, ``upperarm_l``), Unity Humanoid
   (``LeftUpperLeg``, ``LeftToes``), ``UpperLeg_L``/``Toes_L`` style, LAFAN1, SMPL
   (``L_Hip``, ``L_Ankle``, ``L_Foot`` = the toe), Xsens MVN (``RightUpperLeg``, ``L5``,
   ``T8``), Rokoko (``LeftThigh``, ``LeftShin``), Blender Rigify (``DEF-thigh.L``,
   ``DEF-spine.003``), Eyes Japan. :func:`parse_name` reads a name as (side, base word,
   index); :func:`joint_roles` turns that into a role per joint.
2. Topology and rest geometry where names say nothing: the pelvis is the joint where two
   leg-like chains (three joints or more at distinct positions, one or two tips) and a
   torso (three tips or more) branch; along a leg, thigh and shin are the two longest
   consecutive bones (hip, knee, ankle), the next joint the toe, the last point the toe
   tip; the chest is where two arm-like chains branch off the torso (shoulder, elbow,
   wrist likewise), the remaining branch is neck and head.
3. Sides, where names give none, from a pose: left is ``up × forward`` with up from the
   feet to the head and forward the way the toes point (else the walking direction).

Joints above the pelvis are *helpers* (a static root bone at the origin, ``Root``,
``joint_Root``, ``Armature``, ``Reference``, or a root bone carrying root motion): see
:func:`carriage` for how commands carry them through.
"""

import re
import weakref
from dataclasses import dataclass, field

import numpy as np

from .errors import MocapfitError

SIDES = ("L", "R")
CENTRAL = ("pelvis", "spine", "neck", "head")
SIDED = ("hip", "knee", "ankle", "toe", "toe_tip", "clavicle", "shoulder", "elbow", "wrist")
LEG = ("hip", "knee", "ankle")
ARM = ("shoulder", "elbow", "wrist")

# Words for messages.
ROLE_WORD = {
    "pelvis": "pelvis (hips)", "spine": "spine", "neck": "neck", "head": "head",
    "hip": "upper leg (hip joint)", "knee": "knee (lower leg)", "ankle": "foot (ankle)", "toe": "toe",
    "toe_tip": "toe tip", "clavicle": "collar (clavicle)", "shoulder": "upper arm (shoulder)",
    "elbow": "forearm (elbow)", "wrist": "hand (wrist)", "hipjoint": "pelvis side", "finger": "finger",
    "thumb": "thumb",
}
SIDE_WORD = {"L": "left", "R": "right", None: ""}
EXAMPLES = {
    "pelvis": "Hips, Pelvis, pelvis", "hip": "LeftUpLeg, LeftHip, thigh_l, UpperLeg_L, L_Hip",
    "knee": "LeftLeg, LeftKnee, calf_l, LowerLeg_L", "ankle": "LeftFoot, LeftAnkle, foot_l, L_Ankle",
    "head": "Head", "shoulder": "LeftArm, upperarm_l", "elbow": "LeftForeArm, lowerarm_l",
    "wrist": "LeftHand, hand_l",
}

# Head top above the head joint when the head has no End Site or child to mark it:
# 0.11 leg lengths (thigh + shin), the ratio of the head's End Site on CMU subject 02
# (1.63 / 14.9), CMU 131 and Eyes Japan (4.14 / 36.4) skeletons alike.
HEAD_TOP_PER_LEG = 0.11

# -- names ----------------------------------------------------------------------------
# Base words (lower case, no separators or trailing digits) -> role. "?" roles are
# settled by context in joint_roles().
_WORDS = {
    "hips": "pelvis", "pelvis": "pelvis", "hip": "hip?", "root": None,
    "hipjoint": "hipjoint",
    "upleg": "hip", "upperleg": "hip", "thigh": "hip", "femur": "hip", "uleg": "hip",
    "leg": "knee", "knee": "knee", "shin": "knee", "calf": "knee", "lowerleg": "knee", "lowleg": "knee",
    "tibia": "knee", "crus": "knee",
    "foot": "ankle", "ankle": "ankle",
    "toe": "toe", "toes": "toe", "toebase": "toe", "ball": "toe",
    "spine": "spine", "chest": "spine", "upperchest": "spine", "lowerback": "spine", "upperback": "spine",
    "back": "spine", "abdomen": "spine", "torso": "spine", "waist": "spine", "abdomenupper": "spine",
    "abdomenlower": "spine", "chestupper": "spine", "chestlower": "spine", "spinelower": "spine",
    "spineupper": "spine",
    "neck": "neck", "lowerneck": "neck", "upperneck": "neck",
    "head": "head",
    "collar": "clavicle", "clavicle": "clavicle", "shoulder": "shoulder?", "shldr": "shoulder",
    "arm": "shoulder", "upperarm": "shoulder", "uparm": "shoulder", "humerus": "shoulder",
    "shldrbend": "shoulder",
    "forearm": "elbow", "elbow": "elbow", "lowerarm": "elbow", "lowarm": "elbow",
    "radius": "elbow", "forearmbend": "elbow",
    "hand": "wrist", "wrist": "wrist",
}
_FINGER = re.compile(r"(finger|index|middle|ring|pinky|little|fingers|carpal)")
_NUB = re.compile(r"(end|nub|site|top|tip)$")
# Not part of the body's chains: twist/roll segments, IK and pole targets, controls.
_EXTRA = re.compile(r"(twist|roll|ik|pole|target|ctrl|control|prop|weapon|helper|nub|end$|jaw|eye|tongue|teeth)")
_PREFIX = re.compile(r"^(character\d*|char\d*|def|org|mch|jnt|joint)[ _\-]", re.I)
_VERTEBRA = re.compile(r"^[LTlt]\d{1,2}$")  # Xsens MVN: L5, L3, T12, T8


def _strip(name):
    # "mixamorig:LeftArm", "Armature|Hips", "Armature/Hips" -> the last component;
    # "DEF-thigh.L", "Character1_Hips", "joint_Root", "Bip01 L Thigh" -> without prefix.
    raw = re.split(r"[:|/]", name)[-1].strip()
    raw = re.sub(r"^(bip0*1|bip)[ _]?", "", raw, flags=re.I)
    return _PREFIX.sub("", raw)


def _known(word):
    base = re.sub(r"\d+$", "", word)
    return base in _WORDS or bool(_FINGER.search(base)) or "thumb" in base


def parse_name(name):
    """(side, base word, index) of a joint name; side "L", "R" or None.

    ``base`` is lower case with separators and trailing digits removed, ``index`` the
    trailing number (0 when none): ``LeftUpLeg`` -> ("L", "upleg", 0), ``thigh.R`` ->
    ("R", "thigh", 0), ``DEF-spine.003`` -> (None, "spine", 3), ``Spine2`` -> (None,
    "spine", 2).
    """
    raw = _strip(name)
    index = None
    m = re.match(r"^(.+?)[._](\d{3})$", raw)  # Blender's duplicate suffix: thigh.L.001
    if m:
        raw, index = m.group(1), int(m.group(2))
    side = None
    rest = raw
    patterns = [
        (r"^(left)[ _.\-]?(.+)$", re.I), (r"^(right)[ _.\-]?(.+)$", re.I),
        (r"^(.+?)[ _.\-]?(left)$", re.I), (r"^(.+?)[ _.\-]?(right)$", re.I),
        (r"^([LR])[ _.\-](.+)$", re.I), (r"^(.+?)[ _.\-]([LR])$", re.I),
        (r"^([LR])([A-Z].*)$", 0), (r"^([lr])([A-Z].*)$", 0),
    ]
    for pat, flags in patterns:
        m = re.match(pat, raw, flags)
        if not m:
            continue
        a, b = m.group(1), m.group(2)
        tag, body = (a, b) if a.lower() in ("l", "r", "left", "right") else (b, a)
        side, rest = ("L" if tag[0].lower() == "l" else "R"), body
        break
    else:
        # "lhand", "rhand": a bare lower-case side letter only when the rest is a word we
        # know ("lowerback" stays unsided).
        m = re.match(r"^([lr])([a-z].*)$", raw)
        if m and _known(re.sub(r"[^a-z0-9]", "", m.group(2))) and not _known(re.sub(r"[^a-z0-9]", "", raw.lower())):
            side, rest = m.group(1).upper(), m.group(2)
    word = re.sub(r"[^a-z0-9]", "", rest.lower())
    m = re.match(r"^(.*?)(\d+)$", word)
    base, num = (m.group(1), int(m.group(2))) if m and m.group(1) else (word, 0)
    return side, base, num if index is None else index


def _role_of_base(base):
    if base in _WORDS:
        return _WORDS[base]
    if _EXTRA.search(base):
        return None
    if "thumb" in base:
        return "thumb"
    if _FINGER.search(base):
        return "finger"
    if _NUB.search(base):
        return None
    for word, role in (("upleg", "hip"), ("upperleg", "hip"), ("thigh", "hip"), ("forearm", "elbow"),
                       ("shin", "knee"), ("knee", "knee"), ("lowerleg", "knee"), ("ankle", "ankle"),
                       ("toe", "toe"), ("foot", "ankle"), ("clavicle", "clavicle"), ("collar", "clavicle"),
                       ("upperarm", "shoulder"), ("lowerarm", "elbow"), ("elbow", "elbow"), ("wrist", "wrist"),
                       ("hand", "wrist"), ("spine", "spine"), ("chest", "spine"), ("neck", "neck"),
                       ("head", "head"), ("pelvis", "pelvis")):
        if word in base:
            return role
    return None


def _name_roles(skeleton):
    """Per joint ``[side, role, index]`` from its name alone, or None."""
    roles = []
    for name in skeleton.names:
        side, base, index = parse_name(name)
        role = "spine" if _VERTEBRA.match(_strip(name)) else _role_of_base(base)
        roles.append(None if role is None else [side, role, index])
    present = {(r[0], r[1]) for r in roles if r}
    for j, r in enumerate(roles):
        if r is None:
            continue
        side, role, _ = r
        if role == "hip?":
            r[1] = "pelvis" if side is None else "hip"
        elif role == "pelvis" and side is not None:
            r[1] = "hipjoint"  # Rigify's DEF-pelvis.L: a side bone of the pelvis
        elif role == "shoulder?":
            if side is None:
                r[1] = None
            elif (side, "clavicle") in present:
                r[1] = "shoulder"
            elif (side, "shoulder") in present:
                r[1] = "clavicle"
            else:  # the joint whose child is the elbow is the upper arm
                kids = [roles[c][1] if roles[c] else None for c in skeleton.children(j)]
                r[1] = "shoulder" if "elbow" in kids else "clavicle"
        if r[1] is None:
            roles[j] = None
    # SMPL: L_Foot below L_Ankle is the toe; L_Hand below L_Wrist stays in the wrist chain.
    for j, r in enumerate(roles):
        if r and r[1] == "ankle" and r[0] is not None:
            p = int(skeleton.parents[j])
            while p >= 0:
                q = roles[p]
                if q and q[0] == r[0] and q[1] == "ankle":
                    r[1] = "toe"
                    break
                if q and q[1] in ("knee", "hip", "pelvis"):
                    break
                p = int(skeleton.parents[p])
    return roles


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
        for j in range(J - 1, -1, -1):
            own = len(self.ends[j]) + (1 if not self.kids[j] and not self.ends[j] else 0)
            self.tips[j] = own + sum(self.tips[c] for c in self.kids[j])
            cand = [self.length[c] + self.reach[c] for c in self.kids[j]]
            cand += [self.end_length[e - J] for e in self.ends[j]]
            self.reach[j] = max(cand, default=0.0)

    def bone(self, p):
        """Rest length of the bone ending at point p (a joint or End Site column)."""
        return self.length[p] if p < self.J else self.end_length[p - self.J]

    def main_path(self, c):
        """Points from joint c down its longest line to a tip (End Site last if any)."""
        out = [c]
        j = c
        while True:
            opts = [(self.length[k] + self.reach[k], k) for k in self.kids[j]]
            opts += [(self.end_length[e - self.J], e) for e in self.ends[j]]
            if not opts:
                return out
            _, nxt = max(opts)
            out.append(nxt)
            if nxt >= self.J:
                return out
            j = nxt

    def kept(self, path):
        """The points of a path at distinct rest positions (zero-length joints dropped:
        CMU's LHipJoint sits at the hips)."""
        return [p for p in path if self.bone(p) > self.eps]

    def depth(self, j):
        return len(self.skel.chain(j))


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
    return tree.tips[c] <= 3 and len([p for p in tree.kept(tree.main_path(c)) if p < tree.J]) >= 3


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


# -- the body ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Body:
    """The roles of one skeleton's joints.

    roles: {role: joint} for "pelvis", "head" and the sided roles keyed ``(side, role)``;
    chains: {"spine": (joints,), "neck": (joints,)}, root side first; joint_roles: per
    joint ``(side, role, index)`` or None (the chains' and the mapping's view);
    helpers: joints above the pelvis, root first; sides_from: "names", "geometry",
    "order" or None (no legs).
    """

    skeleton: object
    roles: dict
    chains: dict
    joint_roles: tuple
    helpers: tuple = ()
    sides_from: str = None
    notes: tuple = field(default_factory=tuple)

    def get(self, role, side=None):
        """The joint (or toe-tip point) of a role, None if unknown."""
        return self.roles.get(role if side is None else (side, role))

    @property
    def pelvis(self):
        return self.roles.get("pelvis")

    @property
    def head(self):
        return self.roles.get("head")

    def has(self, *roles):
        """True if every role is known (sided roles on both sides)."""
        return not self.missing(roles)

    def missing(self, roles):
        """Descriptions ("left knee (lower leg)", …) of the roles not found."""
        out = []
        for r in roles:
            if r in CENTRAL:
                if (r in self.chains and not self.chains[r]) or (r not in self.chains and self.roles.get(r) is None):
                    out.append(ROLE_WORD[r])
            else:
                out += [f"{SIDE_WORD[s]} {ROLE_WORD[r]}" for s in SIDES if self.roles.get((s, r)) is None]
        return out

    def require(self, roles, what):
        """Raise MocapfitError (one line) naming every role of ``roles`` not found."""
        miss = self.missing(roles)
        if miss:
            names = sorted({EXAMPLES[r] for r in roles if r in EXAMPLES and any(ROLE_WORD[r] in m for m in miss)})
            hint = f" (names like {'; '.join(names)})" if names else ""
            raise MocapfitError(f"{what}: the skeleton has no recognisable {', '.join(miss)}{hint}")
        return self

    def leg(self, side):
        """(hip, knee, ankle) joints of one side, or None."""
        j = tuple(self.roles.get((side, r)) for r in LEG)
        return None if None in j else j

    def arm(self, side):
        j = tuple(self.roles.get((side, r)) for r in ARM)
        return None if None in j else j

    def foot_points(self, side=None):
        """Points of the feet, sorted: each ankle and every joint and End Site below it
        (toes, toe tips, heels)."""
        out = []
        for s in (SIDES if side is None else (side,)):
            a = self.roles.get((s, "ankle"))
            if a is not None:
                out += subtree_points(self.skeleton, a)
        return sorted(out)

    def body_points(self):
        """Points in the pelvis's subtree (everything but helper bones), sorted."""
        p = self.pelvis
        if p is None:
            return list(range(self.skeleton.num_joints + len(self.skeleton.end_site_parents)))
        return sorted(subtree_points(self.skeleton, p))

    def head_top(self):
        """(point, None) for the head's highest marker (an End Site or child of the head,
        the longest), or (head joint, lift) where none exists: lift = the head top's
        estimated height above the head joint (file units)."""
        h = self.head
        if h is None:
            return None, None
        skel = self.skeleton
        J = skel.num_joints
        cands = [(np.linalg.norm(skel.end_site_offsets[e]), J + e) for e in range(len(skel.end_site_parents))
                 if skel.end_site_parents[e] == h]
        cands += [(np.linalg.norm(skel.offsets[c]), c) for c in skel.children(h)]
        legs = self.leg_length()
        if cands:
            d, p = max(cands)
            if d > 0.03 * (legs or d):
                return p, None
        return h, HEAD_TOP_PER_LEG * (legs or 0.0)

    def leg_length(self):
        """Mean rest thigh + shin length (file units), 0 without legs."""
        out = []
        for s in SIDES:
            lg = self.leg(s)
            if lg:
                hip, knee, ankle = lg
                out.append(_span(self.skeleton, hip, knee) + _span(self.skeleton, knee, ankle))
        return float(np.mean(out)) if out else 0.0


def _span(skel, a, b):
    v = np.zeros(3)
    j = b
    while j != a and j >= 0:
        v = v + skel.offsets[j]
        j = int(skel.parents[j])
    return float(np.linalg.norm(v))


def subtree_points(skeleton, j):
    """Point columns of joint j, the joints below it and their End Sites."""
    J = skeleton.num_joints
    below = np.zeros(J, dtype=bool)
    below[j] = True
    for k in range(j + 1, J):
        if below[skeleton.parents[k]]:
            below[k] = True
    joints = np.flatnonzero(below).tolist()
    ends = [J + e for e, p in enumerate(skeleton.end_site_parents) if below[p]]
    return joints + ends


_CACHE = weakref.WeakKeyDictionary()


def body_of(skeleton, pose=None):
    """The :class:`Body` of ``skeleton`` (cached per skeleton object).

    pose: optional ``(P, 3)`` world positions of one frame (all points), used for sides
    that neither names nor the rest pose settle (LAFAN1-like rigs, whose rest pose with
    identity rotations lies every bone along one axis)."""
    hit = _CACHE.get(skeleton)
    if hit is not None and (hit.sides_from != "order" or pose is None):
        return hit
    body = _build(skeleton, pose)
    if pose is None or body.sides_from != "order":
        _CACHE[skeleton] = body
    return body


def _build(skel, pose):
    tree = _Tree(skel)
    J = tree.J
    named = _name_roles(skel)
    roles, chains = {}, {}
    notes = []

    def first(side, role, within=None):
        for j, r in enumerate(named):
            if r and r[0] == side and r[1] == role and (within is None or within[j]):
                return j
        return None

    # Legs and the pelvis.
    hips_named = {s: first(s, "hip") for s in SIDES}
    leg_branch = {}
    if all(v is not None for v in hips_named.values()):
        lca = _lca(skel, hips_named["L"], hips_named["R"])
        pel = lca
        for j in skel.chain(lca):  # the deepest joint named like the pelvis at or above it
            if named[j] and named[j][1] == "pelvis" and named[j][0] is None:
                pel = j
        roles["pelvis"] = pel
        for s in SIDES:
            leg_branch[s] = _branch_of(skel, lca, hips_named[s])
        sides_from = "names"
        torso = None
    else:
        pel, legs, torso = _find_pelvis(tree)
        if pel is not None:
            # Names may still say which leg is which (a side on any joint of the branch).
            roles["pelvis"] = pel
            side_of = {}
            for c in legs:
                sub = subtree_points(skel, c)
                ss = {named[j][0] for j in sub if j < J and named[j] and named[j][0]}
                if len(ss) == 1:
                    side_of[c] = ss.pop()
            if len(legs) == 2 and len(set(side_of.values())) == 2:
                leg_branch = {side_of[c]: c for c in legs}
                sides_from = "names"
            elif len(legs) == 2:
                leg_branch = {"L": legs[0], "R": legs[1]}
                sides_from = "order"
            else:
                sides_from = None
        else:
            sides_from = None
    pel = roles.get("pelvis")
    helpers = tuple(skel.chain(pel)[:-1]) if pel is not None else ()

    for s, c in leg_branch.items():
        if c is None:
            continue
        inside = _within(skel, c)
        names_here = {r: first(s, r, inside) for r in ("hip", "knee", "ankle", "toe")}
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

    # Torso: chest, arms, neck and head.
    in_legs = np.zeros(J, dtype=bool)
    for c in leg_branch.values():
        if c is not None:
            in_legs |= _within(skel, c)
    arm_named = {s: first(s, "shoulder") or first(s, "clavicle") or first(s, "elbow") for s in SIDES}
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
            arms = [c for c in tree.kids[j] if len([p for p in tree.kept(tree.main_path(c)) if p < J]) >= 3]
            if len(arms) >= 2 and len(tree.kids[j]) >= 3:
                # Three arm-like branches (a long neck chain): the pair most alike are arms.
                arms = _pick_pair(tree, arms)
                chest = j
                arm_branch = {"L": arms[0], "R": arms[1]}
                # Sides of the arms: from any sided name, else from the legs below (later).
                sided = {}
                for c in arms:
                    ss = {named[k][0] for k in subtree_points(skel, c) if k < J and named[k] and named[k][0]}
                    if len(ss) == 1:
                        sided[c] = ss.pop()
                if len(set(sided.values())) == 2:
                    arm_branch = {sided[c]: c for c in arms}
                break
            kids = [c for c in tree.kids[j]]
            j = max(kids, key=lambda c: tree.tips[c]) if kids else None
    if chest is not None and pel is not None and chest in skel.chain(chest) and pel in skel.chain(chest):
        chains["spine"] = tuple(skel.chain(chest)[skel.chain(chest).index(pel) + 1:])
    else:
        chains["spine"] = tuple(j for j, r in enumerate(named) if r and r[1] == "spine" and r[0] is None)
    for s, c in arm_branch.items():
        if c is None:
            continue
        inside = _within(skel, c)
        names_here = {r: first(s, r, inside) for r in ("clavicle", "shoulder", "elbow", "wrist")}
        sh, el, wr = _three(tree, chest, c, [names_here[r] for r in ARM], names_here["wrist"] or names_here["elbow"])
        roles[(s, "shoulder")], roles[(s, "elbow")], roles[(s, "wrist")] = sh, el, wr
        clav = names_here["clavicle"]
        if clav is None and sh is not None:
            above = [j for j in skel.chain(sh)[:-1] if inside[j]]  # CMU's LeftShoulder: zero length
            clav = above[0] if above else None
        roles[(s, "clavicle")] = clav
    # Head and neck.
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

    if sides_from == "order":
        resolved = _sides_by_geometry(skel, roles, pose)
        if resolved is not None:
            roles = resolved[0]
            sides_from = "geometry"
    body_roles = _joint_roles(skel, named, roles, chains, helpers)
    roles = {k: (None if v is None else int(v)) for k, v in roles.items()}
    return Body(skel, roles, {k: tuple(int(j) for j in v) for k, v in chains.items()}, body_roles,
                tuple(int(h) for h in helpers), sides_from, tuple(notes))


def _sides_by_geometry(skel, roles, pose):
    """Roles with "L"/"R" swapped where a pose shows the first-found leg is the right
    one: left = up × forward, up from the ankles to the head (else the pelvis) and
    forward the way the toes point. Rest pose first, then ``pose``. Returns (roles,
    swapped) or None when no pose settles it."""
    from . import quat
    from .fk import world_positions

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


def joint_roles(skeleton):
    """Per joint ``(side, role, index)`` or None (see the module docstring)."""
    return body_of(skeleton).joint_roles


# -- helper roots -----------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Carriage:
    """How a motion carries the joints above its pelvis (and any joint outside the
    pelvis's subtree), so that commands can work on the body alone and put them back.

    skeleton: the full skeleton; body: the pelvis-rooted skeleton the commands see;
    keep: (Jb,) full joint index of each body joint (keep[0] is the pelvis); helpers:
    joints above the pelvis, root first; extras: other joints outside the body;
    translations/rotations: (F, J, 3)/(F, J, 4) the source's local values; mode:
    "none" (no helpers), "static" (helpers fixed in the world: carried as they are) or
    "follow" (the root bone carries root motion: on a new timeline its ground position
    follows the pelvis's, its height and rotation kept, as the source's root did);
    up: vertical axis index for "follow"."""

    skeleton: object
    body: object
    keep: np.ndarray
    helpers: tuple
    extras: tuple
    translations: np.ndarray
    rotations: np.ndarray
    mode: str
    up: int = 1
    follow_offset: np.ndarray = None  # (3,) root minus pelvis ground position (median)

    @property
    def identity(self):
        return self.mode == "none"

    def body_point(self, p):
        """The body skeleton's point column of the full skeleton's point ``p`` (None for a
        helper or extra joint and their End Sites)."""
        J, Jb = self.skeleton.num_joints, self.body.num_joints
        if self.identity:
            return int(p)
        if p < J:
            hit = np.flatnonzero(self.keep == p)
            return int(hit[0]) if len(hit) else None
        e = int(p) - J
        ends = self._body_ends()
        hit = np.flatnonzero(ends == e)
        return Jb + int(hit[0]) if len(hit) else None

    def full_point(self, q):
        """The full skeleton's point column of body point ``q``."""
        if self.identity:
            return int(q)
        Jb = self.body.num_joints
        return int(self.keep[q]) if q < Jb else self.skeleton.num_joints + int(self._body_ends()[q - Jb])

    def _body_ends(self):
        inside = np.zeros(self.skeleton.num_joints, dtype=bool)
        inside[self.keep] = True
        return np.flatnonzero(inside[self.skeleton.end_site_parents])

    def restore(self, body_motion, same_frames=False):
        """The full motion for a motion of the body skeleton: helpers as the source
        carried them, the pelvis local to its (helper) parent, body joints as given.

        same_frames: the body motion is on the source's timeline (fit): helpers and
        extras take the source's own values frame by frame; otherwise (stitch,
        retarget) static helpers their first frame's, a root-motion root the pelvis's
        ground path plus its offset, extras their first frame's."""
        if self.identity:
            return body_motion
        from . import quat
        from .fk import forward_kinematics

        skel = self.skeleton
        F = body_motion.num_frames
        if same_frames and F != len(self.translations):
            raise MocapfitError("restore(same_frames=True) needs the source's frame count")
        if same_frames:
            t = self.translations.copy()
            r = self.rotations.copy()
        else:
            t = np.broadcast_to(self.translations[:1], (F,) + self.translations.shape[1:]).copy()
            r = np.broadcast_to(self.rotations[:1], (F,) + self.rotations.shape[1:]).copy()
        pel = int(self.keep[0])
        pw_t, pw_r = body_motion.translations[:, 0], body_motion.rotations[:, 0]
        if self.mode == "follow" and not same_frames:
            root = self.helpers[0]
            g = pw_t.copy()
            g[:, self.up] = 0.0
            t[:, root] = g + self.follow_offset
        t[:, self.keep[1:]] = body_motion.translations[:, 1:]
        r[:, self.keep[1:]] = body_motion.rotations[:, 1:]
        # The pelvis's parent frame from the helpers' (restored) values.
        par = int(skel.parents[pel])
        chain = skel.chain(par)
        sub = skel.replace(names=tuple(skel.names[j] for j in chain),
                           parents=np.arange(-1, len(chain) - 1), offsets=skel.offsets[chain],
                           end_site_parents=np.zeros(0, dtype=int), end_site_offsets=np.zeros((0, 3)),
                           channels=tuple(skel.channels[j] for j in chain))
        wp, wq = forward_kinematics(sub, t[:, chain], r[:, chain])
        hp, hq = wp[:, -1], wq[:, -1]
        t[:, pel] = quat.rotate(quat.conj(hq), pw_t - hp)
        r[:, pel] = quat.normalize(quat.mul(quat.conj(hq), pw_r))
        hint = None
        if body_motion.euler_hint is not None:
            hint = np.full((F, skel.num_joints, 3), np.nan)
            hint[:, self.keep] = body_motion.euler_hint
            static = np.allclose(hq, hq[:1]) and np.allclose(np.abs(hq[0, 3]), 1.0)
            if not static:
                hint[:, pel] = np.nan  # its local angles are not the body's world angles
        return body_motion.replace(skeleton=skel, translations=t, rotations=r, euler_hint=hint)


def carriage(motion, up=None):
    """``(body motion, Carriage)``: the motion on the pelvis-rooted body skeleton (the
    pelvis's world transform as its root; helper and extra joints dropped) and how to
    put them back. A motion whose root is the pelvis comes back as itself."""
    from .fk import forward_kinematics

    skel = motion.skeleton
    b = body_of(skel)
    pel = b.pelvis
    if pel is None or pel == 0:
        return motion, Carriage(skel, skel, np.arange(skel.num_joints), (), (), motion.translations,
                                motion.rotations, "none")
    keep = np.array([j for j in subtree_points(skel, pel) if j < skel.num_joints])
    new_of = np.full(skel.num_joints, -1)
    new_of[keep] = np.arange(len(keep))
    inside = new_of >= 0
    ends = np.flatnonzero(inside[skel.end_site_parents])
    chans = [skel.channels[j] for j in keep]
    if not any(c.endswith("position") for c in chans[0]):
        from .skeleton import DEFAULT_ROOT_CHANNELS

        chans[0] = DEFAULT_ROOT_CHANNELS
    off = skel.offsets[keep].copy()
    body_skel = skel.replace(names=tuple(skel.names[j] for j in keep),
                             parents=np.array([-1] + [int(new_of[skel.parents[j]]) for j in keep[1:]]),
                             offsets=off, end_site_parents=new_of[skel.end_site_parents[ends]],
                             end_site_offsets=skel.end_site_offsets[ends], channels=tuple(chans))
    wp, wq = forward_kinematics(skel, motion.translations, motion.rotations)
    t = motion.translations[:, keep].copy()
    r = motion.rotations[:, keep].copy()
    t[:, 0], r[:, 0] = wp[:, pel], wq[:, pel]
    helpers = tuple(skel.chain(pel)[:-1])
    extras = tuple(j for j in range(skel.num_joints) if not inside[j] and j not in helpers)
    par = helpers[-1]
    moving = not (np.allclose(wp[:, par], wp[:1, par], atol=1e-9 * (1 + np.abs(wp[:, par]).max()))
                  and np.allclose(np.abs(np.sum(wq[:, par] * wq[:1, par], axis=-1)), 1.0, atol=1e-12))
    mode = "follow" if moving else "static"
    hint = None
    if motion.euler_hint is not None:
        hint = motion.euler_hint[:, keep].copy()
        if not (not moving and np.allclose(np.abs(wq[0, par, 3]), 1.0)):
            hint[:, 0] = np.nan  # world angles differ from the file's local ones
    body_motion = motion.replace(skeleton=body_skel, translations=t, rotations=r, euler_hint=hint)
    follow = None
    if mode == "follow":
        from .analysis import up_axis_index

        up = up_axis_index(motion) if up is None else up
        root = helpers[0]
        g = wp[:, pel].copy()
        g[:, up] = 0.0
        follow = np.median(motion.translations[:, root] - g, axis=0)
    return body_motion, Carriage(skel, body_skel, keep, helpers, extras, motion.translations, motion.rotations,
                                 mode, 1 if up is None else int(up), follow)


def calibration_frames(motion, positions=None, jump_ratio=2.5, min_jump=0.1, search=0.25):
    """How many leading frames of ``motion`` are a calibration pose (CMU's and many
    studios' T-pose frame 0): frames up to the largest jump of the body's pose (joint
    positions relative to the pelvis) within the first ``search`` of the clip, when that
    jump is at least ``min_jump`` body heights and ``jump_ratio`` times every later
    frame-to-frame change. 0 when there is none (or no body)."""
    from .analysis import body_height

    b = body_of(motion.skeleton)
    F = motion.num_frames
    if b.pelvis is None or F < 8:
        return 0
    pos = motion.world_positions(include_end_sites=True) if positions is None else positions
    rel = pos[:, b.body_points()] - pos[:, b.pelvis:b.pelvis + 1]
    d = np.linalg.norm(np.diff(rel, axis=0), axis=-1).max(axis=1)  # (F-1,)
    n = max(1, int(search * F))
    k = int(np.argmax(d[:n]))
    rest = d[k + 1:]
    if not len(rest):
        return 0
    h = body_height(motion, pos)
    if d[k] >= min_jump * h and d[k] >= jump_ratio * rest.max():
        return k + 1
    return 0
