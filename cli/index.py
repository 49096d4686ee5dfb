"""``mocapfit index``: build or update a library's transition index (docs/library.md).

    mocapfit index DIR_OR_GLOB_OR_FILE… -o LIB.sqlite [--jobs N] [--scheduler ADDRESS]
        [-k K] [--window SECONDS] [--wait SECONDS] [--json]

Folders are searched recursively for motion files (BVH and USD by extension); a glob is
expanded (``**`` included). Tags come from each file's path below the folder (or the
glob's fixed part); a single file's from its name. The library then holds exactly
these files: a file indexed before and not given now is removed.
"""

import glob
import math
import os

import click

from mocapfit.errors import InputError, MocapfitError

from .common import FiniteFloat, Progress, SchedulerAddress, emit_json, log, quiet_option


def motion_files(sources):
    """``[(path, label)]`` of the motion files named by ``sources`` (folders, globs,
    files), sorted and without repeats; a source naming nothing is an InputError."""
    from mocapfit.formats import BVH_EXTENSIONS, USD_EXTENSIONS

    exts = tuple(e.lower() for e in (*BVH_EXTENSIONS, *USD_EXTENSIONS))
    out, seen = [], set()

    def add(path, label):
        key = os.path.abspath(path)
        if key not in seen:
            seen.add(key)
            out.append((key, label))

    for src in sources:
        src = str(src)
        if os.path.isdir(src):
            found = []
            for root, dirs, files in os.walk(src):
                dirs.sort()
                found += [os.path.join(root, f) for f in sorted(files) if f.lower().endswith(exts)]
            if not found:
                raise InputError("no motion files (.bvh, .usd, .usda, .usdc, .usdz) in this folder", src)
            for p in found:
                add(p, os.path.relpath(p, src))
        elif glob.has_magic(src):
            hits = sorted(p for p in glob.glob(src, recursive=True) if os.path.isfile(p) and p.lower().endswith(exts))
            if not hits:
                raise InputError("no motion file matches this pattern", src)
            parts = src.split(os.sep)
            fixed = os.sep.join(parts[:next(i for i, p in enumerate(parts) if glob.has_magic(p))]) or "."
            for p in hits:
                add(p, os.path.relpath(p, fixed))
        elif os.path.isfile(src):
            add(src, os.path.basename(src))
        else:
            raise InputError("no such file or folder", src)
    return out


def read_motion_bytes(path, data):
    """The index's and the library stitch's reader: a BVH clip parsed from the very bytes
    the library hashed (``data``); USD opened by path (the caller checks the file is
    still the one hashed)."""
    from mocapfit.formats import BVH_EXTENSIONS, load_motion
    from mocapfit.formats.bvh import parse_bvh

    if str(path).lower().endswith(BVH_EXTENSIONS):
        return parse_bvh(data, path)
    return load_motion(path)


_FS_IOC_GETFLAGS = 0x80086601  # Linux: the inode flags chattr sets
_APPEND_ONLY_FLAGS = 0x10 | 0x20  # FS_IMMUTABLE_FL, FS_APPEND_FL


def _append_only(folder):
    """Whether ``folder`` is append-only or immutable (chattr +a / +i): files can be
    added but never removed, so SQLite's journal (and a new library's temporary) would
    stay there for good. False where the flags cannot be read."""
    try:
        import array
        import fcntl

        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except (ImportError, OSError):
        return False
    try:
        flags = array.array("i", [0])
        fcntl.ioctl(fd, _FS_IOC_GETFLAGS, flags, True)
        return bool(flags[0] & _APPEND_ONLY_FLAGS)
    except OSError:
        return False
    finally:
        os.close(fd)


def _check_output(path, files):
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise InputError("is a folder: give the library file's name (LIB.sqlite)", path)
    if not os.path.isdir(folder):
        raise InputError("the output folder does not exist", path)
    if not os.access(folder, os.W_OK):
        raise InputError("the output folder is not writable", path)
    if os.path.exists(path) and not os.path.isfile(path):
        raise InputError("is not a regular file: give the library file's name (LIB.sqlite)", path)
    if _append_only(folder):
        raise InputError("the output folder is append-only (files cannot be removed from it, so SQLite's "
                         "journal would stay): index into another folder", path)
    from mocapfit.formats.atomic import file_keys

    mine = set(file_keys(path))  # x/../clip.bvh, a symlink or a hard link of an input too
    if any(mine.intersection(file_keys(p)) for p, _ in files):
        raise InputError("the library would overwrite one of its inputs", path)


def _pool_map(processes):
    """A ``map`` over a local process pool (the batch's workers: forkserver, Ctrl-C
    left to the parent), and its closer."""
    import multiprocessing as mp

    from mocapfit.cli.batch import stop_pool, worker_init

    methods = mp.get_all_start_methods()
    ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
    if ctx.get_start_method() == "forkserver":
        ctx.set_forkserver_preload(["numpy", "scipy.spatial", "mocapfit.library", "mocapfit.formats.bvh"])
    pool = ctx.Pool(processes, initializer=worker_init, initargs=(os.getpid(),))
    state = {"done": False}

    def run(fn, items):
        yield from pool.imap(fn, items, chunksize=1)  # in input order: ids as a local run's
        state["done"] = True

    def close():
        if state["done"]:
            pool.close()
            pool.join()
        else:
            stop_pool(pool)

    return run, close


DASK_BATCH = 8  # files per Dask task: a task costs the scheduler a few ms, a file ~10 ms


