"""``mocapfit batch``: good and bad jobs, resuming after a kill, byte-identical outputs
for any --jobs, and the Dask backend on a LocalCluster."""

import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import FIXTURES

from mocapfit import __version__
from mocapfit.cli.main import cli
from mocapfit.testing import assert_motion_close

CLIPS = ["cmu_02_01_walk_mb_bartekk.bvh", "cmu_02_03_run_mb.bvh", "eyesjapan_sample_6ch_all_joints.bvh",
         "fairmotion_sinusoidal.bvh", "bartekk_example_wisc_classic.bvh"]
HAVE_USD = importlib.util.find_spec("mocapfit.formats.usd") is not None


def write_plan(folder, jobs, name="plan.json", **extra):
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_text(json.dumps({"jobs": jobs, **extra}))
    return p


def batch(*args):
    r = CliRunner().invoke(cli, ["batch", *[str(a) for a in args]])
    return r.exit_code, r.stdout, r.stderr


def json_lines(out):
    lines = [json.loads(line) for line in out.splitlines() if line.strip()]
    return [x for x in lines if "summary" not in x], next((x for x in lines if "summary" in x), None)


def stray_files(folder):
    """Hidden temporaries (atomic_output's .NAME.XXXX.ext) left behind, if any."""
    return sorted(p.name for p in Path(folder).rglob(".*") if p.is_file())


