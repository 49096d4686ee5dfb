"""Joint correspondence between two skeletons named in different schemes.

Each joint's (side, role, index) comes from :mod:`mocapfit.body` (names across the usual
conventions, completed from the hierarchy): ``LeftUpLeg`` -> ("L", "hip", 0),
``mixamorig:RightForeArm`` -> ("R", "elbow", 0), ``l_knee`` / ``knee_L`` / ``calf_l``
-> ("L", "knee", 0), ``Spine1`` -> (None, "spine", 1). Joints sharing a side
and role form a chain (CMU's ``LowerBack, Spine, Spine1`` against Eyes Japan's
``Chest, Chest2``); chains of different lengths are matched in order by where each
joint sits along its chain in the rest pose ("Shoulder" is the upper arm where a
collar/clavicle joint exists and the collar where an ``Arm`` joint exists).

Essential joints (pelvis, both upper legs, knees and feet) must be mapped; a missing one
is a :class:`MocapfitError` naming it, never a silent identity.
"""

import json
from dataclasses import dataclass

import numpy as np

from mocapfit import quat, textinput
from mocapfit.errors import InputError, MocapfitError
from mocapfit.fk import world_positions

from .model import joint_roles
from .naming import EXAMPLES, ROLE_WORD, SIDE_WORD

# Name reading and roles live in mocapfit.body (one place for every command); the
# mapping keys chains by (side, role) in its vocabulary: pelvis, hip, knee, ankle, toe,
# spine, neck, head, clavicle, shoulder, elbow, wrist, finger, thumb, hipjoint.
ESSENTIAL = (
    (None, "pelvis"),
    ("L", "hip"), ("L", "knee"), ("L", "ankle"),
    ("R", "hip"), ("R", "knee"), ("R", "ankle"),
)


def _rest_positions(skeleton):
    """(J, 3) world joint positions of the rest pose (offsets, no rotation), file units."""
    J = skeleton.num_joints
    return world_positions(skeleton, skeleton.offsets[None], quat.identity((1, J)))[0]


def _chain_fractions(skeleton, joints, pos):
    """Where each joint of a chain sits along it in the rest pose: distance from the
    chain's base (the first joint's parent) over the distance to the last joint, so a
    zero-length first joint (CMU's LowerBack) sits at 0 and loses to a real one; by
    index where the chain has no length."""
    parent = skeleton.parents[joints[0]]
    pts = pos[([parent] if parent >= 0 else []) + list(joints)]
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    total = steps.sum()
    if total <= 1e-9 * (1 + np.abs(pos).max()):
        return np.linspace(0.0, 1.0, len(joints)) if len(joints) > 1 else np.zeros(1)
    f = np.cumsum(steps) / total
    return f if parent >= 0 else np.concatenate([[0.0], f])


def _match_chains(fs, ft):
    """Order-preserving assignment of the shorter chain's joints into the longer one,
    minimising the summed difference of chain fractions (small DP). Returns pairs
    (i_source, i_target)."""
    swap = len(fs) < len(ft)
    a, b = (ft, fs) if swap else (fs, ft)  # len(a) >= len(b); assign every b to a distinct a
    n, m = len(a), len(b)
    cost = np.full((n + 1, m + 1), np.inf)
    cost[:, 0] = 0.0
    take = np.zeros((n + 1, m + 1), dtype=bool)
    for i in range(1, n + 1):
        for k in range(1, min(i, m) + 1):
            skip = cost[i - 1, k]
            use = cost[i - 1, k - 1] + abs(a[i - 1] - b[k - 1])
            if use < skip - 1e-12:  # ties go to the earlier joint (LeftWrist, not lhand)
                cost[i, k], take[i, k] = use, True
            else:
                cost[i, k] = skip
    pairs = []
    i, k = n, m
    while k > 0:
        if take[i, k]:
            pairs.append((i - 1, k - 1))
            k -= 1
        i -= 1
    pairs = pairs[::-1]
    return [(bi, ai) for ai, bi in pairs] if swap else pairs


