"""Every path a command writes is an output (issue 22): a batch's --report, reports and
thumbnails go through the job's transaction and its same-file checks; the file system's
refusals (read-only, append-only, full) are one line with nothing left behind; the
extras a job needs are found missing before any input is read; a missing input is a
FileNotFoundError from Python. In process (CliRunner), the file system's faults made
by monkeypatching ``os`` where a real one (chattr, a small tmpfs) needs root."""

import errno
import hashlib
import json
import os
import shutil
import subprocess

import pytest
from clirun import mocapfit
from clirun import one_line as refused
from conftest import FIXTURES

from mocapfit.cli import common
from mocapfit.errors import InputError, MissingFileError

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
CONSTRAINTS = FIXTURES / "fit_walk_constraints.json"


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def listing(folder):
    """Every file and folder below ``folder`` (hidden temporaries included)."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture
def studio(tmp_path):
    """A folder with two clips and a plan converting one of them."""
    shutil.copy(WALK, tmp_path / "walk.bvh")
    shutil.copy(RUN, tmp_path / "run.bvh")
    (tmp_path / "x").mkdir()
    (tmp_path / "plan.json").write_text(json.dumps(
        {"jobs": [{"type": "convert", "input": "run.bvh", "output": "out/{stem}.bvh"},
                  {"type": "fit", "input": "walk.bvh", "constraints": str(CONSTRAINTS), "output": "out/fit.bvh",
                   "levels": 1}]}))
    return tmp_path


# ----------------------------------------------------------------- 1. batch --report
@pytest.mark.parametrize("report, why", [
    ("run.bvh", "is also an input"),  # an input clip of the plan
    ("plan.json", "is also an input ('"),
    ("x/../plan.json", "is also an input ('"),
    (str(CONSTRAINTS), "is also an input"),  # a file a job's option names
    ("out/run.bvh", "is also an output of job 0 (convert:run.bvh)"),
])
def test_a_batch_report_onto_the_plan_an_input_or_an_output_is_refused_before_any_job(studio, monkeypatch,
                                                                                       report, why):
    monkeypatch.chdir(studio)
    before = {p: digest(studio / p) for p in ("plan.json", "run.bvh", "walk.bvh")} | {"c": digest(CONSTRAINTS)}
    files = listing(studio)
    refused(mocapfit("batch", "plan.json", "--report", report, "-q"), 1, report, why)
    assert {p: digest(studio / p) for p in ("plan.json", "run.bvh", "walk.bvh")} | {"c": digest(CONSTRAINTS)} \
        == before
    assert listing(studio) == files  # no job ran (no out/), no temporary left


def test_a_batch_report_is_written_whole_after_the_jobs(studio, monkeypatch):
    monkeypatch.chdir(studio)
    code, _, err = mocapfit("batch", "plan.json", "--report", "x/report.json", "-q")
    assert code == 0, err
    report = json.loads((studio / "x" / "report.json").read_text())
    assert [j["status"] for j in report["jobs"]] == ["ok", "ok"] and report["plan"] == "plan.json"
    assert listing(studio / "x") == ["report.json"]


def test_a_failed_batch_job_leaves_no_folder_it_made(studio, monkeypatch):
    monkeypatch.chdir(studio)
    (studio / "bad.bvh").write_text("not a BVH\n")
    (studio / "plan.json").write_text(json.dumps({"jobs": [
        {"type": "convert", "input": "bad.bvh", "output": "new/deeper/{stem}.bvh"},
        {"type": "convert", "input": "run.bvh", "output": "kept/{stem}.bvh"}]}))
    files = listing(studio)
    code, out, err = mocapfit("batch", "plan.json", "-q", "--jobs", "1")
    assert code == 1 and "bad.bvh:1: expected 'HIERARCHY'" in out.splitlines()[0], out
    assert listing(studio) == sorted(files + ["kept", "kept/run.bvh"])  # no new/, no new/deeper/


def test_a_dry_run_report_of_a_library_sequence_cannot_replace_the_library(tmp_path):
    lib = tmp_path / "lib.sqlite"
    lib.write_bytes(b"not touched")
    from mocapfit.cli.common import emit_json

    with pytest.raises(InputError, match="is also an input"):
        emit_json({"dry_run": True}, str(lib), inputs=[str(lib)])  # what run_sequence's dry run calls
    assert lib.read_bytes() == b"not touched" and listing(tmp_path) == ["lib.sqlite"]


# ----------------------------------------------------------------- 2. the file system refuses
def _fail_on(monkeypatch, name, error, when=lambda *a: True):
    real = getattr(os, name)

    def fake(*args, **kwargs):
        if when(*args):
            raise OSError(error, os.strerror(error), str(args[0]))
        return real(*args, **kwargs)

    monkeypatch.setattr(os, name, fake)


@pytest.mark.parametrize("error", [errno.EROFS, errno.EPERM, errno.EACCES, errno.ENOSPC])
def test_a_folder_that_refuses_a_new_file_is_one_line(tmp_path, monkeypatch, error):
    # A read-only file system (EROFS), a folder without write permission (EACCES), a full
    # disk (ENOSPC): making the temporary fails, before the clip is read.
    _fail_on(monkeypatch, "open", error, when=lambda path, *a: ".mocapfit-" in str(path))
    err = refused(mocapfit("convert", WALK, tmp_path / "o.bvh"), 1, "o.bvh", "cannot write in",
                  os.strerror(error))
    assert ".mocapfit-" not in err  # the user's name, not a temporary's
    assert listing(tmp_path) == []


@pytest.mark.parametrize("error", [errno.EROFS, errno.EPERM, errno.EACCES, errno.EXDEV])
@pytest.mark.parametrize("undeletable", [False, True])
def test_a_rename_refused_is_one_line_and_the_old_file_kept(tmp_path, monkeypatch, error, undeletable):
    # The folder took the temporaries but refuses the rename (remounted read-only, an
    # append-only folder the flags did not show); even where the temporaries cannot be
    # removed either, the refusal is one line, never the cleanup's PermissionError.
    old = tmp_path / "o.bvh"
    old.write_text("previous\n")
    _fail_on(monkeypatch, "replace", error)
    if undeletable:
        _fail_on(monkeypatch, "unlink", errno.EPERM)
    refused(mocapfit("convert", WALK, old), 1, str(old), os.strerror(error))
    assert old.read_text() == "previous\n"
    if not undeletable:
        assert listing(tmp_path) == ["o.bvh"]


def test_an_append_only_folder_is_refused_before_anything_is_made(tmp_path, monkeypatch):
    from mocapfit.formats import atomic

    folder = tmp_path / "ao"
    folder.mkdir()
    real = shutil.which("chattr") and subprocess.run(["chattr", "+a", folder], capture_output=True).returncode == 0
    if not real:  # not root, or no such flag here: the flag as the kernel would report it
        monkeypatch.setattr(atomic, "_locked", lambda d: "append-only" if os.path.samefile(d, folder) else None)
    try:
        refused(mocapfit("convert", WALK, folder / "o.bvh"), 1, "the folder is append-only (chattr +a)")
        refused(mocapfit("fit", WALK, "-c", CONSTRAINTS, "-o", tmp_path / "ok.bvh", "--report", folder / "r.json"),
                1, "r.json", "append-only")
        assert listing(folder) == [] and not (tmp_path / "ok.bvh").exists()
    finally:
        if real:
            subprocess.run(["chattr", "-a", folder])


@pytest.fixture
def fake_render(monkeypatch):
    """mocapfit.render.thumbnail replaced by ``fake_render(write)``'s ``write(path)``
    (the picture's bytes need no pyvista here); returns the calls."""
    import mocapfit.render

    calls = []

    def install(write):
        def thumbnail(motions, path, **options):
            calls.append(path)
            write(path)
            return {"path": path, "frames": [0]}

        monkeypatch.setattr(mocapfit.render, "thumbnail", thumbnail)
        monkeypatch.setattr(common, "have_module", lambda name: True)
        return calls

    return install


def test_a_thumbnail_on_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, fake_render):
    def full(path):
        with open(path, "wb") as fh:
            fh.write(b"\x89PNG")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # as a write on a full disk says it

    calls = fake_render(full)
    err = refused(mocapfit("convert", WALK, tmp_path / "o.usda", "--thumbnail", tmp_path / "t.png"), 1,
                  "t.png", "No space left on device")
    assert calls and "units:" not in err  # the units guess of o.usda is not printed before the refusal
    assert listing(tmp_path) == []


