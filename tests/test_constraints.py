"""Constraint files: duplicates merged before any IK, positions bounded."""

import numpy as np
import pytest
from conftest import FIXTURES

from mocapfit import quat
from mocapfit.errors import InputError
from mocapfit.fitting import constraints as C
from mocapfit.formats.bvh import read_bvh


@pytest.fixture(scope="module")
def walk():
    return read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")[:60]


def test_entries_for_one_point_and_frame_become_their_weighted_mean(walk):
    q = quat.exp(np.array([0.0, 0.4, 0.0]))
    spec = {"constraints": [
        {"joint": "LeftHand", "frame": 10, "position": [1.0, 2.0, 3.0]},
        {"joint": "RightFoot", "frame": 10, "position": [0.0, 0.0, 0.0]},
        {"joint": "LeftHand", "frame": 10, "position": [5.0, 2.0, -1.0], "weight": 3.0},
        {"joint": "Head", "frames": [9, 11], "orientation": list(q)},
        {"joint": "Head", "frame": 10, "orientation": list(-q), "weight": 2.0},  # the same rotation, other sign
    ]}
    cs = C.from_spec(walk, spec)
    assert [(walk.skeleton.names[c.point], c.frame) for c in cs] == \
        [("LeftHand", 10), ("RightFoot", 10), ("Head", 9), ("Head", 10), ("Head", 11)]
    hand = cs[0]
    assert hand.weight == 4.0 and np.allclose(hand.position, [(1 + 15) / 4, 2.0, (3 - 3) / 4])
    head = cs[3]
    assert head.weight == 3.0 and head.position is None
    assert quat.angle_between(head.orientation, q) < 1e-9
    # Nothing to merge: the list is returned as built.
    single = C.from_spec(walk, {"constraints": [{"joint": "LeftHand", "frames": [0, 4], "hold": True}]})
    assert [c.frame for c in single] == [0, 1, 2, 3, 4]


def test_positions_beyond_any_motion_are_refused(walk):
    with pytest.raises(InputError, match=r"c.json: constraints\[0\].position: value 1e\+300"):
        C.from_spec(walk, {"constraints": [{"joint": "LeftHand", "frame": 1, "position": [1e300, 0, 0]}]},
                    source="c.json")
    with pytest.raises(InputError, match=r"constraints\[0\].offset"):
        C.from_spec(walk, {"constraints": [{"joint": "LeftHand", "frame": 1, "offset": [0, -2e9, 0]}]})


def test_constraint_set_errors_and_rows_against_full_clip_kinematics(walk):
    """``ConstraintSet.errors`` (FK of the constrained frames alone) agrees with the
    whole clip's forward kinematics; rows carry what the reports show."""
    rng = np.random.default_rng(3)
    pos, rot = walk.fk()
    end = walk.world_positions(include_end_sites=True)
    cons = []
    for _ in range(12):
        f, j = int(rng.integers(0, walk.num_frames)), int(rng.integers(0, walk.num_joints))
        q = quat.normalize(rot[f, j] + rng.normal(0, 0.1, 4))
        cons.append(C.Constraint(point=j, frame=f, position=pos[f, j] + rng.normal(0, 1.0, 3), orientation=q))
    tip = walk.num_joints  # the first End Site
    cons.append(C.Constraint(point=tip, frame=5, position=end[5, tip] + [0.0, 2.0, 0.0], weight=2.0))
    targets = C.ConstraintSet(cons, walk)
    got, pe, oe = targets.errors(walk)
    for c, g, e, o in zip(cons, got, pe, oe):
        assert np.allclose(g, end[c.frame, c.point], atol=1e-9)
        assert e == pytest.approx(np.linalg.norm(end[c.frame, c.point] - c.position), abs=1e-9)
        if c.orientation is not None:
            d = abs(float(np.dot(rot[c.frame, c.point], c.orientation)))
            assert o == pytest.approx(2 * np.arccos(min(d, 1.0)), abs=1e-6)
    assert pe[-1] == pytest.approx(2.0) and oe[-1] == 0.0
    # From positions already at hand (the whole clip's): the same.
    got2, pe2 = targets.position_errors(end[targets.frames])
    assert np.allclose(got2, got, atol=1e-9) and np.allclose(pe2, pe, atol=1e-9)
    # Given the points (then only the orientation rows' world rotations are computed),
    # or the points and world rotations: the same bits (FK is per frame).
    for given in ((end[targets.frames],), (end[targets.frames], rot[targets.frames])):
        got3, pe3, oe3 = targets.errors(walk, *given)
        assert np.array_equal(got3, got) and np.array_equal(pe3, pe) and np.array_equal(oe3, oe)
    rows = targets.rows(got, pe, oe, tol=1.0, ori_tol=np.radians(5))
    assert rows[-1]["joint"].endswith("_End") and rows[-1]["weight"] == 2.0 and rows[-1]["satisfied"] is False
    assert all(r["satisfied"] == (r["error"] <= 1.0 and r["orientation_error_deg"] <= 5) for r in rows[:-1])
    assert "satisfied" not in targets.rows(got, pe, oe)[0]
    with pytest.raises(Exception, match="out of range"):
        C.ConstraintSet([C.Constraint(point=0, frame=walk.num_frames, position=np.zeros(3))], walk)
