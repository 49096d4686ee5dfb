"""The hierarchical fitting loop on real clips, its regression golden, the CLI.

Regenerate the golden after an intended change with
``MOCAPFIT_REGEN=1 python3 -m pytest -q tests/test_fitter.py -k golden`` and say why in
the commit message.
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest
import relayout
from click.testing import CliRunner
from conftest import CORPUS, need_corpus

from mocapfit.body import topology
from mocapfit.body.analysis import body_height
from mocapfit.errors import InputError, MocapfitError
from mocapfit.fitting import bspline, metrics
from mocapfit.fitting import constraints as C
from mocapfit.fitting.fitter import MEASURE_FRAMES, FitOptions, default_tolerance, fit
from mocapfit.fitting.warp import FrameEdits, WarpLevel
from mocapfit.formats import load_motion

FIX = Path(__file__).resolve().parents[1] / "fixtures"
WALK = FIX / "cmu_02_01_walk_mb_bartekk.bvh"
JUMPS = CORPUS / "bvh" / "cmu_01_01_jumps_mb_fairmotion.bvh"
GOLDEN_REPORT = FIX / "fit_walk_report.json"
GOLDEN_MOTION = FIX / "fit_walk_expected.bvh"
SPEC = FIX / "fit_walk_constraints.json"


@pytest.fixture(scope="module")
def walk():
    return load_motion(WALK)


@pytest.fixture(scope="module")
def walk_fit(walk):
    spec = json.loads(SPEC.read_text())
    cons = C.from_spec(walk, spec, SPEC)
    return cons, fit(walk, cons)


def _scenario(motion, foot_frames, hand_frame):
    """Hold a foot (ankle and toe) over a stance and move a hand by 6 % of the height."""
    h = body_height(motion)
    offset = (0.06 * h * np.array([0.8, 0.6, 0.0])).tolist()
    spec = {"constraints": [
        {"joint": "LeftFoot", "frames": foot_frames, "hold": True},
        {"joint": "LeftToeBase", "frames": foot_frames, "hold": True},
        {"joint": "RightHand", "frame": hand_frame, "offset": offset},
    ]}
    return C.from_spec(motion, spec)


def _check_must_show(motion, cons, result):
    tol = default_tolerance(motion)
    assert tol == pytest.approx(0.0005 * body_height(motion))
    levels = result.levels
    # At most the levels that reach one frame per knot (5 at 30 fps, 7 at 120 fps).
    assert 1 <= len(levels) <= 1 + int(np.log2(levels[0]["frames_per_knot"]))
    # Every constraint holds within the default tolerance ...
    assert result.satisfied
    assert max(c["error"] for c in result.constraints) <= tol
    # ... the max error falls level by level ...
    errs = [result.initial["max_error"]] + [lv["max_error"] for lv in levels]
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    # ... frames more than three coarsest knot spans from every constraint are unchanged ...
    h0 = levels[0]["frames_per_knot"]
    frames = np.array(sorted({c.frame for c in cons}))
    dist = np.min(np.abs(np.arange(motion.num_frames)[:, None] - frames[None]), axis=1)
    far = dist > 3 * h0
    assert far.sum() > 50
    p0 = motion.world_positions(True)
    p1 = result.motion.world_positions(True)
    assert np.abs(p1[far] - p0[far]).max() < 1e-6
    assert np.abs(result.motion.rotations[far] - motion.rotations[far]).max() < 1e-6
    # ... and no pops: peak joint acceleration at most 1.2x the source's (frame 0 of a
    # CMU clip is the T-pose calibration frame, so frames 2.. only).
    inner = range(2, motion.num_frames - 1)
    a0 = metrics.peak_acceleration(p0, motion.frame_time, inner)
    a1 = metrics.peak_acceleration(p1, motion.frame_time, inner)
    assert a1 <= 1.2 * a0
    # Near the edit, too: the changed frames' peak stays below the clip's source peak.
    changed = np.flatnonzero(~far)
    assert metrics.peak_acceleration(p1, motion.frame_time, changed[changed >= 2]) <= 1.2 * a0
    assert np.isfinite(result.motion.rotations).all()


def test_walk_hold_and_hand_edit_meets_every_requirement(walk, walk_fit):
    cons, result = walk_fit
    _check_must_show(walk, cons, result)
    # The hold really is stricter than the capture: the source foot slid.
    src = walk.world_positions(True)[20:61, walk.skeleton.index("LeftFoot")]
    assert np.linalg.norm(src - src[0], axis=-1).max() > 0.1
    out = result.motion.world_positions(True)[20:61, walk.skeleton.index("LeftFoot")]
    assert np.linalg.norm(out - src[0], axis=-1).max() <= result.tolerance
    assert result.levels[0]["frames_per_knot"] == 64.0  # about 0.5 s at 120 fps


def test_long_jumps_clip_meets_every_requirement():
    need_corpus()
    m = load_motion(JUMPS)
    assert m.num_frames > 2000
    cons = _scenario(m, [300, 380], 340)
    result = fit(m, cons)
    _check_must_show(m, cons, result)


def test_report_json_shape(walk, walk_fit):
    cons, result = walk_fit
    d = json.loads(json.dumps(result.to_dict()))
    assert set(d) >= {"levels", "constraints", "body_height", "units"}
    for lv in d["levels"]:
        assert set(lv) >= {"level", "frames_per_knot", "samples", "max_error", "mean_error",
                           "max_error_pct_height", "seconds"}
    assert len(d["constraints"]) == len(cons) == 41 + 41 + 1
    c = d["constraints"][-1]
    assert c["joint"] == "RightHand" and c["frame"] == 40
    assert np.linalg.norm(np.subtract(c["target"], c["achieved"])) == pytest.approx(c["error"], abs=1e-12)
    assert d["units"] is None
    assert d["body_height"] == pytest.approx(body_height(walk))


def test_regression_golden(walk, walk_fit):
    cons, result = walk_fit
    if os.environ.get("MOCAPFIT_REGEN"):
        from mocapfit.cli.common import emit_json
        from mocapfit.formats import save_motion

        d = result.to_dict()
        for lv in d["levels"]:
            lv["seconds"] = 0.0  # timings are not part of the golden
        d["seconds"] = 0.0
        emit_json(d, GOLDEN_REPORT)
        save_motion(result.motion, GOLDEN_MOTION)
    golden = json.loads(GOLDEN_REPORT.read_text())
    assert len(golden["levels"]) == len(result.levels)
    for g, lv in zip(golden["levels"], result.levels):
        assert lv["frames_per_knot"] == g["frames_per_knot"]
        assert lv["samples"] == g["samples"]
        assert lv["max_error"] == pytest.approx(g["max_error"], rel=1e-3, abs=1e-6)
        assert lv["mean_error"] == pytest.approx(g["mean_error"], rel=1e-3, abs=1e-6)
    for g, c in zip(golden["constraints"], result.constraints):
        assert (g["joint"], g["frame"]) == (c["joint"], c["frame"])
        assert np.allclose(g["achieved"], c["achieved"], atol=1e-5)
        assert c["error"] == pytest.approx(g["error"], abs=1e-5)
    expected = load_motion(GOLDEN_MOTION)
    # BVH stores angles to a few decimals: compare world positions to 1e-3 units.
    diff = np.abs(expected.world_positions(True) - result.motion.world_positions(True)).max()
    assert diff < 1e-3


def test_no_constraints_and_already_met_constraints_change_nothing(walk):
    r = fit(walk, [])
    assert r.levels == [] and r.motion is walk
    pts = walk.world_positions(True)
    met = [C.Constraint(4, f, pts[f, 4]) for f in range(30, 40)]
    r = fit(walk, met)
    assert r.levels == [] and r.satisfied
    assert np.array_equal(r.motion.rotations, walk.rotations)


def test_unreachable_constraint_reports_its_residual_without_nan(walk):
    pts = walk.world_positions(True)
    lf, rf, rh = (walk.skeleton.index(n) for n in ("LeftFoot", "RightFoot", "RightHand"))
    cons = [C.Constraint(rh, 100, pts[100, rh] + [60.0, 0.0, 0.0])]
    cons += [C.Constraint(lf, 100, pts[100, lf]), C.Constraint(rf, 100, pts[100, rf])]
    r = fit(walk, cons, max_levels=3)
    assert np.isfinite(r.motion.rotations).all() and np.isfinite(r.motion.translations).all()
    assert not r.satisfied
    hand = r.constraints[0]
    assert 10 < hand["error"] < 60 and not hand["satisfied"]
    assert len(r.levels) == 3


def test_explicit_tolerance_units_and_spacing(walk):
    pts = walk.world_positions(True)
    rh = walk.skeleton.index("RightHand")
    cons = [C.Constraint(rh, 150, pts[150, rh] + [0.0, 1.0, 0.0])]
    r = fit(walk, cons, meters_per_unit=0.0254 / 0.45, coarsest_frames_per_knot=32)
    assert r.units == "0.0564444 m"
    assert r.tolerance == pytest.approx(0.001 / (0.0254 / 0.45))
    assert r.levels[0]["frames_per_knot"] == 32.0
    # One isolated sample is interpolated exactly by the first level.
    assert r.levels[0]["max_error"] < 1e-9 and len(r.levels) == 1
    r2 = fit(walk, cons, tolerance=0.5, max_levels=2)
    assert r2.tolerance == 0.5 and r2.satisfied


def test_fit_options_record_gives_the_keyword_fit_and_refuses_bad_settings(walk):
    """``fit(m, cons, FitOptions(...))`` is the keyword call, field for field (keywords
    override a record's fields), and bad settings are refused in one place, before work."""
    pts = walk.world_positions(True)
    rh = walk.skeleton.index("RightHand")
    cons = [C.Constraint(rh, f, pts[f, rh] + [0.0, 1.0, 0.0]) for f in (150, 151)]
    by_keywords = fit(walk, cons, max_levels=2, coarsest_frames_per_knot=32, tolerance=0.01)
    by_record = fit(walk, cons, FitOptions(max_levels=2, coarsest_frames_per_knot=32, tolerance=0.01))
    overridden = fit(walk, cons, FitOptions(max_levels=5, coarsest_frames_per_knot=32), max_levels=2, tolerance=0.01)
    for r in (by_record, overridden):
        assert np.array_equal(r.motion.rotations, by_keywords.motion.rotations)
        assert np.array_equal(r.motion.translations, by_keywords.motion.translations)
        assert [c["error"] for c in r.constraints] == [c["error"] for c in by_keywords.constraints]
    assert len(by_keywords.levels) <= 2 and by_keywords.levels[0]["frames_per_knot"] == 32.0
    assert FitOptions(**FitOptions(max_levels=3).to_dict()) == FitOptions(max_levels=3)
    for bad, words in [(dict(method="cubic"), "unknown fit method 'cubic'"),
                       (dict(tolerance=-1.0), "tolerance must be positive, got -1.0"),
                       (dict(max_levels=0), "max_levels must be at least 1, got 0"),
                       (dict(pop_window_seconds=0.0), "pop_window_seconds must be positive, got 0.0")]:
        with pytest.raises(MocapfitError, match=words):
            FitOptions(**bad)
    with pytest.raises(TypeError):
        fit(walk, cons, max_level=2)  # a misspelt setting is no silent default


def test_joint_weights_keep_a_joint_still(walk):
    pts = walk.world_positions(True)
    head = walk.skeleton.index("Head")
    cons = [C.Constraint(head, 150, pts[150, head] + [0.0, -0.5, 0.5])]
    r = fit(walk, cons, joint_weights={"Spine": np.inf, "root_translation": 1.0})
    sp = walk.skeleton.index("Spine")
    assert np.abs(r.motion.rotations[:, sp] - walk.rotations[:, sp]).max() < 1e-12
    assert r.satisfied


def test_spec_errors_name_the_entry(walk):
    bad = [
        ({"constraints": [{"joint": "Nope", "frame": 1, "hold": True}]}, "constraints[0].joint"),
        ({"constraints": [{"joint": "Head", "frame": 1, "hold": True},
                          {"joint": "Head", "frame": 999, "hold": True}]}, "constraints[1].frame"),
        ({"constraints": [{"joint": "Head", "frames": [5, 2], "hold": True}]}, "constraints[0].frames"),
        ({"constraints": [{"joint": "Head", "frame": 3, "offset": [1, 2]}]}, "constraints[0].offset"),
        ({"constraints": [{"joint": "Head", "frame": 3, "position": [1, 2, 3], "orientation": [0, 0, 0]}]},
         "constraints[0].orientation"),
        ({"constraints": [{"joint": "Head_End", "frame": 3, "orientation": [0, 0, 0, 1]}]}, "constraints[0].orientation"),
        ({"constraints": [{"joint": "Head", "frame": 3, "weight": -1, "hold": True}]}, "constraints[0].weight"),
        ({"constraints": [{"joint": "Head", "frame": 3, "hold": True, "offset": [0, 0, 0]}]}, "constraints[0]"),
        ({"constraints": [{"joint": "Head", "frame": 3, "hodl": True}]}, "constraints[0]"),
        ({"constraints": [{"joint": "Head", "frame": 3}]}, "constraints[0]"),
        ({"nope": []}, "c.json"),
    ]
    for spec, where in bad:
        with pytest.raises(InputError) as e:
            C.from_spec(walk, spec, "c.json")
        assert str(e.value).startswith("c.json") and where in str(e.value), str(e.value)


def test_spec_forms(walk):
    pts = walk.world_positions(True)
    _, wq = walk.fk()
    spec = {"constraints": [
        {"joint": "LeftFoot", "frames": [90, 92], "hold": True},
        {"joint": "RightHand", "frame": 200, "offset": [1.5, 0, 0]},
        {"joint": "Head", "frame": 50, "position": [0.0, 17.2, 3.1], "weight": 2.0},
        {"joint": "Head_End", "frames": [7, 8], "offset": [0, 1, 0]},
        {"joint": "LeftHand", "frame": 9, "orientation": "hold"},
    ]}
    cs = C.from_spec(walk, spec)
    assert [c.frame for c in cs] == [90, 91, 92, 200, 50, 7, 8, 9]
    assert all(np.array_equal(c.position, pts[90, 4]) for c in cs[:3])
    assert np.allclose(cs[3].position, pts[200, walk.skeleton.index("RightHand")] + [1.5, 0, 0])
    assert cs[4].weight == 2.0 and np.array_equal(cs[4].position, [0.0, 17.2, 3.1])
    he = topology.point_index(walk.skeleton, "Head_End")
    assert he == walk.num_joints + 2 and topology.point_name(walk.skeleton, he) == "Head_End"
    assert np.allclose(cs[6].position, pts[8, he] + [0, 1, 0])
    assert cs[7].position is None and np.allclose(cs[7].orientation, wq[9, walk.skeleton.index("LeftHand")])
    with pytest.raises(MocapfitError, match="Nope"):
        topology.point_index(walk.skeleton, "Nope")
    # to_spec reads back to the same constraints.
    back = C.from_spec(walk, C.to_spec(walk.skeleton, cs))
    for a, b in zip(cs, back):
        assert a.point == b.point and a.frame == b.frame and a.weight == b.weight
        assert (a.position is None and b.position is None) or np.allclose(a.position, b.position)


def test_cli_fit_writes_motion_and_report(tmp_path):
    from mocapfit.cli.main import cli

    out = tmp_path / "out.bvh"
    rep = tmp_path / "r.json"
    res = CliRunner().invoke(cli, ["fit", str(WALK), "--constraints", str(SPEC), "-o", str(out),
                                   "--report", str(rep), "--levels", "5"])
    assert res.exit_code == 0, res.output
    d = json.loads(rep.read_text())
    assert d["satisfied"] and len(d["levels"]) <= 5
    assert "level 1: 64 frames/knot" in res.stderr
    m = load_motion(out)
    lf = m.skeleton.index("LeftFoot")
    p = m.world_positions(True)[20:61, lf]
    assert np.linalg.norm(p - p[0], axis=-1).max() < 2 * d["tolerance"] + 1e-3  # BVH rounding
    bad = tmp_path / "bad.json"
    bad.write_text('{"constraints": [{"joint": "Nope", "frame": 1, "hold": true}]}')
    res = CliRunner().invoke(cli, ["fit", str(WALK), "-c", str(bad), "-o", str(tmp_path / "x.bvh")])
    assert res.exit_code == 1 and "constraints[0].joint" in res.stderr and "\n" == res.stderr[-1]
    assert not (tmp_path / "x.bvh").exists()
    bad.write_text('{"constraints": [')
    res = CliRunner().invoke(cli, ["fit", str(WALK), "-c", str(bad), "-o", str(tmp_path / "x.bvh")])
    assert res.exit_code == 1 and "invalid JSON" in res.stderr


def test_last_pass_refuses_a_pop_and_meets_a_smooth_stretch(walk):
    # One level only, so the spline leaves a residual for the last per-frame pass.
    h = body_height(walk)
    p0 = walk.world_positions(True)
    a0 = metrics.peak_acceleration(p0, walk.frame_time, range(2, walk.num_frames - 1))
    rh = walk.skeleton.index("RightHand")
    # A frame asked 3 % of the height away while its neighbours stay put: setting it
    # exactly would jerk the hand out and back within two frames, so it keeps the
    # spline's pose.
    # Judged within 0.1 s: this clip's peak (at the T-pose frame) would excuse anything.
    lone = [C.Constraint(rh, 150, p0[150, rh] + [0.03 * h, 0.0, 0.0]),
            C.Constraint(rh, 148, p0[148, rh]), C.Constraint(rh, 152, p0[152, rh])]
    r = fit(walk, lone, max_levels=1, pop_window_seconds=0.1)
    lv = r.levels[-1]
    assert lv.get("exact_pass_frames", 0) == 0
    assert r.max_error > r.tolerance  # left unmet rather than popped
    p1 = r.motion.world_positions(True)
    assert metrics.peak_acceleration(p1, walk.frame_time, range(2, walk.num_frames - 1)) <= a0 * (1 + 1e-9)
    # The same offset eased in and out over 40 frames is a smooth path, finer than two
    # levels' knots follow: the last pass sets the frames where it makes no pop.
    ease = np.sin(np.pi * (np.arange(130, 171) - 130) / 40.0) ** 2
    run = [C.Constraint(rh, f, p0[f, rh] + [0.03 * h * e, 0.0, 0.0]) for f, e in zip(range(130, 171), ease)]
    r = fit(walk, run, max_levels=2, pop_window_seconds=0.1)
    last = r.levels[-1]
    assert last["exact_pass_frames"] >= 10 and last["max_error"] < last["spline_max_error"]
    met = [c for c in r.constraints if c["satisfied"]]
    assert len(met) >= 10
    p1 = r.motion.world_positions(True)
    assert metrics.peak_acceleration(p1, walk.frame_time, range(2, walk.num_frames - 1)) <= a0 * (1 + 1e-9)


def test_exact_pass_moves_nothing_it_was_not_asked_about(walk):
    """A held left foot whose target dips 0.4 % of the height below the leg's reach at
    every other frame (faster than the finest knot spacing follows, too small to see):
    meeting it by moving the pelvis one frame at a time would shake the free leg and the
    head at 120 fps (the jitter of issue 11). The last pass may move only the constrained
    leg there: the head and the right toe stay exactly where the spline put them (their
    accelerations unchanged), and the frames within reach end far closer than the
    spline left them."""
    h = body_height(walk)
    s = walk.skeleton
    lf, head, rtoe = s.index("LeftFoot"), s.index("Head"), s.index("RightToeBase")
    pos = walk.world_positions(True)
    cons = []
    for f in range(20, 61):
        x = pos[20, lf].copy()
        if f % 2:
            x[1] -= 0.004 * h  # below the straight leg's reach at mid-stance
        cons.append(C.Constraint(lf, f, x))
    # Five levels end at 4 frames per knot at 120 fps: too coarse for a target that
    # alternates frame by frame, which is the exact pass's case.
    spline = fit(walk, cons, max_levels=5, exact_pass=False)
    exact = fit(walk, cons, max_levels=5)
    assert exact.levels[-1]["exact_pass_frames"] >= 35
    p0, p1 = spline.motion.world_positions(True), exact.motion.world_positions(True)
    assert np.abs(p1[:, [head, rtoe]] - p0[:, [head, rtoe]]).max() < 1e-9
    e0 = np.array([c["error"] for c in spline.constraints])
    e1 = np.array([c["error"] for c in exact.constraints])
    assert e0[::2].max() > 0.002 * h  # frames 20, 22, ...: the spline's wiggle misses them ...
    assert e1[::2].max() < 0.25 * e0[::2].max()  # ... the leg alone meets them (nearly)


def test_the_fit_result_warp_reproduces_the_fitted_motion(walk, walk_fit):
    """FitResult.warp is what the fit did: its B-spline levels (each windowed to the
    constrained frames) and, where the exact pass set frames, that pass's per-frame
    edits as the last layer; applied to the source it gives FitResult.motion."""
    _, res = walk_fit
    assert isinstance(res.warp.levels[-1], FrameEdits) == ("exact_pass_frames" in res.levels[-1])
    assert sum(isinstance(lv, WarpLevel) for lv in res.warp.levels) == len(res.levels)
    again = res.warp.apply(walk)
    assert np.abs(again.translations - res.motion.translations).max() < 1e-12
    assert np.abs(again.rotations - res.motion.rotations).max() < 1e-12
    # The frames it may change are the frames it changed.
    changed = np.any(np.abs(res.motion.rotations - walk.rotations) > 0, axis=(1, 2))
    assert not (changed & ~res.warp.changed_frames(walk.num_frames)).any()


@pytest.mark.parametrize("copies, pop_window_seconds", [(1, None), (11, 0.5)])
def test_a_fit_in_place_gives_the_same_result_in_the_source_arrays(walk, walk_fit, copies, pop_window_seconds):
    """``in_place`` reuses the motion's arrays for the result (no copy of a long clip),
    giving bit for bit the result of a fit that copies; that one leaves its source as
    it was. On a clip longer than ``fitter.MEASURE_FRAMES`` with a short pop window the
    exact pass reads only some source rows (the start, and the frames near the
    constraints), which the fit in place keeps before changing the clip."""
    cons, _ = walk_fit
    m = relayout.looped(walk, copies) if copies > 1 else walk
    assert (m.num_frames > MEASURE_FRAMES) == (copies > 1)
    before_t, before_r = m.translations.copy(), m.rotations.copy()
    copied = fit(m, cons, pop_window_seconds=pop_window_seconds)
    assert np.array_equal(m.translations, before_t) and np.array_equal(m.rotations, before_r)
    own = m.replace(translations=before_t.copy(), rotations=before_r.copy())
    inplace = fit(own, cons, pop_window_seconds=pop_window_seconds, in_place=True)
    assert inplace.motion.rotations is own.rotations and inplace.motion.translations is own.translations
    assert np.array_equal(inplace.motion.translations, copied.motion.translations)
    assert np.array_equal(inplace.motion.rotations, copied.motion.rotations)
    assert inplace.levels[-1].get("exact_pass_frames", 0) > 0
    assert [{k: v for k, v in lv.items() if k != "seconds"} for lv in inplace.levels] == \
        [{k: v for k, v in lv.items() if k != "seconds"} for lv in copied.levels]
    assert inplace.constraints == copied.constraints
    # Its warp replayed on the source reproduces it, and each level, which reads only
    # the control rows near its window, finds every nonzero one (as a scan of the whole
    # control array does).
    again = inplace.warp.apply(m)
    assert np.abs(again.rotations - inplace.motion.rotations).max() < 1e-12
    for lv in inplace.warp.levels:
        if isinstance(lv, WarpLevel):
            nonzero = np.flatnonzero(np.any(lv.control.reshape(len(lv.control), -1) != 0, axis=1))
            scan = bspline.support_frames(nonzero, lv.spacing, m.num_frames)
            assert np.array_equal(scan, lv.frames_changed(m.num_frames))
