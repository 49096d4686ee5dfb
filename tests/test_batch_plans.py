"""Hostile batch plans (issue 15, "nothing lost, nothing silently wrong"): a failed job
removes nothing, files are compared by real path, options are checked by the commands'
own click types and parsers, plans are decoded strictly, templates take plain fields
only, and an OS refusal fails one job in one line while the others write theirs."""

import hashlib
import importlib.util
import json
import os
import threading
from pathlib import Path

import pytest
from conftest import FIXTURES
from test_batch import batch, json_lines, stray_files, write_plan

from mocapfit.cli.batch.jobs import API_ONLY, JOB_TYPES, expand_plan, load_plan, run_job
from mocapfit.cli.batch.plan_options import JobKind
from mocapfit.errors import InputError

RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
HAVE_PYVISTA = importlib.util.find_spec("pyvista") is not None


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture
def folder(tmp_path):
    """A plan folder with its own clip, a clip's slice, constraints and an existing
    output-to-be (prev.bvh), as a user's session folder would hold them."""
    (tmp_path / "clip.bvh").write_bytes(RUN.read_bytes())
    text = RUN.read_text()
    head, motion = text.split("MOTION", 1)
    lines = motion.strip().splitlines()  # Frames:, Frame Time:, then one line per frame
    (tmp_path / "short.bvh").write_text(head + "MOTION\nFrames: 20\n" + lines[1] + "\n" + "\n".join(lines[2:22]) + "\n")
    (tmp_path / "prev.bvh").write_bytes(RUN.read_bytes()[:-1] + b" \n")  # not the clip's bytes
    (tmp_path / "c.json").write_bytes((FIXTURES / "fit_walk_constraints.json").read_bytes())
    (tmp_path / "x").mkdir()
    return tmp_path


def hashes(folder):
    return {p.name: digest(p) for p in sorted(folder.iterdir()) if p.is_file()}


def plan_error(folder, jobs, **extra):
    """The one-line error expand_plan raises for ``jobs`` (a plan in ``folder``)."""
    with pytest.raises(InputError) as e:
        expand_plan({"jobs": jobs, **extra}, str(folder / "plan.json"))
    text = str(e.value)
    assert "\n" not in text and text.startswith(f"{folder / 'plan.json'}: "), text
    return text


def cli_plan_error(folder, jobs, **extra):
    """A plan refused before anything runs: exit 1, one line on stderr, no file of the
    folder changed or added."""
    before = {k: v for k, v in hashes(folder).items() if k != "bad.json"}
    code, out, err = batch(write_plan(folder, jobs, "bad.json", **extra), "--jobs", "1")
    assert code == 1 and out == "" and err.count("\n") == 1 and err.startswith("mocapfit: error: "), err
    assert {k: v for k, v in hashes(folder).items() if k != "bad.json"} == before
    assert stray_files(folder) == []
    return err.strip()


# ----------------------------------------------------------------- 1. nothing removed
def test_a_failed_job_leaves_its_inputs_and_existing_files_alone(folder):
    # The issue's plans: an output that is the input by another spelling, and an existing
    # file beside an output of an unknown type. Both exit 1 with the clip and prev.bvh
    # byte for byte as they were (the clean-up after a failed job deleted both).
    fit = {"type": "fit", "input": "clip.bvh", "constraints": "c.json"}
    err = cli_plan_error(folder, [{**fit, "output": ["x/../clip.bvh", "out.xyz"]}])
    assert err == f"mocapfit: error: {folder / 'bad.json'}: jobs[0]: writes its own input '{folder / 'clip.bvh'}': " \
                  "refusing to overwrite it"
    before = hashes(folder)
    code, out, err = batch(write_plan(folder, [{**fit, "output": ["prev.bvh", "out.xyz"]}]), "--jobs", "1", "--json")
    results, _ = json_lines(out)
    assert code == 1 and results[0]["status"] == "failed"
    assert results[0]["error"] == f"{folder / 'out.xyz'}: unknown file type '.xyz', expected one of .bvh, .usd, " \
                                  ".usda, .usdc, .usdz"
    assert {k: v for k, v in hashes(folder).items() if k != "plan.json"} == before
    assert stray_files(folder) == []
    # An output that is a folder is refused as the command line refuses it, before any
    # work (it used to fail at the last rename, and prev.bvh, renamed already, was deleted).
    (folder / "d.bvh").mkdir()
    err = cli_plan_error(folder, [{**fit, "output": ["prev.bvh", "d.bvh"]}])
    assert err.endswith(f"bad.json: jobs[0].output: File '{folder / 'd.bvh'}' is a directory.")


