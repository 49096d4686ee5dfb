"""Forward kinematics once per pose change (issue 25 item 4): the frames a fixture stitch
(CMU 02 walk -> run, ``--trim-start 1``) runs through forward kinematics, counted.

What is counted: every call of ``mocapfit.fk``'s public functions (``world_positions``,
``forward_kinematics``, ``world_rotations``, ``world_transforms``,
``world_points_and_rotations``) adds its number of frames, wherever the call comes from
(a module that imported the function by name included), except calls made by
``mocapfit.fitting.ik``: the IK's inner iterations each change the pose they measure. A
call on some of the joints (``joints=``) adds that share of each frame: its cost is
theirs alone. Each frame's pose (its local translations and rotations, bit for bit) and
the joints computed for it are recorded too, so that work done twice on a pose is seen.

Before this test the stitch ran 6688 such frames (12.9x its 518 input frames); then
2322 (4.5x), with whole poses at every fitter level and the initial motion's aligned
clip-B frames computed again. Now 1540 (2.97x): each clip once (516, its world
rotations from the same pass when the warp will read them), the initial motion's blend
window (30; its other frames are the aligned clips' positions and rotations, moved
rigidly), the plant holds' foot chains (46: the targets by forward kinematics, as
before, so that they do not move with that rounding), the constrained points' chains
at the frames each level changes (190: 536 whole frames' worth of poses, the chains 11
of 31 joints), the exact pass's region (389) and its edited frames (171), the
orientation targets' chains after it (44), the output's frames the confining ramps
changed (62) and the report's blends in the window (90).
Work done twice: the exact pass computes whole the constrained frames whose chains the
levels measured (44 frames' worth), the holds' foot chains where a blend window or
another hold computed them (17), and the rest pose both clips' floors are measured on.
"""

import sys

import numpy as np
import pytest
from conftest import FIXTURES

from mocapfit import fk
from mocapfit.fitting import constraints as C
from mocapfit.fitting.fitter import fit
from mocapfit.formats.bvh import read_bvh
from mocapfit.stitch.stitcher import stitch

PUBLIC = ("world_positions", "forward_kinematics", "world_rotations", "world_transforms",
          "world_points_and_rotations")
# Helpers whose calls are their callers' (the stitcher's one way to a clip's world arrays).
HELPERS = ("_world",)


def _joints_of(name, args, kwargs, num_joints):
    """(J,) bool: the joints one public FK call computes (its ``joints=``, else all)."""
    at = {"world_rotations": 2, "world_transforms": 3, "world_points_and_rotations": 3}.get(name)
    joints = kwargs.get("joints", args[at] if at is not None and len(args) > at else None)
    mask = np.zeros(num_joints, dtype=bool)
    mask[slice(None) if joints is None else np.asarray(joints, dtype=int)] = True
    return mask


def _poses(name, args, kwargs):
    """The frames' poses of one public FK call, as bytes, one per frame (a rotations-only
    call's marked apart: it computes no positions), and the joints it computes (J,) bool."""
    rot = np.asarray(kwargs.get("rotations", args[1] if name == "world_rotations" else args[2]), dtype=float)
    joints = _joints_of(name, args, kwargs, rot.shape[1])
    if name == "world_rotations":
        return [b"R" + r.tobytes() for r in rot], joints
    tr = np.asarray(kwargs.get("translations", args[1]), dtype=float)
    return [t.tobytes() + r.tobytes() for t, r in zip(tr, rot)], joints


