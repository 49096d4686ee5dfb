"""mocapfit.compare and mocapfit.testing on real clips with known, hand-made differences."""

from fractions import Fraction

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocapfit import quat
from mocapfit.body.analysis import body_height
from mocapfit.body.topology import point_names
from mocapfit.compare import compare_motions, default_tolerance, match_points
from mocapfit.errors import MocapfitError
from mocapfit.formats import load_motion
from mocapfit.testing import assert_motion_close

WALK = "cmu_02_01_walk_mb_bartekk.bvh"


@pytest.fixture(scope="module")
def walk():
    from conftest import FIXTURES

    return load_motion(FIXTURES / WALK)


def rotate_joint(m, joint, frames, rotvec):
    """The motion with joint's local rotation followed by ``rotvec`` on ``frames``."""
    j = m.skeleton.index(joint)
    r = m.rotations.copy()
    r[frames, j] = quat.mul(r[frames, j], quat.exp(np.asarray(rotvec, float)))
    return m.replace(rotations=r)


def test_identical_is_zero_and_within(walk):
    c = compare_motions(walk, walk)
    assert c.max_diff == 0 and c.mean_diff == 0
    assert c.within_tolerance and c.first_differing_frame is None
    assert c.matched_by == "hierarchy" and len(c.joints) == 31 + 7
    assert c.frames == (344, 344) and not c.frame_count_differs and not c.frame_rate_differs
    # BVH has no units: the default tolerance is 0.05 % of body height.
    assert c.tolerance == pytest.approx(0.0005 * body_height(walk))


def test_head_rotation_moves_only_its_end_site(walk):
    frames = np.arange(100, 121)
    v = np.array([0.0, 0.0, np.radians(10.0)])
    b = rotate_joint(walk, "Head", frames, v)
    c = compare_motions(walk, b)
    # Independent: the End Site offset e turns by the rotation in Head's frame, and world
    # rotations keep lengths, so the point moves by |R(v) e - e| on every edited frame.
    e = walk.skeleton.end_site_offsets[walk.skeleton.end_site_of(walk.skeleton.index("Head"))]
    expected = np.linalg.norm(Rotation.from_rotvec(v).apply(e) - e)
    assert c.worst_joint == "Head_End"
    assert c.max_diff == pytest.approx(expected, rel=1e-9)
    assert c.first_differing_frame == 100
    assert 100 <= c.worst_frame <= 120
    per = {j["joint"]: j for j in c.joints}
    assert per["Head_End"]["max"] == pytest.approx(expected, rel=1e-9)
    assert per["Head_End"]["mean"] == pytest.approx(expected * 21 / 344, rel=1e-9)
    assert max(j["max"] for n, j in per.items() if n != "Head_End") < 1e-9
    assert c.max_diff_pct_height == pytest.approx(100 * expected / c.body_height)
    assert not c.within_tolerance
    assert compare_motions(walk, b, tolerance=expected * 1.001).within_tolerance
    assert not compare_motions(walk, b, tolerance=expected * 0.999).within_tolerance


def test_root_shift_is_exact_everywhere(walk):
    t = walk.translations.copy()
    t[200:, 0, 0] += 0.5
    c = compare_motions(walk, walk.replace(translations=t))
    assert c.max_diff == pytest.approx(0.5, abs=1e-12)
    assert c.mean_diff == pytest.approx(0.5 * 144 / 344, abs=1e-12)
    assert c.first_differing_frame == 200
    assert all(j["max"] == pytest.approx(0.5, abs=1e-12) for j in c.joints)
    # In percent of body height: 1 % of it is within "1%", 0.5 units is not within 0.5 % ...
    h = c.body_height
    assert compare_motions(walk, walk.replace(translations=t), tolerance_pct=100 * 0.5 / h * 1.01).within_tolerance
    assert not compare_motions(walk, walk.replace(translations=t), tolerance_pct=100 * 0.5 / h * 0.99).within_tolerance


def test_frame_count_difference(walk):
    c = compare_motions(walk, walk[:-10])
    assert c.frame_count_differs and c.frames == (344, 334) and c.frames_compared == 334
    assert c.max_diff == 0 and not c.within_tolerance and c.first_differing_frame == 334
    assert compare_motions(walk, walk[:-10], check_frame_count=False).within_tolerance