def test_run_job_removes_no_file_that_changed_while_it_failed(folder):
    # run_job used to delete any output whose stat changed during a failed job. Here the
    # convert's input is a FIFO: opening it for writing returns once the job has opened
    # it (the event, no sleep); then another program saves prev.bvh, the job's output,
    # and the job fails on the input's garbage. prev.bvh is that program's file: kept.
    fifo = folder / "in.bvh"
    os.mkfifo(fifo)
    [job] = expand_plan({"jobs": [{"type": "convert", "input": "in.bvh", "output": "prev.bvh"}]},
                        str(folder / "plan.json"))
    result = {}
    release = []

    def work():
        try:
            result.update(run_job(job))
        finally:
            # Should the job never open the FIFO, this reader lets the writer's open
            # below return, so a regression fails the test instead of hanging it.
            release.append(os.open(fifo, os.O_RDONLY | os.O_NONBLOCK))

    t = threading.Thread(target=work)
    t.start()
    saved = b"HIERARCHY saved by another program meanwhile\n"
    with open(fifo, "wb") as writer:
        (folder / "prev.bvh").write_bytes(saved)
        writer.write(b"this is not a BVH file\n")
    t.join()
    os.close(release[0])
    assert result["status"] == "failed" and "HIERARCHY" in result["error"] and "\n" not in result["error"]
    assert (folder / "prev.bvh").read_bytes() == saved
    assert stray_files(folder) == []


# ----------------------------------------------------------------- 2. real paths
def test_same_file_checks_compare_real_paths(folder):
    (folder / "out").mkdir()
    (folder / "out" / "sub").mkdir()
    (folder / "link").symlink_to(folder / "out")
    conv = {"type": "convert", "input": "clip.bvh"}
    for other in ["out/sub/../a.bvh", "link/a.bvh"]:
        e = plan_error(folder, [{**conv, "output": "out/a.bvh"}, {**conv, "input": "short.bvh", "output": other}])
        assert e.endswith(f"jobs[1]: '{folder / other}' is written by two jobs (also jobs[0] #0)"), e
    e = plan_error(folder, [{**conv, "output": "out/a.bvh"}, {"type": "diff", "input": "short.bvh", "b": "link/a.bvh"}])
    assert e.endswith(f"jobs[1]: reads '{folder / 'link/a.bvh'}', which jobs[0] #0 writes: the jobs of a plan run in "
                      "any order, so run the jobs that use outputs in a later plan")
    e = plan_error(folder, [{"type": "fit", "input": "clip.bvh", "constraints": "c.json",
                             "output": ["out/b.bvh", "out/sub/../b.bvh"]}])
    assert e.endswith(f"jobs[0]: '{folder / 'out/sub/../b.bvh'}' is named twice as an output of one job")
    e = plan_error(folder, [{**conv, "output": "link/../clip.bvh"}])
    assert "jobs[0]: writes its own input" in e  # link/.. is the folder that holds out, i.e. the plan's
    # A hard link is the same file too (same inode).
    os.link(folder / "prev.bvh", folder / "out" / "hard.bvh")
    e = plan_error(folder, [{**conv, "output": "prev.bvh"}, {**conv, "input": "short.bvh", "output": "out/hard.bvh"}])
    assert "is written by two jobs (also jobs[0] #0)" in e
    # Different files stay different: both jobs are planned.
    jobs = expand_plan({"jobs": [{**conv, "output": "out/a.bvh"}, {**conv, "input": "short.bvh",
                                                                   "output": "link/sub/a.bvh"}]},
                       str(folder / "plan.json"))
    assert [j["outputs"] for j in jobs] == [[str(folder / "out/a.bvh")], [str(folder / "link/sub/a.bvh")]]


