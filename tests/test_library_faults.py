"""A library knows its files: ``index`` under faults (files deleted, replaced, turned into
FIFOs while it runs, names that are not UTF-8, two runs at once, damaged or locked
library files, append-only folders) and ``stitch --library`` on clips changed since.

The seeded test injects one fault per case into an in-process ``build_index`` (through
its ``map`` and its reader: at the moment a file is scanned, read or parsed) and checks
what must hold whatever happened: one ``skipped`` line per file that could not be read
as it was, every stored clip's hash the sha256 of exactly the bytes its features came
from, the database whole, and a clean run afterwards finding the library true to the
disk."""

import hashlib
import json
import os
import random
import shutil
import sqlite3
import subprocess
import sys

import pytest
from click.testing import CliRunner

from mocapfit import library
from mocapfit.cli.index import motion_files, read_motion_bytes
from mocapfit.cli.main import cli
from mocapfit.formats import load_motion, save_motion

from conftest import FIXTURES

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
SEEDS, CASES = 3, 8  # 24 cases, in three tests that xdist can run side by side


@pytest.fixture(scope="module")
def clip_bytes(tmp_path_factory):
    """Six short, different clips' BVH bytes (slices of the walk and the run)."""
    d = tmp_path_factory.mktemp("slices")
    walk, run = load_motion(WALK), load_motion(RUN)
    out = []
    for k, (m, start) in enumerate([(walk, 0), (walk, 90), (walk, 180), (run, 0), (run, 40), (run, 80)]):
        p = d / f"s{k}.bvh"
        save_motion(m[start:start + 70], p)
        out.append(p.read_bytes())
    return out


def sha(data):
    return hashlib.sha256(data).hexdigest()


def stored(db):
    with library.Library(db) as lib:
        rows = {p: (h, size, mt, frames) for p, h, size, mt, frames in
                lib.db.execute("SELECT path, hash, size, mtime_ns, frames FROM clips")}
        assert lib.db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    return rows


class Faults:
    """One seeded fault at one moment of an index run: ``when`` is "scan" (once the run
    has looked at the files, before it reads any), "read" (before a file's bytes are read), "parse" (after
    they were read, before the clip is built from them) or "after" (once its features
    are made); ``what`` is "delete", "replace", "fifo" or "touch" (same bytes, a new
    modification time)."""

    def __init__(self, rng, files, pool):
        self.rng, self.pool = rng, pool
        self.when = rng.choice(["scan", "read", "parse", "after"])
        self.what = rng.choice(["delete", "replace", "fifo", "touch"])
        self.target = rng.choice(files)
        self.done = False
        self.parsed = {}  # path -> (sha256 of the bytes parsed, frames)
        self.to_read = []  # the paths the run reads

    def hit(self, when, path):
        if self.done or when != self.when or (when != "scan" and path != self.target):
            return
        self.done = True
        p = self.target
        if self.what == "delete":
            os.unlink(p)
        elif self.what == "replace":  # another clip's bytes, renamed over it (a new inode)
            tmp = p + ".new"
            with open(tmp, "wb") as f:
                f.write(self.rng.choice([b for b in self.pool if b != open(p, "rb").read()]))
            os.replace(tmp, p)
        elif self.what == "fifo":
            os.unlink(p)
            os.mkfifo(p)
        else:
            st = os.stat(p)
            os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))

    def reader(self, path, data):
        self.hit("parse", path)
        m = read_motion_bytes(path, data)
        self.parsed[path] = (sha(data), m.num_frames)
        self.hit("after", path)
        return m

    def map(self, fn, items):
        self.to_read = [item[0] for item in items]
        self.hit("scan", None)
        for item in items:
            self.hit("read", item[0])
            yield fn(item)