def bad_inputs(folder):
    folder.mkdir(parents=True, exist_ok=True)
    text = (FIXTURES / "cmu_02_03_run_mb.bvh").read_bytes()
    (folder / "truncated.bvh").write_bytes(text[: len(text) // 2])
    (folder / "garbage.bvh").write_text("this is not a BVH file\n")
    return [folder / "truncated.bvh", folder / "garbage.bvh", folder / "missing.bvh"]


def test_good_and_bad_inputs(tmp_path):
    bad = bad_inputs(tmp_path / "in")
    plan = write_plan(tmp_path, [
        {"type": "convert", "input": [str(FIXTURES / c) for c in CLIPS], "output": "out/{stem}.bvh"},
        {"type": "convert", "input": [str(p) for p in bad], "output": "out/{stem}.bvh"},
        {"type": "convert", "input": str(FIXTURES / "fairmotion_sinusoidal.bvh"), "output": "out/sinus.txt"},
    ])
    code, out, err = batch(plan, "--jobs", "2", "--json")
    assert code == 1
    results, summary = json_lines(out)
    assert [r["index"] for r in results] == list(range(9))  # plan order
    assert summary["summary"]["ok"] == 5 and summary["summary"]["failed"] == 4
    assert summary["mocapfit_version"] == __version__ and summary["options"]["jobs"] == 2
    for c, r in zip(CLIPS, results[:5]):
        assert r["id"] == f"convert:{c}"
        assert r["status"] == "ok" and r["metrics"]["frames"] > 0 and r["seconds"] >= 0
        assert_motion_close(FIXTURES / c, r["outputs"][0], tolerance=1e-5)
    assert [r["status"] for r in results[5:]] == ["failed"] * 4
    errors = dict(zip(("truncated.bvh", "garbage.bvh", "missing.bvh", "fairmotion_sinusoidal.bvh"),
                      (r["error"] for r in results[5:])))
    assert "truncated.bvh:" in errors["truncated.bvh"] and "frame" in errors["truncated.bvh"]
    assert "garbage.bvh:1:" in errors["garbage.bvh"] and "HIERARCHY" in errors["garbage.bvh"]
    assert "missing.bvh" in errors["missing.bvh"]
    assert "sinus.txt" in errors["fairmotion_sinusoidal.bvh"] and "unknown file type" in errors["fairmotion_sinusoidal.bvh"]
    assert all("\n" not in e for e in errors.values())
    # Each failure is also one log line on stderr; no partial or stray files anywhere.
    assert sum(1 for line in err.splitlines() if line.startswith("mocapfit: job ")) == 4
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(CLIPS)
    assert stray_files(tmp_path) == []


def test_dry_run_toml_and_plan_errors(tmp_path):
    (tmp_path / "plan.toml").write_text(
        '[[jobs]]\ntype = "convert"\ninput = "%s/cmu_02_0*.bvh"\noutput = "out/{index}_{stem}.bvh"\n' % FIXTURES)
    code, out, _ = batch(tmp_path / "plan.toml", "--dry-run", "--json")
    results, summary = json_lines(out)
    assert code == 0 and [r["status"] for r in results] == ["planned", "planned"]
    assert [Path(r["outputs"][0]).name for r in results] == ["0_cmu_02_01_walk_mb_bartekk.bvh", "1_cmu_02_03_run_mb.bvh"]
    assert not (tmp_path / "out").exists()
    code, out, _ = batch(tmp_path / "plan.toml")
    assert code == 0 and sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "0_cmu_02_01_walk_mb_bartekk.bvh", "1_cmu_02_03_run_mb.bvh"]
    code, out, _ = batch(tmp_path / "plan.toml", "--dry-run", "--skip-existing")
    assert code == 0 and out.count("skipped") == 2

    f = str(FIXTURES / CLIPS[0])
    for jobs, message in [
        ([{"type": "juggle", "input": f, "output": "x.bvh"}], "unknown job type 'juggle'"),
        ([{"type": "convert", "input": f, "output": "x.bvh", "colour": 1}], "unknown option 'colour'"),
        ([{"type": "convert", "input": f}], 'needs "output"'),
        ([{"type": "convert", "input": f, "output": "{nope}.bvh"}], "bad template"),
        ([{"type": "convert", "input": [f, f], "output": "same.bvh"}], "written by two jobs"),
        ([{"type": "convert", "input": f, "output": "o/{stem}.bvh"},
          {"type": "diff", "input": f, "b": "o/{stem}.bvh"}], "which jobs[0] #0 writes"),
        ([{"type": "diff", "input": f, "b": f, "output": "d.json"}], 'writes no file'),
    ]:
        p = subprocess.run([sys.executable, "-m", "mocapfit", "batch", str(write_plan(tmp_path, jobs, "bad.json"))],
                           capture_output=True, text=True)
        assert p.returncode == 1 and message in p.stderr and f"bad.json: jobs[{len(jobs) - 1}]" in p.stderr, p.stderr
        assert p.stderr.count("\n") == 1


def _determinism_plan(folder, stitch=False):
    jobs = [{"type": "convert", "input": [str(FIXTURES / c) for c in CLIPS], "output": "out/{stem}.bvh"}]
    if stitch:
        # Fitted outputs too: a stitch (motion warp through the hierarchical fit) and its report.
        jobs.append({"type": "stitch", "clips": [[str(FIXTURES / CLIPS[0]), str(FIXTURES / CLIPS[1])]],
                     "output": ["out/{stems}.bvh"] + (["out/{stems}.usda"] if HAVE_USD else []),
                     "report": "out/{stems}.json"})
    if HAVE_USD:
        jobs.append({"type": "convert", "input": [str(FIXTURES / c) for c in CLIPS[:3]],
                     "output": "out/{stem}.usda", "units": "cm"})
        jobs.append({"type": "convert", "input": [str(FIXTURES / c) for c in CLIPS[:2]],
                     "output": "out/{stem}.usdc", "units": "cm"})
    return write_plan(folder, jobs)


def _contents(folder):
    return {p.name: p.read_bytes() for p in sorted((folder / "out").iterdir())}


def test_byte_identical_outputs_for_runs_and_job_counts(tmp_path):
    runs = {}
    for name, j in [("a", "1"), ("b", "2"), ("c", "2")]:
        code, _, _ = batch(_determinism_plan(tmp_path / name, stitch=True), "--jobs", j)
        assert code == 0
        runs[name] = _contents(tmp_path / name)
    report = "cmu_02_01_walk_mb_bartekk_cmu_02_03_run_mb.json"
    assert len(runs["a"]) == len(CLIPS) + (5 if HAVE_USD else 0) + (3 if HAVE_USD else 2)
    motions = {name: {k: v for k, v in r.items() if k != report} for name, r in runs.items()}
    assert motions["a"] == motions["b"] == motions["c"]  # every BVH and USD file, byte for byte
    # The stitch report differs only by its timings and the run's folder in the paths it names.

    def facts(name):
        def strip(x):
            if isinstance(x, dict):
                return {k: strip(v) for k, v in x.items() if not k.endswith("seconds")}
            if isinstance(x, list):
                return [strip(v) for v in x]
            return x.replace(str(tmp_path / name), "RUN") if isinstance(x, str) else x
        return strip(json.loads(runs[name][report]))

    assert facts("a") == facts("b") == facts("c") and facts("a")["frames"] > 300


def test_skip_existing_after_kill_completes_exactly_the_missing_jobs(tmp_path):
    clip = str(FIXTURES / "cmu_131_03_starthopstop_max.bvh")
    n = 40
    plan = write_plan(tmp_path, [{"type": "convert", "input": [clip] * n, "output": "out/hop_{index:02d}.bvh"}])
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mocapfit", "batch", str(plan), "--jobs", "1", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # The event: a job's JSON line is printed once its output is renamed into place, so
    # after the 4th "ok" line 4 whole outputs exist. No polling of the folder, no sleep.
    oks = 0
    for line in proc.stdout:
        oks += json.loads(line)["status"] == "ok"
        if oks == 4:
            break
    else:
        pytest.fail(f"the batch ended before 4 jobs were done: {proc.communicate()[1]}")
    proc.send_signal(signal.SIGTERM)
    stdout, _ = proc.communicate(timeout=30)
    assert proc.returncode != 0
    done = sorted(p.name for p in out.glob("hop_*.bvh"))
    assert 4 <= len(done) < n, "the run was not interrupted part-way"
    assert stray_files(tmp_path) == []  # the killed job's temporary was removed
    reference = (tmp_path / "ref.bvh")
    from mocapfit.cli.convert import run_convert

    run_convert(clip, str(reference))
    ref = reference.read_bytes()
    assert all((out / d).read_bytes() == ref for d in done)  # whole files only

    code, stdout, _ = batch(plan, "--jobs", "2", "--json", "--skip-existing")
    results, summary = json_lines(stdout)
    assert code == 0
    ran = sorted(Path(r["outputs"][0]).name for r in results if r["status"] == "ok")
    skipped = sorted(Path(r["outputs"][0]).name for r in results if r["status"] == "skipped")
    assert skipped == done
    assert ran == sorted(set(f"hop_{k:02d}.bvh" for k in range(n)) - set(done))
    assert summary["summary"]["ok"] == n - len(done) and summary["summary"]["skipped"] == len(done)
    assert all(p.read_bytes() == ref for p in out.glob("hop_*.bvh")) and len(list(out.iterdir())) == n


def test_dask_local_cluster_matches_local_pool(tmp_path):
    distributed = pytest.importorskip("distributed")
    bad = bad_inputs(tmp_path / "in")
    for name in ("local", "dask"):
        plan = _determinism_plan(tmp_path / name, stitch=True)
        data = json.loads(plan.read_text())
        data["jobs"].append({"type": "convert", "input": str(bad[0]), "output": "out/bad_{stem}.bvh"})
        plan.write_text(json.dumps(data))
    code, out_local, _ = batch(tmp_path / "local" / "plan.json", "--jobs", "2", "--json")
    assert code == 1
    # Worker processes behind a TCP scheduler, as on a farm: jobs and results are
    # pickled over the wire, and each job runs in another process than the client.
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, protocol="tcp://",
                                  dashboard_address=":0") as cluster:
        code, out_dask, _ = batch(tmp_path / "dask" / "plan.json", "--scheduler", cluster.scheduler_address,
                                  "--json")
    assert code == 1
    local, _ = json_lines(out_local)
    dask, summary = json_lines(out_dask)
    assert summary["options"]["scheduler"] == cluster.scheduler_address and summary["options"]["jobs"] is None
    assert summary["options"]["scheduler"].startswith("tcp://")
    assert os.getpid() not in {r["pid"] for r in dask if "pid" in r}
    assert [(r["id"], r["status"]) for r in local] == [(r["id"], r["status"]) for r in dask]
    assert [r.get("error") for r in local] == [r.get("error") for r in dask]
    local_files, dask_files = _contents(tmp_path / "local"), _contents(tmp_path / "dask")
    assert sorted(local_files) == sorted(dask_files) and len(dask_files) == len(CLIPS) + (8 if HAVE_USD else 2)
    assert {k: v for k, v in local_files.items() if not k.endswith(".json")} == \
        {k: v for k, v in dask_files.items() if not k.endswith(".json")}
    assert "bad_truncated.bvh" not in dask_files
    assert stray_files(tmp_path) == []


