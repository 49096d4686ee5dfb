"""Building a library's index (docs/library.md, ``mocapfit index``): which files to read
again, reading them (the caller's reader, in the caller's ``map``), storing their
features and searching the candidate transitions of every skeleton signature that
changed, in one SQLite transaction.

Reading files is the caller's: ``read(path) -> Motion`` (the CLI passes
``mocapfit.formats.load_motion``); the core reads no mocap files itself.
"""

import json
import os
import stat
import time
from dataclasses import dataclass, field

from mocapfit.body import joint_roles
from mocapfit.errors import MocapfitError

from .candidates import SearchOptions, search_transitions
from .features import canonical_skeleton, clip_features
from .store import (
    LOCK_TIMEOUT, MAX_FILE_BYTES, FileUnreadable, Library, parse_snapshot, snapshot, stamp_of, store_clip,
    store_transitions
)
from .tags import path_tags


def read_clip(item):
    """Worker: ``item = (path, read[, max_bytes])`` -> (status, path, payload, Stamp of
    the bytes read or None): ("ok", path, (ClipFeatures, skeleton names, roles), stamp),
    ("error", path, one-line message, stamp) for a file whose bytes do not read as a
    clip, ("unreadable", path, one-line message, None) for one that is gone, not a
    regular file, too large or changed while it was read. Never raises for a bad file
    (even for a reader's internal error on it); KeyboardInterrupt and SystemExit pass.
    ``read`` is ``read(path, data)`` (parses the bytes hashed) or ``read(path)``
    (``library.store.parse_snapshot``)."""
    path, read, max_bytes = (*item, MAX_FILE_BYTES)[:3]
    stamp = None
    try:
        data, stamp = snapshot(path, max_bytes)
        motion = parse_snapshot(path, read, data, stamp)
        del data
        motion = motion.replace(skeleton=canonical_skeleton(motion.skeleton))  # one body model per rig
        feat = clip_features(motion)
        roles = [None if r is None else list(r) for r in joint_roles(motion.skeleton)]
        return "ok", path, (feat, list(motion.skeleton.names), roles), stamp
    except FileUnreadable as e:
        return "unreadable", path, " ".join(str(e).split()), None
    except MocapfitError as e:
        return "error", path, " ".join(str(e).split()), stamp
    except OSError as e:
        return "unreadable", path, f"{path}: {e.strerror or ' '.join(str(e).split())}", None
    except Exception as e:  # noqa: BLE001 - a reader's bug on one file must not stop the index
        return "error", path, f"{path}: internal error: {type(e).__name__}: {' '.join(str(e).split())}", stamp


@dataclass
class IndexReport:
    read: list = field(default_factory=list)  # paths (re)read
    unchanged: int = 0
    removed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)  # [{"path", "error", "unchanged"}]
    signatures_updated: list = field(default_factory=list)
    transitions: int = 0
    clips: int = 0
    frames_read: int = 0
    seconds: dict = field(default_factory=dict)

    def to_dict(self):
        return {k: getattr(self, k) for k in ("clips", "read", "unchanged", "removed", "skipped",
                                               "signatures_updated", "transitions", "frames_read", "seconds")}


@dataclass
class _Run:
    """One index run's state: the library's rows before it, the inputs, what changed."""

    db: object
    rep: IndexReport
    note: object  # on_file(status, path, message)
    known: dict  # path -> (id, hash, size, mtime_ns, signature) of the indexed clips
    bad: dict  # path -> (hash, size, mtime_ns, error) of the skipped files
    wanted: set = field(default_factory=set)  # absolute paths of the inputs
    labels: dict = field(default_factory=dict)  # path -> label
    stat_of: dict = field(default_factory=dict)  # path -> (size, mtime_ns)
    todo: list = field(default_factory=list)  # [(path, hash or None, same bytes as indexed)]
    touched: set = field(default_factory=set)  # signatures whose transitions are searched again


@dataclass(frozen=True)
class IndexOptions:
    """``k`` transitions kept per clip, exit window of ``window_seconds`` and target tag;
    only regular files of at most ``max_bytes`` are read; ``lock_timeout`` seconds to
    wait for another index writing the library; ``jobs`` threads search the transitions
    (``library.candidates.SearchOptions``; with more than one, a skeleton's search
    overlaps the last one's inserts)."""

    k: int = 4
    window_seconds: float = 1.0
    max_bytes: int = MAX_FILE_BYTES
    lock_timeout: float = LOCK_TIMEOUT
    jobs: int = 1


