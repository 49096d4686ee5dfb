"""``mocapfit stitch`` on real CMU clips: issue 4's "Must show" list.

Cases (all with the first, T-pose calibration frame of each file trimmed, as the CLI's
``--trim-start 1``): CMU subject 02 walk->run and run->walk at 120 fps, subject 131
start-walk-stop <-> start-hop-stop at 120 fps and resampled to 30 fps.

"Away from the transition" means outside the stretch the warp may change: from the first
constrained output frame minus the ramp to the last plus the ramp, the ramp being half
the coarsest knot span (the level-1 ``frames_per_knot`` of the report). The stitch fades
the fitter's displacement out over that ramp (``stitch.confine``), so every other frame
of a source stretch must be the source frame itself: local rotations of all joints
(the root's after the report's ground alignment) within 0.01 degrees. Each case also
checks that such frames exist at both ends (at least 0.25 s of A and of B), so the
assertion is never empty.

Units: CMU BVH files carry none; like the CLI, the test guesses them from the body
height ('cmu', 0.0254/0.45 m per unit) and the constraint tolerance is 1 mm.

Every stitch is computed once per module (about half a second each).
"""

import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES

from mocapfit import quat
from mocapfit.body.analysis import body_height, guess_meters_per_unit, up_axis_index
from mocapfit.body.topology import num_points, point_name
from mocapfit.fitting.metrics import foot_sliding, joint_accelerations
from mocapfit.formats.bvh import read_bvh
from mocapfit.ground.align import GroundTransform
from mocapfit.resample import resample, source_frame_time
from mocapfit.stitch.results import measured
from mocapfit.stitch.stitcher import stitch

WALK02, RUN02 = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh", FIXTURES / "cmu_02_03_run_mb.bvh"
WALK131, HOP131 = FIXTURES / "cmu_131_01_startwalkstop_max.bvh", FIXTURES / "cmu_131_03_starthopstop_max.bvh"

# name: (A, B, fps, stitch options). run->walk: with the default 1.5 s search the best
# match lies 0.37 s into the 1.4 s run clip, leaving no run frames away from the
# transition; a 0.6 s search keeps 1.2 s of the run before it.
CASES = {
    "walk_run": (WALK02, RUN02, None, {}),
    "run_walk": (RUN02, WALK02, None, {"search_seconds": 0.6}),
    "walk_hop_120": (WALK131, HOP131, None, {}),
    "hop_walk_120": (HOP131, WALK131, None, {}),
    "walk_hop_30": (WALK131, HOP131, 30, {}),
    "hop_walk_30": (HOP131, WALK131, 30, {}),
}
MAX_DEG = 0.01
PAPER_FINAL_PCT = 0.74  # Table 1's largest final-level error (% of body height)

_clips = {}
_results = {}


def clip(path):
    if path not in _clips:
        _clips[path] = read_bvh(path)
    return _clips[path]


def units_of(path):
    """Metres per unit as the CLI guesses them (body height of the trimmed clip)."""
    mpu, name = guess_meters_per_unit(body_height(clip(path)[1:]))
    assert name == "cmu"
    return mpu


def case(name):
    if name not in _results:
        a, b, fps, kw = CASES[name]
        res = stitch([clip(a), clip(b)], trim_start=1, fps=fps, meters_per_unit=units_of(a), **kw)
        _results[name] = res
    return _results[name]


def at_rate(path, fps):
    """The file at the output rate (the resampler for 30 fps, the file itself otherwise)."""
    m = clip(path)
    return m if fps is None else resample(m, frame_time=Fraction(1, fps))


def alignment(res, k):
    if k == 0:
        return GroundTransform(0.0, np.zeros(3), int(res.motion.up_axis or 1))
    return res.transitions[k - 1].alignment.transform()


def away_range(res):
    """[lo, hi): the output frames the warp may change, from the constraints and level 1."""
    frames = np.array([c["frame"] for c in res.constraints])
    ramp = int(round(res.levels[0]["frames_per_knot"] / 2))
    return max(0, frames.min() - ramp), min(res.motion.num_frames, frames.max() + ramp + 1)


