"""Joint mapping across naming schemes (mocapfit.body.mapping), on the bundled fixtures and
on copies of the CMU skeleton renamed into other schemes."""

import json

import numpy as np
import pytest
from conftest import FIXTURES

from mocapfit.body.mapping import apply_map, auto_map, build_map, check_essential, load_map_file
from mocapfit.body.naming import parse_name
from mocapfit.errors import InputError, MocapfitError
from mocapfit.formats import load_motion

CMU = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
MAX = FIXTURES / "cmu_131_01_startwalkstop_max.bvh"
EJ = FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh"


@pytest.fixture(scope="module")
def skels():
    return {k: load_motion(p).skeleton for k, p in (("cmu", CMU), ("max", MAX), ("ej", EJ))}


def remove_joint(skel, name):
    """A copy of ``skel`` without joint ``name``: its children hang from its parent with
    the summed offset (a target 'missing a leg joint')."""
    j = skel.index(name)
    keep = [k for k in range(skel.num_joints) if k != j]
    new_index = {k: i for i, k in enumerate(keep)}
    parents, offsets = [], []
    for k in keep:
        p = int(skel.parents[k])
        off = skel.offsets[k].copy()
        if p == j:
            off = off + skel.offsets[j]
            p = int(skel.parents[j])
        parents.append(-1 if p < 0 else new_index[p])
        offsets.append(off)
    ends = [(new_index[p] if p != j else new_index[int(skel.parents[j])], o)
            for p, o in zip(skel.end_site_parents, skel.end_site_offsets)]
    return skel.replace(names=tuple(skel.names[k] for k in keep), parents=np.array(parents),
                        offsets=np.array(offsets), end_site_parents=np.array([e[0] for e in ends]),
                        end_site_offsets=np.array([e[1] for e in ends]),
                        channels=tuple(skel.channels[k] for k in keep))


@pytest.mark.parametrize("name, expected", [
    ("LeftUpLeg", ("L", "upleg", 0)),
    ("mixamorig:RightForeArm", ("R", "forearm", 0)),
    ("l_knee", ("L", "knee", 0)),
    ("knee_L", ("L", "knee", 0)),
    ("thigh.R", ("R", "thigh", 0)),
    ("lKnee", ("L", "knee", 0)),
    ("Bip01 L Thigh", ("L", "thigh", 0)),
    ("LHipJoint", ("L", "hipjoint", 0)),
    ("lhand", ("L", "hand", 0)),       # a bare lower-case side letter before a known word
    ("lowerback", (None, "lowerback", 0)),  # ... but not before an unknown one
    ("Spine2", (None, "spine", 2)),
    ("RightHandIndex1", ("R", "handindex", 1)),
])
def test_parse_name(name, expected):
    assert parse_name(name) == expected


def test_cmu_to_3dsmax_names(skels):
    m = build_map(skels["cmu"], skels["max"]).to_dict()["map"]
    expected = {
        "Hips": "Hips", "LeftUpLeg": "LeftHip", "LeftLeg": "LeftKnee", "LeftFoot": "LeftAnkle",
        "LeftToeBase": "LeftToe", "RightUpLeg": "RightHip", "RightLeg": "RightKnee", "RightFoot": "RightAnkle",
        "RightToeBase": "RightToe", "LowerBack": "lowerback", "Spine": "Chest", "Spine1": "Chest2",
        "Neck": "lowerneck", "Neck1": "Neck", "Head": "Head",
        # CMU's "Shoulder" is the clavicle, 3ds Max's the upper arm (it has Collar joints).
        "LeftShoulder": "LeftCollar", "LeftArm": "LeftShoulder", "LeftForeArm": "LeftElbow",
        "LeftHand": "LeftWrist", "RightShoulder": "RightCollar", "RightArm": "RightShoulder",
        "RightForeArm": "RightElbow", "RightHand": "RightWrist",
        "LHipJoint": "LHipJoint", "LThumb": "LThumb",
    }
    for s, t in expected.items():
        assert m[s] == t, s


def test_spine_chains_of_different_lengths(skels):
    """CMU LowerBack/Spine/Spine1 + Neck/Neck1 onto Eyes Japan Chest/Chest2 + Neck: the
    zero-length LowerBack and Neck (at their parents' positions) lose to real joints."""
    jm = build_map(skels["cmu"], skels["ej"])
    d = jm.to_dict()
    assert d["map"]["Spine"] == "Chest" and d["map"]["Spine1"] == "Chest2"
    assert d["map"]["Neck1"] == "Neck" and d["map"]["Head"] == "Head"
    assert "LowerBack" in d["unmapped_source"] and "LeftToeBase" in d["unmapped_source"]
    assert d["unmapped_target"] == []  # every Eyes Japan joint is driven
    assert len(d["map"]) == 19
    text = jm.format()
    assert "LeftUpLeg     -> LeftHip" in text and "unmapped source joints (12)" in text


def _renamed(skel, rename):
    return skel.replace(names=tuple(rename.get(n, n) for n in skel.names))