def test_frame_rate_difference_resamples(walk):
    half = walk[::2].replace(frame_time=walk.frame_time * 2)  # 172 frames at 60 fps
    c = compare_motions(walk, half, check_frame_rate=False, check_frame_count=False, tolerance=1e9)
    assert c.frame_rate_differs and c.resampled and c.fps == (120.0, 60.0)
    assert c.within_tolerance
    # Independent: even frames coincide; odd frames k are compared with the midpoint of
    # k-1 and k+1 (linear resampling); frames past b's last time are not compared.
    p = walk.world_positions(include_end_sites=True)
    n = c.frames_compared
    assert n == 343  # a's frames up to b's duration (171 * 2 a-frames)
    odd = np.arange(1, n, 2)
    dev = np.linalg.norm(p[odd] - 0.5 * (p[odd - 1] + p[odd + 1]), axis=-1)
    assert c.max_diff == pytest.approx(dev.max(), rel=1e-9)
    assert c.mean_diff == pytest.approx(dev.sum() / (n * p.shape[1]), rel=1e-9)
    assert not compare_motions(walk, half, check_frame_count=False, tolerance=1e9).within_tolerance


def test_names_mapping_and_units(walk):
    sk = walk.skeleton
    renamed = sk.replace(names=tuple("mixamorig:" + n.lower() for n in sk.names),
                         offsets=sk.offsets * 100, end_site_offsets=sk.end_site_offsets * 100)
    b = walk.replace(skeleton=renamed, translations=walk.translations * 100, meters_per_unit=0.0001)
    a = walk.replace(meters_per_unit=0.01)
    c = compare_motions(a, b)
    assert c.matched_by == "names" and c.unit_scale == pytest.approx(0.01)
    assert c.max_diff < 1e-9 and c.within_tolerance
    assert c.tolerance == pytest.approx(0.1)  # 1 mm in centimetres
    assert c.joints[0]["joint_b"] == "mixamorig:hips"
    assert default_tolerance(a) == pytest.approx(0.1)
    # An explicit map overrides names: swapping the feet makes the feet the worst points.
    c2 = compare_motions(a, b, mapping={"LeftFoot": "mixamorig:rightfoot", "RightFoot": "mixamorig:leftfoot"})
    assert c2.worst_joint in ("LeftFoot", "RightFoot")
    per = {j["joint"]: j for j in c2.joints}
    assert per["LeftFoot"]["joint_b"] == "mixamorig:rightfoot" and per["LeftToeBase"]["max"] < 1e-9
    with pytest.raises(MocapfitError, match="Nope"):
        compare_motions(a, b, mapping={"Nope": "mixamorig:hips"})


def test_partial_name_match_reports_unmatched(walk):
    sk = walk.skeleton
    names = list(sk.names)
    names[sk.index("Head")] = "Skull"
    b = walk.replace(skeleton=sk.replace(names=tuple(names)))
    ia, ib, how = match_points(sk, b.skeleton)
    assert how == "names" and len(ia) == 30 + 6  # Head and its End Site lost their partners
    c = compare_motions(walk, b)
    assert c.unmatched == (("Head", "Head_End"), ("Skull", "Skull_End"))
    assert point_names(b.skeleton)[-5] == "Skull_End"


def test_no_common_joint_is_an_error(walk):
    sk = walk.skeleton
    b = walk.replace(skeleton=sk.replace(names=tuple(f"j{k}" for k in range(sk.num_joints))))
    with pytest.raises(MocapfitError, match="no joint names in common"):
        compare_motions(walk, b)


def test_assert_motion_close(walk, fixture_path):
    assert assert_motion_close(fixture_path(WALK), walk).max_diff == 0
    b = rotate_joint(walk, "LeftUpLeg", np.arange(50, 60), [np.radians(5), 0, 0])
    with pytest.raises(AssertionError) as err:
        assert_motion_close(walk, b)
    msg = str(err.value)
    assert "first differing frame 50" in msg and "LeftToeBase" in msg
    assert_motion_close(walk, b, tolerance=100.0)
    with pytest.raises(AssertionError, match="frame counts differ: 344 vs 343"):
        assert_motion_close(walk, walk[1:])
    assert_motion_close(walk[1:], walk[1:].replace(frame_time=Fraction(1, 120)))
