"""mocapfit.body: what each joint is, on the bundled rigs and on the CMU skeleton renamed
into every naming convention of relayout.NAMING; up axis, height and floor from the body
(mocapfit.body.analysis); helper roots; the one-line error for a skeleton without legs."""

import numpy as np
import pytest
import relayout as R
from conftest import FIXTURES

from mocapfit import Motion, Skeleton, quat
from mocapfit.body import analysis, body_of, joint_roles
from mocapfit.body.naming import name_roles
from mocapfit.body.topology import point_name
from mocapfit.errors import MocapfitError
from mocapfit.formats import load_motion

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
MAX = FIXTURES / "cmu_131_01_startwalkstop_max.bvh"
EJ = FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh"
WISC = FIXTURES / "bartekk_example_wisc_classic.bvh"

CMU_ROLES = {
    "pelvis": "Hips", "head": "Head",
    ("L", "hip"): "LeftUpLeg", ("L", "knee"): "LeftLeg", ("L", "ankle"): "LeftFoot", ("L", "toe"): "LeftToeBase",
    ("L", "toe_tip"): "LeftToeBase_End", ("L", "clavicle"): "LeftShoulder", ("L", "shoulder"): "LeftArm",
    ("L", "elbow"): "LeftForeArm", ("L", "wrist"): "LeftHand",
    ("R", "hip"): "RightUpLeg", ("R", "knee"): "RightLeg", ("R", "ankle"): "RightFoot",
    ("R", "toe"): "RightToeBase", ("R", "toe_tip"): "RightToeBase_End", ("R", "clavicle"): "RightShoulder",
    ("R", "shoulder"): "RightArm", ("R", "elbow"): "RightForeArm", ("R", "wrist"): "RightHand",
}


@pytest.fixture(scope="module")
def walk():
    return load_motion(WALK)


def named_roles(skel):
    b = body_of(skel)
    return {k: (None if v is None else point_name(skel, v)) for k, v in b.roles.items()}


def test_cmu_roles_and_chains(walk):
    s = walk.skeleton
    b = body_of(s)
    assert named_roles(s) == CMU_ROLES
    assert [s.names[j] for j in b.chains["spine"]] == ["LowerBack", "Spine", "Spine1"]
    assert [s.names[j] for j in b.chains["neck"]] == ["Neck", "Neck1"]
    assert b.helpers == () and b.sides_from == "names"
    assert [point_name(s, p) for p in b.foot_points("L")] == ["LeftFoot", "LeftToeBase", "LeftToeBase_End"]


@pytest.mark.parametrize("path, expected", [
    (MAX, {("L", "hip"): "LeftHip", ("L", "ankle"): "LeftAnkle", ("L", "toe"): "LeftToe",
           ("L", "clavicle"): "LeftCollar", ("L", "shoulder"): "LeftShoulder", ("R", "wrist"): "RightWrist"}),
    # Eyes Japan: no toe joint; the ankle's End Site is the toe tip.
    (EJ, {("L", "ankle"): "LeftAnkle", ("L", "toe"): None, ("L", "toe_tip"): "LeftAnkle_End",
          ("R", "shoulder"): "RightShoulder", "head": "Head"}),
    # The classic Biovision example: collar bones are not the shoulder.
    (WISC, {("L", "shoulder"): "LeftUpArm", ("L", "elbow"): "LeftLowArm", ("L", "clavicle"): "LeftCollar",
            ("R", "knee"): "RightLowLeg"}),
])
def test_other_bundled_rigs(path, expected):
    got = named_roles(load_motion(path).skeleton)
    for k, v in expected.items():
        assert got[k] == v, k