MIXAMO = {n: "mixamorig:" + n for n in (
    "Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot",
    "RightToeBase", "Spine", "Spine1", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand")}
MIXAMO.update({"LowerBack": "mixamorig:Spine0", "Spine": "mixamorig:Spine1", "Spine1": "mixamorig:Spine2"})
UNREAL = {  # _l/_r suffixes, "pelvis", "thigh/calf/ball", "clavicle/upperarm/lowerarm"
    "Hips": "pelvis", "LHipJoint": "hipjoint_l", "LeftUpLeg": "thigh_l", "LeftLeg": "calf_l", "LeftFoot": "foot_l",
    "LeftToeBase": "ball_l", "RHipJoint": "hipjoint_r", "RightUpLeg": "thigh_r", "RightLeg": "calf_r",
    "RightFoot": "foot_r", "RightToeBase": "ball_r", "LowerBack": "spine_01", "Spine": "spine_02",
    "Spine1": "spine_03", "Neck": "neck_01", "Neck1": "neck_02", "Head": "head", "LeftShoulder": "clavicle_l",
    "LeftArm": "upperarm_l", "LeftForeArm": "lowerarm_l", "LeftHand": "hand_l", "RightShoulder": "clavicle_r",
    "RightArm": "upperarm_r", "RightForeArm": "lowerarm_r", "RightHand": "hand_r",
}
PREFIX = {  # l_/r_ prefixes, "hip/knee/ankle/toe", "collar/shoulder/elbow/wrist"
    "Hips": "root", "LeftUpLeg": "l_hip", "LeftLeg": "l_knee", "LeftFoot": "l_ankle", "LeftToeBase": "l_toe",
    "RightUpLeg": "r_hip", "RightLeg": "r_knee", "RightFoot": "r_ankle", "RightToeBase": "r_toe",
    "LeftShoulder": "l_collar", "LeftArm": "l_shoulder", "LeftForeArm": "l_elbow", "LeftHand": "l_wrist",
    "RightShoulder": "r_collar", "RightArm": "r_shoulder", "RightForeArm": "r_elbow", "RightHand": "r_wrist",
}


@pytest.mark.parametrize("scheme", [MIXAMO, UNREAL, PREFIX], ids=["mixamo", "unreal_suffix", "l_prefix"])
def test_renamed_copies_map_back_joint_for_joint(skels, scheme):
    """The CMU skeleton renamed into another scheme maps every renamed joint to its
    original (same index), in both directions."""
    src = skels["cmu"]
    tgt = _renamed(src, scheme)
    for a, b in ((src, tgt), (tgt, src)):
        jm = build_map(a, b)
        for s, t in jm.pairs:
            assert s == t, (a.names[s], b.names[t])
        mapped = {s for s, _ in jm.pairs}
        for j, name in enumerate(src.names):
            if name in scheme:
                assert j in mapped, name


def test_map_file_overrides(tmp_path, skels):
    path = tmp_path / "map.json"
    path.write_text(json.dumps({"map": {"LeftHand": "lhand", "LThumb": None}}))
    jm = load_map_file(path, skels["cmu"], skels["max"])
    d = jm.to_dict()
    assert d["map"]["LeftHand"] == "lhand"
    assert "LThumb" in d["unmapped_source"]
    assert "LeftWrist" in d["unmapped_target"]  # it was LeftHand's, and nothing drives it now
    assert d["map"]["LeftUpLeg"] == "LeftHip"  # the rest stays automatic
    only = apply_map({"map": {"Hips": "Hips"}, "auto": False}, skels["cmu"], skels["max"])
    assert only.pairs == [(0, 0)]
    with pytest.raises(MocapfitError, match="left upper leg"):
        check_essential(only)


@pytest.mark.parametrize("doc, field, message", [
    ({"map": {"NoSuchJoint": "Hips"}}, "map.NoSuchJoint", "unknown source joint 'NoSuchJoint'"),
    ({"map": {"LeftHand": "Nope"}}, "map.LeftHand", "unknown target joint 'Nope'"),
    ({"map": {"LeftHand": "Head", "RightHand": "Head"}}, "map.RightHand", "already driven by 'LeftHand'"),
    ({"map": {"LeftHand": 3}}, "map.LeftHand", "expected a target joint name or null"),
    ({"joints": {}}, "joints", "unknown key 'joints'"),
    ({"mapp": {}}, "mapp", "unknown key 'mapp' (did you mean 'map'?)"),
    ({"auto": True}, "map", "expected an object"),
    ({"map": {}, "auto": "yes"}, "auto", "true or false"),
])
def test_map_file_errors_name_the_entry(tmp_path, skels, doc, field, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError) as e:
        load_map_file(path, skels["cmu"], skels["max"])
    assert str(e.value).startswith(f"{path}: {field}: ") and message in str(e.value)


def test_bad_json_names_the_line(tmp_path, skels):
    path = tmp_path / "bad.json"
    path.write_text('{"map": {\n  "LeftHand": "lhand",\n}}')
    with pytest.raises(InputError, match=r"bad\.json:3: invalid JSON"):
        load_map_file(path, skels["cmu"], skels["max"])


@pytest.mark.parametrize("missing, what, source_joint", [
    ("RightKnee", "right knee", "RightLeg"),
    ("LeftAnkle", "left foot", "LeftFoot"),
    ("LeftHip", "left upper leg", "LeftUpLeg"),
])
def test_target_missing_a_leg_joint_is_a_clear_error(skels, missing, what, source_joint):
    target = remove_joint(skels["max"], missing)
    assert missing not in target.names
    jm = auto_map(skels["cmu"], target)  # the automatic map alone does not check
    with pytest.raises(MocapfitError) as e:
        check_essential(jm, target_label="target 'broken.bvh'")
    msg = str(e.value)
    assert what in msg and f"'{source_joint}'" in msg and "target 'broken.bvh'" in msg


def test_identity_map(skels):
    for s in skels.values():
        jm = build_map(s, s)
        assert jm.pairs == [(j, j) for j in range(s.num_joints)]
        assert jm.unmapped_source() == [] and jm.unmapped_target() == []