@dataclass(frozen=True, eq=False)
class JointMap:
    """Which source joint drives each target joint.

    source_of: (J_target,) int, the source joint index for each target joint, -1 where
        the target joint is unmapped (it keeps its rest pose relative to its parent).
    roles: per target joint, the (side, role, index) read from its name, or None.
    """

    source: object
    target: object
    source_of: np.ndarray
    roles: tuple = ()

    @property
    def pairs(self):
        """[(source index, target index)] of every mapped target joint, in target order."""
        return [(int(s), t) for t, s in enumerate(self.source_of) if s >= 0]

    def target_of(self):
        """(J_source,) int: the target joint each source joint drives, -1 if none."""
        out = np.full(self.source.num_joints, -1)
        for s, t in self.pairs:
            out[s] = t
        return out

    def unmapped_source(self):
        used = set(int(s) for s in self.source_of if s >= 0)
        return [self.source.names[j] for j in range(self.source.num_joints) if j not in used]

    def unmapped_target(self):
        return [self.target.names[t] for t in range(self.target.num_joints) if self.source_of[t] < 0]

    def essential(self):
        """{(side, role): (source index, target index)} for the essential joints, keyed
        by the source joints' roles (so a map file may drive oddly named targets)."""
        out = {}
        target_of = self.target_of()
        for s, r in enumerate(joint_roles(self.source)):
            if r and (r[0], r[1]) in ESSENTIAL and target_of[s] >= 0 and (r[0], r[1]) not in out:
                out[(r[0], r[1])] = (s, int(target_of[s]))
        return out

    def to_dict(self):
        """JSON form: ``{"map": {source: target}, "unmapped_source": [...], "unmapped_target": [...]}``."""
        return {
            "map": {self.source.names[s]: self.target.names[t] for s, t in self.pairs},
            "unmapped_source": self.unmapped_source(),
            "unmapped_target": self.unmapped_target(),
        }

    def format(self):
        """Human-readable table for ``--show-map``."""
        lines = []
        width = max([len(self.source.names[s]) for s, _ in self.pairs] + [6])
        for s, t in self.pairs:
            lines.append(f"{self.source.names[s]:<{width}} -> {self.target.names[t]}")
        lines.append(f"unmapped source joints ({len(self.unmapped_source())}): "
                     + (", ".join(self.unmapped_source()) or "none"))
        lines.append(f"unmapped target joints ({len(self.unmapped_target())}): "
                     + (", ".join(self.unmapped_target()) or "none (every target joint is driven)"))
        return "\n".join(lines)


def _describe(side, role):
    return f"{SIDE_WORD[side] + ' ' if side else ''}{ROLE_WORD.get(role, role)}"


def auto_map(source, target):
    """The automatic :class:`JointMap` from ``source`` to ``target`` (no checks)."""
    rs, rt = joint_roles(source), joint_roles(target)
    ps, pt = _rest_positions(source), _rest_positions(target)
    chains_s, chains_t = {}, {}
    for j, r in enumerate(rs):
        if r:
            chains_s.setdefault((r[0], r[1]), []).append(j)
    for j, r in enumerate(rt):
        if r:
            chains_t.setdefault((r[0], r[1]), []).append(j)
    source_of = np.full(target.num_joints, -1)
    for key, tj in chains_t.items():
        sj = chains_s.get(key)
        if not sj:
            continue
        if key[1] == "pelvis":  # one pelvis joint on each side
            source_of[tj[0]] = sj[0]
            continue
        fs = _chain_fractions(source, sj, ps)
        ft = _chain_fractions(target, tj, pt)
        for i_s, i_t in _match_chains(fs, ft):
            source_of[tj[i_t]] = sj[i_s]
    # Anything else: the same name on both sides (fingers, thumbs, custom joints).
    used = set(source_of[source_of >= 0].tolist())
    sindex = {n: j for j, n in enumerate(source.names)}
    for t, name in enumerate(target.names):
        if source_of[t] < 0 and name in sindex and sindex[name] not in used:
            source_of[t] = sindex[name]
            used.add(sindex[name])
    return JointMap(source, target, source_of, tuple(rt))


