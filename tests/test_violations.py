"""Say when it failed: ``fit``, ``stitch`` and ``retarget`` compare their result with
their own limits (``mocapfit.fitting.violations``): one warning line per violation, ``ok`` and
``violations`` in the report, and ``--strict`` fails the job with nothing written."""

import json
from fractions import Fraction

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import FIXTURES

from mocapfit import quat
from mocapfit.cli.main import cli
from mocapfit.fitting.violations import ACCELERATION_FACTOR, acceleration_violations, peak_joint_acceleration
from mocapfit.formats import load_motion
from mocapfit.motion import Motion
from mocapfit.skeleton import Skeleton

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
# Both feet held over frames 95-105 while the right hand is asked to be three body
# heights (~25 units) away at frame 100: out of reach of the arm, and the feet keep the
# body from flying there.
OUT_OF_REACH = {"constraints": [
    {"joint": "LeftFoot", "frames": [95, 105], "hold": True},
    {"joint": "RightFoot", "frames": [95, 105], "hold": True},
    {"joint": "RightHand", "frame": 100, "position": [100.0, 20.0, 0.0]}]}
# The walk -> run stitch with one fitter level (0.5 s knots) cannot hold its plants to
# 1e-9 units: a tolerance far below what it reaches.
TIGHT_STITCH = [str(WALK), str(RUN), "--trim-start", "1", "--levels", "1", "--tolerance", "1e-9"]


def run(*args):
    r = CliRunner().invoke(cli, [str(a) for a in args])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    return r.exit_code, r.stdout, r.stderr.splitlines()


def warnings(lines):
    return [line for line in lines if line.startswith("warning: ")]


def expected_constraint_runs(rows, tolerance):
    """{(joint, worst frame, [first, end)): worst error} of the rows above the
    tolerance, runs of consecutive frames per joint: computed here, row by row."""
    by_joint = {}
    for r in rows:
        if r["error"] > tolerance:
            by_joint.setdefault(r["joint"], []).append((r["frame"], r["error"]))
    out = {}
    for joint, items in by_joint.items():
        items.sort()
        run_ = [items[0]]
        for item in items[1:] + [None]:
            if item is not None and item[0] == run_[-1][0] + 1:
                run_.append(item)
                continue
            worst = max(run_, key=lambda x: x[1])
            out[(joint, worst[0], (run_[0][0], run_[-1][0] + 1))] = worst[1]
            run_ = [item]
    return out


def of_limit(report, limit):
    return [v for v in report["violations"] if v["limit"] == limit]


def check_reported(report, stderr, tolerance):
    """The report's violations are what its rows say, and each is one warning line."""
    assert report["ok"] is False and report["violations"]
    assert warnings(stderr) == [f"warning: {v['message']}" for v in report["violations"]]
    got = {(v["joint"], v["frame"], tuple(v["frames"])): v["amount"] for v in of_limit(report, "constraint_tolerance")}
    want = expected_constraint_runs(report["constraints"], tolerance)
    assert got.keys() == want.keys()
    assert all(got[k] == pytest.approx(want[k], rel=1e-12) for k in want)
    for v in report["violations"]:
        assert v["message"].startswith(f"{v['joint']} frame {v['frame']}")


def check_refused(folder, code, stderr, report, before):
    """--strict: exit 1, the same warnings, one error line naming the first violation,
    and nothing in the folder but what was there before (no output, no temporary)."""
    v = report["violations"]
    assert code == 1
    assert warnings(stderr) == [f"warning: {x['message']}" for x in v]
    assert stderr[-1] == (f"mocapfit: error: --strict: {len(v)} limits broken (the first: {v[0]['message']}); "
                          "nothing written")
    assert sorted(p.name for p in folder.iterdir()) == before


