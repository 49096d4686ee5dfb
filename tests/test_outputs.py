"""Outputs as one transaction (issue "Nothing lost"): checked before any work, written to
temporaries, read back, renamed together; on failure none exists and no existing file
(least of all an input) was touched. Through the real entry point."""

import contextlib
import hashlib
import os
import shutil
import subprocess
import sys

import pytest

from mocapfit.formats.atomic import remove_stale_temporaries

from conftest import FIXTURES

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
CONSTRAINTS = FIXTURES / "fit_walk_constraints.json"


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mocapfit", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd)


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def clip(tmp_path):
    """A private copy of the walk (so a test can see whether it was touched) and its hash."""
    c = tmp_path / "clip.bvh"
    shutil.copy(WALK, c)
    return c, digest(c)


def assert_refused(r, *names):
    assert r.returncode == 1, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    for n in names:
        assert n in r.stderr, r.stderr


def test_a_bad_second_output_leaves_no_first_output(tmp_path, clip):
    c, before = clip
    for job in (["fit", c, "-c", CONSTRAINTS], ["stitch", c, RUN], ["retarget", c, "--to", RUN]):
        r = run(*job, "-o", tmp_path / "o1.bvh", "-o", tmp_path / "bad.xyz")
        assert_refused(r, "bad.xyz", "unknown file type '.xyz'")
        assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.bvh"], job
        assert digest(c) == before


@pytest.mark.parametrize("spelling", ["{dir}/clip.bvh", "{dir}/sub/../clip.bvh", "{dir}/./clip.bvh"])
def test_an_output_that_is_the_input_is_refused_and_the_input_kept(tmp_path, clip, spelling):
    # Every command goes through the one check (cli.common.job_outputs): every spelling
    # with convert, every command with the first spelling.
    c, before = clip
    (tmp_path / "sub").mkdir()
    out = spelling.format(dir=tmp_path)
    jobs = [["convert", c, out]]
    if spelling == "{dir}/clip.bvh":
        jobs += [["fit", c, "-c", CONSTRAINTS, "-o", out], ["stitch", c, RUN, "-o", out],
                 ["fit", c, "-c", CONSTRAINTS, "-o", tmp_path / "ok.bvh", "-o", out]]
    for job in jobs:
        r = run(*job)
        assert_refused(r, "is also an input")
        assert digest(c) == before and not (tmp_path / "ok.bvh").exists()


def test_a_symlinked_output_onto_the_input_is_refused(tmp_path, clip):
    c, before = clip
    (tmp_path / "link.bvh").symlink_to(c)
    assert_refused(run("convert", c, tmp_path / "link.bvh"), "is also an input")
    assert digest(c) == before


def test_the_same_output_twice_is_refused(tmp_path, clip):
    c, _ = clip
    (tmp_path / "sub").mkdir()
    r = run("fit", c, "-c", CONSTRAINTS, "-o", tmp_path / "o.bvh", "-o", tmp_path / "sub" / ".." / "o.bvh")
    assert_refused(r, "named twice as an output")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.bvh", "sub"]


def test_an_existing_output_is_untouched_when_the_job_fails(tmp_path, clip):
    c, _ = clip
    prev = tmp_path / "prev.bvh"
    prev.write_text("previous content\n")
    r = run("fit", c, "-c", tmp_path / "missing.json", "-o", prev, "-o", tmp_path / "o.usda")
    assert_refused(r, "missing.json")
    assert prev.read_text() == "previous content\n" and not (tmp_path / "o.usda").exists()


def test_a_file_in_place_of_the_folder_and_an_overlong_name(tmp_path, clip):
    c, _ = clip
    (tmp_path / "notdir").write_text("x")
    assert_refused(run("convert", c, tmp_path / "notdir" / "o.bvh"), "is not a folder")
    long = tmp_path / ("n" * 300 + ".bvh")
    assert_refused(run("convert", c, long), "file name too long (304 bytes; this folder allows 255)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.bvh", "notdir"]


def test_an_immutable_folder_is_one_line(tmp_path, clip):
    # Root ignores permission bits; an immutable folder refuses even root.
    c, _ = clip
    ro = tmp_path / "ro"
    ro.mkdir()
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", ro], capture_output=True).returncode:
        pytest.skip("chattr +i is not available here (not root, or the filesystem has no such flag)")
    try:
        r = run("convert", c, ro / "o.bvh")
        assert_refused(r, "cannot write in", str(ro))
        assert list(ro.iterdir()) == []
    finally:
        subprocess.run(["chattr", "-i", ro])


@contextlib.contextmanager
def small_filesystem(folder, size="48k"):
    folder.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", folder],
                      capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (not root)")
    try:
        yield folder
    finally:
        subprocess.run(["umount", folder])


@pytest.mark.parametrize("ext", [".bvh", ".usda", ".usdz"])
def test_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, clip, ext):
    pytest.importorskip("pxr") if ext != ".bvh" else None
    c, before = clip
    with small_filesystem(tmp_path / "small") as small:
        r = run("convert", c, small / f"o{ext}", "--units", "cmu")
        assert_refused(r, f"o{ext}")
        assert list(small.iterdir()) == []
    assert digest(c) == before


def test_stale_temporaries_of_a_killed_run_are_removed_and_live_ones_kept(tmp_path, clip):
    c, _ = clip
    out = tmp_path / "out"
    out.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()  # a process that has exited
    stale = out / f".o.bvh.mocapfit-{dead}-0123abcd.bvh"
    live = out / f".o.bvh.mocapfit-{os.getpid()}-0123abcd.bvh"
    other = out / ".hidden-user-file"
    for p in (stale, live, other):
        p.write_text("x")
    r = run("convert", c, out / "o.bvh")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(["o.bvh", live.name, other.name])
    assert remove_stale_temporaries(out) == []  # the live one's process (this test) still runs


def test_a_rename_failing_half_way_puts_every_earlier_output_back(tmp_path, monkeypatch):
    from mocapfit.errors import InputError
    from mocapfit.formats import atomic

    old, new = tmp_path / "old.txt", tmp_path / "new.txt"
    old.write_text("before\n")
    real = atomic._replace
    calls = []

    def flaky(tmp, path):
        calls.append(path)
        if len(calls) == 2:
            raise InputError("cannot write the file: disk went away", path)
        real(tmp, path)

    monkeypatch.setattr(atomic, "_replace", flaky)
    with pytest.raises(InputError, match="disk went away"):
        with atomic.output_transaction([old, new, tmp_path / "third.txt"]) as out:
            for p in (old, new, tmp_path / "third.txt"):
                with open(out.temp(p), "w") as fh:
                    fh.write("after\n")
    assert old.read_text() == "before\n"  # replaced, then put back
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]  # no new file, no temporary


def test_a_folder_as_output_is_refused_before_any_work(tmp_path, clip):
    c, _ = clip
    (tmp_path / "d.bvh").mkdir()
    prev = tmp_path / "prev.bvh"
    prev.write_text("previous\n")
    r = run("fit", c, "-c", CONSTRAINTS, "-o", prev, "-o", tmp_path / "d.bvh")
    assert r.returncode == 2 and "is a directory" in r.stderr  # click's own check of -o
    from mocapfit.cli.fit import run_fit
    from mocapfit.errors import InputError

    with pytest.raises(InputError, match="d.bvh: is a folder"):  # the same through the API (and batch)
        run_fit(str(c), str(CONSTRAINTS), [str(prev), str(tmp_path / "d.bvh")], quiet=True)
    assert prev.read_text() == "previous\n"