def point_index(skel):
    """{point name: column of world_positions(include_end_sites=True)}."""
    return {point_name(skel, p): p for p in range(num_points(skel))}


def rot_deg(a, b):
    return np.degrees(quat.angle_between(a, b))


ALL = list(CASES)


# -- the output is A's frames, then B's, unchanged away from the transition ---------------
@pytest.mark.parametrize("name", ALL)
def test_sources_unchanged_away_from_transition(name):
    res = case(name)
    a, b, fps, _ = CASES[name]
    lo, hi = away_range(res)
    assert tuple(res.changed_frames) == (lo, hi)
    segs = res.segments
    assert [s.clip for s in segs] == [0, 1]
    assert segs[0].out_start == 0 and segs[-1].out_end == res.motion.num_frames
    t = res.transitions[0]
    assert segs[0].out_end == t.out_start and t.out_end == segs[1].out_start
    minimum = int(round(0.25 * res.motion.fps))
    assert lo - segs[0].out_start >= minimum  # A frames before the warp
    assert segs[1].out_end - hi >= minimum  # B frames after it
    for k, (path, seg) in enumerate(zip((a, b), segs)):
        src = alignment(res, k).apply(at_rate(path, fps)[seg.src_start:seg.src_end])
        out = res.motion[seg.out_start:seg.out_end]
        f = np.arange(seg.out_start, seg.out_end)
        keep = (f < lo) | (f >= hi)
        assert keep.sum() >= minimum
        assert rot_deg(out.rotations[keep], src.rotations[keep]).max() <= MAX_DEG
        assert np.abs(out.translations[keep, 0] - src.translations[keep, 0]).max() <= 1e-6 * res.body_height
        # and inside the warp's stretch the output does differ (the fit did something)
        assert rot_deg(out.rotations[~keep], src.rotations[~keep]).max() > MAX_DEG


# -- every plant constraint holds ------------------------------------------------------
@pytest.mark.parametrize("name", ALL)
def test_plant_constraints_within_1mm(name):
    res = case(name)
    mpu = units_of(CASES[name][0])
    assert len(res.constraints) > 50
    assert any(c.kind == "held" for c in res.contacts)
    pos = res.motion.world_positions(include_end_sites=True)
    names = [c["joint"] for c in res.constraints]
    point = point_index(res.motion.skeleton)
    err = np.array([np.linalg.norm(pos[c["frame"], point[c["joint"]]] - c["target"]) for c in res.constraints])
    assert np.allclose(err, [c["error"] for c in res.constraints], atol=1e-9)
    assert err.max() * mpu <= 0.001, f"{names[int(err.argmax())]} frame {res.constraints[int(err.argmax())]['frame']}"
    # the crossfade misses them: the warp's work is real
    assert res.metrics["crossfade"]["max_constraint_error"] * mpu > 0.01


# -- no pop: peak joint acceleration at the transition --------------------------------
def _peak(motion, lo, hi, frame_time):
    acc = joint_accelerations(motion.world_positions()[:, :motion.num_joints], frame_time)
    rows = np.arange(max(lo, 1), min(hi, motion.num_frames - 1)) - 1
    return acc[rows].max()


def _naive_cut(res, name):
    """A (aligned: identity) up to the blend start, then aligned B from its first
    blended frame, no blend; and the frame of the cut."""
    a, b, fps, _ = CASES[name]
    s0, t = res.segments[0], res.transitions[0]
    A = at_rate(a, fps)[s0.src_start:s0.src_end]
    B = alignment(res, 1).apply(at_rate(b, fps)[t.b_frame:])
    return A.replace(translations=np.concatenate([A.translations, B.translations]),
                     rotations=np.concatenate([A.rotations, B.rotations]), euler_hint=None), A.num_frames