def build_index(db_path, files, read, *, map=map, on_file=None, options=IndexOptions()):
    """Index ``files`` (a list of ``(path, label)``: the tags come from the label) into
    the library ``db_path`` (made if absent) with :class:`IndexOptions` ``options``.
    ``read(path, data) -> Motion`` parses one file's bytes as read and hashed (or
    ``read(path) -> Motion`` reads it again, checked unchanged after); picklable when
    ``map`` runs in other processes. ``map(fn, items)`` yields ``fn(item)`` for each
    (default the built-in): new clips get their ids in the order it yields them, so a
    map in input order (the CLI's pool and Dask maps) makes the same library whatever
    runs it. ``on_file(status, path, message)`` is called per file: "read",
    "unchanged", "skipped", "removed".

    Incremental: a file whose size and modification time (else content hash) are as
    indexed is not read again; clips no longer among ``files`` are removed; a file that
    fails to read, vanishes, changes while read or has a name that is not UTF-8 is
    skipped (one message) and never stops the index. The candidate transitions of every
    skeleton signature that gained, changed or lost a clip are searched again from the
    stored features. One SQLite transaction, taken before the library is read (another
    index into the same file waits for it, up to ``lock_timeout`` seconds): an interrupted run
    leaves the library as it was. Returns an :class:`IndexReport`."""
    t0 = time.perf_counter()
    rep = IndexReport()
    k, window_seconds, max_bytes = options.k, options.window_seconds, options.max_bytes
    lib = Library(db_path, create=True, timeout=options.lock_timeout)
    db = lib.db
    try:
        db.execute("BEGIN IMMEDIATE")  # the write lock first: two runs never read the same old rows
        run = _Run(db, rep, on_file or (lambda *a: None),
                   {p: (cid, h, size, mt, sig) for cid, p, h, size, mt, sig in
                    db.execute("SELECT id, path, hash, size, mtime_ns, signature FROM clips")},
                   {p: (h, size, mt, err) for p, h, size, mt, err in
                    db.execute("SELECT path, hash, size, mtime_ns, error FROM skipped")})
        for path, label in files:
            _scan(run, os.path.abspath(str(path)), str(label), max_bytes)
        _drop_vanished(run)
        to_read = _to_read(run)
        t1 = time.perf_counter()
        _read_files(run, to_read, read, map, max_bytes)
        t2 = time.perf_counter()
        _search_signatures(lib, sorted(run.touched), SearchOptions(k=k, window_seconds=window_seconds,
                                                                   jobs=options.jobs))
        rep.signatures_updated = sorted(run.touched)
        db.execute("DELETE FROM skeletons WHERE signature NOT IN (SELECT signature FROM clips)")
        lib.set_meta(updated=time.time(), k=k, window_seconds=window_seconds)
        db.commit()
        rep.clips = db.execute("SELECT COUNT(*) FROM clips").fetchone()[0]
        rep.transitions = db.execute("SELECT COUNT(*) FROM transitions").fetchone()[0]
        t3 = time.perf_counter()
        rep.seconds = {"scan": t1 - t0, "read": t2 - t1, "transitions": t3 - t2, "total": t3 - t0}
    except BaseException:
        try:
            db.rollback()
        except MocapfitError:  # the error that stopped the run is the one to report
            pass
        raise
    finally:
        lib.close()
    return rep


def _skip(run, path, message):
    run.rep.skipped.append({"path": path, "error": message, "unchanged": False})
    run.note("skipped", path, message)