@pytest.mark.parametrize("seed", range(SEEDS))
def test_seeded_faults_during_index_never_store_a_clip_unlike_its_file(tmp_path, clip_bytes, seed):
    rng = random.Random(20261225 + seed)
    for case in range(CASES):
        root = tmp_path / f"case{case}"
        root.mkdir()
        for k in range(4):
            (root / f"take_{k}.bvh").write_bytes(clip_bytes[rng.randrange(len(clip_bytes))] + b" " * k)
        db = tmp_path / f"case{case}.sqlite"
        if rng.random() < 0.5:  # an update of an existing library, or a first index
            library.build_index(db, motion_files([root]), read_motion_bytes)
        files = [p for p, _ in motion_files([root])]
        faults = Faults(rng, files, clip_bytes)
        lines = []
        rep = library.build_index(db, [(p, os.path.basename(p)) for p in files], faults.reader, map=faults.map,
                                  on_file=lambda status, path, msg: lines.append((status, path, msg)))
        what = (case, faults.when, faults.what)
        rows = stored(db)
        for path, (h, size, mt, frames) in rows.items():
            if path in faults.parsed:  # read this run: the hash of the very bytes parsed
                assert (h, frames) == faults.parsed[path], what
        skipped = [p for s, p, _ in lines if s == "skipped"]
        assert len(skipped) == len(set(skipped)) == len(rep.skipped), what
        assert all(msg.startswith(p) and "\n" not in msg for s, p, msg in lines if s == "skipped"), what
        if faults.target in faults.to_read and faults.what in ("delete", "fifo") and faults.when in ("scan", "read"):
            assert skipped == [faults.target], (what, lines)
        # A clean run finds every regular file and stores each as it is on disk now.
        if os.path.exists(faults.target) and not os.path.isfile(faults.target):
            os.unlink(faults.target)
        library.build_index(db, motion_files([root]), read_motion_bytes)
        rows = stored(db)
        assert sorted(rows) == sorted(p for p, _ in motion_files([root])), what
        for path, (h, size, mt, frames) in rows.items():
            data = open(path, "rb").read()
            st = os.stat(path)
            assert (h, size, mt) == (sha(data), st.st_size, st.st_mtime_ns), what
            assert frames == read_motion_bytes(path, data).num_frames, what
        again = library.build_index(db, motion_files([root]), read_motion_bytes)
        assert again.unchanged == len(rows) and again.read == [], what


def test_replaced_between_read_and_parse_is_skipped_then_read_as_it_is(tmp_path, clip_bytes):
    # Before, the hash was a second read: a file replaced after its read was stored with
    # the new file's hash and the old frames, and every later index called it unchanged.
    root = tmp_path / "clips"
    root.mkdir()
    a = root / "walk.bvh"
    a.write_bytes(clip_bytes[0])
    db = tmp_path / "lib.sqlite"

    def reader(path, data):
        m = load_motion(path)  # a one-argument style reader, parsing the file again ...
        return m

    def replacing(path):  # ... after the file was replaced
        (root / "x").write_bytes(clip_bytes[3])
        os.replace(root / "x", path)
        return reader(path, None)

    rep = library.build_index(db, motion_files([root]), replacing)
    assert [s["error"] for s in rep.skipped] == [f"{a}: changed while it was read"] and stored(db) == {}
    rep = library.build_index(db, motion_files([root]), load_motion)
    (h, size, _, frames), = stored(db).values()
    assert rep.read == [str(a)] and h == sha(clip_bytes[3]) == sha(a.read_bytes())
    assert frames == load_motion(a).num_frames


def invoke(*args):
    r = CliRunner().invoke(cli, [str(a) for a in args])
    return r.exit_code, r.stdout, r.stderr


def test_fifo_device_link_oversize_and_non_utf8_names_are_one_skipped_line_each(tmp_path, clip_bytes):
    root = tmp_path / "clips"
    root.mkdir()
    (root / "walk.bvh").write_bytes(clip_bytes[0])
    os.mkfifo(root / "pipe.bvh")  # before: index blocked for ever opening it
    os.symlink("/dev/zero", root / "zero.bvh")  # before: read until memory ran out
    with open(os.fsencode(str(root)) + b"/caf\xe9.bvh", "wb") as f:  # Latin-1: not UTF-8
        f.write(clip_bytes[2])  # before: the whole index stopped at it
    db = tmp_path / "lib.sqlite"
    code, out, err = invoke("index", root, "-o", db, "--json")
    assert code == 0, err
    lines = err.splitlines()
    assert lines[:3] == [f"skipped {root}/caf\\xe9.bvh: the file name is not UTF-8 (rename it to index it)",
                         f"skipped {root}/pipe.bvh: not a regular file",
                         f"skipped {root}/zero.bvh: not a regular file"], err
    assert len(lines) == 4 and lines[3].startswith(f"index {db}: 1 clips (1 read, 0 unchanged, 0 removed, "
                                                   "3 skipped)"), err
    assert [s["path"] for s in json.loads(out)["skipped"]] == [f"{root}/caf\\xe9.bvh", f"{root}/pipe.bvh",
                                                               f"{root}/zero.bvh"]
    assert list(stored(db)) == [str(root / "walk.bvh")]
    # A file over the size cap is skipped before it is read.
    (root / "big.bvh").write_bytes(clip_bytes[1])
    cap = len(clip_bytes[1]) - 1
    rep = library.build_index(db, [(str(root / n), n) for n in ("walk.bvh", "big.bvh")], read_motion_bytes,
                              options=library.IndexOptions(max_bytes=cap))
    assert [s["error"] for s in rep.skipped] == [
        f"{root}/big.bvh: {cap + 1} bytes, more than the {cap} a library clip may have"]