def test_names_alone_before_the_structure(walk):
    """naming.name_roles: what the names say before topology completes them (CMU's
    LHipJoint a pelvis side bone, LowerBack and Spine both index 0, fingers and thumbs)."""
    s = walk.skeleton
    by_name = dict(zip(s.names, name_roles(s)))
    assert by_name["Hips"] == [None, "pelvis", 0] and by_name["LHipJoint"] == ["L", "hipjoint", 0]
    assert by_name["LowerBack"] == by_name["Spine"] == [None, "spine", 0] and by_name["Spine1"] == [None, "spine", 1]
    assert by_name["LeftShoulder"] == ["L", "clavicle", 0] and by_name["RightArm"] == ["R", "shoulder", 0]
    assert by_name["LeftHandIndex1"] == ["L", "finger", 1] and by_name["RThumb"] == ["R", "thumb", 0]
    # The body drops the pelvis side bones and the fingers from the roles it keys.
    b = body_of(s)
    assert s.names.index("LHipJoint") not in b.roles.values()
    assert b.joint_roles[s.names.index("LeftUpLeg")] == ("L", "hip", 0)


def test_body_is_the_public_face_of_its_modules():
    import mocapfit.body as body
    from mocapfit.body import carriers as carriage
    from mocapfit.body import model as bodymodel
    from mocapfit.body import naming, topology

    assert body.body_of is bodymodel.body_of and body.joint_roles is bodymodel.joint_roles
    assert body.Body is bodymodel.Body and body.Carriage is carriage.Carriage
    assert body.carriage is carriage.carriage and body.calibration_frames is carriage.calibration_frames
    assert body.parse_name is naming.parse_name and body.subtree_points is topology.subtree_points


@pytest.mark.parametrize("convention", sorted(R.NAMING))
def test_every_naming_convention_gives_the_same_body(walk, convention):
    """The CMU skeleton renamed into each convention (names only; same joints in the same
    order): every role lands on the same joint, and every joint the CMU names give a
    limb or spine role keeps that role (fingers aside: conventions name them apart)."""
    ref = body_of(walk.skeleton)
    m = R.renamed(walk, convention)
    b = body_of(m.skeleton)
    assert b.roles == ref.roles, convention
    assert b.chains == ref.chains
    assert b.helpers == ()
    body_roles = ("pelvis", "hip", "knee", "ankle", "toe", "spine", "neck", "head", "clavicle", "shoulder", "elbow")
    for j, (a, c) in enumerate(zip(b.joint_roles, ref.joint_roles)):
        if c and c[1] in body_roles:
            assert a is not None and a[:2] == c[:2], (m.skeleton.names[j], a, c)
    # Sides come from the names, except where the names say nothing: from the rest
    # pose (left = up x forward, forward the way the toes point).
    assert b.sides_from == ("geometry" if convention == "anonymous" else "names")


def test_sides_from_geometry_follow_the_pose(walk):
    """Anonymous names and the legs listed right first: sides from the rest pose still
    put "L" on the character's left (the CMU LeftUpLeg)."""
    anon = R.reordered(R.renamed(walk, "anonymous"))
    b = body_of(anon.skeleton)
    left_hip = anon.skeleton.names[b.get("hip", "L")]
    assert left_hip == R.NAMING["anonymous"][R.CMU.index("LeftUpLeg")]
    assert anon.skeleton.names[b.get("wrist", "R")] == R.NAMING["anonymous"][R.CMU.index("RightHand")]


def test_helper_roots_are_found(walk):
    for m, helper in ((R.static_root(walk, "joint_Root", away=400.0), "joint_Root"),
                      (R.root_motion_bone(walk, "root"), "root"),
                      (R.static_root(R.static_root(walk, "Armature"), "Reference"), "Reference")):
        b = body_of(m.skeleton)
        assert m.skeleton.names[b.pelvis] == "Hips"
        assert m.skeleton.names[b.helpers[0]] == helper
        assert named_roles(m.skeleton) == CMU_ROLES
        # Helpers are not body points.
        assert not set(b.helpers) & set(b.body_points())


def test_mapping_reads_roles_from_the_body(walk):
    roles = joint_roles(walk.skeleton)
    names = walk.skeleton.names
    assert roles[names.index("LeftUpLeg")][:2] == ("L", "hip")
    assert roles[names.index("LHipJoint")][:2] == ("L", "hipjoint")
    assert roles[names.index("Spine1")] == (None, "spine", 1)


