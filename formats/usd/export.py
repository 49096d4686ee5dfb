"""Writing a USD file: the stage exported in this process or, when the export would
hold the interpreter for long, by a child Python process that can be stopped at any
moment; and the read-back check of what was written (``check_written``), which the
export child can do on the way. The child's protocol (``_call_in_child`` /
``_child_main``) lives here with its two tasks, so that both ends change together."""

import contextlib
import json
import os
import pickle
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mocapfit.errors import InputError, MocapfitError
from mocapfit.formats.atomic import atomic_output

from .build import build_stage
from .inspect import list_skeletons
from .pxr import load_pxr


def write_usd(motion, path, lossless=True, name=None):
    """Write ``motion`` as UsdSkel to ``path`` (.usda text, .usdc/.usd binary, .usdz
    package, by extension), atomically. ``lossless`` adds the double-precision channel
    values that make USD->BVH reproduce the source's channels to 1e-6. name: the path
    the file will have when ``path`` is a temporary of it (a .usdz package's layer is
    named after it, so that the bytes do not depend on the temporary's name).

    A stage whose export would hold the interpreter for long is built and exported
    by a child process (see ``_write_layer``), so that SIGTERM and Ctrl-C still act
    within a second; the bytes are the same either way."""
    pxr = load_pxr()
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".usd", ".usda", ".usdc", ".usdz"):
        raise InputError(f"unknown USD extension '{ext}', expected .usd, .usda, .usdc or .usdz", path)
    if motion.num_frames == 0:
        raise MocapfitError("cannot write a motion without frames to USD")
    with atomic_output(path) as tmp:
        if ext == ".usdz":
            with tempfile.TemporaryDirectory() as d:
                stem = Path(name).stem if name is not None else path.stem
                inner = Path(d) / (pxr.Tf.MakeValidIdentifier(stem) + ".usdc")
                _write_layer(motion, lossless, inner, path)
                # The zip entry records the file's mtime: a fixed one keeps output deterministic.
                # (zip stores local time, so 2000-01-01 00:00 in the local zone)
                stamp = time.mktime((2000, 1, 1, 0, 0, 0, 0, 0, -1))
                os.utime(inner, (stamp, stamp))
                zw = pxr.Sdf.ZipFileWriter.CreateNew(str(tmp))
                try:
                    zw.AddFile(str(inner), inner.name)
                    zw.Save()
                except BaseException:
                    # An unsaved writer saves itself when collected, after atomic_output
                    # removed the temporary (a SIGTERM here left a 1.6 MB file behind).
                    zw.Discard()
                    raise
        else:
            checked = _write_layer(motion, lossless, Path(tmp), path)
            if checked is not None:  # read back by the export child: as the file is now named
                _checked[str(path)] = checked


# ``Sdf.Layer.Export`` holds the interpreter lock from start to end, so no signal
# handler runs meanwhile: it takes about 8 us per joint-frame as .usda text and 0.6 us
# as .usdc (measured, 11k-50k frames x 31 joints; a 500k-frame clip would be 2 minutes
# of .usda). Exports estimated longer than this are done by a child process, which the
# caller can stop at any moment (``_export_in_child``). Starting one costs about 1 s
# (Python, numpy and pxr; more on a loaded machine), so stages whose export ends well
# within the second SIGTERM is given stay in process (cmu_01_01, 2752 x 31, as .usda).
IN_PROCESS_EXPORT_SECONDS = 0.75
_EXPORT_SECONDS_PER_JOINT_FRAME = {".usda": 8e-6}
_BINARY_EXPORT_SECONDS_PER_JOINT_FRAME = 6e-7
# Test hook: a FIFO the export child opens for writing just before Sdf writes the file
# (the event "the export has begun", without a sleep in the test).
EXPORT_STARTED_FIFO_ENV = "MOCAPFIT_TEST_EXPORT_STARTED_FIFO"


def _write_layer(motion, lossless, target, shown):
    """Build the stage of ``motion`` and export it to ``target`` (format by its
    extension), in this process or, when the export is long, in a child. Returns the
    ``_stat_key`` of the file when the child has also read it back, else None."""
    rate = _EXPORT_SECONDS_PER_JOINT_FRAME.get(target.suffix.lower(), _BINARY_EXPORT_SECONDS_PER_JOINT_FRAME)
    if motion.num_frames * motion.num_joints * rate <= IN_PROCESS_EXPORT_SECONDS:
        stage = build_stage(motion, lossless=lossless)  # (held: the layer lives as long as its stage)
        _export(stage.GetRootLayer(), target, shown)
        return None
    return _export_in_child(motion, lossless, target, shown)


def _export_in_child(motion, lossless, target, shown):
    """``build_stage`` and ``_export`` run by a child Python process, which then reads
    the file back (``list_skeletons``, what ``formats.io.verify_written`` asks) so that
    the caller need not open a big text stage again in process (``check_written``).
    Errors of the child come back as the InputError (naming ``shown``) or
    MocapfitError it raised. Stopped early (SIGTERM, Ctrl-C), the child is killed and
    the temporary file Sdf writes beside ``target`` removed; the caller's own
    temporary handling (``atomic_output``, ``Outputs``) does the rest."""
    result = _call_in_child("export", (motion, lossless, str(target)), shown, lambda: _remove_sdf_temporaries(target))
    return tuple(result)


