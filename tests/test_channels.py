"""BVH channel layout and Euler angles (``mocapfit.formats.channels``)."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocapfit import quat
from mocapfit.formats.channels import _canonical_euler, from_euler, to_euler

from conftest import FIXTURES

rng = np.random.default_rng(7)


@pytest.mark.parametrize("order", ["ZYX", "ZXY", "XYZ", "YXZ", "XZY", "YZX"])
def test_from_euler_equals_scipy(order):
    a = rng.uniform(-400, 400, size=(30, 4, 3))
    got = from_euler(a, order)
    expect = Rotation.from_euler(order, a.reshape(-1, 3), degrees=True).as_quat().reshape(got.shape)
    assert np.allclose(quat.align(got, expect), expect, atol=1e-14)


def test_from_euler_wide_angles_and_table_edges():
    # Whole and half degrees (the split between table and series), the ends of the
    # table (+-2160 degrees) and beyond it, and a proper-Euler order.
    a = np.concatenate([np.arange(-2170.0, 2170.0, 0.5), rng.uniform(-1e5, 1e5, 3000),
                        np.array([2160.0, -2160.0, 2161.0, 1e-300, -0.0])])
    a = np.stack([a, np.roll(a, 7), np.roll(a, 101)], axis=-1)
    for order in ("ZXY", "ZXZ"):
        got = from_euler(a, order)
        expect = Rotation.from_euler(order, a, degrees=True).as_quat()
        # scipy's own sin/cos of radians past 1e3 rad carry ~1e-13 of range reduction
        tol = np.where(np.abs(a).max(axis=1) > 2170, 1e-12, 1e-14)[:, None]
        assert np.all(np.abs(quat.align(got, expect) - expect) <= tol)
    # Without alignment: the same hemisphere as scipy (signs follow the angles).
    b = rng.uniform(-700, 700, size=(500, 3))
    assert np.abs(from_euler(b, "ZYX") - Rotation.from_euler("ZYX", b, degrees=True).as_quat()).max() < 1e-14
    assert from_euler([10.0, 20.0, 30.0], "XYZ").shape == (4,)
    assert from_euler(np.zeros((0, 5, 3)), "XYZ").shape == (0, 5, 4)


@pytest.mark.parametrize("order", ["ZYX", "ZXY", "XYZ"])
def test_to_euler_is_continuous_without_hint(order):
    # A rotation spinning 3 full turns about the first axis, with wobble on the others.
    t = np.linspace(0, 1, 400)
    angles = np.stack([1080 * t, 20 * np.sin(9 * t), 30 * np.cos(5 * t)], axis=-1)
    q = from_euler(angles, order)
    e = to_euler(q, order)
    assert np.abs(np.diff(e, axis=0)).max() < 15.0  # no +-180 / 360 jumps
    assert np.allclose(quat.align(from_euler(e, order), q), q, atol=1e-12)
    assert e[-1, 0] > 1000.0  # unwrapped past 180 as the motion goes


def test_to_euler_follows_hint_branch_and_unhinted_rows_continue():
    order = "ZYX"
    src = np.array([[190.0, 100.0, -30.0], [191.0, 101.0, -29.0], [370.0, 10.0, 5.0]])
    q = from_euler(src, order)
    assert np.allclose(to_euler(q, order, src), src, atol=1e-9)
    hint = src.copy()
    hint[1:] = np.nan  # rows 1, 2 continue from row 0's branch
    e = to_euler(q, order, hint)
    assert np.allclose(e[0], src[0], atol=1e-9)
    assert np.allclose(quat.align(from_euler(e, order), q), q, atol=1e-12)
    assert np.abs(e[1] - src[1]).max() < 1e-9


def test_canonical_euler_is_scipys_triple_without_scipy():
    from scipy.spatial.transform import Rotation

    q = Rotation.random(20000, random_state=3).as_quat()
    rng = np.random.default_rng(4)
    for order in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
        ours = _canonical_euler(q, order)
        assert np.abs(ours - Rotation.from_quat(q).as_euler(order, degrees=True)).max() < 1e-10
        # Near gimbal lock (the middle angle 0.01° to 0.1° from ±90°): the same rotation,
        # to well below the BVH text's 1e-6 degree resolution; nearer still, scipy's own
        # triple (its convention for splitting the first and last angle).
        e = rng.uniform(-180, 180, (2000, 3))
        e[:, 1] = np.sign(e[:, 1]) * (90 - 10 ** rng.uniform(-2, -1, 2000))
        near = Rotation.from_euler(order, e, degrees=True)
        back = Rotation.from_euler(order, _canonical_euler(near.as_quat(), order), degrees=True)
        assert (back.inv() * near).magnitude().max() < 1e-10
        e[:, 1] = np.sign(e[:, 1]) * (90 - 10 ** rng.uniform(-12, -3, 2000))
        locked = Rotation.from_euler(order, e, degrees=True).as_quat()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # scipy's gimbal-lock warning
            ref = Rotation.from_quat(locked).as_euler(order, degrees=True)
        assert np.array_equal(_canonical_euler(locked, order), ref)


def test_writing_a_bvh_never_imports_scipy():
    import subprocess
    import sys

    code = ("import sys; from mocapfit.formats.bvh import read_bvh, format_bvh; "
            f"format_bvh(read_bvh({str(FIXTURES / 'cmu_131_01_startwalkstop_max.bvh')!r})); "
            "print(sorted(m for m in sys.modules if m.startswith('scipy')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_to_euler_with_every_row_hinted_skips_the_continuity_pass_and_agrees():
    # All rows hinted: each row is its hint's nearest triple (no continuity pass); the
    # same rows where one other row lacks its hint (the general path) are bit-identical.
    order = "ZYX"
    src = rng.uniform(-400, 400, size=(50, 2, 3))
    q = from_euler(src, order)
    hint = src + rng.normal(scale=1e-3, size=src.shape)
    fast = to_euler(q, order, hint)
    assert np.allclose(fast, src, atol=1e-6)
    gap = hint.copy()
    gap[20, 1] = np.nan
    slow = to_euler(q, order, gap)
    assert np.array_equal(fast[:, 0], slow[:, 0])
    assert np.array_equal(np.delete(fast[:, 1], 20, axis=0), np.delete(slow[:, 1], 20, axis=0))
