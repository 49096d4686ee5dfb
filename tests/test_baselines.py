"""The blends beside the warp (``mocapfit.stitch.baselines``; ``stitch --method``): the quintic
decay's known values, identity joins, continuity at both ends of the window on smooth
analytic motions as the frame rate rises, and the stitch's report for every method.

Analytic motions are the CMU walk fixture's skeleton with a root sliding on a curve and
every joint turning at its own constant angular velocity, q_j(t) = q_j(0) · exp(t ω_j)
(the displacement convention's right-multiplied rotation vector).
"""

from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest
from conftest import FIXTURES

from mocapfit import quat
from mocapfit.fitting.blend import smootherstep
from mocapfit.formats.bvh import read_bvh
from mocapfit.motion import Motion
from mocapfit.stitch import baselines
from mocapfit.stitch.baselines import dead_blend, frames_at, inertialize, quintic_decay
from mocapfit.stitch.stitcher import METHODS, stitch

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
CMU_MPU = 0.0254 / 0.45
_cache = {}


def walk():
    if "walk" not in _cache:
        _cache["walk"] = read_bvh(WALK)
    return _cache["walk"]


def analytic(fps, seconds=1.0, root_velocity=(3.0, 0.0, 1.0), wobble=0.0, seed=0):
    """A smooth motion on the walk's skeleton: root p(t) = p0 + t v (+ wobble · sin),
    joint j's rotation q_j(0) · exp(t ω_j) with ω_j random within 1 rad/s per axis."""
    skel = walk().skeleton
    rng = np.random.default_rng(seed)
    F = int(round(seconds * fps)) + 1
    t = np.arange(F) / fps
    J = skel.num_joints
    w = rng.uniform(-1.0, 1.0, (J, 3))
    q0 = quat.exp(rng.uniform(-0.5, 0.5, (J, 3)))
    rot = quat.mul(np.broadcast_to(q0, (F, J, 4)), quat.exp(t[:, None, None] * w[None]))
    tr = np.broadcast_to(skel.offsets, (F, J, 3)).copy()
    tr[:, 0] = walk().translations[0, 0] + t[:, None] * np.asarray(root_velocity) + wobble * np.sin(
        np.stack([2 * t, 3 * t, 5 * t], axis=1))
    return Motion(skel, tr, rot, Fraction(1, fps))


def same_pose(a, b):
    """Largest difference of translations and of quaternion components (sign-aligned)."""
    dq = np.abs(quat.align(a.rotations, b.rotations) - b.rotations).max()
    return max(float(np.abs(a.translations - b.translations).max()), float(dq))


# -- the quintic decay ---------------------------------------------------------------

def test_quintic_constant_offset_known_values_and_zero_at_T():
    x0 = np.array([[0.3, -0.4, 1.2], [0.0, 0.0, 0.0]])  # a slot with no offset stays 0
    T = 0.25
    t = np.array([0.0, T / 2, T, T + 0.1])
    x = quintic_decay(x0, np.zeros_like(x0), T, t)
    assert x.shape == (4, 2, 3)
    np.testing.assert_allclose(x[0], x0, atol=1e-15)
    # (1 - u)^4 (1 + 4u) at u = 1/2: 3/16
    np.testing.assert_allclose(x[1, 0], 3.0 / 16.0 * x0[0], rtol=1e-12)
    assert np.all(x[2:] == 0.0)  # exactly zero at T and after
    assert np.all(x[:, 1] == 0.0)
    # zero velocity and acceleration at T: x(T - h) is O(h^4)
    h = 1e-3
    near = quintic_decay(x0, np.zeros_like(x0), T, [T - h])[0, 0]
    assert np.linalg.norm(near) / np.linalg.norm(x0[0]) < 20 * (h / T) ** 4
    # the velocity at 0 is zero too (no velocity given): x(h) - x0 is O(h^2)
    first = quintic_decay(x0, np.zeros_like(x0), T, [h])[0, 0]
    assert np.linalg.norm(first - x0[0]) / np.linalg.norm(x0[0]) < 20 * (h / T) ** 2