def test_two_first_index_runs_at_once_leave_one_whole_library(tmp_path, clip_bytes):
    # Before: an IntegrityError traceback from the run that lost the race.
    root = tmp_path / "clips"
    root.mkdir()
    for k in range(3):
        (root / f"take_{k}.bvh").write_bytes(clip_bytes[k])
    db = tmp_path / "lib.sqlite"
    procs = [subprocess.Popen([sys.executable, "-m", "mocapfit", "index", str(root), "-o", str(db)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [p.communicate() + (p.returncode,) for p in procs]
    for out, err, code in results:
        assert code == 0 and "Traceback" not in err and out == "", err
        assert err.splitlines()[-1].startswith(f"index {db}: 3 clips"), err
    assert sorted(stored(db)) == [str(root / f"take_{k}.bvh") for k in range(3)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clips", "lib.sqlite"]  # no temporary, no journal


@pytest.fixture
def small_library(tmp_path, clip_bytes):
    root = tmp_path / "clips"
    root.mkdir()
    (root / "walk.bvh").write_bytes(clip_bytes[0])
    db = tmp_path / "lib.sqlite"
    assert invoke("index", root, "-o", db)[0] == 0
    return root, db


def test_a_library_another_run_is_writing_is_one_line_after_the_wait(small_library, clip_bytes):
    root, db = small_library
    before = db.read_bytes()
    holder = sqlite3.connect(db)
    holder.execute("BEGIN IMMEDIATE")  # another writer, mid-transaction
    try:
        (root / "run.bvh").write_bytes(clip_bytes[3])
        code, out, err = invoke("index", root, "-o", db, "--wait", "0.2")
    finally:
        holder.rollback()
        holder.close()
    assert (code, out) == (1, "")
    assert err == (f"mocapfit: error: {db}: another mocapfit command is writing this library (waited 0.2 s): "
                   "try again when it ends\n")
    assert db.read_bytes() == before


def test_a_failed_or_interrupted_first_index_leaves_no_file(tmp_path, clip_bytes, monkeypatch):
    import mocapfit.cli.index as cli_index

    root = tmp_path / "clips"
    root.mkdir()
    for k in range(3):
        (root / f"take_{k}.bvh").write_bytes(clip_bytes[k])
    calls = []

    def failing(path, data):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C while the second file is read
        return read_motion_bytes(path, data)

    monkeypatch.setattr(cli_index, "read_motion_bytes", failing)
    with pytest.raises(KeyboardInterrupt):
        cli_index.run_index([str(root)], str(tmp_path / "lib.sqlite"))
    assert len(calls) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clips"]  # no library, no journal, no temporary

    # A failure: the library's disk fills up (a small tmpfs, where this machine lets a test mount one).
    monkeypatch.setattr(cli_index, "read_motion_bytes", read_motion_bytes)
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], capture_output=True).returncode:
        return
    try:
        code, out, err = invoke("index", root, "-o", disk / "lib.sqlite")
        assert (code, out) == (1, "")
        assert err.startswith(f"mocapfit: error: {disk / 'lib.sqlite'}: the disk is full ("), err
        assert err.count("\n") == 1 and list(disk.iterdir()) == [], err
    finally:
        busy = subprocess.run(["umount", str(disk)], capture_output=True).returncode
        if busy:
            subprocess.run(["umount", "-l", str(disk)], capture_output=True)
    assert busy == 0  # no file of the library left open


def test_every_sqlite_error_of_the_library_is_one_line(small_library):
    root, db = small_library
    good = db.read_bytes()
    cases = {
        "garbage": lambda: db.write_bytes(b"not a database at all " * 300),
        "truncated": lambda: db.write_bytes(good[: len(good) // 3]),
        "damaged pages": lambda: db.write_bytes(good[:4096] + bytes(len(good) - 4096)),
        "table dropped": lambda: _sql(db, "DROP TABLE clips"),
        "column dropped": lambda: _sql(db, "ALTER TABLE clips DROP COLUMN words"),
    }
    for name, damage in cases.items():
        db.write_bytes(good)
        damage()
        for args in (["library", db, "list"], ["library", db, "stats"], ["index", root, "-o", db],
                     ["stitch", "--library", db, "--sequence", "walk:1s, walk:1s", "-o", db.parent / "o.bvh"]):
            code, out, err = invoke(*args)
            assert code == 1 and out == "" and err.startswith(f"mocapfit: error: {db}: "), (name, args, err)
            assert err.count("\n") == 1 and "Traceback" not in err, (name, args, err)
        assert not (db.parent / "o.bvh").exists()


def _sql(db, statement):
    con = sqlite3.connect(db)
    con.execute(statement)
    con.commit()
    con.close()


def _chattr(flag, path):
    if shutil.which("chattr") is None:
        return False
    return subprocess.run(["chattr", flag, str(path)], capture_output=True).returncode == 0


def test_index_into_an_append_only_folder_changes_nothing(small_library, clip_bytes):
    # Before: the library's bytes changed, a traceback, and a journal that could never go.
    root, db = small_library
    folder = db.parent
    (root / "run.bvh").write_bytes(clip_bytes[3])
    before = db.read_bytes()
    if not _chattr("+a", folder):
        pytest.skip("chattr +a is not available here (needs root and a file system with the flag)")
    try:
        for out_db in (db, folder / "new.sqlite"):
            code, out, err = invoke("index", root, "-o", out_db)
            assert (code, out) == (1, "")
            assert err == (f"mocapfit: error: {out_db}: the output folder is append-only (files cannot be removed "
                           "from it, so SQLite's journal would stay): index into another folder\n")
        assert db.read_bytes() == before
        assert sorted(p.name for p in folder.iterdir()) == ["clips", "lib.sqlite"]
    finally:
        _chattr("-a", folder)


def test_stitch_refuses_a_clip_changed_since_indexing_until_it_is_indexed_again(tmp_path):
    root = tmp_path / "clips"
    root.mkdir()
    shutil.copy(WALK, root / "walk.bvh")
    shutil.copy(RUN, root / "run.bvh")
    db = tmp_path / "lib.sqlite"
    assert invoke("index", root, "-o", db)[0] == 0
    seq = ["stitch", "--library", db, "--sequence", "walk:1s, run:1s", "-o", tmp_path / "out.bvh"]
    # Another take at the old path, same size and bytes but one (a re-export), then one
    # edited in place back to the same modification time: the hash tells.
    data = (root / "run.bvh").read_bytes()
    st = os.stat(root / "run.bvh")
    edited = data.replace(b"Frame Time:", b"Frame Time: ", 1)[:-1]
    (root / "run.bvh").write_bytes(edited)
    os.utime(root / "run.bvh", ns=(st.st_atime_ns, st.st_mtime_ns))
    assert os.stat(root / "run.bvh").st_size == st.st_size
    code, out, err = invoke(*seq)
    assert (code, out) == (1, "") and err.splitlines()[-1] == (
        f"mocapfit: error: {root / 'run.bvh'}: its contents changed since it was indexed into {db}: "
        "run mocapfit index on it again"), err
    (root / "run.bvh").write_bytes(data + b"\n")
    code, out, err = invoke(*seq)
    assert code == 1 and err.splitlines()[-1] == (
        f"mocapfit: error: {root / 'run.bvh'}: its size or modification time changed since it was indexed into "
        f"{db}: run mocapfit index on it again"), err
    assert not (tmp_path / "out.bvh").exists()
    assert invoke("index", root, "-o", db)[0] == 0
    code, out, err = invoke(*seq)
    assert code == 0, err
    assert load_motion(tmp_path / "out.bvh").num_frames > 100


def test_a_read_only_library_is_one_line_for_index_and_still_reads(small_library, clip_bytes):
    root, db = small_library
    (root / "run.bvh").write_bytes(clip_bytes[3])
    before = db.read_bytes()
    if not _chattr("+i", db):  # immutable: refused to root as well, unlike a mode of 0444
        pytest.skip("chattr +i is not available here")
    try:
        code, out, err = invoke("index", root, "-o", db)
        assert (code, out, err) == (1, "", f"mocapfit: error: {db}: the library cannot be written "
                                           "(attempt to write a readonly database)\n")
        code, out, err = invoke("library", db, "stats")
        assert code == 0 and "1 clips" in out, err
    finally:
        _chattr("-i", db)
    assert db.read_bytes() == before and sorted(p.name for p in db.parent.iterdir()) == ["clips", "lib.sqlite"]


def test_a_killed_first_index_leaves_what_the_next_one_removes(tmp_path, clip_bytes):
    # SIGKILL leaves no chance to clean: the next index removes the temporary library and
    # its journal (named with the dead run's pid), and nothing of a live run.
    root = tmp_path / "clips"
    root.mkdir()
    (root / "walk.bvh").write_bytes(clip_bytes[0])
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = [f".lib.sqlite.mocapfit-{dead.pid}-0123abcd.sqlite{end}" for end in ("", "-journal")]
    live = f".lib.sqlite.mocapfit-{os.getpid()}-0123abcd.sqlite"
    for name in stale + [live]:
        (tmp_path / name).write_bytes(b"x")
    assert invoke("index", root, "-o", tmp_path / "lib.sqlite")[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live, "clips", "lib.sqlite"])