def _apply(fn, items):
    """A Dask task: ``fn`` of each of ``items``, in order."""
    return [fn(item) for item in items]


def _dask_map(scheduler):
    """A ``map`` over a Dask cluster (``mocapfit[distributed]``; the files must be
    visible to its workers), and its closer."""
    from mocapfit.cli.batch import dask_client

    client, _ = dask_client(scheduler)

    def run(fn, items):
        items = list(items)
        batches = [items[i:i + DASK_BATCH] for i in range(0, len(items), DASK_BATCH)]
        futures = client.map(_apply, [fn] * len(batches), batches, pure=False)
        for fut in futures:  # in input order: the clips get the ids of a local run
            yield from fut.result()
            fut.release()

    return run, client.close


def _build(output, files, **kw):
    """``library.build_index`` into ``output``; a new library is built in a temporary
    beside it and renamed into place when whole, so that a failed or interrupted first
    index leaves no file (and two first runs at once leave one whole library, each
    run's clips once)."""
    from mocapfit import library
    from mocapfit.formats.atomic import atomic_output, remove_stale_temporaries

    # A killed first index's temporary and its journal (its process is gone) go first.
    remove_stale_temporaries(os.path.dirname(os.path.abspath(output)))
    if os.path.exists(output):
        return library.build_index(output, files, read_motion_bytes, **kw)
    with atomic_output(output) as tmp:
        try:
            return library.build_index(tmp, files, read_motion_bytes, **kw)
        except MocapfitError as e:  # named as the user's file, not its temporary
            raise MocapfitError(str(e).replace(tmp, str(output))) from None


def run_index(sources, output, jobs=1, scheduler=None, k=4, window=1.0, wait=None):
    """Index the motion files of ``sources`` into the library ``output``; returns the
    report dict (``library.IndexReport.to_dict`` plus the library's stats). ``wait``:
    seconds to wait for another index writing ``output`` (default LOCK_TIMEOUT)."""
    from mocapfit import library
    from mocapfit.library import LOCK_TIMEOUT

    files = motion_files(sources)
    _check_output(output, files)
    if scheduler:
        run_map, close = _dask_map(scheduler)
    elif jobs and jobs > 1 and len(files) > 1:
        run_map, close = _pool_map(min(jobs, len(files)))
    else:
        run_map, close = map, (lambda: None)
    with Progress(len(files), "index") as bar:
        def on_file(status, path, message):
            if status in ("skipped", "removed"):
                log(f"{status} {message}" if status == "removed" else f"skipped {message}")
            if status != "removed":
                bar.advance(what=os.path.basename(path))

        try:
            opts = library.IndexOptions(k=k, window_seconds=window, jobs=jobs or 1,
                                        lock_timeout=LOCK_TIMEOUT if wait is None else wait)
            rep = _build(output, files, map=run_map, on_file=on_file, options=opts)
        finally:
            close()
    out = rep.to_dict()
    with library.Library(output) as lib:
        stats = lib.counts()  # what the report keeps of stats(): no costs, no motion flags read
    out["library"] = os.path.abspath(output)
    out["stats"] = stats
    s = rep.seconds
    rate = rep.frames_read / s["read"] if s.get("read") else 0.0
    log(f"index {output}: {rep.clips} clips ({len(rep.read)} read, {rep.unchanged} unchanged, "
        f"{len(rep.removed)} removed, {len(rep.skipped)} skipped), {rep.transitions} transitions, "
        f"{len(stats['skeletons'])} skeletons; {s['total']:.2f} s"
        + (f" ({rate:.0f} frames/s read)" if rep.read else ""))
    return out


def _finite(param, value):
    if value is not None and not math.isfinite(value):
        raise click.BadParameter(f"{value!r} is not a finite number of seconds", param=param)
    return value


@click.command()
@click.argument("sources", nargs=-1, required=True)
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), metavar="LIB.sqlite",
              help="The library file (made if absent, else updated: only new or changed files are read).")
@click.option("--jobs", "-j", default=1, show_default=True, type=click.IntRange(min=1),
              help="Worker processes reading files (and threads searching the transitions).")
@click.option("--scheduler", default=None, metavar="ADDRESS", type=SchedulerAddress(),
              help="Read the files on a Dask cluster (e.g. tcp://farm-head:8786) instead; needs "
                   "mocapfit[distributed] and the files visible to the workers.")
@click.option("-k", "k", default=4, show_default=True, type=click.IntRange(min=1, max=64),
              help="Transitions kept per clip, exit window and target tag.")
@click.option("--window", default=1.0, show_default=True, type=FiniteFloat(min=0.1, max=60.0),
              metavar="SECONDS", help="Exit window: the k best transitions are kept per this much of each clip.")
@click.option("--wait", default=None, type=click.FloatRange(min=0.0, max=86400.0), metavar="SECONDS",
              callback=lambda ctx, param, v: _finite(param, v),
              help="How long to wait for another index writing the same library (default 60).")
@click.option("--json", "as_json", is_flag=True, help="Print the report on stdout.")
@quiet_option
def index(sources, output, jobs, scheduler, k, window, wait, as_json):
    """Index motion files (folders, globs, files) into the library LIB.sqlite: clips, tags,
    skeletons, pose features and candidate transitions."""
    rep = run_index(sources, output, jobs=jobs, scheduler=scheduler, k=k, window=window, wait=wait)
    if as_json:
        emit_json(rep)