@pytest.fixture(scope="module")
def out_of_reach(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reach")
    c = folder / "reach.json"
    c.write_text(json.dumps(OUT_OF_REACH))
    code, _, stderr = run("fit", WALK, "-c", c, "-o", folder / "out.bvh", "--report", folder / "out.json")
    return folder, code, stderr, json.loads((folder / "out.json").read_text())


def test_fit_out_of_reach_warns_once_per_violation_and_exits_0(out_of_reach):
    folder, code, stderr, report = out_of_reach
    assert code == 0 and (folder / "out.bvh").exists()
    assert report["satisfied"] is False
    check_reported(report, stderr, report["tolerance"])
    hand = [v for v in of_limit(report, "constraint_tolerance") if v["joint"] == "RightHand"]
    row = next(r for r in report["constraints"] if r["joint"] == "RightHand")
    e, h, tol = row["error"], report["body_height"], report["tolerance"]
    assert e > 2 * h  # out of reach indeed
    assert [v["message"] for v in hand] == [
        f"RightHand frame 100: constraint error {e:.3g} units ({100 * e / h:.3g} % of body height) > tolerance "
        f"{tol:.3g} units ({100 * tol / h:.3g} % of body height)"]
    # The arm yanked towards the target pops: the peak over the changed frames against
    # the source's own peak past its T-pose frame 0, measured here from the files (the
    # output's BVH is rounded to its decimals).
    (v,) = of_limit(report, "peak_acceleration")
    source = load_motion(WALK)
    dt = float(source.frame_time)
    acc = lambda p: np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1) / dt ** 2  # noqa: E731  (F-2, J)
    assert v["source_peak"] == pytest.approx(acc(source.world_positions())[1:].max(), rel=1e-9)
    out = acc(load_motion(folder / "out.bvh").world_positions())
    assert v["peak"] == pytest.approx(out[v["frame"] - 1, source.skeleton.names.index(v["joint"])], rel=1e-3)
    assert v["amount"] == pytest.approx(v["peak"] / v["source_peak"]) and v["amount"] > ACCELERATION_FACTOR
    assert 90 <= v["frame"] <= 110  # at the constrained frames, which the warp changed


def test_fit_out_of_reach_with_strict_writes_nothing(out_of_reach, tmp_path):
    _, _, _, report = out_of_reach
    c = tmp_path / "reach.json"
    c.write_text(json.dumps(OUT_OF_REACH))
    code, stdout, stderr = run("fit", WALK, "-c", c, "-o", tmp_path / "out.bvh",
                               "--report", tmp_path / "out.json", "--json", "--strict")
    check_refused(tmp_path, code, stderr, report, ["reach.json"])
    assert stdout == ""


@pytest.fixture(scope="module")
def tight_stitch(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tight")
    code, _, stderr = run("stitch", *TIGHT_STITCH, "-o", folder / "out.bvh", "--report", folder / "out.json")
    return folder, code, stderr, json.loads((folder / "out.json").read_text())


def test_stitch_below_reach_warns_once_per_violation_and_exits_0(tight_stitch):
    folder, code, stderr, report = tight_stitch
    assert code == 0 and (folder / "out.bvh").exists()
    check_reported(report, stderr, 1e-9)
    assert of_limit(report, "constraint_tolerance")
    # Every held plant whose point leaves its hold (the constraint target of each of its
    # frames: a held foot follows its sources' path) by more than 1e-9 units: measured
    # here on the written file, whose decimals move a held point by well under 1e-4 units.
    pos = load_motion(folder / "out.bvh").world_positions(include_end_sites=True)
    targets = {(c["joint"], c["frame"]): c["target"] for c in report["constraints"]}
    moved = {}
    for c in report["contacts"]:
        if c["kind"] == "held":
            fr = [f for f in range(c["start"], c["end"]) if (c["joint"], f) in targets]
            d = np.linalg.norm(pos[fr, c["point"]] - np.array([targets[(c["joint"], f)] for f in fr]), axis=-1)
            moved[(c["joint"], c["start"])] = d.max()
    plants = {(v["joint"], v["frames"][0]): v for v in of_limit(report, "plant_held")}
    assert plants.keys() == {k for k, d in moved.items() if d > 1e-4}
    for k, v in plants.items():
        assert v["amount"] == pytest.approx(moved[k], abs=1e-4) and v["limit_value"] == 1e-9
        assert v["frames"][0] <= v["frame"] < v["frames"][1]


def test_stitch_below_reach_with_strict_writes_nothing(tight_stitch, tmp_path):
    _, _, _, report = tight_stitch
    code, _, stderr = run("stitch", *TIGHT_STITCH, "-o", tmp_path / "out.bvh", "--report", tmp_path / "out.json",
                          "--thumbnail", tmp_path / "t.png", "--strict")
    check_refused(tmp_path, code, stderr, report, [])


def test_results_within_their_limits_are_ok_and_silent(tmp_path):
    code, out, stderr = run("stitch", WALK, RUN, "--trim-start", "1", "-o", tmp_path / "s.bvh", "--json", "--strict")
    rep = json.loads(out)
    assert code == 0 and rep["ok"] is True and rep["violations"] == [] and warnings(stderr) == []
    assert rep["metrics"]["output"]["acceleration_ratio"] < ACCELERATION_FACTOR  # what the check passed
    code, out, stderr = run("fit", WALK, "-c", FIXTURES / "fit_walk_constraints.json", "-o", tmp_path / "f.bvh",
                            "--json", "--strict")
    rep = json.loads(out)
    assert code == 0 and rep["ok"] is True and rep["violations"] == [] and warnings(stderr) == []
    assert rep["satisfied"] is True
    code, out, stderr = run("retarget", RUN, "--to", FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh",
                            "-o", tmp_path / "r.bvh", "--json", "--strict")
    rep = json.loads(out)
    assert code == 0 and rep["ok"] is True and rep["violations"] == [] and warnings(stderr) == []
    assert rep["constraints"] > 0 and rep["max_constraint_error"] < 1e-6  # the plants held, as checked
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bvh", "r.bvh", "s.bvh"]


def _chain(frames, dt):
    """A three-joint chain (root -> A -> B, bones of 1 unit along x) whose root moves
    along x with a constant acceleration of 2 units/s²: x = t², every joint alike."""
    skel = Skeleton(("root", "A", "B"), np.array([-1, 0, 1]), np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 0]]))
    t = np.arange(frames) * dt
    tr = np.zeros((frames, 3, 3))
    tr[:, 1:] = skel.offsets[1:]
    tr[:, 0, 0] = t ** 2
    return Motion(skel, tr, quat.identity((frames, 3)), Fraction(1, 30))


