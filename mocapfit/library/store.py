"""The library file: one SQLite database (the standard library's ``sqlite3``; a
database, not a motion file format), schema version ``SCHEMA_VERSION``, tables as
``SCHEMA`` documents them (docs/library.md, "The library file"), and :class:`Library`,
its reader; :func:`store_clip` and :func:`store_transitions` write it for the index.

Feature arrays are stored as float32 blobs; times are seconds; "file frames" are
0-based frames of a clip at its own rate.
"""

import hashlib
import inspect
import itertools
import json
import os
import sqlite3
import stat
import time
from collections import namedtuple
from fractions import Fraction

import numpy as np

from mocapfit.errors import MocapfitError

from .features import DEFAULT_GAIT_CYCLE, FEATURE_RATE, WINDOW_SAMPLES, ClipFeatures, sample_time_of
from .motion import tag_runs, tag_seconds
from .tags import clip_matches, known_tags, path_tags

SCHEMA_VERSION = 2
HASH_CHUNK = 1 << 20  # bytes read at a time for a file's hash
# A clip file larger than this is not read (a library holds takes, not 30 GB dumps; a
# link to /dev/zero is refused as not a regular file before this).
MAX_FILE_BYTES = 1 << 30
# Seconds a command waits for another one writing the library (an index) to finish.
LOCK_TIMEOUT = 60.0
SQL_CHUNK = 500  # ids bound per query (SQLite allows 999 at least)

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS skeletons (
    signature TEXT PRIMARY KEY,   -- sha1 of parents + body roles per joint
    joints INTEGER NOT NULL,
    names TEXT NOT NULL,          -- JSON: joint names of the first clip seen
    roles TEXT NOT NULL           -- JSON: per joint [side, role, index] or null
);
CREATE TABLE IF NOT EXISTS clips (
    id INTEGER PRIMARY KEY,
    path TEXT NOT NULL UNIQUE,    -- absolute path
    label TEXT NOT NULL,          -- the path the tags were read from (relative to its root)
    hash TEXT NOT NULL,           -- sha256 of the file's bytes
    size INTEGER NOT NULL,
    mtime_ns INTEGER NOT NULL,
    signature TEXT NOT NULL REFERENCES skeletons(signature),
    joints INTEGER NOT NULL,
    fps REAL NOT NULL,
    frame_time TEXT NOT NULL,     -- exact, as a fraction "83333/10000000"
    frames INTEGER NOT NULL,
    duration REAL NOT NULL,       -- seconds, first to last frame
    first_frame INTEGER NOT NULL, -- calibration frames skipped (feature sample 0's frame)
    body_height REAL,             -- file units (null: no body)
    up_axis TEXT,
    gait_cycle REAL,              -- seconds (median between left-foot plants; 1.0 if none)
    tags TEXT NOT NULL,           -- JSON list: walk, run, turn, turn-left, styles ...
    words TEXT NOT NULL,          -- JSON list: every word of the label
    note TEXT,                    -- why a clip has no features (no legs, too short)
    indexed_at REAL NOT NULL      -- unix time the file was read
);
CREATE TABLE IF NOT EXISTS features (
    clip_id INTEGER PRIMARY KEY REFERENCES clips(id) ON DELETE CASCADE,
    samples INTEGER NOT NULL,     -- S: samples at FEATURE_RATE from first_frame
    points INTEGER NOT NULL,      -- P: body joints
    dims INTEGER NOT NULL,        -- D: pose vector length
    positions BLOB NOT NULL,      -- float32 (S, P, 3), canonical (Y up, floor 0, body heights)
    velocities BLOB NOT NULL,     -- float32 (S, P, 3), body heights per second
    pose BLOB NOT NULL            -- float32 (S - WINDOW_SAMPLES + 1, D)
);
CREATE TABLE IF NOT EXISTS motion (
    clip_id INTEGER PRIMARY KEY REFERENCES clips(id) ON DELETE CASCADE,
    samples INTEGER NOT NULL,     -- S, as features.samples
    flags BLOB NOT NULL,          -- int32 (S,): per sample, bit i set = library_motion.MOTION_TAGS[i]
    heading BLOB NOT NULL,        -- float32 (S,): pelvis heading, radians, unwrapped, counter-clockwise from above
    travel BLOB NOT NULL,         -- float32 (S,): cumulative pelvis ground path, body heights
    units TEXT NOT NULL,          -- units class: the file's unit or the guess from the body height (cm, m, ...)
    meters_per_unit REAL,         -- the file's own (null: unknown)
    proportions TEXT NOT NULL     -- JSON: rest spans over the leg length (library_features.PROPORTION_SPANS)
);
CREATE TABLE IF NOT EXISTS transitions (
    id INTEGER PRIMARY KEY,
    from_clip INTEGER NOT NULL REFERENCES clips(id) ON DELETE CASCADE,
    from_frame INTEGER NOT NULL,  -- file frame of A where the blend starts
    from_time REAL NOT NULL,
    to_clip INTEGER NOT NULL REFERENCES clips(id) ON DELETE CASCADE,
    to_frame INTEGER NOT NULL,    -- file frame of B blended first
    to_time REAL NOT NULL,
    to_tag TEXT NOT NULL,         -- the tag whose tree found it ("" untagged)
    cost REAL NOT NULL            -- rms mismatch in body heights (the stitch's cost)
);
CREATE INDEX IF NOT EXISTS transitions_from ON transitions(from_clip, cost);
CREATE INDEX IF NOT EXISTS transitions_to ON transitions(to_clip);
CREATE TABLE IF NOT EXISTS skipped (
    path TEXT PRIMARY KEY, hash TEXT NOT NULL, size INTEGER NOT NULL, mtime_ns INTEGER NOT NULL,
    error TEXT NOT NULL
);
"""



def file_hash(path):
    """sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(HASH_CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


class FileUnreadable(MocapfitError):
    """A clip file that cannot be read as it is now (gone, not a regular file, too large,
    changed while it was read): one line, the file is skipped and the run goes on."""


# What a read saw of a file: sha256 of the bytes read, their count, the modification
# time (ns) and ``ident`` (device, inode, size, mtime, ctime) to tell whether the file
# is still the one read.
Stamp = namedtuple("Stamp", "hash size mtime_ns ident")


def _ident(st):
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def _kind(mode):
    for test, what in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return "not a regular file"


def _open_regular(path, max_bytes):
    """(fd, stat) of ``path`` opened for reading without blocking (a FIFO opens at once)
    when it is a regular file of at most ``max_bytes``; else FileUnreadable."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise FileUnreadable(f"{path}: {e.strerror}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise FileUnreadable(f"{path}: {_kind(st.st_mode)}, not a regular file")
    if st.st_size > max_bytes:
        os.close(fd)
        raise FileUnreadable(f"{path}: {st.st_size} bytes, more than the {max_bytes} a library clip may have")
    return fd, st


def snapshot(path, max_bytes=MAX_FILE_BYTES):
    """(bytes, Stamp) of the regular file ``path``, read once through one descriptor: the
    hash is of exactly these bytes. FileUnreadable when it is not a regular file, is
    larger than ``max_bytes``, cannot be opened or changes size while read."""
    fd, st = _open_regular(path, max_bytes)
    buf = bytearray(st.st_size + 1)  # one byte more: a file that grew is seen
    view, n = memoryview(buf), 0
    try:
        while n < len(buf):
            got = os.readv(fd, [view[n:]])
            if not got:
                break
            n += got
    except OSError as e:
        raise FileUnreadable(f"{path}: {e.strerror}") from None
    finally:
        view.release()
        os.close(fd)
    if n != st.st_size:
        raise FileUnreadable(f"{path}: changed while it was read")
    del buf[n:]
    data = bytes(buf)
    return data, Stamp(hashlib.sha256(data).hexdigest(), st.st_size, st.st_mtime_ns, _ident(st))


def stamp_of(path, max_bytes=MAX_FILE_BYTES):
    """The Stamp of the regular file ``path``, hashed in chunks (nothing kept); the
    same refusals as :func:`snapshot`."""
    fd, st = _open_regular(path, max_bytes)
    h = hashlib.sha256()
    try:
        with os.fdopen(fd, "rb", closefd=True) as f:
            for chunk in iter(lambda: f.read(HASH_CHUNK), b""):
                h.update(chunk)
    except OSError as e:
        raise FileUnreadable(f"{path}: {e.strerror}") from None
    if not still_same(path, _ident(st)):
        raise FileUnreadable(f"{path}: changed while it was read")
    return Stamp(h.hexdigest(), st.st_size, st.st_mtime_ns, _ident(st))


def still_same(path, ident):
    """Whether ``path`` is still the file ``ident`` (a Stamp's) describes: same device,
    inode, size, modification and change time (a rename over it, a rewrite in place or
    a ``touch`` back to the old time all change one)."""
    try:
        return _ident(os.stat(path)) == ident
    except OSError:
        return False


def _takes_bytes(read):
    """Whether the reader is ``read(path, data)`` (parses the bytes given) rather than
    ``read(path)``."""
    try:
        params = inspect.signature(read).parameters.values()
    except (TypeError, ValueError):
        return False
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 2 or any(p.kind == p.VAR_POSITIONAL for p in params)


def parse_snapshot(path, read, data, stamp):
    """The Motion of ``path`` whose bytes ``data`` (Stamp ``stamp``) were read by
    :func:`snapshot`: ``read(path, data)`` parses these very bytes (a USD reader may
    still open the path); a ``read(path)`` reads the file again. Either way the file
    must then still be the one hashed, whatever the read gave (else FileUnreadable: it
    changed while it was read)."""
    gone = FileUnreadable(f"{path}: changed while it was read")
    try:
        motion = read(path, data) if _takes_bytes(read) else read(path)
    except Exception:
        if not still_same(path, stamp.ident):
            raise gone from None
        raise
    if not still_same(path, stamp.ident):
        raise gone
    return motion


def read_stamped(path, read, max_bytes=MAX_FILE_BYTES):
    """(Motion, Stamp) of ``path``: :func:`snapshot` then :func:`parse_snapshot`."""
    data, st = snapshot(path, max_bytes)
    return parse_snapshot(path, read, data, st), st


def indexed_reader(library, read):
    """A ``read(path) -> Motion`` for the clips of ``library`` (a path or Library) that
    refuses, in one MocapfitError naming the file and ``mocapfit index`` as the fix, a
    file whose size, modification time or contents are no longer as indexed (the stitch
    would cut another take at the planned frames); ``read`` is ``read(path, data)`` or
    ``read(path)`` as for :func:`read_stamped`."""
    own = not isinstance(library, Library)
    lib = Library(library) if own else library
    try:
        stored = {p: (h, size, mt) for p, h, size, mt in lib.db.execute("SELECT path, hash, size, mtime_ns FROM clips")}
    finally:
        if own:
            lib.close()
    name = lib.path

    def changed(path, why):
        return MocapfitError(f"{path}: {why} since it was indexed into {name}: run mocapfit index on it again")

    def read_indexed(path):
        path = os.path.abspath(str(path))
        if path not in stored:
            raise MocapfitError(f"{path}: not a clip of {name} (see mocapfit library LIB list)")
        h, size, mt = stored[path]
        try:
            st = os.stat(path)
        except OSError as e:
            raise changed(path, f"{e.strerror.lower()}") from None
        if (st.st_size, st.st_mtime_ns) != (size, mt):
            raise changed(path, "its size or modification time changed")
        try:
            motion, now = read_stamped(path, read)
        except FileUnreadable as e:
            raise changed(path, str(e).removeprefix(f"{path}: ")) from None
        if (now.hash, now.size, now.mtime_ns) != (h, size, mt):
            raise changed(path, "its contents changed")
        return motion

    return read_indexed


def _guard(connection, method, *args):
    """``method(*args)`` with its SQLite error made one MocapfitError naming the library of
    ``connection`` (a ``_Connection``)."""
    try:
        return method(*args)
    except sqlite3.Error as e:
        raise library_error(connection.path, e, connection.timeout) from None


class _Cursor(sqlite3.Cursor):
    """A cursor whose SQLite errors are one-line MocapfitErrors naming the library."""

    def execute(self, *args):
        return _guard(self.connection, super().execute, *args)

    def __next__(self):
        return _guard(self.connection, super().__next__)

    def fetchone(self):
        return _guard(self.connection, super().fetchone)

    def fetchmany(self, *args):
        return _guard(self.connection, super().fetchmany, *args)

    def fetchall(self):
        return _guard(self.connection, super().fetchall)


class _Connection(sqlite3.Connection):
    """The library's connection: every SQLite error (a damaged file, a read-only one, a
    full disk, another writer past LOCK_TIMEOUT) becomes one MocapfitError naming the
    library, whichever command or module runs the query."""

    path = "<library>"
    timeout = LOCK_TIMEOUT

    def cursor(self, factory=_Cursor):
        return super().cursor(factory)

    def execute(self, *args):
        return _guard(self, self.cursor().execute, *args)

    def executemany(self, *args):
        return _guard(self, super().executemany, *args)

    def executescript(self, *args):
        return _guard(self, super().executescript, *args)

    def commit(self):
        return _guard(self, super().commit)

    def rollback(self):
        return _guard(self, super().rollback)


def library_error(path, e, timeout=LOCK_TIMEOUT):
    """One line for SQLite error ``e`` on the library ``path`` (``timeout``: the seconds
    waited for a lock): what happened and what to do."""
    text = " ".join(str(e).split()) or type(e).__name__
    low = text.lower()
    if "locked" in low or "busy" in low:
        what = (f"another mocapfit command is writing this library (waited {timeout:g} s): "
                "try again when it ends")
    elif "readonly" in low or "read-only" in low:
        what = f"the library cannot be written ({text})"
    elif "full" in low:
        what = f"the disk is full ({text}): the library is left as it was"
    elif any(w in low for w in ("malformed", "not a database", "no such table", "no such column", "corrupt")):
        what = f"the library is damaged ({text}): index again into a new file"
    else:
        what = f"library error ({text})"
    return MocapfitError(f"{path}: {what}")


def _blob(a):
    """An array's float32 bytes (C order)."""
    return np.ascontiguousarray(a, dtype=np.float32).tobytes()


def _array(b, shape):
    """A float32 array of ``shape`` over blob ``b`` (read-only)."""
    return np.frombuffer(b, dtype=np.float32).reshape(shape)


def _ints(b, n):
    """An int32 array (n,) over blob ``b`` (read-only)."""
    return np.frombuffer(b, dtype=np.int32).reshape(n)


class Library:
    """An index file (SQLite). ``Library(path)`` opens one (``create=True`` makes it);
    a file of another schema version is refused in one line."""

    def __init__(self, path, create=False, timeout=LOCK_TIMEOUT):
        self.path = str(path)
        if not create and not os.path.isfile(self.path):
            raise MocapfitError(f"{self.path}: no such library (make one with mocapfit index)")
        try:
            self.db = sqlite3.connect(self.path, timeout=timeout, factory=_Connection)
            self.db.path, self.db.timeout = self.path, timeout
            self.db.execute("PRAGMA foreign_keys = ON")
            have = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except (sqlite3.Error, MocapfitError) as e:
            if hasattr(self, "db"):
                self.db.close()
            if "not a database" in str(e):
                raise MocapfitError(f"{self.path}: not a mocapfit library (file is not a database)") from None
            raise library_error(self.path, e) if isinstance(e, sqlite3.Error) else e from None
        if "meta" in have:
            row = self.db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            version = int(row[0]) if row else None
            if version != SCHEMA_VERSION:
                self.db.close()
                raise MocapfitError(f"{self.path}: library schema version {version}, this mocapfit reads "
                                    f"version {SCHEMA_VERSION}: index again into a new file")
        elif have:
            self.db.close()
            raise MocapfitError(f"{self.path}: an SQLite file that is not a mocapfit library")
        elif not create:
            self.db.close()
            raise MocapfitError(f"{self.path}: an empty file, not a mocapfit library")
        else:
            try:
                self.db.executescript(SCHEMA)
                self.set_meta(schema_version=SCHEMA_VERSION, feature_rate=FEATURE_RATE, window_samples=WINDOW_SAMPLES,
                              created=time.time())
                self.db.commit()
            except BaseException:  # a full disk, Ctrl-C: the file is not left open
                self.db.close()
                raise

    def close(self):
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def set_meta(self, **values):
        """Store ``meta`` rows (strings as they are, other values as JSON)."""
        for k, v in values.items():
            self.db.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)",
                            (k, v if isinstance(v, str) else json.dumps(v)))

    def meta(self):
        """The ``meta`` table as a dict (JSON values decoded)."""
        out = {}
        for k, v in self.db.execute("SELECT key, value FROM meta"):
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out

    # -- reading ---------------------------------------------------------------------
    _CLIP_COLS = ("id", "path", "label", "hash", "signature", "joints", "fps", "frame_time", "frames", "duration",
                  "first_frame", "body_height", "up_axis", "gait_cycle", "tags", "words", "note")

    def _clip_row(self, row):
        d = dict(zip(self._CLIP_COLS, row))
        d["tags"], d["words"] = json.loads(d["tags"]), json.loads(d["words"])
        return d

    def clips(self, tag=None, signature=None):
        """Every clip as a dict (id, path, label, hash, signature, fps, frames, duration,
        tags (of the path), motion_tags ({tag: seconds} of its frames), units, ...), by
        path; only those answering ``tag`` / of ``signature`` if given."""
        rows = self._clip_rows()
        if signature is not None:
            rows = [r for r in rows if r["signature"] == signature]
        if tag is not None:
            rows = [r for r in rows if clip_matches(r, tag)]
        return rows

    def _clip_rows(self, ids=None):
        """The :meth:`clips` dicts of every clip, or of the clip ids ``ids`` only, by path."""
        where, args = "", ()
        if ids is not None:
            ids = sorted(set(int(i) for i in ids))  # at most SQL_CHUNK: callers ask for a few
            where, args = f" WHERE id IN ({','.join('?' * len(ids))})", tuple(ids)
        # fetchall: the rows in one call each, not a guarded call per row
        rows = [self._clip_row(r) for r in
                self.db.execute(f"SELECT {', '.join(self._CLIP_COLS)} FROM clips{where} ORDER BY path",
                                args).fetchall()]
        motion = {cid: (_ints(fb, S), units) for cid, S, fb, units in
                  self.db.execute(f"SELECT clip_id, samples, flags, units FROM motion{where.replace('id', 'clip_id')}",
                                  args).fetchall()}
        for r in rows:
            flags, units = motion.get(r["id"], (np.zeros(0, np.int32), "?"))
            r["motion_tags"] = tag_seconds(flags, FEATURE_RATE)
            r["units"] = units
        return rows

    def clip(self, ref):
        """One clip by id, path, label, file name or stem (unique), else MocapfitError."""
        names = self.db.execute("SELECT id, path, label FROM clips ORDER BY path").fetchall()
        if isinstance(ref, int) or (isinstance(ref, str) and ref.isdigit()):
            hit = [r for r in names if r[0] == int(ref)]
        else:
            full = os.path.abspath(str(ref))
            hit = [r for r in names if r[1] == full or r[2] == ref]
            if not hit:
                hit = [r for r in names if os.path.basename(r[1]) == ref]
            if not hit:
                hit = [r for r in names if os.path.splitext(os.path.basename(r[1]))[0] == ref]
        if len(hit) != 1:
            what = "no clip" if not hit else f"{len(hit)} clips ({', '.join(r[2] for r in hit[:4])})"
            raise MocapfitError(f"{self.path}: {what} named '{ref}' (see mocapfit library LIB list)")
        return self._clip_rows([hit[0][0]])[0]

    def features(self, ids=None, poses=True):
        """{clip id: ClipFeatures} of the clips ``ids`` (default all). Without ``poses``
        the body's arrays are left unread, most of a library's bytes: positions and
        velocities (S, 0, 3), pose (S - WINDOW_SAMPLES + 1, 0), for readers of the motion
        only (the planner)."""
        body = "f.positions, f.velocities, f.pose" if poses else "NULL, NULL, NULL"
        sql = ("SELECT c.id, c.signature, c.frames, c.frame_time, c.first_frame, c.body_height, c.up_axis, "
               f"c.gait_cycle, c.note, f.samples, f.points, f.dims, {body}, "
               "m.flags, m.heading, m.travel, m.units, m.meters_per_unit, m.proportions "
               "FROM clips c LEFT JOIN features f ON f.clip_id = c.id LEFT JOIN motion m ON m.clip_id = c.id")
        out = {}
        if ids is None:
            rows = self.db.execute(sql)
        else:  # only the rows asked for (the blobs are most of a library), in chunks of bound ids
            want = sorted(set(int(i) for i in ids))
            rows = (r for k in range(0, len(want), SQL_CHUNK) for r in
                    self.db.execute(f"{sql} WHERE c.id IN ({','.join('?' * len(want[k:k + SQL_CHUNK]))})",
                                    want[k:k + SQL_CHUNK]).fetchall())
        frame_times = {}  # the few frame times' Fractions, parsed once
        for (cid, sig, frames, ft, first, h, up, gait, note, S, P, D, pb, vb, qb,
             mf, mh, mt, units, mpu, props) in rows:
            if S and not poses:
                pos = vel = np.zeros((S, 0, 3), np.float32)
                pose = np.zeros((S - WINDOW_SAMPLES + 1, 0), np.float32)
            elif S:
                pos, vel = _array(pb, (S, P, 3)), _array(vb, (S, P, 3))
                pose = _array(qb, (S - WINDOW_SAMPLES + 1, D))
            else:
                pos = vel = np.zeros((0, 0, 3), np.float32)
                pose = np.zeros((0, 0), np.float32)
            n = S or 0
            flags = _ints(mf, n) if mf is not None else np.zeros(n, np.int32)
            heading = _array(mh, n) if mh is not None else np.zeros(n, np.float32)
            travel = _array(mt, n) if mt is not None else np.zeros(n, np.float32)
            if ft not in frame_times:
                frame_times[ft] = Fraction(ft)
            out[cid] = ClipFeatures(sig, frames, frame_times[ft], first, h, "XYZ".index(up) if up else 1,
                                    gait or DEFAULT_GAIT_CYCLE, pos, vel, pose, note, flags, heading, travel,
                                    units or "?", np.asarray(json.loads(props) if props else [], float), mpu)
        return out

    def frame_tags(self, ref):
        """{motion tag: [[first file frame, last file frame], ...]} of clip ``ref`` (an id,
        or as :meth:`clip`): the runs of its 0.1 s windows carrying each tag, each window
        from half a sample before its frame to half a sample after."""
        cid = int(ref) if isinstance(ref, int) else self.clip(ref)["id"]
        # The clip's columns and its motion flags only: its feature blobs are not needed.
        row = self.db.execute("SELECT c.first_frame, c.frame_time, c.frames, m.samples, m.flags FROM clips c "
                              "LEFT JOIN motion m ON m.clip_id = c.id WHERE c.id = ?", (cid,)).fetchone()
        if row is None:
            raise MocapfitError(f"{self.path}: no clip of id {cid} (see mocapfit library LIB list)")
        first, ft_text, frames, S, fb = row
        if not S:
            return {}
        frame_time = Fraction(ft_text)
        half = 0.5 / FEATURE_RATE
        ft = float(frame_time)
        out = {}
        for tag, rr in tag_runs(_ints(fb, S)).items():
            out[tag] = [[int(max(0, np.ceil((sample_time_of(first, frame_time, a) - half) / ft - 1e-9))),
                         int(min(frames - 1, np.ceil((sample_time_of(first, frame_time, b) + half) / ft - 1e-9) - 1))]
                        for a, b in rr]
        return out

    def known_tags(self):
        """Every tag a query may ask for: the clips' path tags and words, the motion tags
        their frames carry, "turn" where a frame turns (library_tags.known_tags)."""
        return known_tags(self.clips())

    def check_tag(self, tag, what):
        """The clips answering ``tag`` (as :meth:`clips` gives them), or when none does a
        MocapfitError of one line naming ``what`` (the option) and the closest known tag."""
        from .tags import unknown_tag_message

        hit = self.clips(tag=tag)
        if hit:
            return hit
        # Every clip read again only for the error's closest tag.
        raise MocapfitError(unknown_tag_message(tag, self.known_tags(), f"{self.path}: {what}"))

    def transitions(self, ref=None, to_tag=None, limit=None):
        """Transitions out of clip ``ref`` (all clips when None), cheapest first, as dicts
        (from/to clip id and label, frames, times, cost); only into clips answering
        ``to_tag`` if given."""
        sql = ("SELECT t.from_clip, a.label, t.from_frame, t.from_time, t.to_clip, b.label, b.tags, b.words, "
               "t.to_frame, t.to_time, t.to_tag, t.cost FROM transitions t JOIN clips a ON a.id = t.from_clip "
               "JOIN clips b ON b.id = t.to_clip")
        args = ()
        if ref is not None:
            cid = int(ref) if isinstance(ref, int) else self.clip(ref)["id"]
            sql += " WHERE t.from_clip = ?"
            args = (cid,)
        sql += " ORDER BY t.cost, t.from_clip, t.from_frame, t.to_clip, t.to_frame"
        out = []
        seen = set()
        rows = self.db.execute(sql, args)
        answers = None
        if to_tag is not None:
            rows = rows.fetchall()
            # The target clips of these rows only: a clip's rows are a few hundred of a
            # library's million.
            targets = {r[4] for r in rows}
            answers = ({c["id"] for c in self.clips(tag=to_tag)} if len(targets) > SQL_CHUNK else
                       {c["id"] for c in self._clip_rows(targets) if clip_matches(c, to_tag)})
        for a, al, af, at, b, bl, btags, bwords, bf, bt, tag, cost in rows:
            if answers is not None and b not in answers:
                continue
            key = (a, af, b, bf)  # one junction found by the trees of several of B's tags: once
            if key in seen:
                continue
            seen.add(key)
            out.append({"from_clip": a, "from": al, "from_frame": af, "from_time": at,
                        "to_clip": b, "to": bl, "to_frame": bf, "to_time": bt, "to_tag": tag, "cost": cost})
            if limit is not None and len(out) >= limit:
                break
        return out

    RUN_TIMES = {"meta": "key NOT IN ('created', 'updated')"}  # rows a run stamps with its clock

    def digest(self):
        """sha256 hex of the library's contents: every table's rows in id order, without
        the times a run writes (``meta`` created/updated, ``clips.indexed_at``). Two indexes
        of the same files give the same digest, whichever executor read them."""
        h = hashlib.sha256()
        tables = [t for (t,) in self.db.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name")]
        for t in tables:
            cols = [c for _, c, *_ in self.db.execute(f"PRAGMA table_info({t})") if c != "indexed_at"]
            where = f" WHERE {self.RUN_TIMES[t]}" if t in self.RUN_TIMES else ""
            h.update(f"{t}({','.join(cols)})".encode())
            for row in self.db.execute(f"SELECT {', '.join(cols)} FROM {t}{where} ORDER BY rowid"):
                h.update(repr(row).encode())
        return h.hexdigest()

    def counts(self):
        """What an index run reports of the library: clips, frames, seconds, joinable
        clips, skeletons, path tag counts and transitions (the keys of :meth:`stats`
        they share, the same values), from the clips' rows and a count: no motion flags,
        no transition costs."""
        # Every column :meth:`clips` reads, though a few are counted: a library missing
        # one is damaged, and the index run says so in one line (as stats did for it).
        rows = [dict(zip(self._CLIP_COLS, r)) for r in
                self.db.execute(f"SELECT {', '.join(self._CLIP_COLS)} FROM clips ORDER BY path").fetchall()]
        for r in rows:
            r["tags"] = json.loads(r["tags"])  # the one JSON column counted
        return self._counts(rows)

    def _counts(self, clips):
        """:meth:`counts` of ``clips`` (dicts with signature, frames, duration, note and
        tags, by path: the order the seconds are summed in)."""
        tags, sk = {}, {}
        for c in clips:
            for t in c["tags"]:
                tags[t] = tags.get(t, 0) + 1
            sk[c["signature"]] = sk.get(c["signature"], 0) + 1
        names = {s: json.loads(n) for s, n in self.db.execute("SELECT signature, names FROM skeletons")}
        return {
            "clips": len(clips), "frames": int(sum(c["frames"] for c in clips)),
            "seconds": float(sum(c["duration"] for c in clips)),
            "joinable_clips": sum(1 for c in clips if not c["note"]),
            "skeletons": [{"signature": s, "clips": n, "joints": len(names.get(s, [])),
                           "root": (names.get(s) or ["?"])[0]} for s, n in sorted(sk.items())],
            "tags": dict(sorted(tags.items())),
            "transitions": self.db.execute("SELECT COUNT(*) FROM transitions").fetchone()[0],
        }

    def transition_cost(self):
        """{"min", "max", "median"} of the transitions' costs (body heights), None
        without transitions."""
        # One fetch into numpy: the cursor row by row (each row through _Cursor's guard)
        # costs twice as much on 400k transitions, np.array of the row tuples a third more.
        rows = self.db.execute("SELECT cost FROM transitions").fetchall()
        costs = np.fromiter(itertools.chain.from_iterable(rows), float, len(rows))
        if not len(costs):
            return None
        return {"min": float(np.min(costs)), "median": float(np.median(costs)), "max": float(np.max(costs))}

    def stats(self):
        """Counts: clips, frames, seconds, skeletons, tags, motion tags, transitions and
        their costs, skipped files, meta."""
        clips = self.clips()
        counts = self._counts(clips)
        motion_tags = {}
        for c in clips:
            for t, sec in c["motion_tags"].items():
                n, total = motion_tags.get(t, (0, 0.0))
                motion_tags[t] = (n + 1, total + sec)
        skipped = [{"path": p, "error": e} for p, e in self.db.execute("SELECT path, error FROM skipped ORDER BY path")]
        out = {"library": self.path, "schema_version": SCHEMA_VERSION}
        out.update((k, counts[k]) for k in ("clips", "frames", "seconds", "joinable_clips", "skeletons", "tags"))
        out["motion_tags"] = {t: {"clips": n, "seconds": sec} for t, (n, sec) in sorted(motion_tags.items())}
        out["transitions"] = counts["transitions"]
        out["transition_cost"] = self.transition_cost()
        out["skipped"], out["meta"] = skipped, self.meta()
        return out


def store_clip(db, file, feat, rig, prev):
    """Write one clip read from a file (``file``: (path, label, h, size, mt): the path,
    the path its tags come from, its sha256, bytes and mtime in ns) with its ClipFeatures
    ``feat`` and its rig (``rig``: the skeleton's joint names and body roles); ``prev``:
    the clip's row (id first) when it was indexed before (its id is kept, its
    transitions and features dropped). Returns the clip id."""
    (path, label, h, size, mt), (names, roles) = file, rig
    tags, words = path_tags(label)
    db.execute("INSERT OR IGNORE INTO skeletons(signature, joints, names, roles) VALUES (?,?,?,?)",
               (feat.signature, len(names), json.dumps(names), json.dumps(roles)))
    values = (path, label, h, size, mt, feat.signature, len(names), feat.fps, str(feat.frame_time), feat.frames,
              feat.duration, feat.first, feat.height, "XYZ"[feat.up] if feat.height else None, feat.gait_cycle,
              json.dumps(tags), json.dumps(words), feat.note, time.time())
    cols = ("path, label, hash, size, mtime_ns, signature, joints, fps, frame_time, frames, duration, first_frame, "
            "body_height, up_axis, gait_cycle, tags, words, note, indexed_at")
    if prev is not None:
        cid = prev[0]
        db.execute(f"UPDATE clips SET ({cols}) = ({', '.join('?' * len(values))}) WHERE id=?", (*values, cid))
        db.execute("DELETE FROM transitions WHERE from_clip=? OR to_clip=?", (cid, cid))
        db.execute("DELETE FROM features WHERE clip_id=?", (cid,))
    else:
        cid = db.execute(f"INSERT INTO clips({cols}) VALUES ({', '.join('?' * len(values))})", values).lastrowid
    if feat.samples:
        db.execute("INSERT INTO features(clip_id, samples, points, dims, positions, velocities, pose) "
                   "VALUES (?,?,?,?,?,?,?)",
                   (cid, feat.samples, feat.positions.shape[1], feat.pose.shape[1], _blob(feat.positions),
                    _blob(feat.velocities), _blob(feat.pose)))
    _store_motion(db, cid, feat, prev is not None)
    return cid


def _store_motion(db, cid, feat, replace):
    """The clip's ``motion`` row: per-sample motion tags, heading and travel, its units
    class and proportions (what the planner and the queries read of the motion)."""
    if replace:
        db.execute("DELETE FROM motion WHERE clip_id=?", (cid,))
    n = feat.samples
    flags = feat.flags if feat.flags is not None and n else np.zeros(n, np.int32)
    heading = feat.heading if feat.heading is not None and n else np.zeros(n)
    travel = feat.travel if feat.travel is not None and n else np.zeros(n)
    props = [] if feat.proportions is None else [float(x) if np.isfinite(x) else None for x in feat.proportions]
    db.execute("INSERT INTO motion(clip_id, samples, flags, heading, travel, units, meters_per_unit, proportions) "
               "VALUES (?,?,?,?,?,?,?,?)",
               (cid, n, np.ascontiguousarray(flags, dtype=np.int32).tobytes(), _blob(heading), _blob(travel),
                feat.units or "?", feat.meters_per_unit, json.dumps(props)))


def store_transitions(db, feats, kept):
    """Insert the kept transitions ``kept`` (``library.candidates.Kept``) among the clips
    of ``feats`` ({clip id: ClipFeatures}) as ``transitions`` rows, in their order (file
    frames and seconds of both clips, as ``ClipFeatures.sample_frame``/``sample_time``)."""
    if not len(kept):
        return
    ids = np.fromiter(feats, int, len(feats))
    size = int(ids.max()) + 1
    first, step, frames = np.zeros(size), np.ones(size), np.zeros(size, int)
    first[ids] = [feats[c].first for c in ids]
    step[ids] = [float(feats[c].frame_time) for c in ids]
    frames[ids] = [feats[c].frames for c in ids]

    def at(clip, sample):
        t = first[clip] * step[clip] + sample / FEATURE_RATE
        return np.minimum(np.rint(t / step[clip]).astype(int), frames[clip] - 1), t

    fa, ta = at(kept.from_clip, kept.from_sample)
    fb, tb = at(kept.to_clip, kept.to_sample)
    tags = np.asarray(kept.tags, dtype=object)[kept.tag]
    db.executemany(
        "INSERT INTO transitions(from_clip, from_frame, from_time, to_clip, to_frame, to_time, to_tag, "
        "cost) VALUES (?,?,?,?,?,?,?,?)",
        zip(kept.from_clip.tolist(), fa.tolist(), ta.tolist(), kept.to_clip.tolist(), fb.tolist(), tb.tolist(),
            tags.tolist(), kept.cost.tolist()))