def test_batch_report_file(tmp_path):
    plan = write_plan(tmp_path, [{"type": "convert", "input": str(FIXTURES / CLIPS[3]), "output": "out/{stem}.bvh"}])
    code, _, _ = batch(plan, "--jobs", "1", "--report", tmp_path / "report.json")
    rep = json.loads((tmp_path / "report.json").read_text())
    assert code == 0 and rep["mocapfit_version"] == __version__
    assert rep["options"] == {"jobs": 1, "scheduler": None, "skip_existing": False, "dry_run": False,
                              "tasks_per_worker": None}
    assert rep["jobs"][0]["metrics"] == {"frames": 120, "joints": 4, "fps": 60.0} or \
        rep["jobs"][0]["metrics"]["frames"] == 120
    assert os.path.getsize(tmp_path / "out" / "fairmotion_sinusoidal.bvh") > 0


def test_job_logs_captured_not_spewed_and_options_resolved_from_the_plan(tmp_path):
    # A fit with its constraints file named relative to the plan, and a USD conversion
    # that has to guess units (it says so in its log). Run through a pipe: no progress
    # bar, and stderr holds only the summary; each job's log is in its JSON line.
    from mocapfit.cli.fit import run_fit

    (tmp_path / "cons").mkdir()
    (tmp_path / "cons" / "walk.json").write_bytes((FIXTURES / "fit_walk_constraints.json").read_bytes())
    jobs = [{"type": "fit", "input": str(FIXTURES / CLIPS[0]), "constraints": "cons/walk.json",
             "output": "out/fit_{stem}.bvh", "levels": 5}]
    if HAVE_USD:
        jobs.append({"type": "convert", "input": str(FIXTURES / CLIPS[1]), "output": "out/{stem}.usda"})
    plan = write_plan(tmp_path, jobs)
    p = subprocess.run([sys.executable, "-m", "mocapfit", "batch", str(plan), "--jobs", "2", "--json"],
                       capture_output=True, text=True, cwd="/")
    assert p.returncode == 0, p.stderr
    assert p.stderr.count("\n") == 1 and p.stderr.startswith(f"mocapfit {__version__} batch ") and "\r" not in p.stderr
    results, summary = json_lines(p.stdout)
    assert "all constraints met" in results[0]["log"][-2] and results[0]["log"][-1].startswith("wrote ")
    if HAVE_USD:
        assert any("assuming 1 unit" in line for line in results[1]["log"])
    # The batch's fit is the fit command's: same bytes.
    run_fit(str(FIXTURES / CLIPS[0]), str(tmp_path / "cons" / "walk.json"), outputs=[str(tmp_path / "ref.bvh")],
            levels=5, quiet=True)
    assert (tmp_path / "out" / f"fit_{Path(CLIPS[0]).stem}.bvh").read_bytes() == (tmp_path / "ref.bvh").read_bytes()
    # --verbose: the logs on stderr, each line tagged with its job.
    p = subprocess.run([sys.executable, "-m", "mocapfit", "batch", str(plan), "--jobs", "1", "-v"],
                       capture_output=True, text=True)
    tagged = [line for line in p.stderr.splitlines() if line.startswith("  [0] ")]
    assert p.returncode == 0 and tagged[1:] and tagged[-1].startswith("  [0] wrote ")


