"""Joint names: the words of the body's roles, and what a name says about its joint.

:func:`parse_name` reads a name as (side, base word, index) across the conventions in
common use (CMU MotionBuilder, cgspeed / 3ds Max, Biped, Mixamo, the Unreal mannequin,
Unity Humanoid, SMPL, Xsens MVN, Rokoko, Blender Rigify, Eyes Japan: see
:mod:`mocapfit.body`); :func:`name_roles` turns the names of a skeleton into a role per
joint where the name alone says it. The words for messages (:data:`ROLE_WORD`,
:data:`SIDE_WORD`, :data:`EXAMPLES`) live here too.
"""

import re

# The roles (see mocapfit.body): central, and per side "L"/"R".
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

# Base words (lower case, no separators or trailing digits) -> role. "?" roles are
# settled by context in name_roles().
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


def name_roles(skeleton):
    """Per joint of ``skeleton`` ``[side, role, index]`` (a list: callers complete it)
    from its name alone, or None: "hip?" and "shoulder?" words settled by the names
    around them, SMPL's ``L_Foot`` below ``L_Ankle`` read as the toe."""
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

