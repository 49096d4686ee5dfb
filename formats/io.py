"""Load, save and read back motions by file extension (atomic output: ``formats.atomic``)."""

import os
from pathlib import Path

from mocapfit.errors import InputError, MissingFileError
from mocapfit.formats.bvh import read_bvh, write_bvh
from mocapfit.formats.usd import check_written, read_usd, write_usd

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
    """Read a motion from a BVH or USD file (by extension). USD options: ``skeleton``.
    A file that does not exist raises MissingFileError (an InputError that is also a
    FileNotFoundError)."""
    kind = _kind(path)
    try:
        return read_bvh(path) if kind == "bvh" else read_usd(path, **options)
    except InputError as e:
        if e.line is None and e.field is None and not os.path.lexists(path):
            raise MissingFileError(e.message, e.path) from None
        raise


def save_motion(motion, path, name=None, **options):
    """Write a motion to BVH or USD (by extension), atomically. name: the path the file
    will have when ``path`` is a temporary of it (see ``write_usd``)."""
    kind = _kind(path)
    if kind == "bvh":
        return write_bvh(motion, path)
    return write_usd(motion, path, name=name, **options)


def check_motion_paths(paths):
    """InputError naming the first of ``paths`` whose extension is not a motion format,
    before any work is done."""
    for p in paths:
        _kind(p)


def verify_written(tmp, shown):
    """Read back a just-written motion file (by extension; other kinds are not checked)
    so that a truncated write (a full disk) is an error, not a broken output: the
    ``verify`` of a job's ``atomic.output_transaction``. ``shown``: the path a message names."""
    kind = Path(tmp).suffix.lower()
    if kind not in BVH_EXTENSIONS + USD_EXTENSIONS:
        return
    check = read_bvh if kind in BVH_EXTENSIONS else check_written  # USD: opens the stage, finds its skeletons
    try:
        check(tmp)
    except InputError as e:
        raise InputError(f"the written file does not read back ({e.message})", shown) from None