def shown_path(path):
    """``path`` as text a message and JSON can carry: bytes that are not UTF-8 shown as
    ``\\xNN`` escapes."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def _scan(run, path, label, max_bytes):
    """Queue input ``path``: to read, or unchanged (same size and mtime, or same hash:
    its stored size and mtime are updated); a path that cannot be stat'ed, is not a
    regular file or whose name is not UTF-8 (SQLite holds text) is skipped."""
    try:
        path.encode("utf-8")
        label.encode("utf-8")
    except UnicodeEncodeError:
        shown = shown_path(path)
        _skip(run, shown, f"{shown}: the file name is not UTF-8 (rename it to index it)")
        return
    if path in run.wanted:
        return
    run.wanted.add(path)
    run.labels[path] = label
    try:
        st = os.stat(path)
    except OSError as e:
        _skip(run, path, f"{path}: {e.strerror}")
        return
    if not stat.S_ISREG(st.st_mode):
        _skip(run, path, f"{path}: not a regular file")
        return
    run.stat_of[path] = (st.st_size, st.st_mtime_ns)
    prev = run.known.get(path) or run.bad.get(path)
    if prev is None:
        run.todo.append((path, None, False))
        return
    h_prev, size, mt = (prev[1], prev[2], prev[3]) if path in run.known else prev[:3]
    if (size, mt) == run.stat_of[path]:
        run.todo.append((path, None, True))
        return
    try:
        h = stamp_of(path, max_bytes).hash
    except FileUnreadable as e:
        _skip(run, path, " ".join(str(e).split()))
        return
    if h == h_prev:
        table = "clips" if path in run.known else "skipped"
        run.db.execute(f"UPDATE {table} SET size=?, mtime_ns=? WHERE path=?", (*run.stat_of[path], path))
        run.todo.append((path, h, True))
        return
    run.todo.append((path, h, False))


def _drop_vanished(run):
    """Remove the clips and skipped files no longer among the inputs."""
    for path in sorted(set(run.known) - run.wanted):
        cid, _, _, _, sig = run.known[path]
        run.db.execute("DELETE FROM clips WHERE id=?", (cid,))
        run.touched.add(sig)
        run.rep.removed.append(path)
        run.note("removed", path, "no longer among the inputs: removed")
    for path in sorted(set(run.bad) - run.wanted):
        run.db.execute("DELETE FROM skipped WHERE path=?", (path,))


def _to_read(run):
    """[(path, hash or None)] of the queued files to read; the unchanged ones reported
    (a skipped one by its stored error), an unchanged clip under a new label re-tagged."""
    db, to_read = run.db, []
    for path, h, same in run.todo:
        if same and path in run.bad:
            err = run.bad[path][3]
            run.rep.skipped.append({"path": path, "error": err, "unchanged": True})
            run.note("skipped", path, err)
        elif same:
            run.rep.unchanged += 1
            run.note("unchanged", path, None)
            if run.labels[path] != db.execute("SELECT label FROM clips WHERE path=?", (path,)).fetchone()[0]:
                tags, words = path_tags(run.labels[path])
                db.execute("UPDATE clips SET label=?, tags=?, words=? WHERE path=?",
                           (run.labels[path], json.dumps(tags), json.dumps(words), path))
                run.touched.add(run.known[path][4])
        else:
            to_read.append((path, h))
    return to_read


def _read_files(run, to_read, read, map, max_bytes):
    """Read ``to_read`` ([(path, hash or None)]) by ``map(read_clip, ...)`` and store each
    clip, or its error as a skipped file, with the hash, size and modification time of
    the bytes read; a file unreadable now (gone, changed while read) is skipped and its
    rows left as they were."""
    db, rep = run.db, run.rep
    for status, path, payload, stamp in map(read_clip, [(p, read, max_bytes) for p, _ in to_read]):
        if status == "unreadable":
            _skip(run, path, payload)
            continue
        h, size, mt = stamp.hash, stamp.size, stamp.mtime_ns
        if status == "error":
            db.execute("DELETE FROM clips WHERE path=?", (path,))
            if path in run.known:
                run.touched.add(run.known[path][4])
            db.execute("INSERT OR REPLACE INTO skipped(path, hash, size, mtime_ns, error) VALUES (?,?,?,?,?)",
                       (path, h, size, mt, payload))
            rep.skipped.append({"path": path, "error": payload, "unchanged": False})
            run.note("skipped", path, payload)
            continue
        feat, names, roles = payload
        db.execute("DELETE FROM skipped WHERE path=?", (path,))
        store_clip(db, (path, run.labels[path], h, size, mt), feat, (names, roles), run.known.get(path))
        run.touched.add(feat.signature)
        if path in run.known:
            run.touched.add(run.known[path][4])
        rep.read.append(path)
        rep.frames_read += feat.frames
        run.note("read", path, None)


def _search_signatures(lib, sigs, search):
    """Search again the transitions out of the clips of each signature of ``sigs`` from
    their stored features (or drop a skeleton with no clip left), storing each
    signature's rows in turn. With ``search.jobs`` > 1 a signature's search runs in a
    thread while the previous one's rows are inserted (the insert is a serial third of
    the work): the same statements in the same order as one worker."""
    if search.jobs <= 1:
        for sig in sigs:
            _store_signature(lib, sig, *_signature_features(lib, sig, search))
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as ex:
        pending = None
        for sig in sigs:
            feats, kept = _signature_features(lib, sig, search, ex.submit)
            if pending is not None:
                _store_signature(lib, *pending)
            pending = (sig, feats, kept)
        if pending is not None:
            _store_signature(lib, *pending)


def _signature_features(lib, sig, search, submit=None):
    """(features, kept) of the clips of ``sig``: the search of their transitions
    (``library.candidates.Kept``), or a Future of it from ``submit``; (None, None)
    without clips. Reads only."""
    tags = {cid: json.loads(t) for cid, t in lib.db.execute("SELECT id, tags FROM clips WHERE signature=?", (sig,))}
    if not tags:
        return None, None
    feats = lib.features(tags)
    if submit is None:
        return feats, search_transitions(feats, tags, search)
    return feats, submit(search_transitions, feats, tags, search)


def _store_signature(lib, sig, feats, kept):
    """Replace the transitions out of the clips of ``sig`` by ``kept`` (None: the
    signature has no clip left, its skeleton goes; a Future: its result)."""
    db = lib.db
    db.execute("DELETE FROM transitions WHERE from_clip IN (SELECT id FROM clips WHERE signature=?)", (sig,))
    if feats is None:
        db.execute("DELETE FROM skeletons WHERE signature=?", (sig,))
        return
    store_transitions(db, feats, kept.result() if hasattr(kept, "result") else kept)