def test_diff_jobs_check_outputs_against_references(tmp_path):
    # A regression plan: outputs of a first batch checked against references by a
    # second. A check beyond its tolerance fails its job (one line naming both files
    # and the worst joint) and the batch; the others pass.
    import numpy as np

    from mocapfit import quat
    from mocapfit.formats import load_motion, save_motion

    names = CLIPS[:3]
    code, _, _ = batch(write_plan(tmp_path, [{"type": "convert", "input": [str(FIXTURES / c) for c in names],
                                              "output": "out/{stem}.bvh"}], "make.json"), "--jobs", "2")
    assert code == 0
    m = load_motion(tmp_path / "out" / names[1])
    j = m.skeleton.index("LeftForeArm")
    r = m.rotations.copy()
    r[40:50, j] = quat.mul(r[40:50, j], quat.exp(np.array([0.0, 0.0, 0.4])))
    save_motion(m.replace(rotations=r), tmp_path / "out" / names[1])  # a regression
    plan = write_plan(tmp_path, [{"type": "diff", "input": [str(FIXTURES / c) for c in names],
                                  "b": "out/{name}", "tolerance": "0.01%"}], "check.json")
    code, out, err = batch(plan, "--jobs", "2", "--json")
    results, summary = json_lines(out)
    assert code == 1 and [x["status"] for x in results] == ["ok", "failed", "ok"]
    assert results[0]["metrics"]["max_diff"] < 1e-4 and results[0]["outputs"] == []
    e = results[1]["error"]
    assert e.startswith(f"{FIXTURES / names[1]} vs {tmp_path / 'out' / names[1]}: max difference ")
    assert "at joint LeftHand" in e or "at joint LeftFingerBase" in e or "at joint LThumb" in e \
        or "at joint LeftHandIndex1" in e, e
    assert "first differing frame 40" in e