@pytest.mark.parametrize("name", ALL)
def test_transition_acceleration_no_pop_and_naive_cut_pops(name):
    res = case(name)
    a, b, fps, _ = CASES[name]
    src = [at_rate(p, fps)[1 if fps is None else res.clips[k].first_file_frame_at_output_rate:]
           for k, p in enumerate((a, b))]
    # The stitch's own timeline: exact 1/120 s for files that say .0083333 (the output
    # file keeps saying .0083333, as its inputs did).
    ft = source_frame_time(res.motion)
    source_peak = max(_peak(m, 0, m.num_frames, ft) for m in src)
    assert res.metrics["output"]["peak_acceleration_sources"] == pytest.approx(source_peak, rel=1e-9)
    margin = max(2, int(round(0.1 * res.motion.fps)))
    t = res.transitions[0]
    # Every frame the stitch changed (the warp's reach, one frame either side for the
    # central difference) and the blend window widened by 0.1 s: a pop the warp makes
    # away from the window counts too.
    lo, hi = res.changed_frames
    out_peak = _peak(res.motion, min(t.out_start - margin, lo - 1), max(t.out_end + margin, hi + 1), ft)
    assert out_peak / source_peak == pytest.approx(res.metrics["output"]["acceleration_ratio"], rel=1e-9)
    assert out_peak <= 1.5 * source_peak
    # the whole output too: the warp's fade-out adds no pop either
    assert _peak(res.motion, 0, res.motion.num_frames, ft) <= 1.5 * source_peak
    cut, at = _naive_cut(res, name)
    cut_peak = _peak(cut, at - 1 - margin, at + margin, ft)
    assert res.metrics["cut"]["cut_frames"] == [at]
    assert cut_peak / source_peak == pytest.approx(res.metrics["cut"]["acceleration_ratio"], rel=1e-9)
    assert cut_peak > 1.5 * source_peak  # the check fails on a naive cut ...
    assert cut_peak > 2.0 * out_peak  # ... by far


