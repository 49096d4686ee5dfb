"""Atomic output: every file is written to a hidden temporary beside it and renamed
into place, so a half-written file never exists under a user's name.

``atomic_output`` / ``write_text_atomic`` for one file; ``output_transaction`` (over
``Outputs``) for every file of a job at once: checked before any work, verified, then
renamed together, or none. Knows no file format: the read-back check is passed in
(``formats.io.verify_written``).
"""

import array
import contextlib
import os
import re
from pathlib import Path

try:
    import fcntl
except ImportError:  # not a Unix: no inode flags to read
    fcntl = None

from mocapfit.errors import InputError, MissingFileError


def output_folder(path):
    """The folder ``path`` will be written in; InputError naming it if it is missing, or
    if it takes new files but never lets one be replaced or removed (append-only)."""
    directory = Path(path).parent
    if not directory.is_dir():
        raise InputError("output folder does not exist" if not directory.exists() else "is not a folder",
                         directory)
    flag = _locked(directory)
    if flag:
        raise InputError(f"cannot write in {directory}: the folder is {flag} (chattr +{flag[0]}): its files "
                         "cannot be replaced or removed", path)
    return directory


# Linux's inode flags (FS_IOC_GETFLAGS): in an append-only folder a temporary can be
# made but never renamed or removed, so it is refused before anything is made there.
_FS_IOC_GETFLAGS = 0x80086601
_LOCK_FLAGS = ((0x10, "immutable"), (0x20, "append-only"))


def _locked(directory):
    """"append-only" or "immutable" where the folder has that flag, else None (also
    where flags cannot be read: other systems, other file systems)."""
    if fcntl is None or not hasattr(os, "O_DIRECTORY"):
        return None
    try:
        fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return None
    try:
        buf = array.array("i", [0, 0])  # the kernel writes an int; the ioctl's size says long
        fcntl.ioctl(fd, _FS_IOC_GETFLAGS, buf, True)
    except OSError:
        return None
    finally:
        os.close(fd)
    return next((name for bit, name in _LOCK_FLAGS if buf[0] & bit), None)


def _remove(names):
    """Remove the temporaries ``names``; whatever the file system says (gone already, a
    read-only or vanished folder), never raise: a cleanup must not hide the error that
    caused it."""
    for name in names:
        with contextlib.suppress(OSError):
            os.unlink(name)


# Temporaries are named ".<name>.mocapfit-<pid>-<random><ext>": hidden, recognisable, and
# carrying the writer's process id, so a later run can remove those a killed run left
# (its pid is gone) without touching a live run's.
_TEMP_TAG = ".mocapfit-"
_TEMP_RE = re.compile(r"^\..*\.mocapfit-(\d+)-[0-9a-f]{8}[^/]*$")


def _create_temp(path, record):
    """Create an empty temporary file beside ``path`` (same extension, the user's usual
    mode) and return its name. ``record(name)`` is called before the file is created,
    so that a signal arriving at any moment leaves no file its owner does not know of.
    InputError naming ``path`` if the folder refuses."""
    path = Path(path)
    directory = output_folder(path)
    # The temporary's name must fit where the target's does (NAME_MAX, often 255 bytes).
    prefix = f".{path.name[:80]}{_TEMP_TAG}{os.getpid()}-"
    while True:
        # (os.urandom is what secrets.token_hex reads; importing secrets costs 7 ms of every start)
        tmp = str(directory / f"{prefix}{os.urandom(4).hex()}{path.suffix[:16]}")
        record(tmp)
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))  # the umask applies
            return tmp
        except FileExistsError:
            continue
        except OSError as e:
            raise InputError(f"cannot write in {directory}: {e.strerror}", path) from None


