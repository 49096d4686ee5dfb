import importlib
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import FIXTURES

from mocapfit import __version__
from mocapfit.body import analysis
from mocapfit.formats.bvh import read_bvh

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"


def run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "mocapfit", *map(str, args)], capture_output=True, text=True, **kw)


def test_version_and_help():
    r = run("--version")
    assert r.returncode == 0 and __version__ in r.stdout
    r = run("-h")
    assert r.returncode == 0 and "convert" in r.stdout and "info" in r.stdout


def test_help_and_version_import_neither_numpy_nor_any_command():
    # The menu is static text: printing it must not pay for numpy/scipy (about 1 s cold).
    code = ("import sys; from mocapfit.cli.main import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'scipy') "
            "or m.startswith('mocapfit.cli.') and m not in ('mocapfit.cli.main', 'mocapfit.cli.common')))")
    for args in (["--help"], ["--version"]):
        r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)
        assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "[]", (args, r.stdout, r.stderr)
    from mocapfit.cli.main import COMMANDS, cli

    assert sorted(COMMANDS) == sorted(cli.list_commands(None))
    assert all(importlib.import_module(t.split(":")[0]) for t, _ in COMMANDS.values())


def test_usage_error_exits_2():
    r = run("info", "--no-such-option", WALK)
    assert r.returncode == 2