# ----------------------------------------------------------------- 3. the CLI's checks
def _click_message(type_, option, text):
    """What the command's own click parameter (for units: parse_units, as the commands
    use it) says of ``text``: the message expected."""
    import click

    if option == "units":
        from mocapfit.cli.common import parse_units

        with pytest.raises(click.BadParameter) as e:
            parse_units(text)
        return e.value.message
    kind = JobKind(type_, ("plan", None, "jobs[0]"))
    param = kind.cli[option]
    with pytest.raises(click.BadParameter) as e:
        param.type.convert(text, param, kind.ctx)
    return e.value.message


@pytest.mark.parametrize("type_, option, value, message", [
    ("fit", "levels", -3, None),
    ("fit", "levels", 13, None),
    ("fit", "levels", 3.5, None),
    ("fit", "tolerance", 0, None),
    ("fit", "coarsest_frames_per_knot", 0.5, None),
    ("stitch", "method", "blend", None),
    ("stitch", "blend", -1, None),
    ("retarget", "plants", "maybe", None),
    ("render", "camera", "orbit", None),
    ("fit", "levels", True, "expected an integer, got true"),
    ("fit", "levels", [4], "expected an integer, got a list"),
    ("retarget", "levels", None, "null is not a value (leave the key out for the default, 7)"),
    ("fit", "units", "parsecs", "'parsecs' is neither a unit"),
    ("convert", "units", -2, None),
    ("convert", "thumbnail", "t.jpg", "the thumbnail is a PNG; name it .png"),
    ("render", "size", [10, 10], "10x10: each side must be 16 to 8192 pixels"),
    ("render", "size", [640], "expected [WIDTH, HEIGHT] or 'WIDTHxHEIGHT', got a list of 1"),
    ("render", "highlight", "9:3", "'9:3': need 0 <= START < END"),
    ("stitch", "at", [[10, 20], [30, 40]], "give one --at per junction: 1 for 2 clips, got 2"),
    ("stitch", "at", ["10-20"], "'10-20' is not A_FRAME:B_FRAME (two integers) or 'auto'"),
    ("diff", "tolerance", "x%", "'x%' is not a number of file units or a percentage like 0.1%"),
])
def test_options_are_checked_by_the_commands_click_types(folder, type_, option, value, message):
    # "levels": -3 was accepted ("ok", a fit of 0 levels) though --levels is 1 to 12:
    # every value goes through its command's click parameter (and the parsing the
    # command does after it), so the message is click's, at jobs[0].OPTION.
    inputs = {"stitch": {"clips": ["clip.bvh", "short.bvh"]}, "diff": {"input": "clip.bvh", "b": "short.bvh"},
              "retarget": {"input": "clip.bvh", "to": "short.bvh"},
              "fit": {"input": "clip.bvh", "constraints": "c.json"}}
    entry = {"type": type_, **inputs.get(type_, {"input": "clip.bvh"}), option: value}
    if type_ != "diff":  # a check writes nothing
        entry["output"] = "out/o.png" if type_ == "render" else "out/o.bvh"
    if message is None:
        message = _click_message(type_, option, str(value).lower() if isinstance(value, bool) else str(value))
    e = plan_error(folder, [entry])
    assert e.startswith(f"{folder / 'plan.json'}: jobs[0].{option}: ") and message in e, e


def test_defaults_are_checked_for_each_job_they_apply_to(folder):
    # 20 levels is a valid stitch but not a valid fit: named by the default and the job.
    jobs = [{"type": "stitch", "clips": ["clip.bvh", "short.bvh"], "output": "out/s.bvh"},
            {"type": "fit", "input": "clip.bvh", "constraints": "c.json", "output": "out/f.bvh"}]
    e = plan_error(folder, jobs, defaults={"levels": 20})
    assert e.endswith(f"defaults.levels (for jobs[1], fit): {_click_message('fit', 'levels', '20')}"), e
    e = plan_error(folder, jobs, defaults={"level": 3})
    assert e.endswith("defaults.level: not an option of any job type in this plan (fit, stitch)")