def test_the_units_guess_is_printed_once_the_outputs_are_written(tmp_path, fake_render):
    pytest.importorskip("pxr")
    fake_render(lambda path: open(path, "wb").write(b"\x89PNG"))
    code, _, err = mocapfit("convert", WALK, tmp_path / "o.usda", "--thumbnail", tmp_path / "t.png")
    assert code == 0, err
    assert err.splitlines()[0].startswith("units: the input states none; assuming 1 unit = ")
    assert sorted(listing(tmp_path)) == ["o.usda", "t.png"]


# ----------------------------------------------------------------- 3. refuse before work
@pytest.mark.parametrize("missing, job, words", [
    ("pxr", ["convert", WALK, "{tmp}/o.usda"], ["USD support needs the 'usd-core' package", ".[usd]"]),
    ("pxr", ["fit", WALK, "-c", CONSTRAINTS, "-o", "{tmp}/o.bvh", "-o", "{tmp}/o.usdz"], ["usd-core"]),
    ("pyvista", ["stitch", WALK, RUN, "-o", "{tmp}/s.bvh", "--thumbnail", "{tmp}/t.png"],
     ["Rendering needs the 'pyvista' package", ".[render]"]),
    ("PIL", ["retarget", WALK, "--to", RUN, "-o", "{tmp}/r.bvh", "--thumbnail", "{tmp}/t.png"], ["'pillow'"]),
    ("pyvista", ["render", WALK, "-o", "{tmp}/w.gif"], ["pyvista"]),
    ("pxr", ["stitch", "--library", "{tmp}/lib.sqlite", "--sequence", "walk", "-o", "{tmp}/s.usdc"], ["usd-core"]),
    ("imageio_ffmpeg", ["render", WALK, "-o", "{tmp}/w.mp4"], ["MP4 output needs the 'imageio-ffmpeg'"]),
])
def test_a_missing_extra_is_found_before_any_input_is_read(tmp_path, monkeypatch, missing, job, words):
    monkeypatch.setattr(common, "have_module", lambda name: name != missing)
    import mocapfit.formats as formats

    reads = []
    real = formats.load_motion
    monkeypatch.setattr(formats, "load_motion", lambda *a, **k: reads.append(a) or real(*a, **k))
    refused(mocapfit(*[str(a).format(tmp=tmp_path) for a in job]), 1, *words)
    assert reads == [] and listing(tmp_path) == []


