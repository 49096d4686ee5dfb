import numpy as np

from mocapfit import quat
from mocapfit.formats.bvh import read_bvh

from conftest import FIXTURES


def test_oplus_ominus_round_trip_on_real_clip():
    m = read_bvh(FIXTURES / "cmu_02_03_run_mb.bvh")
    rng = np.random.default_rng(1)
    d = rng.normal(scale=0.3, size=(m.num_frames, m.num_joints + 1, 3))
    moved = m.oplus(d)
    assert np.abs(moved.ominus(m) - d).max() < 1e-12
    back = m.oplus(moved.ominus(m))
    assert np.abs(quat.align(back.rotations, moved.rotations) - moved.rotations).max() < 1e-12
    assert np.abs(back.translations - moved.translations).max() < 1e-12
    # ⊕ moves the root translation by slot 0 and nothing else's translation.
    assert np.allclose(moved.root_positions - m.root_positions, d[:, 0])
    assert np.array_equal(moved.translations[:, 1:], m.translations[:, 1:])


def test_slicing_keeps_arrays_in_step():
    m = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    s = m[10:20]
    assert s.num_frames == 10
    assert np.array_equal(s.rotations, m.rotations[10:20])
    assert np.array_equal(s.euler_hint, m.euler_hint[10:20])
    assert s.frame_time == m.frame_time
    assert m[5].num_frames == 1 and np.array_equal(m[5].translations[0], m.translations[5])


def test_repr_is_a_summary_not_the_arrays():
    m = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    assert repr(m) == "<Motion 344 frames x 31 joints at 120 fps (2.858 s), units unknown, up unknown>"
    assert repr(m.skeleton) == "<Skeleton 31 joints (root 'Hips'), 7 End Sites>"
    assert repr(m.replace(meters_per_unit=0.01, up_axis="Y")).endswith("0.01 m/unit, up Y>")