def test_quintic_keeps_velocity_toward_zero_and_never_overshoots():
    x0 = np.array([[1.0, 0.0, 0.0]])
    T = 1.0
    h = 1e-6
    slow = quintic_decay(x0, np.array([[-2.0, 0.0, 0.0]]), T, [0.0, h])
    assert (slow[1, 0, 0] - slow[0, 0, 0]) / h == pytest.approx(-2.0, rel=1e-4)  # x'(0) = v0
    # Faster than 5 x0 / T toward zero: the time shortens to t1 = -5 x0 / v0 = 0.5 s and
    # the curve is x0 (1 - t/t1)^5, reaching zero there and staying.
    t = np.linspace(0.0, T, 101)
    fast = quintic_decay(x0, np.array([[-10.0, 0.0, 0.0]]), T, t)[:, 0, 0]
    np.testing.assert_allclose(fast, np.clip(1.0 - t / 0.5, 0.0, None) ** 5, atol=1e-14)
    assert fast.min() >= 0.0
    # A velocity away from zero, or across the offset, is dropped (Bollo's clamp).
    still = quintic_decay(x0, np.zeros((1, 3)), T, t)
    away = quintic_decay(x0, np.array([[3.0, 2.0, -1.0]]), T, t)
    np.testing.assert_array_equal(away, still)
    assert np.all(np.diff(still[:, 0, 0]) <= 0.0)


# -- extrapolation and identity joins --------------------------------------------------

def test_frames_at_extrapolates_a_constant_velocity_motion_exactly():
    m = analytic(30)
    ref = analytic(30, seconds=1.0 + 4 / 30)  # the same motion, four frames longer
    t, r = frames_at(m[2:], [-2, -1, 0, m.num_frames - 2, m.num_frames - 1])
    want = ref[[0, 1, 2, m.num_frames, m.num_frames + 1]]
    assert same_pose(m.replace(translations=t, rotations=r), want) < 1e-12


@pytest.mark.parametrize("method", ["crossfade", "inertialize"])
def test_identity_join_returns_the_clip(method):
    """A clip joined to itself at the same frame (--at k:k): every frame is the clip's."""
    m = walk()
    k = m.num_frames // 2
    res = stitch([m, m], trim_start=1, at=[(k, k)], method=method, meters_per_unit=CMU_MPU)
    src = m[1:]
    assert res.motion.num_frames == src.num_frames
    assert res.transitions[0].out_end - res.transitions[0].out_start == 30
    np.testing.assert_allclose(res.motion.world_positions(), src.world_positions(), atol=1e-12)
    assert same_pose(res.motion, src) < 1e-12


@pytest.mark.parametrize("fps", [30, 120])
def test_dead_blend_without_decay_keeps_a_constant_velocity_clip(fps):
    """Extrapolation at A's own velocity is A itself when A's velocity is constant; the
    default half-life (the velocity decaying) then moves away from it."""
    m = analytic(fps)
    i = m.num_frames // 2
    n = int(round(0.25 * fps))
    beta = smootherstep((np.arange(n) + 1.0) / (n + 1.0))
    t, r = dead_blend(m, i, m, i, beta, m.frame_time, half_life=np.inf)
    assert same_pose(m[i:i + n].replace(translations=t, rotations=r), m[i:i + n]) < 1e-12
    t2, r2 = dead_blend(m, i, m, i, beta, m.frame_time)
    assert same_pose(m[i:i + n].replace(translations=t2, rotations=r2), m[i:i + n]) > 1e-3