def _call_in_child(task, args, shown, cleanup=lambda: None):
    """Run ``_CHILD_TASKS[task](*args)`` in a child Python process (the arguments
    pickled on its stdin) and return its JSON result. Any exception while waiting
    (KeyboardInterrupt from SIGTERM or Ctrl-C) kills the child, runs ``cleanup`` and
    propagates."""
    main = "from mocapfit.formats.usd.export import _child_main; _child_main()"
    proc = subprocess.Popen([sys.executable, "-c", main], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        try:
            pickle.dump((task, args), proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
        except BrokenPipeError:  # the child ended early: its output says why
            pass
        out, err = proc.communicate()  # (closes stdin, reads both pipes)
    except BaseException:
        proc.kill()
        proc.wait()
        cleanup()
        raise
    try:
        report = json.loads(out.decode("utf-8").strip().splitlines()[-1])
    except (ValueError, IndexError):
        report = None
    if proc.returncode == 0 and report is not None and "result" in report:
        return report["result"]
    cleanup()
    if report is None:
        last = (err.decode("utf-8", "replace").strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
        raise MocapfitError(f"{shown}: the USD process failed: {last[:300]}")
    if "input_error" in report:
        message, line, field = report["input_error"]
        raise InputError(message, shown, line, field)
    raise MocapfitError(report["error"])


# Files the export child wrote and read back: path -> (size, mtime_ns, inode) then
# (a rename keeps all three). ``check_written`` takes an entry out when it uses it.
_checked = {}


def _stat_key(path):
    st = os.stat(path)
    return (st.st_size, st.st_mtime_ns, st.st_ino)


def check_written(path):
    """InputError unless the USD file ``path`` opens and its skeletons can be listed
    (``list_skeletons``): ``formats.io.verify_written``'s check. Skipped for a file the
    export child already read back, unchanged since; a big .usda (opening its text
    holds the interpreter for ~50 ns per byte: 5 s for a 95 MB file) is opened by a
    child process."""
    path = Path(path)
    with contextlib.suppress(OSError):
        if _checked.pop(str(path), None) == _stat_key(path):
            return
    if path.suffix.lower() == ".usda" and path.stat().st_size * 5e-8 > IN_PROCESS_EXPORT_SECONDS:
        _call_in_child("check", (str(path),), path)
    else:
        list_skeletons(path)


def _child_export(motion, lossless, target):
    stage = build_stage(motion, lossless=lossless)
    fifo = os.environ.get(EXPORT_STARTED_FIFO_ENV)
    if fifo:
        open(fifo, "wb").close()
    _export(stage.GetRootLayer(), Path(target), target)
    del stage
    try:
        list_skeletons(target)
    except InputError as e:
        raise InputError(f"the written file does not read back ({e.message})", target) from None
    return _stat_key(target)


def _child_check(path):
    list_skeletons(path)
    return True


_CHILD_TASKS = {"export": _child_export, "check": _child_check}


def _child_main():
    """A USD child process's main: read ``(task, args)`` pickled on stdin, run the
    task, print one JSON line on stdout, ``{"result": ...}`` and exit 0, or the error
    and exit 1."""
    with contextlib.suppress(Exception):  # Linux: die with the parent (a SIGKILL leaves no writer behind)
        import ctypes
        import signal

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    try:
        task, args = pickle.load(sys.stdin.buffer)
        print(json.dumps({"result": _CHILD_TASKS[task](*args)}))
    except InputError as e:
        print(json.dumps({"input_error": [e.message, e.line, e.field]}))
        sys.exit(1)
    except MocapfitError as e:
        print(json.dumps({"error": str(e)}))
        sys.exit(1)


def _export(layer, target, shown):
    from pxr import Tf

    try:
        ok = layer.Export(str(target))
    except Tf.ErrorException as e:  # a full disk, a quota: USD's first message, one line
        first = re.findall(r" : '(.*?)'", " ".join(str(e).split())) or [" ".join(str(e).split())[:200]]
        raise InputError(f"USD could not write the file: {first[0]}", shown) from None
    if not ok:
        raise InputError("USD could not write the file", shown)


def _remove_sdf_temporaries(target):
    """Remove what an interrupted ``Sdf.Layer.Export`` to ``target`` left: Sdf writes
    ``<target without extension>.<6 characters>`` beside it and renames that at the
    end. (``target`` is itself a temporary with a unique name, so nothing else has
    that prefix.)"""
    target = Path(target)
    prefix = target.stem + "."
    with contextlib.suppress(OSError):
        for name in os.listdir(target.parent):
            if name.startswith(prefix) and len(name) == len(prefix) + 6 and name != target.name:
                with contextlib.suppress(OSError):
                    os.unlink(target.parent / name)
