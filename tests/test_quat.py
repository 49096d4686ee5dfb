"""Quaternion helpers (Euler angles: test_channels.py)."""

import numpy as np
from scipy.spatial.transform import Rotation

from mocapfit import quat

rng = np.random.default_rng(7)


def random_quats(n):
    return Rotation.random(n, random_state=3).as_quat()


def test_mul_matches_scipy_composition():
    a, b = random_quats(50), random_quats(50)[::-1]
    expect = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
    got = quat.mul(a, b)
    assert np.allclose(quat.align(got, expect), expect, atol=1e-14)


def test_exp_log_round_trip_and_scipy_convention():
    v = rng.normal(size=(40, 3)) * 1.2
    v[0] = 0.0
    v[1] = [1e-9, 0, 0]
    q = quat.exp(v)
    assert np.allclose(quat.align(q, Rotation.from_rotvec(v).as_quat()), Rotation.from_rotvec(v).as_quat(), atol=1e-14)
    # log returns the angle in [0, pi]; inside that range exp/log are inverse.
    inside = np.linalg.norm(v, axis=1) < np.pi
    assert np.allclose(quat.log(q)[inside], v[inside], atol=1e-12)
    assert np.allclose(quat.log(-q)[inside], v[inside], atol=1e-12)


def test_rotate_and_matrix_agree_with_scipy():
    q = random_quats(20)
    p = rng.normal(size=(20, 3))
    assert np.allclose(quat.rotate(q, p), Rotation.from_quat(q).apply(p), atol=1e-13)
    assert np.allclose(quat.to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-14)


def test_slerp_and_make_continuous():
    a, b = random_quats(2)
    mid = quat.slerp(a, b, 0.5)
    assert np.isclose(quat.angle_between(a, mid), quat.angle_between(mid, b), atol=1e-12)
    seq = np.array([a, -a, a, -a])
    c = quat.make_continuous(seq)
    assert np.all(np.sum(c[1:] * c[:-1], axis=-1) > 0)


def test_from_matrix_is_scipys_quaternion_without_scipy():
    m = Rotation.random(5000, random_state=6).as_matrix()
    # half turns about each axis: three of the four components vanish
    m = np.concatenate([m, [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]])
    assert np.abs(quat.from_matrix(m) - Rotation.from_matrix(m).as_quat()).max() < 1e-15
    assert quat.from_matrix(m.reshape(5004 // 4, 4, 3, 3)).shape == (1251, 4, 4)


def test_continuity_signs_are_make_continuous_flips_along_any_frame_axis():
    q = random_quats(60).reshape(10, 6, 4)
    q[3:7] *= -1.0
    for axis in (0, 1, -2):
        s = quat.continuity_signs(q, axis)
        assert s.shape == q.shape[:-1] and set(np.unique(s)) <= {-1.0, 1.0}
        c = quat.make_continuous(q, axis)
        assert np.array_equal(c, q * s[..., None])
        ref = np.moveaxis(c, axis, 0)
        assert np.all(np.sum(ref[1:] * ref[:-1], axis=-1) >= 0)
        first = np.take(s, 0, axis=axis % q.ndim)  # (the first frame keeps its sign)
        assert np.array_equal(first, np.ones(first.shape))
