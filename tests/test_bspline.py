"""Uniform cubic B-splines, the BA fit, the multilevel warp and ⊕/⊖."""

import numpy as np
import pytest

from mocapfit import quat
from mocapfit.fitting import bspline as B
from mocapfit.fitting.warp import Warp, WarpLevel, default_coarsest_spacing, level_spacings
from mocapfit.formats import load_motion

WALK = "cmu_02_01_walk_mb_bartekk.bvh"


def _reference_curve(control, h, t):
    """§2 literally, one frame at a time: i = floor(t/h) - 1, s = t/h - floor(t/h)."""
    m = len(control) - 3
    fl = min(int(np.floor(t / h)), m - 1)
    s = t / h - fl
    Bs = [(1 - s) ** 3 / 6, (3 * s**3 - 6 * s**2 + 4) / 6, (-3 * s**3 + 3 * s**2 + 3 * s + 1) / 6, s**3 / 6]
    return sum(Bs[k] * control[fl + k] for k in range(4))  # row fl+k is b_{i+k}, i = fl - 1


def _reference_ba(frames, values, h, F):
    """§3 literally: proposals phi and weighted means, sample by sample."""
    n = B.num_control(h, F)
    num = np.zeros((n,) + values.shape[1:])
    den = np.zeros(n)
    for t, x in zip(frames, values):
        m = n - 3
        fl = min(int(np.floor(t / h)), m - 1)
        s = t / h - fl
        w = np.array([(1 - s) ** 3 / 6, (3 * s**3 - 6 * s**2 + 4) / 6, (-3 * s**3 + 3 * s**2 + 3 * s + 1) / 6, s**3 / 6])
        for k in range(4):
            phi = w[k] * x / np.sum(w**2)
            num[fl + k] += w[k] ** 2 * phi
            den[fl + k] += w[k] ** 2
    out = np.zeros_like(num)
    out[den > 0] = num[den > 0] / den[den > 0].reshape((-1,) + (1,) * (values.ndim - 1))
    return out


def test_basis_is_a_partition_of_unity_and_matches_the_formula():
    s = np.linspace(0, 1, 11)
    w = B.basis(s)
    assert np.allclose(w.sum(axis=-1), 1.0, atol=1e-15)
    assert np.allclose(w[0], [1 / 6, 4 / 6, 1 / 6, 0])
    assert np.allclose(w[-1], [0, 1 / 6, 4 / 6, 1 / 6])


def test_evaluate_matches_the_literal_formula_for_any_spacing_and_channels():
    rng = np.random.default_rng(1)
    F = 57
    for h in (1.0, 3.0, 7.5, 16.0, 64.0):
        c = rng.normal(size=(B.num_control(h, F), 5, 3))
        got = B.evaluate(c, h, F)
        assert got.shape == (F, 5, 3)
        ref = np.array([_reference_curve(c, h, t) for t in range(F)])
        assert np.abs(got - ref).max() < 1e-12
        # Constant control points give that constant everywhere.
        assert np.allclose(B.evaluate(np.ones((B.num_control(h, F), 2)), h, F), 1.0, atol=1e-14)


def test_ba_matches_the_literal_rule():
    rng = np.random.default_rng(2)
    F = 80
    frames = rng.integers(0, F, size=40)
    values = rng.normal(size=(40, 4, 3))
    for h in (2.0, 5.0, 16.0):
        got = B.fit_ba(frames, values, h, F)
        assert np.abs(got - _reference_ba(frames, values, h, F)).max() < 1e-12


def test_ba_interpolates_one_isolated_sample_exactly():
    x = np.array([[1.5, -2.0, 0.25]])
    for h in (4.0, 16.0, 64.0):
        c = B.fit_ba([37], x, h, 200)
        assert np.abs(B.evaluate(c, h, 200, [37]) - x).max() < 1e-12
        # Only the four control points the sample touches are nonzero.
        assert np.count_nonzero(np.any(c != 0, axis=1)) <= 4