def test_good_values_reach_the_run_function_as_the_command_passes_them(folder):
    jobs = expand_plan({"defaults": {"units": "cm"}, "jobs": [
        {"type": "fit", "input": "clip.bvh", "constraints": "c.json", "output": "o.bvh", "levels": "4",
         "tolerance": 1, "coarsest_frames_per_knot": 8},
        {"type": "stitch", "clips": ["clip.bvh", "short.bvh"], "output": "s.bvh", "at": [[10, 2]], "blend": 0,
         "method": "crossfade"},
        {"type": "stitch", "clips": ["clip.bvh", "short.bvh"], "output": "s2.bvh", "at": [None]},
        {"type": "render", "input": "clip.bvh", "output": "r.png", "size": "640x480", "highlight": [3, 9],
         "trajectories": False, "labels": "run"},
        {"type": "diff", "input": "clip.bvh", "b": "short.bvh", "tolerance": 0.05}]}, str(folder / "plan.json"))
    fit, stitch, stitch2, render, diff = (j["kwargs"] for j in jobs)
    assert fit["levels"] == 4 and fit["tolerance"] == 1.0 and fit["coarsest_frames_per_knot"] == 8.0
    assert fit["units"] == "cm" and fit["outputs"] == [str(folder / "o.bvh")]
    assert fit["input"] == str(folder / "clip.bvh")
    assert stitch["at"] == [(10, 2)] and stitch["blend"] == 0.0 and stitch["method"] == "crossfade"
    assert stitch2["at"] == [None]
    assert render["size"] == [640, 480] and render["highlight"] == [3, 9] and render["trajectories"] is False
    assert render["labels"] == ["run"] and render["inputs"] == [str(folder / "clip.bvh")]
    assert diff["tolerance"] == "0.05"  # run_diff parses it, as the command passes its text


def test_every_run_parameter_has_its_command_line_parameter():
    # The plan options are the run functions' parameters; each is checked by a click
    # parameter of its command (CLI_NAMES maps the few named otherwise). A new option
    # without one would go unchecked: it must be mapped, or listed as API-only.
    for type_ in JOB_TYPES:
        kind = JobKind(type_, ("plan", None, "jobs[0]"))
        assert [k for k in kind.params if k not in kind.cli and (type_, k) not in API_ONLY] == [], type_


# ----------------------------------------------------------------- 4. strict decoding
@pytest.mark.parametrize("name, data, message", [
    ("latin1.json", '{"jobs": [{"type": "convert", "input": "café.bvh", "output": "o.bvh"}]}'.encode("latin-1"),
     ":1: not UTF-8 text: byte 0xe9 at offset 43"),
    ("utf16.json", '{"jobs": []}'.encode("utf-16"),
     ":1: not UTF-8 text: byte 0xff at offset 0 (it looks like UTF-16: save the plan as UTF-8)"),
    ("utf16.toml", "jobs = []".encode("utf-16-le"),  # no byte order mark: valid UTF-8, with NULs
     ":1: contains NUL bytes (it looks like UTF-16: save the plan as UTF-8)"),
    ("deep.json", b"[" * 100000, ": nested too deeply to be a plan"),
    ("deep.toml", b"a = " + b"[" * 100000, ": nested too deeply to be a plan"),
    ("twice.json", b'{"jobs": [], "jobs": []}', ": key 'jobs' is given twice in one object"),
    ("nan.json", b'{"jobs": [{"type": "fit", "levels": NaN}]}', ": jobs[0].levels: NaN is not a JSON value"),
])
def test_plan_files_are_decoded_strictly(folder, name, data, message):
    (folder / name).write_bytes(data)
    with pytest.raises(InputError) as e:
        load_plan(folder / name)
    assert str(e.value) == f"{folder / name}{message}"


def test_a_deeply_nested_plan_is_one_line_on_the_command_line(folder):
    (folder / "deep.json").write_bytes(b"[" * 100000)
    code, out, err = batch(folder / "deep.json")
    assert code == 1 and err == f"mocapfit: error: {folder / 'deep.json'}: nested too deeply to be a plan\n"