def test_no_legs_is_one_line_naming_the_missing_roles():
    # A chain of four bones (a tail, a rope): nothing to stand on.
    sk = Skeleton(("base", "a", "b", "c"), [-1, 0, 1, 2], [[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0]],
                  end_site_parents=[3], end_site_offsets=[[0, 1, 0]])
    b = body_of(sk)
    assert b.pelvis is None and b.foot_points() == []
    with pytest.raises(MocapfitError) as e:
        b.require(("pelvis", "hip", "knee", "ankle"), "stitch")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("stitch: the skeleton has no recognisable pelvis")
    for word in ("left upper leg", "right knee", "left foot (ankle)", "right foot (ankle)"):
        assert word in msg


# -- up axis, height, floor -----------------------------------------------------------------


def test_cmu_height_and_up_unchanged_where_no_helper(walk):
    """On a rig without helpers whose head End Site tops every frame and whose feet are
    its lowest points (CMU 02's walk), the body's height is the old all-joint extent:
    25.3768 units, up Y."""
    assert analysis.up_axis_index(walk) == 1
    pos = walk.world_positions(include_end_sites=True)
    extent = np.median(pos[..., 1].max(axis=1) - pos[..., 1].min(axis=1))
    assert analysis.body_height(walk) == pytest.approx(extent, rel=1e-12)
    assert analysis.body_height(walk) == pytest.approx(25.3768, abs=1e-4)


def test_raised_hand_does_not_count_in_the_height():
    """The Biovision example raises its right hand above the head: the height is the
    head top above the feet (60.2 units), not the hand's (67.7)."""
    m = load_motion(WISC)
    assert analysis.body_height(m) == pytest.approx(60.23, abs=0.01)


def test_one_frame_tpose_reports_up_y(walk):
    """A single T-pose frame: the arm span (56.6 units) beats the height (28.1), so the
    extent of all joints said X; the feet->head direction says Y."""
    tpose = Motion.rest(walk.skeleton)
    pos = tpose.world_positions(include_end_sites=True)
    ext = pos[0].max(axis=0) - pos[0].min(axis=0)
    assert np.argmax(ext) == 0  # the old measure's answer
    assert analysis.up_axis_index(tpose) == 1
    h = analysis.body_height(tpose)
    assert h == pytest.approx(ext[1], rel=1e-9)  # standing straight: head End Site to toes


def test_static_root_far_away_keeps_up_and_height(walk):
    """A static root bone at the origin while the (looped) walk ends 20 m away: up and
    height as on the clip itself (the all-joint extent said up Z and a height of metres)."""
    mpu = 0.0254 / 0.45
    loop = R.looped(R.at_30(walk), 7)
    far = R.static_root(loop, away=5.0 / mpu)
    end = far.world_positions()[-1, 1]
    assert np.hypot(end[0], end[2]) * mpu >= 20.0
    assert analysis.up_axis_index(far) == 1
    assert analysis.body_height(far) == pytest.approx(analysis.body_height(walk), rel=0.02)
    assert analysis.floor_level(far) == pytest.approx(analysis.floor_level(walk), abs=0.01 * 25)


def test_height_without_head_end_site_is_estimated(walk):
    """A rig whose head has no End Site: the head top is estimated 0.11 leg lengths above
    the head joint, within 1 % of the CMU End Site's height."""
    s = walk.skeleton
    head = s.index("Head")
    keep = s.end_site_parents != head
    cut = walk.replace(skeleton=s.replace(end_site_parents=s.end_site_parents[keep],
                                          end_site_offsets=s.end_site_offsets[keep]))
    assert analysis.body_height(cut) == pytest.approx(analysis.body_height(walk), rel=0.01)


def test_no_body_falls_back_on_the_extent():
    sk = Skeleton(("base", "a"), [-1, 0], [[0, 0, 0], [0, 0, 3.0]])
    m = Motion(sk, np.broadcast_to(sk.offsets, (2, 2, 3)).copy(), quat.identity((2, 2)), 1 / 30)
    assert analysis.up_axis_index(m) == 2 and analysis.body_height(m) == pytest.approx(3.0)