def test_ba_of_a_spline_sampled_at_every_frame_recovers_it_at_fine_spacing():
    rng = np.random.default_rng(3)
    F = 101
    h = 8.0
    c = rng.normal(size=(B.num_control(h, F), 3))
    x = B.evaluate(c, h, F)
    # One BA level at a spacing finer than a third of a frame: every sample owns its
    # control points, so the curve passes through all of them.
    fine = B.fit_ba(np.arange(F), x, 0.25, F)
    assert np.abs(B.evaluate(fine, 0.25, F) - x).max() < 1e-12
    # Coarse-to-fine BA (8, 4, 2, 1, 0.5 frames per knot): the residual falls every
    # level and ends below 1e-3 of the curve's size.
    errs = []
    for L in range(1, 6):
        levels = B.fit_multilevel(np.arange(F), x, h, F, L)
        y = sum(B.evaluate(cc, hh, F) for hh, cc in levels)
        errs.append(np.abs(y - x).max())
    assert all(b < a for a, b in zip(errs, errs[1:]))
    assert errs[-1] < 1e-3 * np.abs(x).max()
    # Least squares at the curve's own spacing recovers its control points.
    assert np.abs(B.fit_lsq(np.arange(F), x, h, F, damping=0.0) - c).max() < 1e-9


def test_zero_samples_give_a_zero_warp():
    m = load_motion_fixture()
    F, J = m.num_frames, m.num_joints
    c = B.fit_ba([10, 50, 51, 200], np.zeros((4, J + 1, 3)), 16.0, F)
    assert not c.any()
    assert not B.fit_ba([], np.zeros((0, J + 1, 3)), 16.0, F).any()
    w = Warp().add(16.0, c)
    out = w.apply(m)
    assert np.abs(out.rotations - m.rotations).max() < 1e-15
    assert np.array_equal(out.translations, m.translations)
    assert not w.changed_frames(F).any()


def test_channel_weights_keep_silent_channels_free():
    F = 100
    vals = np.zeros((2, 2, 3))
    vals[0, 0] = [1.0, 2.0, 3.0]  # frame 40 speaks for channel 0 ...
    conf = np.array([[1.0, 0.0], [0.0, 1.0]])[:, :, None]  # ... frame 42 only for channel 1
    c = B.fit_ba([40, 42], vals, 16.0, F, weights=conf)
    got = B.evaluate(c, 16.0, F, [40, 42])
    assert np.abs(got[0, 0] - vals[0, 0]).max() < 1e-12  # not averaged with frame 42's zero
    assert np.abs(got[:, 1]).max() < 1e-15


def load_motion_fixture():
    from pathlib import Path

    return load_motion(Path(__file__).resolve().parents[1] / "fixtures" / WALK)


def test_oplus_ominus_round_trip_on_a_real_clip():
    m0 = load_motion_fixture()
    rng = np.random.default_rng(4)
    F, J = m0.num_frames, m0.num_joints
    # A smooth displacement from a coarse B-spline, rotation vectors well below pi.
    c = rng.normal(scale=0.4, size=(B.num_control(32.0, F), J + 1, 3))
    w = B.evaluate(c, 32.0, F)
    m1 = m0.oplus(w)
    back = m1.ominus(m0)
    assert np.abs(back - w).max() < 1e-12
    m2 = m0.oplus(back)
    assert np.abs(m2.translations - m1.translations).max() < 1e-12
    assert np.abs(quat.align(m2.rotations, m1.rotations) - m1.rotations).max() < 1e-12


def test_warp_composes_levels_in_order():
    m0 = load_motion_fixture()[:120]
    F, J = m0.num_frames, m0.num_joints
    rng = np.random.default_rng(5)
    w = Warp()
    for h in (32.0, 16.0, 8.0):
        w.add(h, rng.normal(scale=0.2, size=(B.num_control(h, F), J + 1, 3)))
    expect = m0
    for lv in w.levels:
        expect = expect.oplus(B.evaluate(lv.control, lv.spacing, F))
    got = w.apply(m0)
    assert np.abs(got.rotations - expect.rotations).max() < 1e-15
    # Rotations do not commute: summing the levels' displacements is a different motion.
    summed = m0.oplus(sum(lv.displacement(F) for lv in w.levels))
    assert np.abs(quat.angle_between(summed.rotations, got.rotations)).max() > 1e-3