@pytest.mark.parametrize("plan, field, message", [
    ({"defaults": [1], "jobs": []}, "defaults", 'expected a table of options such as {"units": "cm"}, got a list'),
    ({"jobs": [], "job": []}, "job", "unknown key 'job' (a plan has jobs, defaults)"),
    ({"defaults": {"output": "x.bvh"}, "jobs": []}, "defaults.output", "'output' belongs in each job"),
    ({"jobs": [{"type": ["convert"], "input": "clip.bvh", "output": "o.bvh"}]}, "jobs[0].type",
     'expected a job type such as "convert", got a list'),
    ({"jobs": [{"type": "convert", "input": 5, "output": "o.bvh"}]}, "jobs[0].input",
     "expected a path or a list of paths, got a number"),
    ({"jobs": [{"type": "convert", "input": [], "output": "o.bvh"}]}, "jobs[0].input",
     "expected a path or a list of paths, got an empty list"),
    ({"jobs": [{"type": "convert", "input": ["clip.bvh", {"p": 1}], "output": "o.bvh"}]}, "jobs[0].input[1]",
     "expected a path (a string), got an object"),
    ({"jobs": [{"type": "convert", "input": "clip.bvh", "output": 7}]}, "jobs[0].output",
     "expected a path or a list of paths, got a number"),
    ({"jobs": [{"type": "stitch", "clips": [["clip.bvh", 3]], "output": "s.bvh"}]}, "jobs[0].clips[0][1]",
     "expected a path (a string), got a number"),
    ({"jobs": [{"type": "fit", "input": "clip.bvh", "constraints": 5, "output": "o.bvh"}]}, "jobs[0].constraints",
     "expected a path template (a string), got a number"),
    ({"jobs": [{"type": "fit", "input": "clip.bvh", "constraints": "c.json", "report": ["r.json"],
                "output": "o.bvh"}]}, "jobs[0].report", "expected a path template (a string), got a list"),
    ({"jobs": [{"type": "convert", "input": "clip.bvh", "skeleton": 5, "output": "o.usda"}]}, "jobs[0].skeleton",
     None),  # a number is the text "5": the same as --skeleton 5, accepted
    ({"jobs": [{"type": "convert", "input": "clip.bvh", "output": "o\x00.bvh"}]}, "jobs[0].output",
     "contains a NUL character"),
    ({"jobs": [{"type": "convert", "input": "clip.bvh", "output": "{stem.nope}.bvh"}]}, "jobs[0].output",
     "bad template '{stem.nope}.bvh' (only plain fields: no attribute or index access '{stem.nope}')"),
])
def test_plan_fields_of_the_wrong_kind_are_one_line_naming_the_field(folder, plan, field, message):
    if message is None:
        assert len(expand_plan(plan, str(folder / "plan.json"))) == 1
        return
    e = plan_error(folder, plan["jobs"], **{k: v for k, v in plan.items() if k != "jobs"})
    assert e.startswith(f"{folder / 'plan.json'}: {field}: {message}"), e


def test_a_toml_plan_gets_the_same_checks(folder):
    (folder / "plan.toml").write_text('[[jobs]]\ntype = "fit"\ninput = "clip.bvh"\nconstraints = "c.json"\n'
                                      'output = "o.bvh"\nlevels = -3\n')
    with pytest.raises(InputError) as e:
        expand_plan(load_plan(folder / "plan.toml"), str(folder / "plan.toml"))
    assert str(e.value) == f"{folder / 'plan.toml'}: jobs[0].levels: {_click_message('fit', 'levels', '-3')}"
    (folder / "plan.toml").write_text('[[jobs]]\ntype = "convert"\ninput = 2024-01-01\noutput = "o.bvh"\n')
    with pytest.raises(InputError) as e:
        expand_plan(load_plan(folder / "plan.toml"), str(folder / "plan.toml"))
    assert str(e.value) == f"{folder / 'plan.toml'}: jobs[0].input: expected a path or a list of paths, got a date"


# ----------------------------------------------------------------- 5. templates
@pytest.mark.parametrize("template, why", [
    ("{stem.__class__.__name__}.bvh", "only plain fields: no attribute or index access '{stem.__class__.__name__}'"),
    ("{stem[0]}.bvh", "only plain fields: no attribute or index access '{stem[0]}'"),
    ("{index:>100000000}.bvh", "format spec '>100000000': a width or precision over 255 cannot be part of a file name"),
    ("{index:.100000000f}.bvh", "format spec '.100000000f': a width or precision over 255"),
    ("{index:>" + "9" * 5000 + "}.bvh", "a width or precision over 255 cannot be part of a file name"),
    ("{stem}" * 200000 + "{nope}.bvh", "characters)' (unknown field '{nope}')"),
    ("{index:{stem}}.bvh", "format spec '{stem}' is not a simple one"),
    ("{stem!r}.bvh", "'!r' conversions are not supported"),
    ("{}.bvh", "unknown field '{}'"),
    ("{colour}.bvh", "unknown field '{colour}'"),
    ("stem}.bvh", "Single '}' encountered in format string"),
])
def test_templates_take_plain_documented_fields_only(folder, template, why):
    report = template.replace(".bvh", ".json")
    e = plan_error(folder, [{"type": "fit", "input": "clip.bvh", "constraints": "c.json", "output": "o.bvh",
                             "report": report}])
    shown = report if len(report) <= 120 else report[:120] + "..."  # a huge template is cut short
    assert e.startswith(f"{folder / 'plan.json'}: jobs[0].report: bad template '{shown}"), e
    assert why in e and len(e) < 1000
    e = plan_error(folder, [{"type": "convert", "input": "clip.bvh", "output": ["o.usda", template]}])
    assert e.startswith(f"{folder / 'plan.json'}: jobs[0].output[1]: bad template") and why in e


