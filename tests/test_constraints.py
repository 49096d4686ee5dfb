"""Constraint files: duplicates merged before any IK, positions bounded."""

import numpy as np
import pytest

from mocapfit import constraints as C
from mocapfit import quat
from mocapfit.errors import InputError
from mocapfit.formats.bvh import read_bvh

from conftest import FIXTURES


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