@pytest.fixture
def fk_calls(monkeypatch):
    """A list of (calling function, poses, joints computed) filled by every public FK call
    made while the test runs (``mocapfit.fitting.ik``'s calls left out; a Motion method's
    call is its caller's)."""
    calls = []
    for name in PUBLIC:
        orig = getattr(fk, name)

        def counted(*args, _orig=orig, _name=name, **kwargs):
            f = sys._getframe(1)
            while f.f_back is not None and (f.f_globals.get("__name__") in ("mocapfit.motion", "mocapfit.fk")
                                            or f.f_code.co_name in HELPERS):
                f = f.f_back
            caller = f"{f.f_globals.get('__name__', '')}.{f.f_code.co_name}"
            if not caller.startswith("mocapfit.fitting.ik."):
                calls.append((caller, *_poses(_name, args, kwargs)))
            return _orig(*args, **kwargs)

        for mod in [m for k, m in list(sys.modules.items()) if k.startswith("mocapfit")]:
            if getattr(mod, name, None) is orig:
                monkeypatch.setattr(mod, name, counted)
    return calls


def _tally(calls):
    """{caller: frames} and {(first caller's module, repeating caller's module): poses
    computed again} of the recorded calls. A call on some of the joints counts that share
    of each frame (the joints it computes over all of them), and a pose computed again
    counts the share of its joints computed before."""
    by_caller, first, done, again = {}, {}, {}, {}
    for caller, poses, joints in calls:
        share = joints.mean()
        by_caller[caller] = by_caller.get(caller, 0) + len(poses) * share
        for p in poses:
            if p in first:
                pair = (first[p].rsplit(".", 1)[0], caller.rsplit(".", 1)[0])
                repeat = (done[p] & joints).mean()
                if repeat:
                    again[pair] = again.get(pair, 0) + repeat
                done[p] = done[p] | joints
            else:
                first[p], done[p] = caller, joints
    return by_caller, again


def test_the_golden_fit_computes_no_pose_twice(fk_calls):
    """``fit`` of the walk golden (``fixtures/fit_walk_constraints.json``): the source's
    positions once (the body measured on them; the constrained frames and the exact pass
    read them), then only the poses each level and the exact pass change, a level's on
    the constrained points' chains alone (777 frames for a 344-frame clip; 891 with whole
    poses at every level, 1276 with the source twice). The one work done twice: the
    exact pass computes whole the constrained frames whose chains the last level they
    changed at measured."""
    walk = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    cons = C.from_spec(walk, C.read_spec(FIXTURES / "fit_walk_constraints.json"))
    fk_calls.clear()  # the constraints' own source positions are the document's reading
    res = fit(walk, cons)
    assert res.levels and res.levels[-1].get("exact_pass_frames")
    by_caller, again = _tally(fk_calls)
    assert by_caller.get("mocapfit.fitting.fitter._problem") == walk.num_frames  # the source, once
    chains = C.ConstraintSet(cons, walk).joints
    assert 0 < len(chains) < walk.num_joints / 2, chains  # two legs' chains: their share is the levels' cost
    assert set(again) <= {("mocapfit.fitting.fitter", "mocapfit.fitting.exact")}, again
    repeated = again.get(("mocapfit.fitting.fitter", "mocapfit.fitting.exact"), 0.0)
    assert repeated <= len(chains) / walk.num_joints * len({c.frame for c in cons}) + 1e-9, again
    assert sum(by_caller.values()) <= 2.3 * walk.num_frames, by_caller


def test_fixture_stitch_runs_fk_once_per_pose(fk_calls):
    walk = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    run = read_bvh(FIXTURES / "cmu_02_03_run_mb.bvh")
    res = stitch([walk, run], trim_start=1, meters_per_unit=0.0564)
    assert res.levels and res.levels[-1].get("exact_pass_frames")  # the warp ran, its exact pass too
    inputs = walk.num_frames + run.num_frames
    by_caller, again = _tally(fk_calls)
    total = sum(by_caller.values())
    assert by_caller.get("mocapfit.stitch.stitcher._prepared") == inputs - 2  # each clip once (less its T-pose frame)
    window = res.transitions[0].out_end - res.transitions[0].out_start
    assert by_caller.get("mocapfit.stitch.stitcher._assemble") == window  # the initial motion: its blend alone
    assert total <= 3 * inputs, f"{total} FK frames for {inputs} input frames: {by_caller}"
    # Done twice: the constrained frames' chains (the levels' measure, then the exact
    # pass's whole poses), the initial motion's foot chains the holds read where a blend
    # window or another hold computed them (17 frames' worth), and the rest pose both
    # clips' floors are measured on.
    chains = len(_constraint_chains(res)) / walk.num_joints
    levels_then_exact = ("mocapfit.fitting.fitter", "mocapfit.fitting.exact")
    holds = {pair: n for pair, n in again.items() if pair[1] == "mocapfit.stitch.holds"}
    assert set(again) - set(holds) <= {levels_then_exact, ("mocapfit.body.analysis",) * 2}, again
    assert again.get(levels_then_exact, 0.0) <= chains * len({c["frame"] for c in res.constraints}) + 1e-9, again
    assert sum(holds.values()) <= 0.05 * inputs, again
    assert again.get(("mocapfit.body.analysis",) * 2, 0.0) <= 1, again