def test_dead_blend_caps_the_extrapolated_joint_speed():
    """A joint spinning at 20 rad/s is extrapolated at the cap (2 pi rad/s, Unreal's
    default), the others at their own speed (weights 0: the output is A extrapolated)."""
    m = analytic(30)
    w = np.zeros((m.num_frames, m.num_joints + 1, 3))
    w[:, 4, 2] = 20.0 * np.arange(m.num_frames) / 30.0  # joint 3 about its z axis
    spun = m.oplus(w)
    i, n = 15, 7
    t, r = dead_blend(spun, i, spun, i, np.zeros(n), spun.frame_time, half_life=np.inf)
    got = spun[[i - 1] * n].replace(translations=t, rotations=r).ominus(spun[[i - 1] * n])
    times = (np.arange(n) + 1.0) / 30.0
    np.testing.assert_allclose(np.linalg.norm(got[:, 4], axis=-1), 2.0 * np.pi * times, rtol=1e-9)
    own = m[i - 1].ominus(m[i - 2])[0] * 30.0  # the other joints' own velocities (rad/s)
    np.testing.assert_allclose(got[:, 2], times[:, None] * own[2][None], atol=1e-9)


def test_inertialize_constant_offset_decays_to_the_target():
    """A = B ⊕ c at every frame: the window shows B ⊕ c (1-u)^4 (1+4u), u = (p+1)/(n+1)."""
    b = analytic(30, wobble=0.5)
    c = np.random.default_rng(3).uniform(-0.3, 0.3, (b.num_joints + 1, 3))
    a = b.oplus(np.broadcast_to(c, (b.num_frames, b.num_joints + 1, 3)))
    i, n = 10, 7
    t, r = inertialize(a, i, b, i, np.zeros(n), b.frame_time)
    got = b[i:i + n].replace(translations=t, rotations=r).ominus(b[i:i + n])
    u = (np.arange(n) + 1.0) / (n + 1.0)
    want = ((1.0 - u) ** 4 * (1.0 + 4.0 * u))[:, None, None] * c[None]
    np.testing.assert_allclose(got, want, atol=1e-9)


# -- continuity at both ends of the window ----------------------------------------------

def _boundary_jumps(fill, fps, T=0.25):
    """The velocity jump (file units/s) of every joint's world position at the window's
    first and last frame of a join of two smooth, different analytic motions, A's
    offset from B shrinking along its own direction (so Bollo's projection keeps all
    of it). Returns the largest of the two ends."""
    b = analytic(fps, seconds=2.0, wobble=0.5, seed=1)
    F = b.num_frames
    tt = np.arange(F) / fps
    c = np.random.default_rng(4).uniform(-0.2, 0.2, (b.num_joints + 1, 3))
    a = b.oplus((1.0 - 0.3 * tt)[:, None, None] * c[None])
    n = int(round(T * fps)) - 1
    i = F // 2
    beta = smootherstep((np.arange(n) + 1.0) / (n + 1.0))
    t, r = fill(a, i, b, i, beta, b.frame_time)
    # the output timeline: A to i-1, the window, then B from i+n
    tr = np.concatenate([a.translations[:i], t, b.translations[i + n:]])
    rot = np.concatenate([a.rotations[:i], r, b.rotations[i + n:]])
    pos = b.replace(translations=tr, rotations=rot).world_positions()
    vel = np.diff(pos, axis=0) * fps  # row k: frame k -> k+1
    start = np.linalg.norm(vel[i] - vel[i - 1], axis=-1).max()
    end = np.linalg.norm(vel[i + n] - vel[i + n - 1], axis=-1).max()
    return max(start, end), float(np.linalg.norm(vel, axis=-1).max())


@pytest.mark.parametrize("fill", [inertialize, dead_blend], ids=["inertialize", "dead_blend"])
def test_pose_and_velocity_continuous_at_both_ends(fill):
    """A jump in velocity stays as the frame rate rises; a continuous velocity's
    frame-to-frame change is acceleration times the frame time: 8x the rate, 1/8."""
    coarse, speed = _boundary_jumps(fill, 240)
    fine, _ = _boundary_jumps(fill, 1920)
    assert fine < 0.2 * coarse
    assert fine < 0.05 * speed


# -- the stitch with every method --------------------------------------------------------