def test_an_interrupted_local_pool_stops_its_workers(tmp_path):
    # Leaving the result stream early (Ctrl-C, SIGTERM, a closed pipe) stops every worker,
    # busy or idle in the task queue, and returns: no orphans, no wait for ever.
    import multiprocessing as mp

    from mocapfit.cli.batch.jobs import expand_plan, run_local

    clip = str(FIXTURES / "cmu_131_03_starthopstop_max.bvh")
    plan = {"jobs": [{"type": "convert", "input": [clip] * 6, "output": "out/h{index}.usda" if HAVE_USD
                      else "out/h{index}.bvh"}]}
    jobs = expand_plan(plan, str(tmp_path / "plan.json"))
    (tmp_path / "out").mkdir()
    before = set(mp.active_children())
    stream = run_local(jobs, 2)
    first = next(stream)
    assert first["status"] == "ok"
    import threading

    # Not a timing assertion: a guard that turns a hang (the bug this tests) into a failure.
    closer = threading.Thread(target=stream.close)
    closer.start()
    closer.join(120)
    assert not closer.is_alive(), "closing the result stream hung"
    assert not set(mp.active_children()) - before
    assert stray_files(tmp_path) == []
    done = list((tmp_path / "out").iterdir())
    assert 1 <= len(done) <= 6 and all(p.stat().st_size > 0 for p in done)


UNGUARDED_SCRIPT = '''\
from mocapfit.cli.batch.jobs import run_batch

plan = {{"_path": "plan.json",
        "jobs": [{{"type": "convert", "input": {clip!r}, "output": "out/{{stem}}.bvh"}}]}}
{body}
'''


@pytest.mark.parametrize("guarded", [False, True], ids=["unguarded", "guarded"])
def test_run_batch_from_a_script_refuses_or_runs_never_hangs(tmp_path, guarded):
    # docs/batch.md's snippet pasted into a script: forkserver/spawn workers re-import the
    # script, and an unguarded call used to start the batch again in every worker, which
    # died and was replaced for ever (a hang and thousands of tracebacks). Now the call
    # refuses at once with one line; under the guard, it runs.
    call = 'report = run_batch(plan, jobs=2)\nprint(report["summary"]["ok"], "ok")'
    body = 'if __name__ == "__main__":\n' + "".join(f"    {ln}\n" for ln in call.splitlines()) if guarded else call
    script = tmp_path / "script.py"
    script.write_text(UNGUARDED_SCRIPT.format(clip=str(FIXTURES / "fairmotion_sinusoidal.bvh"), body=body))
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    out = tmp_path / "out" / "fairmotion_sinusoidal.bvh"
    if guarded:
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == ["1", "ok"]
        assert_motion_close(FIXTURES / "fairmotion_sinusoidal.bvh", out, tolerance=1e-6)
    else:
        assert r.returncode == 1
        assert r.stdout == ""
        assert r.stderr.count("Traceback") == 1  # one error, no flood from workers
        last = r.stderr.strip().splitlines()[-1]
        assert last.startswith("mocapfit.errors.MocapfitError: run_batch() called at the top level of ")
        assert f"{script}:5" in last and last.endswith('put the call under if __name__ == "__main__":')
        assert not out.exists()