def test_have_module_finds_without_importing():
    import sys

    assert common.have_module("json") and not common.have_module("no_such_module_mocapfit")
    assert not common.have_module("") and "no_such_module_mocapfit" not in sys.modules


# ----------------------------------------------------------------- 4. FileNotFoundError
def test_a_missing_input_is_a_file_not_found_error_from_python_and_one_line_from_the_cli(tmp_path):
    from mocapfit.cli.fit import run_fit
    from mocapfit.fitting.constraints import read_spec
    from mocapfit.formats import load_motion

    for call in (lambda: load_motion(tmp_path / "nope.bvh"), lambda: load_motion(tmp_path / "nope.usda"),
                 lambda: read_spec(tmp_path / "nope.json"),
                 lambda: run_fit(str(WALK), str(tmp_path / "nope.json"), [str(tmp_path / "o.bvh")], quiet=True)):
        with pytest.raises(FileNotFoundError) as e:
            call()
        assert isinstance(e.value, InputError) and isinstance(e.value, MissingFileError)
        assert e.value.filename and str(e.value).startswith(str(tmp_path / "nope"))
    refused(mocapfit("info", tmp_path / "nope.bvh"), 1, "nope.bvh: cannot read file: No such file or directory")
    refused(mocapfit("fit", WALK, "-c", tmp_path / "nope.json", "-o", tmp_path / "o.bvh"), 1,
            "nope.json: cannot read constraints file: no such file")
    assert listing(tmp_path) == []


def test_a_library_onto_an_input_however_named_is_refused(studio):
    (studio / "lib.sqlite").symlink_to(studio / "walk.bvh")
    before = digest(studio / "walk.bvh")
    for out in (studio / "lib.sqlite", studio / "x" / ".." / "walk.bvh"):
        refused(mocapfit("index", studio / "walk.bvh", "-o", out), 1, "the library would overwrite one of its inputs")
    assert digest(studio / "walk.bvh") == before


def test_a_writer_s_error_names_the_output_not_its_temporary(tmp_path):
    from mocapfit.formats.atomic import output_transaction

    out_path = tmp_path / "o.bvh"
    for raised, expected in [
            (lambda out: InputError("bad value", out.temp(str(out_path)), line=3), f"{out_path}:3: bad value"),
            (lambda out: OSError(errno.ENOSPC, "No space left on device", out.temp(str(out_path))),
             f"{out_path}: cannot write the file: No space left on device"),
            (lambda out: OSError(errno.ENOENT, "No such file or directory", str(tmp_path / "in.bvh")),
             f"{tmp_path / 'in.bvh'}: No such file or directory")]:
        with pytest.raises(InputError) as e:
            with output_transaction([out_path]) as out:
                raise raised(out)
        assert str(e.value) == expected and listing(tmp_path) == []
    assert isinstance(e.value, FileNotFoundError)  # an input gone mid-job is still a FileNotFoundError


def test_a_render_output_is_checked_before_any_input_is_read(tmp_path, monkeypatch):
    import mocapfit.formats as formats

    monkeypatch.setattr(formats, "load_motion", lambda *a, **k: pytest.fail("an input was read"))
    (tmp_path / "w.png").mkdir()
    refused(mocapfit("render", WALK, "-o", tmp_path / "w.png"), 2, "w.png' is a directory")  # click's check
    refused(mocapfit("render", WALK, "-o", tmp_path / "none" / "w.gif"), 1, "output folder does not exist")
    refused(mocapfit("render", WALK, "-o", tmp_path / ("n" * 300 + ".png")), 1, "file name too long")
    (tmp_path / "link.png").symlink_to(WALK)
    refused(mocapfit("render", WALK, "-o", tmp_path / "link.png"), 1, "is also an input")
    assert listing(tmp_path) == ["link.png", "w.png"]