def _stitched(method):
    key = ("wr", method)
    if key not in _cache:
        if "run" not in _cache:
            _cache["run"] = read_bvh(RUN)
        _cache[key] = stitch([walk(), _cache["run"]], trim_start=1, method=method, meters_per_unit=CMU_MPU)
    return _cache[key]


def cut(res):
    """A stitch's transitions without their measures: where and how it cut."""
    return [replace(t, measures=None) for t in res.transitions]


def test_methods_share_cut_timeline_and_report_shape():
    assert METHODS == ("warp", "crossfade", "inertialize", "dead-blend")
    res = {m: _stitched(m) for m in METHODS}
    ref = res["crossfade"]
    t = ref.transitions[0]
    s, e = t.out_start, t.out_end
    for m, r in res.items():
        assert r.method == m
        # the same cut: the transitions but their own measures, which differ by method
        assert r.segments == ref.segments and cut(r) == cut(ref)
        assert r.motion.num_frames == ref.motion.num_frames
        assert set(r.metrics) == {"output", "crossfade", "inertialize", "dead_blend", "cut"}
        assert set(r.to_dict()) == set(ref.to_dict())
        # outside the window a blend is the (aligned) source frames, the crossfade's
        if m != "warp":
            assert tuple(r.changed_frames) == (s, e)
            out = np.ones(r.motion.num_frames, bool)
            out[s:e] = False
            np.testing.assert_array_equal(r.motion.translations[out], ref.motion.translations[out])
            np.testing.assert_array_equal(r.motion.rotations[out], ref.motion.rotations[out])
            assert same_pose(r.motion[s:e], ref.motion[s:e]) > 1e-3 or m == "crossfade"
            # the report's own entry for the method is the output's figures
            assert r.metrics[m.replace("-", "_")] == r.metrics["output"]
    # the warp's changed frames contain the window, and its comparison entries are the
    # blends' own outputs measured on the warp's changed frames
    lo, hi = res["warp"].changed_frames
    assert lo <= s and e <= hi
    mw = res["warp"].metrics
    measured = mw["output"]["transition_frames_measured"]
    assert measured[0] <= lo - 1 and measured[1] >= hi + 1
    assert mw["inertialize"]["max_constraint_error"] == pytest.approx(
        res["inertialize"].metrics["output"]["max_constraint_error"], rel=1e-9)


def test_cut_sliding_is_measured_on_the_sources_plants():
    """The naive cut's sliding uses the sources' plants (it was 0.0 with no plants):
    outside the window it shares every frame with the crossfade, so over the whole clip
    the two are close; at the cut, a foot planted on both sides jumps."""
    mc = _stitched("crossfade").metrics
    cut, cross = mc["cut"]["foot_sliding_pct_height_per_s"], mc["crossfade"]["foot_sliding_pct_height_per_s"]
    assert cut > 1.0
    assert abs(cut - cross) < 0.25 * cross
    assert mc["cut"]["foot_sliding_transition_pct_height_per_s"] > 0.0


def test_cli_method_choice_is_the_stitch_methods(tmp_path):
    from click.testing import CliRunner

    from mocapfit.cli.main import cli
    from mocapfit.cli.stitch import stitch as command

    choice = next(p for p in command.params if p.name == "method").type.choices
    assert tuple(choice) == METHODS
    out = tmp_path / "o.bvh"
    r = CliRunner().invoke(cli, ["stitch", str(WALK), str(RUN), "--trim-start", "1", "--method", "dead-blend",
                                 "-o", str(out), "--json", "-q"])
    assert r.exit_code == 0, r.output
    assert out.is_file()
    assert '"method": "dead-blend"' in r.stdout


def test_unknown_method_is_one_line():
    from mocapfit.errors import MocapfitError

    with pytest.raises(MocapfitError, match="unknown stitch method 'blend' .use warp, crossfade, inertialize, "
                                            "dead-blend.$"):
        stitch([walk(), walk()], method="blend")
    assert baselines.METHODS == METHODS[1:]