def test_peak_acceleration_names_the_joint_and_frame_of_a_spike():
    dt = 1 / 30
    source = _chain(40, dt)
    spiked = source.replace(rotations=source.rotations.copy())
    k, theta = 23, np.radians(10.0)
    spiked.rotations[k, 1] = quat.exp(np.array([0.0, 0.0, theta]))  # A turns for one frame: B jumps
    # By hand: B's position at frame k moves by delta = R(theta)(1, 0, 0) - (1, 0, 0), so
    # its acceleration there is (2, 0, 0) - 2 delta / dt² (the root's plus the jump's);
    # A and the root keep 2 units/s².
    delta = np.array([np.cos(theta) - 1.0, np.sin(theta), 0.0])
    peak = np.linalg.norm(np.array([2.0, 0, 0]) - 2 * delta / dt ** 2)
    everywhere = np.ones(40, dtype=bool)
    (v,) = acceleration_violations(spiked, everywhere, 2.0)
    assert (v["limit"], v["joint"], v["frame"]) == ("peak_acceleration", "B", k)
    assert v["amount"] == pytest.approx(peak / 2.0, rel=1e-9) and v["peak"] == pytest.approx(peak, rel=1e-9)
    assert v["message"] == f"B frame {k}: peak acceleration {peak / 2:.3g}x the sources' peak > 1.5x"
    # Measured by blocks of any size, the same peak.
    assert peak_joint_acceleration(spiked, everywhere, block=5) == peak_joint_acceleration(spiked, everywhere)
    # The frames around the spike not counted: nothing above 1.5x (the source's own 2).
    away = everywhere.copy()
    away[k - 1:k + 2] = False
    assert peak_joint_acceleration(spiked, away, block=5)[0] == pytest.approx(2.0, rel=1e-6)
    assert acceleration_violations(spiked, away, 2.0) == []
    # A source peak above the spike's 1/1.5: within the limit.
    assert acceleration_violations(spiked, everywhere, peak / 1.4) == []


def test_a_strict_batch_job_that_breaks_a_limit_fails_the_batch(tight_stitch, tmp_path):
    _, _, _, report = tight_stitch
    job = {"type": "stitch", "clips": [[str(WALK), str(RUN)]], "output": "out/s.bvh", "report": "out/s.json",
           "trim_start": 1, "levels": 1, "tolerance": 1e-9, "strict": True}
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"jobs": [job]}))
    r = CliRunner().invoke(cli, ["batch", str(plan), "--jobs", "1", "--json"])
    assert r.exit_code == 1  # README: 1 for a failed job; docs/batch.md: 1 if any job failed
    (result,) = [json.loads(line) for line in r.stdout.splitlines() if '"summary"' not in line]
    v = report["violations"]
    assert result["status"] == "failed"
    assert result["error"] == f"--strict: {len(v)} limits broken (the first: {v[0]['message']}); nothing written"
    assert warnings(result["log"]) == [f"warning: {x['message']}" for x in v]
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == [plan]  # no output, report or temporary