def test_documented_templates_still_fill_in(folder):
    jobs = expand_plan({"jobs": [
        {"type": "convert", "input": ["clip.bvh", "short.bvh"], "output": "out/{index:03d}_{stem:.4}_{ext}_{type}.bvh"},
        {"type": "stitch", "clips": [["clip.bvh", "short.bvh"]], "output": "{dir}/st/{stems}-{stem1:>6}.bvh"}]},
        str(folder / "plan.json"))
    assert [j["outputs"] for j in jobs] == [[str(folder / "out/000_clip_bvh_convert.bvh")],
                                            [str(folder / "out/001_shor_bvh_convert.bvh")],
                                            [str(folder / "st/clip_short- short.bvh")]]
    e = plan_error(folder, [{"type": "convert", "input": "clip.bvh", "output": "{stem1}.bvh"}])
    assert "jobs[0].output: bad template '{stem1}.bvh' ('stem1')" in e


# ----------------------------------------------------------------- 6. OS errors
def test_os_refusals_fail_their_own_job_in_one_line_and_the_others_run(folder):
    # A name over 255 bytes, a folder name over 255 bytes, a folder under a plain file:
    # each fails its job with the file system's reason (one line); the jobs before and
    # after write their outputs. One such name used to crash the whole run.
    long = "a" * 300
    (folder / "afile").write_text("a file, not a folder\n")
    jobs = [{"type": "convert", "input": "short.bvh", "output": "out/first.bvh"},
            {"type": "convert", "input": "short.bvh", "output": f"out/{long}.bvh"},
            {"type": "convert", "input": "short.bvh", "output": f"out/{long}/x.bvh"},
            {"type": "convert", "input": "short.bvh", "output": "afile/sub/x.bvh"},
            {"type": "diff", "input": "short.bvh", "b": f"{long}.bvh"}]
    if HAVE_PYVISTA:
        jobs.append({"type": "render", "input": "short.bvh", "output": f"out/{long}.png", "frames": 2,
                     "size": [64, 32]})
    jobs.append({"type": "convert", "input": "short.bvh", "output": "out/last.bvh"})
    before = hashes(folder)
    code, out, err = batch(write_plan(folder, jobs), "--jobs", "1", "--json")
    results, summary = json_lines(out)
    assert code == 1 and [r["status"] for r in results] == ["ok"] + ["failed"] * (len(jobs) - 2) + ["ok"]
    errors = [r["error"] for r in results[1:-1]]
    assert errors[0] == f"{folder / 'out' / long}.bvh: file name too long (304 bytes; this folder allows 255)"
    assert errors[1] == f"{folder / 'out' / long}: cannot create the output folder: File name too long"
    assert errors[2] == f"{folder / 'afile' / 'sub'}: cannot create the output folder: Not a directory"
    assert errors[3] == f"{folder / long}.bvh: cannot read file: File name too long"
    if HAVE_PYVISTA:
        assert errors[4] == f"{folder / 'out' / long}.png: file name too long (304 bytes; this folder allows 255)"
    assert sum(1 for line in err.splitlines() if line.startswith("mocapfit: job ")) == len(errors)
    assert len(err.splitlines()) == len(errors) + 1  # and the summary
    assert sorted(p.name for p in (folder / "out").iterdir()) == ["first.bvh", "last.bvh"]
    assert digest(folder / "out" / "first.bvh") == digest(folder / "out" / "last.bvh")
    assert {k: v for k, v in hashes(folder).items() if k != "plan.json"} == before  # inputs unchanged
    assert stray_files(folder) == []
