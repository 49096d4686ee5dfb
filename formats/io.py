"""Load and save motions by file extension; atomic writes."""

import contextlib
import os
import tempfile
from pathlib import Path

from mocapfit.errors import InputError

BVH_EXTENSIONS = (".bvh",)
USD_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")


def _kind(path):
    ext = Path(path).suffix.lower()
    if ext in BVH_EXTENSIONS:
        return "bvh"
    if ext in USD_EXTENSIONS:
        return "usd"
    raise InputError(
        f"unknown file type '{ext or '(none)'}', expected one of {', '.join(BVH_EXTENSIONS + USD_EXTENSIONS)}",
        path,
    )


def load_motion(path, **options):
    """Read a motion from a BVH or USD file (by extension). USD options: ``skeleton``."""
    kind = _kind(path)
    if kind == "bvh":
        from .bvh import read_bvh

        return read_bvh(path)
    from .usd import read_usd

    return read_usd(path, **options)


def save_motion(motion, path, **options):
    """Write a motion to BVH or USD (by extension), atomically."""
    kind = _kind(path)
    if kind == "bvh":
        from .bvh import write_bvh

        return write_bvh(motion, path)
    from .usd import write_usd

    return write_usd(motion, path, **options)


def output_folder(path):
    """The folder ``path`` will be written in; InputError naming it if it is missing."""
    directory = Path(path).parent
    if not directory.is_dir():
        raise InputError("output folder does not exist", directory)
    return directory


def check_output_folders(paths):
    """Fail before any work, rather than after writing some of a job's outputs, when
    one of ``paths`` (None and '-' for stdout are skipped) cannot be written."""
    for p in paths:
        if p not in (None, "-"):
            output_folder(p)


@contextlib.contextmanager
def atomic_output(path):
    """Yield a temporary path beside ``path`` (same extension); on success rename it
    onto ``path``, on any error remove it, so a half-written file never exists."""
    path = Path(path)
    directory = output_folder(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=directory)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the user's usual mode
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path, text):
    """Write ``text`` to ``path`` atomically, LF line endings, UTF-8."""
    with atomic_output(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