def transition_measures(res):
    """Each transition's measures computed here from the output alone, as the library
    split them before the stitch gave them (forward kinematics of the whole output again,
    the output's frame time as written): per part of the output (split at the midpoints
    between transitions) the peak joint acceleration over the blend widened by 0.1 s and
    the changed frames of its part, and its constraints' largest error. Returns
    [(peak, constraints, max error)]."""
    F, J = res.motion.num_frames, res.motion.num_joints
    ft = float(res.motion.frame_time)
    acc = joint_accelerations(res.motion.world_positions()[:, :J], res.motion.frame_time)
    margin = max(2, int(round(0.1 / ft)))
    ts = res.transitions
    mids = [0] + [(a.out_end + b.out_start) // 2 for a, b in zip(ts, ts[1:])] + [F]
    lo, hi = res.changed_frames
    out = []
    for k, t in enumerate(ts):
        frames = set(range(max(0, t.out_start - margin), min(F, t.out_end + margin)))
        frames |= set(range(max(mids[k], lo - 1, 0), min(mids[k + 1], hi + 1, F))) if hi > lo else set()
        rows = [f - 1 for f in frames if 1 <= f <= F - 2]
        errs = [c["error"] for c in res.constraints if mids[k] <= c["frame"] < mids[k + 1]]
        out.append((float(acc[rows].max()), len(errs), max(errs, default=0.0)))
    return out


def test_transitions_carry_their_own_measures():
    """The stitch measures each transition once: the same bits as computing them from the
    output afterwards, and the report carries them."""
    for name in ("walk_run", "walk_hop_30"):
        res = case(name)
        src = res.metrics["output"]["peak_acceleration_sources"]
        for t, (peak, n, err) in zip(res.transitions, transition_measures(res)):
            m = t.measures
            assert (m.peak_acceleration, m.constraints, m.max_constraint_error) == (peak, n, err)
            assert m.peak_acceleration_sources == src and m.acceleration_ratio == peak / src
            assert m.max_constraint_error_pct_height == 100.0 * err / res.body_height
            assert m.tolerance == res.tolerance and m.plants_held and err <= res.tolerance
            assert n == len(res.constraints)  # one junction: every constraint is in its part
            assert t.to_dict()["measures"]["peak_acceleration"] == peak


def test_a_cut_transition_measures_the_frames_the_metrics_do():
    """A cut (no blend frames) is measured by its own measures over the frames the
    output's metrics measure it over (``report.widened_windows``: the cut's frame widened
    by 0.1 s either side, both frames around the cut inside): a crossfade, which changes
    nothing but the window, at 30 fps, so the metrics and the measures share one frame
    time and one transition owns the whole output."""
    res = stitch([clip(WALK02), clip(RUN02)], trim_start=1, fps=30, blend_seconds=0, method="crossfade",
                 meters_per_unit=units_of(WALK02))
    (t,) = res.transitions
    assert t.blend_frames == 0 and t.out_start == t.out_end and tuple(res.changed_frames) == (0, 0)
    out = res.metrics["output"]
    margin = max(2, int(round(0.1 * 30)))
    assert out["transition_frames_measured"] == [t.out_start - margin, t.out_start + 1 + margin]
    assert t.measures.peak_acceleration == out["peak_acceleration_transition"]
    # Its last frame, after the cut's: an acceleration there alone is the transition's.
    F, J = res.motion.num_frames, res.motion.num_joints
    for f, peak in ((t.out_start + margin, 1.0), (t.out_start + margin + 1, 0.0), (t.out_start - margin - 1, 0.0)):
        acc = np.zeros((F - 2, J))
        acc[f - 1, 0] = 1.0  # row r is frame r+1
        (m,) = [x.measures for x in measured(res, acc, res.tolerance or 1.0)]
        assert m.peak_acceleration == peak, f


# -- planted feet in the transition ----------------------------------------------------
def source_paths(res, name):
    """Per clip: its aligned source's world positions (with End Sites) at the output
    rate and its segment row, to read a source's own path at any output frame."""
    a, b, fps, _ = CASES[name]
    out = []
    for k, path in enumerate((a, b)):
        pos = alignment(res, k).apply_points(at_rate(path, fps).world_positions(include_end_sites=True))
        out.append((pos, res.segments[k]))
    return out


def extent(p, up=1):
    """How far a point's path ``(T, 3)`` gets along the floor from where it started (file
    units; a toe lifting as the foot rolls is no slide; CMU files are Y-up)."""
    return float(np.linalg.norm(np.delete(p - p[:1], up, axis=-1), axis=-1).max())


def plant_drifts(res, name, motion):
    """Per held plant of the report: how far its point moves in ``motion`` over the plant,
    minus the most it moves in either aligned source over the same output frames
    (each source read at its own frames: output frame t is source frame
    t - out_start + src_start of that clip's segment), in body heights."""
    sources = source_paths(res, name)
    pos = motion.world_positions(include_end_sites=True)
    out = []
    for c in res.contacts:
        if c.kind != "held":
            continue
        t = np.arange(c.start, c.end)
        own = max(extent(p[np.clip(t - seg.out_start + seg.src_start, 0, len(p) - 1), c.point])
                  for p, seg in sources)
        out.append((extent(pos[t, c.point]) - own) / res.body_height)
    return np.array(out)


@pytest.mark.parametrize("name", ALL)
def test_held_plants_move_no_more_than_their_sources(name):
    """A held foot follows its sources' own path (still where they are still, creeping
    where they creep) with the junction's mismatch taken out: over every held plant it
    moves along the floor at most 0.5 % of body height more than the sources do (what
    is left is the part of the A-to-B mismatch that is no rigid turn and shift: A's and
    B's feet rolling differently, blended), and never more than the crossfade's planted
    feet slide by the mismatch (2-5x less where that is over 1 %)."""
    res = case(name)
    drift = plant_drifts(res, name, res.motion)
    assert len(drift) and drift.max() <= 0.005, drift.max()
    cross = plant_drifts(res, name, res.crossfade)
    assert drift.max() <= cross.max() + 1e-9
    if cross.max() > 0.01:
        assert drift.max() <= 0.5 * cross.max()


# -- the fitter's levels --------------------------------------------------------------
@pytest.mark.parametrize("name", ALL)
def test_levels_reach_one_frame_per_knot_final_error_paper_level(name):
    """The default levels go down to one frame per knot at any frame rate (5 at 30 fps, 7
    at 120 fps), stopping early once every constraint holds."""
    res = case(name)
    lv = res.levels
    assert 1 <= len(lv) <= 1 + int(np.log2(lv[0]["frames_per_knot"]))
    assert lv[-1]["frames_per_knot"] >= 1.0
    assert lv[-1]["max_error_pct_height"] <= PAPER_FINAL_PCT
    spac = [x["frames_per_knot"] for x in lv]
    assert all(b == a / 2 for a, b in zip(spac, spac[1:]))


# -- the CLI ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    from click.testing import CliRunner

    from mocapfit.cli.main import cli

    d = tmp_path_factory.mktemp("stitch")
    out, rep = d / "wr.bvh", d / "wr.json"
    r = CliRunner().invoke(cli, ["stitch", str(WALK02), str(RUN02), "--trim-start", "1", "-o", str(out),
                                  "--report", str(rep)])
    return r, out, rep


def test_cli_writes_bvh_and_report(cli_run):
    r, out, rep = cli_run
    assert r.exit_code == 0, r.output
    data = json.loads(rep.read_text())
    for key in ("segments", "transitions", "constraints", "levels", "metrics"):
        assert key in data
    assert all(set(s) >= {"clip", "src_start", "src_end", "out_start", "out_end"} for s in data["segments"])
    assert all(set(t) >= {"from_clip", "to_clip", "out_start", "out_end"} for t in data["transitions"])
    assert all(set(c) >= {"joint", "frame", "target", "achieved", "error"} for c in data["constraints"])
    for k in ("output", "crossfade"):
        m = data["metrics"][k]
        assert set(m) >= {"foot_sliding_pct_height_per_s", "acceleration_ratio", "max_constraint_error"}
    assert data["units"]["meters_per_unit"] == pytest.approx(0.0254 / 0.45)
    assert "guessed 'cmu'" in data["units"]["assumed"]
    # the written file: as many frames as the report says, and it holds the plants to 1 mm
    m = read_bvh(out)
    assert m.num_frames == data["frames"] == data["segments"][-1]["out_end"]
    pos = m.world_positions(include_end_sites=True)
    pts = point_index(m.skeleton)
    err = max(np.linalg.norm(pos[c["frame"], pts[c["joint"]]] - c["target"]) for c in data["constraints"])
    assert err * data["units"]["meters_per_unit"] <= 0.001
    # same as the API's result
    res = case("walk_run")
    assert data["segments"] == [s.to_dict() for s in res.segments]
    assert data["transitions"] == [t.to_dict() for t in res.transitions]
    assert data["contacts"] == [c.to_dict() for c in res.contacts] and data["clips"][1]["clip"] == res.clips[1].clip
    assert np.abs(m.world_positions() - res.motion.world_positions()).max() <= 1e-4 * res.body_height


@pytest.mark.parametrize("bad", ["missing", "truncated", "other_skeleton", "bad_at"])
def test_cli_bad_input_one_line_exit_1_no_output(tmp_path, bad):
    from click.testing import CliRunner

    from mocapfit.cli.main import cli

    a, b = str(WALK02), str(RUN02)
    extra = []
    if bad == "missing":
        b = str(tmp_path / "nope.bvh")
    elif bad == "truncated":
        text = RUN02.read_text().splitlines()
        cut = tmp_path / "truncated.bvh"
        cut.write_text("\n".join(text[:40]) + "\n")
        b = str(cut)
    elif bad == "other_skeleton":
        b = str(FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh")
    else:
        extra = ["--at", "100000:3"]
    out, rep = tmp_path / "o.bvh", tmp_path / "o.json"
    r = CliRunner().invoke(cli, ["stitch", a, b, "--trim-start", "1", "-o", str(out), "--report", str(rep), *extra])
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("mocapfit: error:")]
    assert len(errors) == 1, r.stderr
    if bad != "bad_at":
        assert Path(b).name in errors[0]
    assert not out.exists() and not rep.exists()


# -- a foot is merged or released as a whole at a junction ---------------------------
def test_junction_plants_decide_per_foot():
    """A foot (ankle, toe) at a junction: A's ankle plant ends before the dominance
    switch, B's ankle plant begins after it 3 units away; the toe is planted through the
    switch with A's and B's spots 0.5 apart. Per point the toe would merge (0.5 < 1) and
    the ankles stay apart, holding A's ankle and B's toe spot in the same frames; per
    foot the disagreement releases the toe too, for 0.1 s (``gap`` frames) around the
    switch. When the ankles agree, the foot merges and the ankle's gap is filled."""
    from mocapfit.fitting.blend import smootherstep
    from mocapfit.ground.plants import merge_junction_plants

    F, n, s, gap = 20, 8, 8, 3
    beta = smootherstep((np.arange(n) + 1.0) / (n + 1.0))
    c = s + int(np.argmax(beta >= 0.5))  # first B-dominant frame: 12
    assert c == 12
    mask = np.zeros((F, 2), dtype=bool)
    mask[2:10, 0] = True   # A's ankle plant
    mask[13:20, 0] = True  # B's ankle plant
    mask[4:20, 1] = True   # the toe, through the switch
    for b_ankle, merged in ((3.0, False), (0.5, True)):
        src = np.zeros((F, 2, 3))
        src[:, 1, 0] = 2.0
        src[c:, 0, 0] = b_ankle
        src[c:, 1, 0] = 2.5
        per_point = merge_junction_plants(mask, src, [(s, s + n)], [beta], gap, 1.0)
        per_foot = merge_junction_plants(mask, src, [(s, s + n)], [beta], gap, 1.0, group=[0, 0])
        if not merged:
            assert (per_point == mask).all()  # the per-point rule keeps the toe through
            # per foot: the toe is released at frames 10..13, so A's plants (ankle, toe)
            # end at 10 and B's begin at 13 (ankle) and 14 (toe)
            assert (per_foot[:, 0] == mask[:, 0]).all()
            assert not per_foot[10:14, 1].any()
            assert per_foot[4:10, 1].all() and per_foot[14:20, 1].all()
        else:
            assert per_foot[2:20, 0].all()  # A's and B's ankle plants became one
            assert (per_foot[:, 1] == mask[:, 1]).all()


def test_hop_to_step_junction_holds_within_1mm():
    """bench/paper_table.py's hop->step row at 30 fps: subject 131's hop phase (131_03,
    frames 23..255 at 30 fps after the T-pose frame) into its standing phase (131_01,
    frames 202..247). A's left ankle is planted up to the window while B's left toe is
    planted through it, the foot turned by about 70 degrees between the clips: held per
    point, A's ankle spot and B's toe spot met in the same frames and the rigid foot
    missed them by 28 mm. Decided per foot, every constraint holds within 1 mm and the
    transition slides less than the crossfade."""
    ft = Fraction(1, 30)
    hop = resample(clip(HOP131), frame_time=ft)[1:][23:256]
    stand = resample(clip(WALK131), frame_time=ft)[1:][202:248]
    mpu, name = guess_meters_per_unit(body_height(hop))
    assert name == "cmu"
    res = stitch([hop, stand], meters_per_unit=mpu)
    pos = res.motion.world_positions(include_end_sites=True)
    point = point_index(res.motion.skeleton)
    err = np.array([np.linalg.norm(pos[c["frame"], point[c["joint"]]] - c["target"]) for c in res.constraints])
    assert len(err) > 50
    assert err.max() * mpu <= 0.001, res.constraints[int(err.argmax())]
    # the left foot's plants around the junction: A's end before B's begin
    t = res.transitions[0]
    left = [k for k in res.contacts if k.kind == "held" and k.joint.startswith("Left")]
    before = [k for k in left if k.start < t.out_start]
    after = [k for k in left if k.end > t.out_end]
    assert before and after
    assert max(k.end for k in before) <= min(k.start for k in after)
    # sliding over the blend window, on the held plants' frames
    feet = sorted({k.point for k in res.contacts})
    col = {p: i for i, p in enumerate(feet)}
    mask = np.zeros((res.motion.num_frames, len(feet)), dtype=bool)
    for k in res.contacts:
        mask[k.start:k.end, col[k.point]] = True
    frames = np.arange(t.out_start, t.out_end)
    out = foot_sliding(pos[:, feet], mask, source_frame_time(res.motion), res.body_height, frames)
    cross = foot_sliding(res.crossfade.world_positions(include_end_sites=True)[:, feet], mask,
                         source_frame_time(res.motion), res.body_height, frames)
    assert out == pytest.approx(res.metrics["output"]["foot_sliding_transition_pct_height_per_s"], abs=1e-6)
    assert cross > 2.0
    assert out <= 0.5 * cross


def test_poor_pose_match_blends_longer_and_says_so():
    """The 02 walk into the run played backwards: no pose of B is near A's (rms 25 % of
    body height with the default 0.25 s window at 30 fps), so the blend is twice as long
    and the transition says why; the longer crossfade pops far less than the short one."""
    walk = resample(clip(WALK02), frame_time=Fraction(1, 30))
    back = resample(clip(RUN02), frame_time=Fraction(1, 30))[1:][::-1]
    kw = dict(trim_start=1, method="crossfade", meters_per_unit=units_of(WALK02))
    short = stitch([walk, back], poor_match=10.0, **kw)  # never poor: the plain 8-frame blend
    long = stitch([walk, back], **kw)
    t0, t1 = short.transitions[0], long.transitions[0]
    assert t0.blend_frames == 8 and t0.note is None
    assert t1.match_rms_pct_height > 25.0
    assert (t1.a_frame, t1.b_frame) == (t0.a_frame, t0.b_frame)  # the same best pair ...
    assert t1.blend_frames == 16 and "poor pose match" in t1.note  # ... blended over 16 frames
    assert long.metrics["output"]["acceleration_ratio"] < 0.5 * short.metrics["output"]["acceleration_ratio"]


@pytest.mark.parametrize("z_up", [False, True])
def test_another_body_on_the_same_hierarchy_is_retargeted_first(z_up):
    """Clip 1 captured on another subject (the same joints, thighs and shins 10 % shorter):
    it is carried onto clip 0's skeleton before the stitch (said in the report), so the
    plants hold within the 1 mm tolerance on clip 0's bones -- in Z-up metres too (the
    retarget keeps clip 0's up axis)."""
    run = resample(clip(RUN02), frame_time=Fraction(1, 30))
    walk = resample(clip(WALK02), frame_time=Fraction(1, 30))
    sk = walk.skeleton
    off = sk.offsets.copy()
    for n in ("LeftLeg", "LeftFoot", "RightLeg", "RightFoot"):
        off[sk.index(n)] *= 0.9
    t = walk.translations.copy()
    t[:, 1:] = off[1:]
    short = walk.replace(skeleton=sk.replace(offsets=off), translations=t)
    mpu = units_of(RUN02)
    if z_up:
        from relayout import z_up_metres

        run, short, mpu = z_up_metres(run, mpu), z_up_metres(short, mpu), 1.0
    res = stitch([run, short], trim_start=1, meters_per_unit=mpu)
    assert up_axis_index(res.motion) == (2 if z_up else 1)
    assert "retargeted onto clip 0's skeleton" in res.clips[1].retargeted
    assert res.clips[0].retargeted is None
    assert np.allclose(res.motion.skeleton.offsets, run.skeleton.offsets)
    assert res.metrics["output"]["max_constraint_error"] * mpu <= 1e-3
    assert res.metrics["output"]["acceleration_ratio"] <= 1.5


def test_smootherstep_is_a_c2_ramp():
    """``blend.smootherstep``: 0 and 1 at the ends (clipped beyond), 1/2 at the middle,
    symmetric, and zero first and second differences at both ends (to the step's order)."""
    from mocapfit.fitting.blend import smootherstep

    assert smootherstep(np.array([-1.0, 0.0, 0.5, 1.0, 2.0])).tolist() == [0.0, 0.0, 0.5, 1.0, 1.0]
    x = np.linspace(0, 1, 101)
    assert np.allclose(smootherstep(x) + smootherstep(1 - x), 1.0, atol=1e-15)
    h = 1e-4
    for end in (0.0, 1.0):
        d1 = (smootherstep(end + h) - smootherstep(end - h)) / (2 * h)
        d2 = (smootherstep(end + h) - 2 * smootherstep(end) + smootherstep(end - h)) / h ** 2
        assert abs(d1) < 1e-5 and abs(d2) < 1e-2


def test_report_and_plants_need_neither_the_fitter_nor_the_stitch():
    """report.py and plants.py sit below the jobs: importing them loads no fitter,
    retarget or stitch (the jobs import them, never the other way round)."""
    import subprocess
    import sys

    code = ("import sys, mocapfit.retarget.report, mocapfit.ground.plants, mocapfit.fitting.blend; "
            "print(sorted(m for m in ('mocapfit.fitting.fitter', 'mocapfit.retarget.retargeter', 'mocapfit.stitch.stitcher') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_stitch_options_record_gives_the_keyword_stitch_and_refuses_bad_options():
    from mocapfit.errors import MocapfitError
    from mocapfit.stitch.options import METHODS, StitchOptions

    a = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")[1:120]
    b = read_bvh(FIXTURES / "cmu_02_03_run_mb.bvh")[1:100]
    opts = StitchOptions(blend_seconds=0.2, method="crossfade", compare=False)
    by_record, by_keywords = stitch([a, b], opts), stitch([a, b], blend_seconds=0.2, method="crossfade", compare=False)
    assert np.array_equal(by_record.motion.rotations, by_keywords.motion.rotations)
    assert by_record.transitions == by_keywords.transitions
    # keywords override the record's fields; the record itself does not change
    assert stitch([a, b], opts, method="inertialize").method == "inertialize" and opts.method == "crossfade"
    assert METHODS == ("warp", "crossfade", "inertialize", "dead-blend") and StitchOptions().merge_fraction == 0.08
    for bad, message in (({"method": "blend"}, "unknown stitch method 'blend'"),
                         ({"blend_seconds": -1.0}, "blend_seconds must be a finite number >= 0"),
                         ({"search_seconds": 0.0}, "search_seconds must be a finite number > 0"),
                         ({"max_levels": 0}, "max_levels must be a whole number >= 1"),
                         ({"trim_start": [1, -2]}, "trim_start must be whole numbers >= 0"),
                         ({"blend": 0.2}, "unknown stitch option: blend")):
        with pytest.raises(MocapfitError, match=message):
            StitchOptions.of(**bad)
    assert StitchOptions(at=[(1, 2)]).at == ((1, 2),)


def test_a_motion_measured_without_its_accelerations_peaks_where_the_whole_clip_does():
    """``motion_metrics`` of a blend computes accelerations at the measured frames alone:
    the same peak, bit for bit, as from the whole clip's ``joint_accelerations``."""
    from mocapfit.retarget.report import Measure, motion_metrics

    walk = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")[1:]
    pos = walk.world_positions(include_end_sites=True)
    feet = [num_points(walk.skeleton) - 1]
    mask = np.zeros((walk.num_frames, 1), dtype=bool)
    for changed in (None, (40, 130), (0, walk.num_frames)):
        m = Measure(feet, [(100, 130), (0, 3)], 1.0, 30.0, walk.frame_time, changed=changed)
        whole = joint_accelerations(pos[:, :walk.num_joints], walk.frame_time)
        given = motion_metrics(walk, mask, m, positions=pos, accelerations=whole)
        alone = motion_metrics(walk, mask, m, positions=pos)
        assert alone["peak_acceleration_transition"] == given["peak_acceleration_transition"] > 0