def test_default_spacings():
    assert default_coarsest_spacing(344, 120.0) == 64.0  # ~0.5 s at 120 fps
    assert default_coarsest_spacing(187, 30.0) == 16.0  # the paper's 16 at 30 fps
    assert default_coarsest_spacing(20, 30.0) <= 9.5  # never longer than the clip allows
    assert level_spacings(64.0, 5) == [64.0, 32.0, 16.0, 8.0, 4.0]


@pytest.mark.parametrize("h", [3.0, 16.0])
def test_support_covers_every_changed_frame(h):
    F = 150
    c = np.zeros((B.num_control(h, F), 3))
    c[5] = 1.0
    vals = np.abs(B.evaluate(c, h, F)).sum(axis=-1)
    mask = np.zeros(F, dtype=bool)
    mask[B.support_frames([5], h, F)] = True
    assert np.all(mask[vals > 0])


def _depends_on(rows, h, F):
    """Independently: the frames whose four basis rows (``locate``) include one of rows."""
    first, _ = B.locate(np.arange(F), h, F)
    touched = np.zeros(B.num_control(h, F), dtype=bool)
    touched[rows] = True
    return np.flatnonzero(touched[first] | touched[first + 1] | touched[first + 2] | touched[first + 3])


def test_support_frames_are_the_frames_that_depend_on_the_rows():
    rng = np.random.default_rng(11)
    for _ in range(400):
        F = int(rng.integers(2, 300))
        h = float(rng.choice([0.5, 1.0, 2.0, 3.7, 8.0, 12.3, 64.0]))
        n = B.num_control(h, F)
        rows = rng.choice(n, size=int(rng.integers(1, min(n, 5) + 1)), replace=False)
        assert np.array_equal(B.support_frames(rows, h, F), _depends_on(rows, h, F))
    assert len(B.support_frames([], 4.0, 50)) == 0


def test_a_windowed_level_reads_every_row_a_fit_can_set():
    """BA and least squares make nonzero exactly the rows the samples weight (generic
    samples), and a level windowed to those frames finds every one of them: its
    changed frames are those of a scan of the whole control array (and a control row
    set far outside the window changes no frame the window lets through)."""
    rng = np.random.default_rng(5)
    for _ in range(60):
        F = int(rng.integers(10, 400))
        h = float(rng.choice([1.0, 2.5, 4.0, 16.0, 64.0]))
        frames = np.unique(rng.integers(0, F, size=int(rng.integers(1, 6))))
        values = rng.normal(size=(len(frames), 2))
        first, w = B.locate(frames, h, F)
        # Independently: the rows with a nonzero basis weight at some sample.
        weighted = np.unique([f + k for f, ws in zip(first, w) for k in range(4) if ws[k] > 0])
        for control in (B.fit_ba(frames, values, h, F), B.fit_lsq(frames, values, h, F)):
            nonzero = np.flatnonzero(np.abs(control).max(axis=1) > 0)
            assert set(weighted) <= set(np.flatnonzero(np.abs(control).max(axis=1) > 1e-12))
            level = WarpLevel(h, control, frames)
            assert np.array_equal(level.frames_changed(F), B.support_frames(nonzero, h, F))
    F, h = 400, 4.0
    control = np.zeros((B.num_control(h, F), 1))
    control[90] = 1.0  # cells 87..90: frames 348..363, far from frame 10's window
    assert len(WarpLevel(h, control, np.array([10])).frames_changed(F)) == 0
    assert len(WarpLevel(h, control, None).frames_changed(F)) > 0