def _check_name_length(path, directory):
    """InputError before any work when the file name does not fit the folder's limit."""
    name = os.fsencode(Path(path).name)
    try:
        limit = os.pathconf(directory, "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    if len(name) > limit:
        raise InputError(f"file name too long ({len(name)} bytes; this folder allows {limit})", path)


def remove_stale_temporaries(directory):
    """Remove the temporaries that killed mocapfit runs left in ``directory`` (their
    process no longer exists); returns their names. Files of live runs and every other
    file are left alone."""
    removed = []
    try:
        names = os.listdir(directory)
    except OSError:
        return removed
    for name in names:
        m = _TEMP_RE.match(name)
        if m is None or _alive(int(m.group(1))):
            continue
        with contextlib.suppress(OSError):
            os.unlink(os.path.join(directory, name))
            removed.append(name)
    return removed


def _alive(pid):
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


@contextlib.contextmanager
def atomic_output(path):
    """Yield a temporary path beside ``path`` (same extension); on success rename it
    onto ``path``, on any error remove it, so a half-written file never exists."""
    _check_name_length(path, output_folder(path))
    made = []
    try:
        tmp = _create_temp(path, made.append)
        yield tmp
        _replace(tmp, path)
    except OSError as e:
        _remove(made)
        if e.filename not in (None, *made) or not e.strerror:
            raise
        raise InputError(f"cannot write the file: {e.strerror}", path) from None  # a full disk, a quota
    except BaseException:
        _remove(made)
        raise


def _replace(tmp, path):
    try:
        os.replace(tmp, path)
    except OSError as e:
        raise InputError(f"cannot write the file: {e.strerror}", path) from None


def write_text_atomic(path, text):
    """Write ``text`` to ``path`` atomically, LF line endings, UTF-8."""
    with atomic_output(path) as tmp:
        try:
            with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(text)
        except OSError as e:  # a full disk, a quota
            raise InputError(f"cannot write the file: {e.strerror}", path) from None


# ------------------------------------------------------------------ job outputs as one
def file_keys(path):
    """What identifies the file ``path`` names: its real path (``x/../a.bvh`` is
    ``a.bvh``, a symlink its target) and, when it exists, its inode (a hard link).
    Two paths name one file when their keys meet."""
    keys = [os.path.realpath(path)]
    with contextlib.suppress(OSError, ValueError):
        st = os.stat(path)
        keys.append((st.st_dev, st.st_ino))
    return keys


def _same_file(a, b):
    return not set(file_keys(a)).isdisjoint(file_keys(b))


def check_outputs(paths, inputs=()):
    """The output paths of ``paths`` (None and '-', stdout, left out) as strings, once
    each is checked as :class:`Outputs` checks them, before any work and without making
    a file: its folder exists and takes new files (not append-only), it is no folder,
    its name fits, and it is neither another output nor one of ``inputs`` by any name.
    For a writer that makes its file itself (``mocapfit render``)."""
    paths = [str(p) for p in paths if p not in (None, "-")]
    for k, p in enumerate(paths):
        directory = output_folder(p)
        if os.path.isdir(p):
            raise InputError("is a folder, not a file that can be written", p)
        _check_name_length(p, directory)
        for q in paths[:k]:
            if _same_file(p, q):
                raise InputError(f"named twice as an output (also as '{q}')", p)
        for q in inputs:
            if q not in (None, "-") and _same_file(p, str(q)):
                raise InputError(f"is also an input ('{q}'): refusing to overwrite it", p)
    return paths


class Outputs:
    """Every file one job writes, as one transaction (use :func:`output_transaction`).

    Checked before any work: each folder exists and takes a new file (a temporary is
    created there at once), no output is an input or another output. The job writes
    each output to ``temp(path)``; at the end each is checked (``verify(tmp, path)``,
    which raises on a bad one: ``formats.io.verify_written`` reads motion files back),
    and only then all are renamed into place. On any failure no output exists and no file that
    was there before was touched.
    """

    def __init__(self, paths, inputs=(), verify=None):
        self.paths = check_outputs(paths, inputs)
        self._verify = verify
        self._temps = {}
        self._made = []  # every temporary name, recorded before its file is created
        try:
            for p in self.paths:
                remove_stale_temporaries(os.path.dirname(os.path.abspath(p)))
                self._temps[p] = _create_temp(p, self._made.append)
        except BaseException:
            self.abort()
            raise

    def temp(self, path):
        """The temporary file to write ``path``'s content to."""
        return self._temps[str(path)]

    def commit(self):
        for p, tmp in self._temps.items():
            try:
                empty = os.path.getsize(tmp) == 0
            except OSError as e:
                raise InputError(f"cannot write the file: {e.strerror}", p) from None
            if empty:
                raise InputError("nothing was written to this output", p)
            if self._verify is not None:
                self._verify(tmp, p)
        # A file an output replaces is kept under a hard link until every rename has
        # succeeded, so a rename failing half-way (the folder changed under us) puts
        # the earlier ones back: existing files are never lost to a failed job.
        done = []
        try:
            for p, tmp in self._temps.items():
                backup = None  # p is new: a rollback removes it
                if os.path.isfile(p):
                    backup = _create_temp(p, self._made.append)
                    try:
                        os.unlink(backup)
                        os.link(p, backup)
                    except OSError:  # no hard links here (FAT, some network shares)
                        backup = False  # p existed; a rollback cannot restore it
                _replace(tmp, p)
                done.append((p, backup))
        except BaseException:
            for p, backup in reversed(done):
                with contextlib.suppress(OSError):
                    if backup is None:
                        os.unlink(p)
                    elif backup:
                        os.replace(backup, p)
            raise
        for _, backup in done:
            if backup:
                with contextlib.suppress(OSError):
                    os.unlink(backup)
        self._temps, self._made = {}, []

    def abort(self):
        _remove(self._made)
        self._temps, self._made = {}, []

    def as_input_error(self, e):
        """The one line for an error raised while writing this job's temporaries: a
        temporary's name replaced by the output's (a writer names the file it was given);
        the file system's refusal (a full disk, a read-only folder) made an InputError.
        None for anything else."""
        shown = {tmp: p for p, tmp in self._temps.items()}
        if isinstance(e, InputError):
            return InputError(e.message, shown[e.path], e.line, e.field) if e.path in shown else None
        if not isinstance(e, OSError) or not e.strerror:
            return None
        if e.filename is None:
            return InputError(f"cannot write the file: {e.strerror}", ", ".join(self.paths))
        if e.filename in shown:
            return InputError(f"cannot write the file: {e.strerror}", shown[e.filename])
        return (MissingFileError if isinstance(e, FileNotFoundError) else InputError)(e.strerror, e.filename)


@contextlib.contextmanager
def output_transaction(paths, inputs=(), verify=None):
    """``with output_transaction(outputs, inputs, verify) as out: write to out.temp(p)``:
    see :class:`Outputs`. None and '-' (stdout) among ``paths`` are skipped."""
    out = Outputs(paths, inputs, verify)
    try:
        yield out
        out.commit()
    except BaseException as e:
        better = out.as_input_error(e)
        out.abort()
        if better is not None:
            raise better from None
        raise