def _constraint_chains(res):
    """The joints a stitch's plant constraints read: their points' chains up to the root."""
    from mocapfit.body import point_index
    skel = res.motion.skeleton
    cons = [C.Constraint(point_index(skel, c["joint"]), c["frame"], np.zeros(3)) for c in res.constraints]
    return C.ConstraintSet(cons, res.motion).joints


def test_a_long_fit_given_positions_measures_the_source_on_them(fk_calls):
    """A clip over ``fitter.MEASURE_FRAMES`` frames given its positions (as the stitcher
    gives them): the body height on the spread frames and the calibration pose on the
    leading ones are measured on rows of them (before: forward kinematics of 3000 + 3000
    source frames), and the result is the one without them, bit for bit."""
    from mocapfit.body import point_index
    from mocapfit.fitting.fitter import MEASURE_FRAMES

    clip = read_bvh(FIXTURES / "cmu_131_01_startwalkstop_max.bvh")
    long = clip.replace(translations=np.concatenate([clip.translations] * 4),
                        rotations=np.concatenate([clip.rotations] * 4), euler_hint=None)
    assert long.num_frames > MEASURE_FRAMES
    pos = long.world_positions(include_end_sites=True)
    foot = point_index(long.skeleton, "LeftAnkle")
    cons = [C.Constraint(foot, f, pos[3500, foot] + [1.0, 0.0, 0.0]) for f in range(3490, 3510)]
    fk_calls.clear()
    res = fit(long, cons, positions=pos)
    by_caller, _ = _tally(fk_calls)
    assert "mocapfit.fitting.fitter._problem" not in by_caller and not any("carriers" in c for c in by_caller), by_caller
    assert sum(by_caller.values()) < 1000, by_caller  # the constrained stretch's, not the clip's
    ref = fit(long, cons)
    assert np.array_equal(res.motion.translations, ref.motion.translations)
    assert np.array_equal(res.motion.rotations, ref.motion.rotations)
    assert res.body_height == ref.body_height and res.constraints == ref.constraints


def test_the_fit_command_computes_the_source_once(fk_calls, tmp_path):
    """``mocapfit fit`` of the README example: the source's positions once, read by its
    peak acceleration, its calibration pose and the fit (1924 frames in all before, the
    source three times: 344 + 343 + 344; 1237 with whole poses at every fitter level;
    now 1123)."""
    from mocapfit.cli.fit import run_fit

    walk = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    run_fit(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh", FIXTURES / "fit_walk_constraints.json",
            [tmp_path / "out.bvh"], quiet=True)
    by_caller, _ = _tally(fk_calls)
    assert by_caller.get("mocapfit.cli.fit.run_fit") == walk.num_frames  # the source, once
    assert not {"mocapfit.fitting.fitter._problem", "mocapfit.body.carriers.calibration_frames"} & set(by_caller)
    # The one acceleration pass left is the result's (fit_violations).
    assert by_caller.get("mocapfit.fitting.violations.peak_joint_acceleration", 0) <= walk.num_frames, by_caller
    assert sum(by_caller.values()) <= 3.6 * walk.num_frames, by_caller  # 5.6x before