def check_essential(jmap, target_label="target", source_label="source"):
    """Raise MocapfitError naming the first essential joint (hips, legs, feet) left
    unmapped: the source must have it and it must drive some target joint."""
    rs, rt = joint_roles(jmap.source), joint_roles(jmap.target)
    skeys = {}
    for s, r in enumerate(rs):
        if r:
            skeys.setdefault((r[0], r[1]), s)
    tkeys = {}
    for t, r in enumerate(rt):
        if r:
            tkeys.setdefault((r[0], r[1]), t)
    target_of = jmap.target_of()
    for key in ESSENTIAL:
        what = _describe(*key)
        hint = f" (names like {EXAMPLES[key[1]]}; or give --map)"
        if key not in skeys:
            raise MocapfitError(f"{source_label} skeleton has no {what} joint{hint}")
        s = skeys[key]
        if target_of[s] < 0:
            if key in tkeys:
                raise MocapfitError(f"essential {what} joint '{jmap.target.names[tkeys[key]]}' of the "
                                    f"{target_label} is not driven by source joint '{jmap.source.names[s]}'{hint}")
            raise MocapfitError(f"{target_label} skeleton has no {what} joint for source joint "
                                f"'{jmap.source.names[s]}'{hint}")
    return jmap


# The top level of a map file (besides notes a studio keeps in it).
MAP_KEYS = {"map", "auto", "comment", "note", "name"}


def load_map_file(path, source, target, base=None):
    """Apply a JSON map file to ``base`` (default: the automatic map) and return it.

    Format: ``{"map": {"SourceJoint": "TargetJoint" | null, ...}, "auto": true}``.
    Each entry sets which target joint a source joint drives (null: it drives none);
    with ``"auto": false`` only the listed pairs are used. Unknown joints, a target
    joint given twice and wrong types are InputErrors naming the entry; the file is read
    strictly (``textinput.load_json``: UTF-8, bounded, no key given twice), and an
    unknown top-level key is refused with the closest known one suggested.
    """
    data = textinput.load_json(path, "map file")
    return apply_map(data, source, target, base=base, path=path)


def apply_map(data, source, target, base=None, path="<map>"):
    """:func:`load_map_file` on already-parsed JSON ``data``."""
    if isinstance(data, dict):
        textinput.check_keys(data, MAP_KEYS, path)
    if not isinstance(data, dict) or not isinstance(data.get("map"), dict):
        raise InputError('expected an object {"map": {"SourceJoint": "TargetJoint", ...}}', path, field="map")
    auto = data.get("auto", True)
    if not isinstance(auto, bool):
        raise InputError("must be true or false", path, field="auto")
    if base is None:
        base = auto_map(source, target) if auto else JointMap(source, target, np.full(target.num_joints, -1),
                                                               tuple(joint_roles(target)))
    source_of = base.source_of.copy()
    snames = {n: j for j, n in enumerate(source.names)}
    tnames = {n: j for j, n in enumerate(target.names)}
    given_t = {}
    for sname, tname in data["map"].items():
        field = f"map.{textinput.shown(sname, 60)}"
        if sname not in snames:
            raise InputError(f"unknown source joint '{textinput.shown(sname, 60)}'", path, field=field)
        s = snames[sname]
        source_of[source_of == s] = -1
        if tname is None:
            continue
        if not isinstance(tname, str):
            raise InputError(f"expected a target joint name or null, got {textinput.shown(json.dumps(tname), 60)}", path,
                             field=field)
        if tname not in tnames:
            raise InputError(f"unknown target joint '{textinput.shown(tname, 60)}'", path, field=field)
        t = tnames[tname]
        if t in given_t:
            raise InputError(f"target joint '{tname}' is already driven by '{given_t[t]}'", path, field=field)
        given_t[t] = sname
        source_of[t] = s
    return JointMap(source, target, source_of, tuple(joint_roles(target)))


def build_map(source, target, map_path=None, target_label="target", source_label="source"):
    """The map to use: automatic, overridden by ``map_path`` if given, then checked."""
    jmap = auto_map(source, target) if map_path is None else load_map_file(map_path, source, target)
    return check_essential(jmap, target_label, source_label)