def test_info_json_reports_layout_and_estimates():
    r = run("info", WALK, "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["frames"] == 344 and d["num_joints"] == 31 and d["num_end_sites"] == 7
    assert d["fps"] == 120.0 and d["frame_time"] == "83333/10000000"
    assert d["up_axis"] == "Y" and d["up_axis_source"] == "estimated"
    assert d["num_channels"] == 96 and d["rotation_orders"] == ["ZYX"]
    m = read_bvh(WALK)
    assert d["body_height"] == pytest.approx(analysis.body_height(m))
    assert d["joints"][1] == {"name": "LHipJoint", "parent": "Hips", "channels": ["Zrotation", "Yrotation", "Xrotation"]}


def test_body_height_and_up_axis_on_known_pose():
    # A 2-joint rest pose standing 10 units up Z: height 10, up Z.
    from mocapfit import Motion, Skeleton

    skel = Skeleton(["root", "head"], [-1, 0], [[0, 0, 0], [0, 0, 10.0]])
    m = Motion.rest(skel, frames=3)
    assert analysis.up_axis_index(m) == 2
    assert analysis.body_height(m) == pytest.approx(10.0)
    assert analysis.guess_meters_per_unit(170.0) == (0.01, "cm")
    assert analysis.guess_meters_per_unit(1.7) == (1.0, "m")


def test_convert_bvh_to_bvh_keeps_values(tmp_path):
    out = tmp_path / "walk.bvh"
    r = run("convert", WALK, out)
    assert r.returncode == 0, r.stderr
    assert r.stdout == ""  # logs go to stderr
    a, b = read_bvh(WALK), read_bvh(out)
    assert np.abs(a.world_positions() - b.world_positions()).max() < 1e-5


def test_missing_extra_names_it(tmp_path):
    # Simulate an install without usd-core: importing pxr fails.
    code = ("import sys; sys.modules['pxr'] = None; from mocapfit.cli.main import main; "
            f"main(['convert', {str(WALK)!r}, {str(tmp_path / 'w.usda')!r}])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 1
    assert "pip install -e '.[usd]' in the mocapfit clone" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "w.usda").exists()


def test_unknown_extension_is_clear_error(tmp_path):
    r = run("convert", WALK, tmp_path / "walk.fbx")
    assert r.returncode == 1 and "unknown file type '.fbx'" in r.stderr


def _assert_interrupted(p, tmp_path, keep=()):
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "mocapfit: interrupted" and "Traceback" not in err
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(keep)  # no output, no temporary


def test_sigterm_while_reading_input_exits_130_with_one_line(tmp_path):
    # The input is a FIFO: opening it for writing returns only once mocapfit has opened
    # it, an event proving the process is past start-up and blocked in the read. No
    # sleep decides when the signal lands.
    import os
    import signal

    fifo = tmp_path / "in.bvh"
    os.mkfifo(fifo)
    p = subprocess.Popen([sys.executable, "-m", "mocapfit", "convert", fifo, tmp_path / "out.bvh"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with open(fifo, "wb") as writer:
        writer.write(WALK.read_bytes()[:2000])  # half a header: the reader waits for more
        writer.flush()
        p.send_signal(signal.SIGTERM)
        _assert_interrupted(p, tmp_path, keep=["in.bvh"])


def test_sigterm_during_a_stitch_exits_130_and_leaves_no_file(tmp_path):
    # A long stitch, cancelled as a build system would once its first fitter level is
    # logged (the event; the remaining levels take most of its time): one line, exit 130,
    # no output and no temporary file beside it.
    import signal

    out = tmp_path / "x.bvh"
    p = subprocess.Popen([sys.executable, "-m", "mocapfit", "stitch", FIXTURES / "cmu_131_01_startwalkstop_max.bvh",
                          FIXTURES / "cmu_131_03_starthopstop_max.bvh", "-o", out, "--report", tmp_path / "r.json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = []
    for line in p.stderr:
        seen.append(line)
        if line.startswith("level 1:"):
            break
    else:
        pytest.fail(f"the stitch never logged its first level: {''.join(seen)}")
    p.send_signal(signal.SIGTERM)
    _assert_interrupted(p, tmp_path)


def test_reports_state_version_and_options(tmp_path):
    r = run("stitch", WALK, FIXTURES / "cmu_02_03_run_mb.bvh", "--trim-start", "1", "-o", tmp_path / "o.bvh",
            "--report", tmp_path / "r.json", "--blend", "0.2")
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["mocapfit_version"] == __version__
    assert rep["options"]["blend"] == 0.2 and rep["options"]["trim_start"] == 1
    assert rep["options"]["inputs"] == [str(WALK), str(FIXTURES / "cmu_02_03_run_mb.bvh")]


def test_fit_report_states_its_own_options(tmp_path):
    r = run("fit", WALK, "-c", FIXTURES / "fit_walk_constraints.json", "-o", tmp_path / "o.bvh",
            "--report", tmp_path / "r.json", "--levels", "4")
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["mocapfit_version"] == __version__
    assert rep["options"]["levels"] == 4 and rep["options"]["input"] == str(WALK)
    assert rep["options"]["constraints"] == str(FIXTURES / "fit_walk_constraints.json")


@pytest.mark.parametrize("args", [
    ["fit", WALK, "-c", FIXTURES / "fit_walk_constraints.json", "-o", "{ok}", "--report", "{bad}"],
    ["stitch", WALK, FIXTURES / "cmu_02_03_run_mb.bvh", "-o", "{ok}", "-o", "{bad}"],
    ["retarget", WALK, "--to", FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh", "-o", "{ok}", "--report", "{bad}"],
    ["convert", WALK, "{ok}", "--thumbnail", "{bad}"],
], ids=["fit", "stitch", "retarget", "convert"])
def test_a_missing_output_folder_fails_before_any_output_is_written(tmp_path, args):
    ok, bad = tmp_path / "out.bvh", tmp_path / "missing" / "x.png"
    bad = bad.with_suffix(".json") if "--report" in args else bad.with_suffix(".usda") if args[0] == "stitch" else bad
    r = run(*[str(a).format(ok=ok, bad=bad) for a in args])
    assert r.returncode == 1
    assert r.stderr.strip() == f"mocapfit: error: {bad.parent}: output folder does not exist"
    assert list(tmp_path.iterdir()) == []


def _fit_args(tmp_path):
    return ["fit", WALK, "-c", FIXTURES / "fit_walk_constraints.json", "-o", tmp_path / "o.bvh"]


def test_quiet_prints_nothing_but_errors(tmp_path):
    loud = run(*_fit_args(tmp_path))
    assert loud.returncode == 0 and "level 1:" in loud.stderr  # levels are logged as they finish
    for args in (["--quiet", *_fit_args(tmp_path)], [*_fit_args(tmp_path), "-q"],
                 ["-q", "convert", WALK, tmp_path / "c.bvh"], ["convert", WALK, tmp_path / "c.bvh", "--quiet"]):
        r = run(*args)
        assert r.returncode == 0 and r.stderr == "" and r.stdout == "", args
    r = run("-q", "info", tmp_path / "missing.bvh")
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "missing.bvh" in r.stderr


def test_convert_json_reports_what_it_wrote(tmp_path):
    r = run("convert", WALK, tmp_path / "w.bvh", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d == {"input": str(WALK), "output": str(tmp_path / "w.bvh"), "frames": 344, "joints": 31,
                 "fps": 120.0, "meters_per_unit": None}


def test_progress_bar_on_a_terminal_only(tmp_path):
    # stderr a pseudo-terminal: the bar is drawn (carriage returns) and cleared; in a
    # pipe (every other test here): log lines only.
    import os
    import pty

    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-m", "mocapfit", *map(str, _fit_args(tmp_path))],
                         stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    p.wait(timeout=120)
    os.close(master)
    tty = b"".join(chunks).decode()
    assert p.returncode == 0
    assert "\rfit [" in tty and "] 1/7" in tty and "level 1:" in tty
    piped = run(*_fit_args(tmp_path)).stderr
    assert "\r" not in piped and "fit [" not in piped and "level 1:" in piped


def test_stitch_output_keeps_the_inputs_frame_time(tmp_path):
    out = tmp_path / "s.bvh"
    r = run("stitch", WALK, FIXTURES / "cmu_02_03_run_mb.bvh", "--trim-start", "1", "-o", out)
    assert r.returncode == 0, r.stderr
    assert "Frame Time: 0.0083333\n" in out.read_text()  # the inputs' ".0083333", not 1/120's 17 digits
    line = next(x for x in r.stderr.splitlines() if x.startswith("transition"))
    rep = json.loads(run("stitch", WALK, FIXTURES / "cmu_02_03_run_mb.bvh", "--trim-start", "1",
                         "-o", out, "--json", "-q").stdout)
    t = rep["transitions"][0]
    assert f"output frames [{t['out_start']}, {t['out_end']})" in line  # the report's numbers, end exclusive


def test_reports_are_strict_json_with_null_for_non_finite_values(tmp_path):
    from mocapfit.cli.common import json_text, strict_json

    assert strict_json({"a": [1.0, float("nan")], "b": {"c": float("inf")}, "d": np.float64(2)}) == \
        {"a": [1.0, None], "b": {"c": None}, "d": 2.0, "non_finite": ["a[1]", "b.c"]}
    assert json_text([float("-inf")]) == "[\n  null\n]"
    # A target too far to reach: its error is huge but the report is still JSON.
    spec = tmp_path / "c.json"
    spec.write_text(json.dumps({"constraints": [{"joint": "LeftHand", "frame": 10, "position": [1e300, 0, 0]}]}))
    r = run("fit", WALK, "-c", spec, "-o", tmp_path / "o.bvh", "--json", "-q")
    if r.returncode == 0:
        d = json.loads(r.stdout, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))
        assert d["constraints"][0]["satisfied"] is False
    else:  # refused as bad input is also a clear answer
        assert r.returncode == 1 and r.stderr.count("\n") == 1 and "c.json" in r.stderr


@pytest.mark.parametrize("units", ["inf", "1e300", "1e-320", "-1", "nan", "0", "furlong"])
def test_units_that_are_no_length_are_a_usage_error(tmp_path, units):
    r = run("convert", WALK, tmp_path / "w.bvh", "--units", units)
    assert r.returncode == 2 and "--units" in r.stderr and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args", [["stitch", WALK, FIXTURES / "cmu_02_03_run_mb.bvh", "--blend", "nan"],
                                  ["stitch", WALK, FIXTURES / "cmu_02_03_run_mb.bvh", "--tolerance", "inf"],
                                  ["fit", WALK, "-c", FIXTURES / "fit_walk_constraints.json", "--tolerance", "nan"]])
def test_non_finite_numbers_are_usage_errors(tmp_path, args):
    r = run(*args, "-o", tmp_path / "o.bvh")
    assert r.returncode == 2 and "is not a finite number" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_resampling_beyond_any_capture_rate_is_one_line(tmp_path):
    r = run("stitch", WALK, FIXTURES / "cmu_02_03_run_mb.bvh", "--fps", "100000", "-o", tmp_path / "o.bvh")
    # Refused by the option's type (cli.common.fps_type), before any clip is read: one line, a usage error.
    assert r.returncode == 2 and r.stderr == \
        "mocapfit: error: Invalid value for '--fps': 100000.0 is not in the range 0.1<=x<=10000.0.\n"
    assert list(tmp_path.iterdir()) == []
