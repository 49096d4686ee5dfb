"""UsdSkel reader and writer (``pxr`` from usd-core, imported lazily).

Writing: one ``SkelRoot`` (the default prim ``/Character``) holding a ``Skeleton`` and
its ``SkelAnimation`` (``/Character/Skeleton/Animation``, bound through
``SkelBindingAPI``'s ``skel:animationSource``). Joint paths follow the hierarchy, each
name made a valid identifier and unique among its siblings; the original names are
kept in ``jointNames``. ``restTransforms`` are the BVH offsets, ``bindTransforms`` the
rest pose in skeleton space. Translations (float3), rotations (quatf) and scales (half3)
are time-sampled at every frame, time code ``f`` = frame ``f``, with
``timeCodesPerSecond`` = ``framesPerSecond`` = the clip's nominal rate. What BVH needs
to come back exactly goes into ``customData["mocapfit"]``: every joint's channel list,
the End Sites, the exact frame time, and (``lossless=True``, the default) a custom
double-precision attribute ``mocapfit:bvhChannelValues`` on the animation holding, per
frame, the channel values the BVH writer would write (float32 quaternions alone would
limit a round trip to about 1e-5 degrees, and cannot say which of the equivalent Euler
triples a source used). Values that are all d-decimal numbers (what a BVH file holds)
are stored exactly as whole numbers, frame 0's value x 10^d and then each frame's
change from the one before (customData ``channelDecimals`` = d), which ``.usdc``
compresses: cmu_01_01 is 3.26 MB against 4.81 MB with the doubles themselves.

Reading: any UsdSkel ``Skeleton`` with a bound ``SkelAnimation``. Joint transforms come
from ``UsdSkel.Cache``/``SkelQuery`` (``ComputeJointWorldTransforms``), so animations
covering a subset of the joints or listing them in another order fall back on
``restTransforms`` by the schema's own rules, and the Skeleton prim's own transform is
baked into the root. Local rotations and translations are recovered from the world
transforms (the nearest rotation of each world matrix), so joint world positions match
UsdSkel's exactly even where the animation scales joints. When the file carries our
``customData`` and it agrees with the animation (a stage edited elsewhere may not), the
stored channel values are used and the motion equals the one written.

Every read ends in a motion that meets ``validate.check_motion`` or in an InputError
whose one-line message names the file and the prim, attribute or customData key. The
raw data is checked before UsdSkel computes with it (UsdSkel quietly takes the rest
pose for an animation array of the wrong length and passes NaN on), the number of
frames is bounded before any is made, and what USD itself prints is kept off stderr.
"""

from fractions import Fraction
from pathlib import Path
import contextlib
import io
import json
import os
import pickle
import re
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np

from mocapfit import quat
from mocapfit.errors import InputError, MissingExtraError, MocapfitError
from mocapfit.fk import CHUNK_FRAMES, world_transforms
from mocapfit.motion import Motion
from mocapfit.skeleton import DEFAULT_CHANNELS, DEFAULT_ROOT_CHANNELS, Skeleton
from mocapfit.validate import MAX_FRAME_TIME, MAX_LENGTH, MIN_FRAME_TIME, check_frame_time, check_lengths, check_motion

from .atomic import atomic_output
from .channels import CHANNEL_NAMES, build_motion, channel_values

ROOT_PATH = "/Character"
SKELETON_PATH = ROOT_PATH + "/Skeleton"
ANIMATION_PATH = SKELETON_PATH + "/Animation"
CUSTOM_KEY = "mocapfit"
VALUES_ATTR = "mocapfit:bvhChannelValues"
# 2: channel values of d-decimal numbers stored as whole-number frame differences
# (customData "channelDecimals"); 1: as the doubles themselves (still read).
FORMAT_VERSION = 2
MAX_DECIMALS = 9
# A stage without metersPerUnit is in centimetres by USD's rules; we write the same.
DEFAULT_METERS_PER_UNIT = 0.01
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


def _pxr():
    """The pxr modules, or MissingExtraError naming the extra that brings them."""
    try:
        from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt  # noqa: F401
    except ImportError:
        raise MissingExtraError("USD support", "usd", "usd-core") from None
    import pxr

    return pxr


# ------------------------------------------------------------------------------ writing
def joint_paths(skeleton):
    """UsdSkel joint paths (tokens) for a skeleton, in its joint order.

    Each name is made a valid identifier (``Tf.MakeValidIdentifier``: ``mixamorig:Hips``
    -> ``mixamorig_Hips``) and, where two siblings would collide, suffixed ``_2``, ``_3``...
    """
    Tf = _pxr().Tf
    paths = []
    taken = {}
    for j, name in enumerate(skeleton.names):
        parent = skeleton.parents[j]
        prefix = paths[parent] + "/" if parent >= 0 else ""
        base = Tf.MakeValidIdentifier(name)
        siblings = taken.setdefault(parent, set())
        ident, k = base, 1
        while ident in siblings:
            k += 1
            ident = f"{base}_{k}"
        siblings.add(ident)
        paths.append(prefix + ident)
    return paths


def _index_order_values(motion):
    """BVH channel values ``(F, C)`` with columns grouped by joint in skeleton index
    order (each joint's channels in its own order), as ``channels.build_motion`` reads them."""
    skel = motion.skeleton
    values, order = channel_values(motion)
    widths = [len(skel.channels[j]) for j in order]
    starts = dict(zip(order, np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(int)))
    cols = [np.arange(starts[j], starts[j] + len(skel.channels[j])) for j in range(skel.num_joints)]
    cols = np.concatenate(cols).astype(int) if cols else np.zeros(0, int)
    out = values[:, cols]
    if motion.euler_hint is not None:
        # Where the writer followed the source's own angle (within round-off), store
        # the source's number itself: exact, and short in .usda text.
        hint = np.full_like(out, np.nan)
        col = 0
        for j, chans in enumerate(skel.channels):
            rot = [col + i for i, c in enumerate(chans) if c.endswith("rotation")]
            if rot:
                hint[:, rot] = motion.euler_hint[:, j, : len(rot)]
            col += len(chans)
        same = np.abs(out - hint) <= 1e-9 * np.maximum(1.0, np.abs(hint))  # False where NaN
        out = np.where(same, hint, out)
    return out


def _decimal_integers(values):
    """``(d, k)``: the fewest decimals ``d`` (0..MAX_DECIMALS) with which every one of
    ``values`` is a d-decimal number, bit for bit (``k / 10**d == values`` for the
    whole numbers ``k = rint(values * 10**d)``, each below 2^52), and ``k``; or
    ``(None, None)`` when there is none (values computed rather than read: full
    doubles). BVH files hold decimals (CMU's have four), and so does every motion the
    BVH reader makes: ``float()`` of "12.3456" is ``123456 / 10**4`` correctly
    rounded, and so is the division here."""
    if values.size == 0:
        return None, None
    sample = values[:256]  # rules most d out cheaply; the whole array confirms
    for d in range(MAX_DECIMALS + 1):
        scale = 10.0**d
        for part in (sample, values):
            k = np.rint(part * scale)
            if not (np.abs(k).max() < 2.0**52 and np.array_equal(k / scale, part)):
                break
        else:
            return d, k
    return None, None


def _matrices(rotations, translations):
    """Row-vector 4x4 matrices (USD's convention) ``(..., 4, 4)`` from quaternions and
    translations."""
    m = np.zeros(rotations.shape[:-1] + (4, 4))
    m[..., :3, :3] = np.swapaxes(quat.to_matrix(rotations), -1, -2)
    m[..., 3, :3] = translations
    m[..., 3, 3] = 1.0
    return m


def build_stage(motion, lossless=True):
    """An in-memory ``Usd.Stage`` holding ``motion`` as UsdSkel (see the module doc)."""
    pxr = _pxr()
    Sdf, Usd, UsdGeom, UsdSkel, Vt = pxr.Sdf, pxr.Usd, pxr.UsdGeom, pxr.UsdSkel, pxr.Vt
    skel = motion.skeleton
    F, J = motion.num_frames, motion.num_joints
    if F == 0:
        raise MocapfitError("cannot write a motion without frames to USD")
    fps = motion.nominal_fps
    up = (motion.up_axis or "Y").upper()
    mpu = motion.meters_per_unit or DEFAULT_METERS_PER_UNIT

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up == "Z" else UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, float(mpu))
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(F - 1))

    root = UsdSkel.Root.Define(stage, ROOT_PATH)
    stage.SetDefaultPrim(root.GetPrim())
    usd_skel = UsdSkel.Skeleton.Define(stage, SKELETON_PATH)
    anim = UsdSkel.Animation.Define(stage, ANIMATION_PATH)
    UsdSkel.BindingAPI.Apply(usd_skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])

    tokens = Vt.TokenArray(joint_paths(skel))
    usd_skel.CreateJointsAttr(tokens)
    usd_skel.CreateJointNamesAttr(Vt.TokenArray(list(skel.names)))
    ident = quat.identity((J,))
    rest_local = _matrices(ident, skel.offsets)
    rest_world = Motion.rest(skel).world_positions()[0]
    usd_skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(rest_local))
    usd_skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(_matrices(ident, rest_world)))
    anim.CreateJointsAttr(tokens)

    values = _index_order_values(motion) if lossless else None
    decimals = None
    if values is not None:
        decimals, ints = _decimal_integers(values)
        if decimals is not None:
            # Frame-to-frame changes of whole numbers: USD's binary format stores an
            # array of whole-number doubles as compressed integers (a few bytes each
            # instead of eight), and the changes are small. Exact: every number here is
            # an integer below 2^52, so the differences and their running sums are too.
            values = np.diff(ints, axis=0, prepend=0.0) + 0.0  # (+0.0: no -0, which .usdc keeps as 0)

    custom = {
        "version": FORMAT_VERSION,
        "joints": Vt.StringArray(list(tokens)),
        "bvhChannels": Vt.StringArray([" ".join(c) for c in skel.channels]),
        "endSiteParents": Vt.IntArray([int(p) for p in skel.end_site_parents]),
        "endSiteOffsets": Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(skel.end_site_offsets)),
        "frameTime": str(motion.frame_time),
        # The source stated no units / up axis (BVH): the stage's values are our defaults,
        # and reading the stage back gives "unknown" again while they are unchanged.
        "metersPerUnitAssumed": motion.meters_per_unit is None,
        "upAxisAssumed": motion.up_axis is None,
    }
    if decimals is not None:
        custom["channelDecimals"] = decimals
    usd_skel.GetPrim().SetCustomDataByKey(CUSTOM_KEY, custom)

    # Consecutive quaternions in one hemisphere, so USD's interpolation between
    # samples takes the short way.
    rot = quat.make_continuous(quat.normalize(motion.rotations)).astype(np.float32)
    trans = motion.translations.astype(np.float32)
    scales = Vt.Vec3hArray.FromNumpy(np.ones((J, 3), dtype=np.float16))
    world = motion.world_positions()
    lo, hi = world.min(axis=1), world.max(axis=1)
    extents = np.stack([lo, hi], axis=1).astype(np.float32)  # (F, 2, 3)

    t_attr, r_attr, s_attr = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr(), anim.CreateScalesAttr()
    ext_attrs = [UsdGeom.Boundable(root).CreateExtentAttr(), UsdGeom.Boundable(usd_skel).CreateExtentAttr()]
    v_attr = None
    if values is not None:
        v_attr = anim.GetPrim().CreateAttribute(VALUES_ATTR, Sdf.ValueTypeNames.DoubleArray, custom=True)
        v_attr.SetDocumentation(
            "mocapfit: each frame's BVH channel values, joints in skeleton order (customData "
            "mocapfit.bvhChannels); with customData mocapfit.channelDecimals = d, each frame holds the "
            "change from the previous frame of the values times 10^d (whole numbers), else the values")
    # Samples go straight into the layer (Sdf), attribute by attribute: a third of the
    # time of UsdAttribute.Set per sample, and the same layer.
    layer = stage.GetRootLayer()
    set_sample = layer.SetTimeSample
    columns = [(t_attr, Vt.Vec3fArray.FromNumpy, trans), (r_attr, Vt.QuatfArray.FromNumpy, rot)]
    columns += [(a, Vt.Vec3fArray.FromNumpy, extents) for a in ext_attrs]
    if v_attr is not None:
        columns.append((v_attr, Vt.DoubleArray.FromNumpy, values))
    with Sdf.ChangeBlock():
        for attr, make, data in columns:
            where = attr.GetPath()
            for f in range(F):
                set_sample(where, float(f), make(data[f]))
        where = s_attr.GetPath()
        for f in range(F):
            set_sample(where, float(f), scales)
    return stage


def write_usd(motion, path, lossless=True):
    """Write ``motion`` as UsdSkel to ``path`` (.usda text, .usdc/.usd binary, .usdz
    package, by extension), atomically. ``lossless`` adds the double-precision channel
    values that make USD->BVH reproduce the source's channels to 1e-6.

    A stage whose export would hold the interpreter for long is built and exported
    by a child process (see ``_write_layer``), so that SIGTERM and Ctrl-C still act
    within a second; the bytes are the same either way."""
    pxr = _pxr()
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".usd", ".usda", ".usdc", ".usdz"):
        raise InputError(f"unknown USD extension '{ext}', expected .usd, .usda, .usdc or .usdz", path)
    if motion.num_frames == 0:
        raise MocapfitError("cannot write a motion without frames to USD")
    with atomic_output(path) as tmp:
        if ext == ".usdz":
            with tempfile.TemporaryDirectory() as d:
                inner = Path(d) / (pxr.Tf.MakeValidIdentifier(path.stem) + ".usdc")
                _write_layer(motion, lossless, inner, path)
                # The zip entry records the file's mtime: a fixed one keeps output deterministic.
                # (zip stores local time, so 2000-01-01 00:00 in the local zone)
                stamp = time.mktime((2000, 1, 1, 0, 0, 0, 0, 0, -1))
                os.utime(inner, (stamp, stamp))
                zw = pxr.Sdf.ZipFileWriter.CreateNew(str(tmp))
                zw.AddFile(str(inner), inner.name)
                zw.Save()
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
    proc = subprocess.Popen([sys.executable, "-c", "from mocapfit.formats.usd import _child_main; _child_main()"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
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


def validate_usd(path):
    """Run every registered ``pxr.UsdValidation`` validator on the stage at ``path``.

    Returns a list of ``{"type", "validator", "name", "message"}`` dicts, one per
    finding (type "Error", "Warn" or "Info"); an empty list means the stage is clean.
    """
    pxr = _pxr()
    from pxr import UsdValidation

    stage = _open(path, pxr)
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    out = []
    for e in context.Validate(stage):
        if e.HasNoError():
            continue
        v = e.GetValidator()
        out.append({
            "type": e.GetType().displayName if hasattr(e.GetType(), "displayName") else str(e.GetType()),
            "validator": v.GetMetadata().name if v else "",
            "name": str(e.GetName()),
            "message": e.GetMessage(),
        })
    return out


# ------------------------------------------------------------------------------ reading
# Bounds on what one read makes, checked before any frame is computed: sparse keys far
# apart (time codes 1, 2 and 1e6) or a huge frame rate would otherwise resample without
# end. A read costs about 100 us per frame of 31 joints and 0.26 kB per joint and frame
# at its peak (measured at 100k frames), so the bounds keep it under about 100 s and
# 5.2 GB: 1e6 frames is 2.3 hours at 120 fps; 2e7 joint-frames is 645k frames of 31
# joints (90 minutes at 120 fps), as long a take as a BVH read holds in comparable memory.
READ_MAX_FRAMES = 10**6
READ_MAX_JOINT_FRAMES = 2 * 10**7
# No rig scales a joint a million times; the bound keeps the rotation fit and FK finite.
MAX_SCALE = 1e6


class _Diagnostics:
    """Keeps USD's own warnings and errors off the terminal while a stage is read.

    USD's C++ code prints them to stderr, several lines for one problem, and goes on
    (an animation array of the wrong length quietly becomes the rest pose); the reader
    checks for those problems itself and says what is wrong in one line. ``take()``
    returns, and forgets, the messages collected so far.
    """

    def __init__(self, pxr):
        self._trap = self._ctx = self._delegate = None
        if hasattr(pxr.Tf, "DiagnosticTrap"):  # newer usd-core
            self._trap = pxr.Tf.DiagnosticTrap()
        else:
            from pxr import UsdUtils

            self._delegate = UsdUtils.CoalescingDiagnosticDelegate()

    def __enter__(self):
        if self._trap is not None:
            self._ctx = self._trap.__enter__()
        return self

    def take(self):
        if self._ctx is not None:
            found = list(self._ctx.GetErrors()) + list(self._ctx.GetWarnings())
            self._ctx.Clear()
        elif self._delegate is not None:
            found = self._delegate.TakeUncoalescedDiagnostics()
        else:
            found = []
        return [_commentary(d) for d in found]

    def __exit__(self, *exc):
        self.take()
        if self._trap is not None:
            self._trap.__exit__(None, None, None)
        self._delegate = None
        return False


def _commentary(diagnostic):
    try:
        return diagnostic.commentary
    except UnicodeDecodeError:  # USD quoting the file's own bytes
        return "(a message quoting text that is not UTF-8)"


def _one_line(text):
    return " ".join(str(text).split())


def _show(value, limit=60):
    """A value from the file as message text: on one line, escaped, not too long."""
    text = str(value)
    text = text if text.isprintable() else repr(text)[1:-1]
    return text if len(text) <= limit else text[:limit] + "..."


def _usd_messages(exc):
    """The messages of a ``Tf.ErrorException``, on one line."""
    try:
        text = _one_line(exc)
    except UnicodeDecodeError:  # USD quoting the file's own bytes
        return "its message quotes text that is not UTF-8"
    # "Error in 'Func' at line N in file F : 'message'" -> the messages only
    msgs = re.findall(r" in file \S+ : '(.*?)'(?= Error in |$)", text) or [text[:300]]
    return _show("; ".join(msgs), 300)


def _text(fetch, path, field):
    """``fetch()``, a pxr call returning data that holds text. Where the file's text is
    not UTF-8, Boost.Python prints the UnicodeDecodeError to ``sys.stderr`` and gives
    None (a whole customData dictionary goes missing); that becomes an InputError."""
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        value = fetch()
    if buf.getvalue():
        raise InputError(f"text that is not UTF-8 ({_show(_one_line(buf.getvalue()), 120)})", path, field=field)
    return value


def _typed(value, vt_type, path, field, t=None):
    """``value`` (from a pxr ``Get``) if it is None or a ``vt_type`` array, else
    InputError: a damaged file can hold another type where the schema fixes one (UsdSkel
    ignores such a value, with a warning)."""
    if value is None or isinstance(value, vt_type):
        return value
    at = "" if t is None else f" at time code {_tc(t)}"
    raise InputError(f"holds a {type(value).__name__}{at}, not a {vt_type.__name__}", path, field=field)


def _tc(t):
    """A time code for a message."""
    return "default" if t is None or (hasattr(t, "IsDefault") and t.IsDefault()) else f"{float(t):g}"


@contextlib.contextmanager
def _usd_quiet(pxr):
    """Keep what USD prints while a stage is read off the terminal: Tf's diagnostics
    (trapped: ``diagnostics.take()``), C code's writes to file descriptor 2 (discarded:
    a damaged .usdc makes the crate reader fprintf "failed call to posix_madvise(...)")
    and Boost.Python's reports of values it cannot convert (printed to ``sys.stderr``,
    the value then missing: collected in ``printed``). Yields (diagnostics, printed).
    Python warnings issued inside would be lost: hold them (``catch_warnings``)."""
    printed = io.StringIO()
    with _Diagnostics(pxr) as diagnostics, _c_stderr_discarded(), contextlib.redirect_stderr(printed):
        yield diagnostics, printed


@contextlib.contextmanager
def _c_stderr_discarded():
    """Discard what is written to file descriptor 2 inside the block."""
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to protect
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved, 2)
    finally:
        os.close(saved)


def _open(path, pxr):
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found" if not path.exists() else "not a file", path)
    if path.stat().st_size == 0:
        raise InputError("the file is empty, not a USD stage", path)
    try:
        stage = pxr.Usd.Stage.Open(str(path))
    except pxr.Tf.ErrorException as e:
        raise InputError(f"USD cannot open the stage: {_usd_messages(e)}", path) from None
    if stage is None:
        raise InputError("USD cannot open the stage", path)
    return stage


def _skeleton_table(stage, pxr, path="<usd>"):
    """(cache, [(prim, query, entry dict, why unreadable or None)]) for every Skeleton
    prim of the stage."""
    Usd, UsdSkel = pxr.Usd, pxr.UsdSkel
    predicate = Usd.TraverseInstanceProxies()
    cache = UsdSkel.Cache()
    prims = list(stage.Traverse(predicate))
    for p in prims:
        if p.IsA(UsdSkel.Root):
            cache.Populate(UsdSkel.Root(p), predicate)
    table = []
    for p in prims:
        if not p.IsA(UsdSkel.Skeleton):
            continue
        skel = UsdSkel.Skeleton(p)
        query = cache.GetSkelQuery(skel)
        field = f"{p.GetPath()}.joints"
        joints = list(_typed(_text(skel.GetJointsAttr().Get, path, field), pxr.Vt.TokenArray, path, field) or [])
        anim_q = query.GetAnimQuery() if query else None
        anim_ok = bool(anim_q)
        samples = list(anim_q.GetJointTransformTimeSamples()) if anim_ok else []
        root = UsdSkel.Root.Find(p)
        entry = {
            "path": str(p.GetPath()),
            "joints": len(joints),
            "skel_root": str(root.GetPath()) if root else None,
            "animation": str(anim_q.GetPrim().GetPath()) if anim_ok else None,
            "animation_joints": len(anim_q.GetJointOrder()) if anim_ok else 0,
            "time_samples": len(samples),
            "start": float(samples[0]) if samples else None,
            "end": float(samples[-1]) if samples else None,
            "readable": bool(joints) and anim_ok and bool(query),
            "selected": False,
        }
        why = None
        if not joints:
            why = "no joints"
        elif not query:
            # UsdSkel gives no query for a skeleton whose joint paths it cannot order
            ok, text = UsdSkel.Topology(joints).Validate()
            why = f"invalid joint hierarchy: {_show(_one_line(text), 200)}" if not ok else "UsdSkel cannot read it"
        elif not anim_ok:
            why = "no animation bound (skel:animationSource)"
        table.append((p, query, entry, why))
    return cache, table


def _select(table, skeleton, path):
    if skeleton is not None:
        want = str(skeleton)
        for row in table:
            if row[2]["path"] == want:
                if row[3] is not None:
                    raise InputError(f"skeleton {want}: {row[3]}", path, field="--skeleton")
                return row
        known = ", ".join(r[2]["path"] for r in table) or "none"
        raise InputError(f"no Skeleton prim at {_show(want)} (skeletons: {known})", path, field="--skeleton")
    for row in table:
        if row[3] is None:
            return row
    if not table:
        raise InputError("no UsdSkel Skeleton in the stage, so no motion to read", path)
    why = "; ".join(f"{e['path']}: {reason}" for _, _, e, reason in table)
    raise InputError(f"no animated skeleton in the stage ({why})", path)


def list_skeletons(path, skeleton=None):
    """The Skeleton prims of a USD stage, as dicts: ``path``, ``joints``, ``skel_root``,
    ``animation`` (bound SkelAnimation path or None), ``animation_joints``,
    ``time_samples``, ``start``/``end`` (time codes), ``readable`` (has joints and an
    animation) and ``selected`` (the one ``read_usd(path, skeleton)`` would read)."""
    pxr = _pxr()
    path = Path(path)
    with _usd_quiet(pxr):
        try:
            stage = _open(path, pxr)
            _, table = _skeleton_table(stage, pxr, path)
        except pxr.Tf.ErrorException as e:
            raise InputError(f"USD cannot read the stage: {_usd_messages(e)}", path) from None
    entries = [e for _, _, e, _ in table]
    try:
        _select(table, skeleton, path)[2]["selected"] = True
    except MocapfitError:
        pass
    return entries


def _check_joint_paths(tokens, field, path, pxr):
    """InputError naming ``field`` unless every joint token is a prim path (UsdSkel's
    rule: each parses as an SdfPath; the last element is the joint's fallback name)
    and none repeats."""
    seen = {}
    for i, tok in enumerate(tokens):
        s = str(tok)
        if not s:
            raise InputError(f"joint {i} has an empty path", path, field=field)
        ok = bool(pxr.Sdf.Path.IsValidPathString(s)) and pxr.Sdf.Path(s).IsPrimPath()
        if not ok or any(e in (".", "..") for e in s.split("/")):
            raise InputError(f"joint {i} path '{_show(s)}' is not a prim path", path, field=field)
        if s in seen:
            raise InputError(f"joint path '{_show(s)}' is listed twice (joints {seen[s]} and {i})", path, field=field)
        seen[s] = i


def _check_transforms(m, field, path, label):
    """InputError naming ``field`` unless the row-vector matrices ``m (..., 4, 4)`` are
    finite, scale by at most MAX_SCALE and translate by at most MAX_LENGTH.
    ``label(index)`` says which matrix, for the message."""
    lin, move = m[..., :3, :3], m[..., 3, :3]
    with np.errstate(invalid="ignore"):
        # Reductions only (no temporaries the size of ``m``): NaN fails every comparison.
        if m.size == 0 or (-MAX_SCALE <= lin.min() and lin.max() <= MAX_SCALE and -MAX_LENGTH <= move.min()
                           and move.max() <= MAX_LENGTH and np.isfinite(m[..., :, 3].min())
                           and np.isfinite(m[..., :, 3].max())):
            return
    bad = ~np.isfinite(m).all(axis=(-1, -2))
    if bad.any():
        raise InputError(f"{label(np.argwhere(bad)[0])}: not finite", path, field=field)
    big = np.abs(m[..., :3, :3]).max(axis=(-1, -2), initial=0) > MAX_SCALE
    if big.any():
        raise InputError(f"{label(np.argwhere(big)[0])}: scales by more than {MAX_SCALE:g}", path, field=field)
    far = np.abs(m[..., 3, :3]).max(axis=-1, initial=0) > MAX_LENGTH
    if far.any():
        raise InputError(f"{label(np.argwhere(far)[0])}: translates beyond ±{MAX_LENGTH:g} units", path, field=field)


def _check_rest(usd_skel, tokens, skel_path, path, pxr):
    """The skeleton's ``restTransforms`` ``(J, 4, 4)``: UsdSkel takes the joints an
    animation does not cover from them (and computes nothing when their count is off)."""
    field = f"{skel_path}.restTransforms"
    rest = _typed(usd_skel.GetRestTransformsAttr().Get(), pxr.Vt.Matrix4dArray, path, field)
    n = 0 if rest is None else len(rest)
    if n != len(tokens):
        raise InputError(f"{n} matrices for {len(tokens)} joints", path, field=field)
    rest = np.array(rest, dtype=float).reshape(-1, 4, 4)
    _check_transforms(rest, field, path, lambda i: f"joint '{_show(tokens[i[0]])}'")
    return rest


def _check_animation(anim_prim, path, pxr):
    """Every authored sample of the animation's translations, rotations and scales has
    one entry per joint of its ``joints`` and finite values of bounded size. (UsdSkel
    itself takes the rest pose for an array of the wrong length, with a warning on
    stderr, and passes NaN on.)"""
    anim = pxr.UsdSkel.Animation(anim_prim)
    where = str(anim_prim.GetPath())
    field = f"{where}.joints"
    tokens = [str(t) for t in (_typed(_text(anim.GetJointsAttr().Get, path, field), pxr.Vt.TokenArray, path, field)
                               or [])]
    _check_joint_paths(tokens, f"{where}.joints", path, pxr)
    attrs = [anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()]
    if not all(a.HasValue() for a in attrs):
        return  # UsdSkel ignores an animation without all three (documented)
    n = len(tokens)
    # (rotations: any finite value; USD normalises the quaternion)
    Vt = pxr.Vt
    for a, bound, vt_type in zip(attrs, (MAX_LENGTH, np.finfo(float).max, MAX_SCALE),
                                 (Vt.Vec3fArray, Vt.QuatfArray, Vt.Vec3hArray)):
        field = f"{where}.{a.GetName()}"
        query = pxr.Usd.AttributeQuery(a)  # (finds where the values come from once, not per sample)
        times = list(a.GetTimeSamples()) or [None]
        # Samples a block at a time (the arrays of a long animation, twice over, were
        # hundreds of MB); every sample's type and length is checked before any value
        # (a value out of bounds is reported after them, the first in time order).
        beyond = None
        for b0 in range(0, len(times), _SAMPLE_BLOCK):
            block = times[b0:b0 + _SAMPLE_BLOCK]
            rows = [query.Get() if t is None else query.Get(t) for t in block]
            for t, v in zip(block, rows):
                _typed(v, vt_type, path, field, t)
                if v is None:
                    raise InputError(f"no value at time code {_tc(t)} (blocked)", path, field=field)
                if len(v) != n:
                    raise InputError(f"{len(v)} entries at time code {_tc(t)} for the animation's {n} joints",
                                     path, field=field)
            if not n or beyond is not None:
                continue
            values = np.stack([np.asarray(v) for v in rows])  # (S, n, 3 or 4), float32 or float16
            # One pass each for max and min (NaN fails both); where the values are only on failure.
            if float(values.max()) <= bound and float(values.min()) >= -bound:  # (a float16 bound would overflow)
                continue
            bad = ~(np.abs(values.astype(float)) <= bound)
            s, j, k = np.argwhere(bad)[0]
            what = "not finite" if not np.isfinite(values[s, j, k]) else f"beyond ±{bound:g}"
            beyond = (f"{float(values[s, j, k])!r} for joint '{_show(tokens[j])}' at time code "
                      f"{_tc(block[s])} is {what}")
        if beyond is not None:
            raise InputError(beyond, path, field=field)


_SAMPLE_BLOCK = 4096  # animation samples checked at once


def _frame_time(tc_per_frame, tcps, path, field):
    """The frame time (Fraction, seconds) of frames ``tc_per_frame`` time codes apart,
    checked against the range every reader keeps; the rate is rounded to a fraction
    with a denominator up to 1000 (29.97 fps stays 2997/100)."""
    seconds = tc_per_frame / tcps
    how = f"frames {tc_per_frame:.10g} time codes apart at {tcps:.10g} time codes per second"
    if not np.isfinite(seconds):
        raise InputError(f"{how} make no frame time", path, field=field)
    try:
        check_frame_time(Fraction(seconds), path, field=field)
    except InputError as e:
        raise InputError(f"{how}: {e.message}", path, field=field) from None
    return 1 / Fraction(tcps / tc_per_frame).limit_denominator(1000)


def _check_frame_count(n, joints, how, path, field):
    if not (n <= READ_MAX_FRAMES and n * joints <= READ_MAX_JOINT_FRAMES):
        raise InputError(f"{how} makes {n:.6g} frames of {joints} joints, more than a read makes "
                         f"({READ_MAX_FRAMES:g} frames, {READ_MAX_JOINT_FRAMES:g} joint-frames)", path, field=field)


def _frame_times(stage, prim, anim_query, pxr, path="<usd>", joints=1):
    """Time codes to sample as frames, and the frame time in seconds (Fraction).

    Uniform samples at least as dense as the stage's frame rate are read as they are;
    otherwise (sparse or uneven keys) the animation is resampled at the stage's
    ``framesPerSecond`` from its first to its last sample, with USD's own interpolation.
    InputError for rates that are not positive, frame times out of range and more
    frames than READ_MAX_FRAMES / READ_MAX_JOINT_FRAMES allow (``joints`` per frame).
    """
    UsdGeom = pxr.UsdGeom
    samples = set(float(t) for t in anim_query.GetJointTransformTimeSamples())
    p = prim
    while p and not p.IsPseudoRoot():  # animated transforms above the skeleton count too
        if p.IsA(UsdGeom.Xformable):
            samples.update(float(t) for t in UsdGeom.Xformable(p).GetTimeSamples())
        p = p.GetParent()
    tcps = float(stage.GetTimeCodesPerSecond())
    fps = float(stage.GetFramesPerSecond())
    for name, rate in (("timeCodesPerSecond", tcps), ("framesPerSecond", fps)):
        if not (np.isfinite(rate) and rate > 0):
            raise InputError(f"{rate:g} is not a rate (a positive number)", path, field=name)
    step = tcps / fps  # time codes per frame at the stage's frame rate
    where = f"{anim_query.GetPrim().GetPath()} time samples"
    # (authored samples are each read and checked: bounded like the frames they make)
    _check_frame_count(len(samples), joints, f"{len(samples)} time samples", path, where)
    if len(samples) <= 1:
        ft = _frame_time(step, tcps, path, "framesPerSecond")
        return [float(t) for t in samples] or [pxr.Usd.TimeCode.Default()], ft
    times = np.array(sorted(samples))
    d = np.diff(times)
    mean = (times[-1] - times[0]) / (len(times) - 1)
    if np.abs(d - mean).max() <= 1e-6 * mean and mean <= step * (1 + 1e-6):
        return [float(t) for t in times], _frame_time(mean, tcps, path, where)
    ft = _frame_time(step, tcps, path, "framesPerSecond")
    with np.errstate(over="ignore", invalid="ignore"):
        n = np.floor((times[-1] - times[0]) / step + 1e-6) + 1
    _check_frame_count(n, joints, f"resampling the keys from time code {times[0]:g} to {times[-1]:g} at {fps:g} fps",
                       path, where)
    return [float(times[0] + k * step) for k in range(int(n))], ft


def _world_transforms(query, times, pxr, joints):
    """UsdSkel's joint world transforms ``(F, J, 4, 4)`` (row-vector matrices), or None
    where UsdSkel computes none or another count than ``joints`` at some frame."""
    xf = pxr.UsdGeom.XformCache()
    out = np.empty((len(times), joints, 4, 4))
    for i, t in enumerate(times):
        xf.SetTime(t if isinstance(t, pxr.Usd.TimeCode) else pxr.Usd.TimeCode(t))
        m = query.ComputeJointWorldTransforms(xf)
        if m is None or len(m) != joints:
            return None
        out[i] = m
    return out


def _rest_world(query, pxr):
    xf = pxr.UsdGeom.XformCache()
    return np.array(query.ComputeJointWorldTransforms(xf, True))[None]


# A 3x3 part within this of orthonormal (max |A^T A - I|) is a rotation up to round-off
# (UsdSkel composes joint transforms in float32: up to 6e-7 on the corpus).
ORTHONORMAL_TOL = 1e-5


def _rotation_part(m):
    """Nearest rotations ``(..., 4)`` to the linear parts of row-vector matrices
    ``m (..., 4, 4)``, and the largest deviation of their singular values from 1
    (scale or shear; exact where it exceeds 3 x ORTHONORMAL_TOL, else a bound).

    The nearest rotation is the orthogonal polar factor U V^T of the SVD. Most joint
    matrices are rotations up to round-off; for those one Newton-Schulz step
    ``A (3I - A^T A) / 2`` gives the same factor (the error e becomes 0.75 e^2: 3e-13
    on the corpus, 1e-10 at the tolerance) from the A^T A the test computes anyway.
    Only the others (scaled, sheared, mirrored) take the SVD.
    """
    shape = m.shape[:-2]
    a = np.swapaxes(m[..., :3, :3], -1, -2).reshape(-1, 3, 3)  # column-vector convention
    eye = np.eye(3)
    gram = np.swapaxes(a, -1, -2) @ a
    dev = np.abs(gram - eye).max(axis=(-1, -2), initial=0.0)
    det = np.einsum("ni,ni->n", a[:, :, 0], np.cross(a[:, :, 1], a[:, :, 2]))
    near = (dev <= ORTHONORMAL_TOL) & (det > 0)
    r = np.empty_like(a)
    r[near] = 0.5 * (a[near] @ (3 * eye - gram[near]))
    # |s - 1| <= |s^2 - 1| <= ||A^T A - I||_2 <= 3 max|A^T A - I| for the near ones
    scale_dev = 3 * float(dev[near].max(initial=0.0))
    far = ~near
    if far.any():
        u, s, vt = np.linalg.svd(a[far])
        d = np.sign(np.linalg.det(u @ vt))
        u[..., :, 2] *= d[..., None]
        r[far] = u @ vt
        scale_dev = max(scale_dev, float(np.abs(s - 1).max()))
    return quat.from_matrix(r.reshape(shape + (3, 3))), scale_dev


def _locals_from_world(parents, world):
    """Local translations ``(F, J, 3)`` and rotations ``(F, J, 4)`` whose FK gives the
    joint positions of ``world (F, J, 4, 4)`` exactly; ``parents`` may hold several
    roots (-1). Returns them with the scale deviation of the world matrices."""
    pos = world[..., 3, :3]
    wrot, scale_dev = _rotation_part(world)
    trans = pos.copy()
    rot = wrot.copy()
    child = np.flatnonzero(parents >= 0)
    if len(child):
        par = parents[child]
        inv = quat.conj(wrot[:, par])
        rot[:, child] = quat.mul(inv, wrot[:, child])
        trans[:, child] = quat.rotate(inv, pos[:, child] - pos[:, par])
    return trans, quat.normalize(rot), scale_dev


def _usable_name(name):
    """A joint name a BVH file holds as it is: printable, no braces, single spaces."""
    return bool(name) and name.isprintable() and "{" not in name and "}" not in name and name == " ".join(name.split())


def _names(usd_skel, tokens, path="<usd>"):
    """Joint names: ``jointNames`` when it gives each joint a usable, unique name, else
    the last element of each joint path (the whole path where leaves repeat)."""
    from pxr import Vt

    field = f"{usd_skel.GetPath()}.jointNames"
    names = [str(n) for n in (_typed(_text(usd_skel.GetJointNamesAttr().Get, path, field), Vt.TokenArray, path, field)
                              or [])]
    if len(names) == len(tokens) and all(map(_usable_name, names)) and len(set(names)) == len(names):
        return names
    leaves = [str(t).rsplit("/", 1)[-1] for t in tokens]
    out, seen = [], set()
    for leaf, tok in zip(leaves, tokens):
        name = leaf if leaves.count(leaf) == 1 else str(tok).replace("/", "_")
        base, k = name, 1
        while name in seen:
            k += 1
            name = f"{base}_{k}"
        seen.add(name)
        out.append(name)
    return out


def _sequence(value):
    """``value`` as a list if it is an array or list (a Vt array, not a string), else None."""
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or not hasattr(value, "__getitem__"):
        return None
    return list(value)


def _channels(text, j, field, path):
    """One joint's BVH channel list from its customData entry, by the BVH reader's rules."""
    if not isinstance(text, str):
        raise InputError(f"joint {j}: {_show(text)} is not a channel list", path, field=field)
    chans = []
    for c in text.split():
        if c.lower() not in CHANNEL_NAMES:
            raise InputError(f"joint {j}: '{_show(c)}' is not a channel name (Xposition ... Zrotation)",
                             path, field=field)
        chans.append(CHANNEL_NAMES[c.lower()])
    rot = [c for c in chans if c.endswith("rotation")]
    pos = [c for c in chans if c.endswith("position")]
    if len(rot) not in (0, 3) or len(pos) not in (0, 3) or len(set(chans)) != len(chans):
        raise InputError(f"joint {j} has channels '{_show(text)}', expected 0 or 3 distinct position and "
                         "0 or 3 distinct rotation channels", path, field=field)
    return tuple(chans)


def _custom(usd_skel, tokens, skel_path="", path="<usd>"):
    """Our customData if present and written for these joints in this order, else None.

    Data written for other joints (another tool renamed or reordered them) is not
    applied; data that is malformed (wrong types, unknown channels, End Sites on no
    joint, a frame time out of range) raises InputError naming the key.
    """
    base = f"{skel_path} customData {CUSTOM_KEY}"
    data = _text(lambda: usd_skel.GetPrim().GetCustomDataByKey(CUSTOM_KEY), path, base)
    if data is None:
        return None
    if not isinstance(data, dict):
        raise InputError(f"{_show(data)} is not a dictionary", path, field=base)
    if "bvhChannels" not in data:
        return None

    def field(key):
        return f"{base}.{key}"

    version = data.get("version", FORMAT_VERSION)
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise InputError(f"{_show(version)} is not a format version", path, field=field("version"))
    if version > FORMAT_VERSION:
        warnings.warn(f"{path}: {base} was written by a newer mocapfit (format {version}, this one reads "
                      f"{FORMAT_VERSION}); reading the stage without it", stacklevel=4)
        return None
    joints = _sequence(data.get("joints", []))
    if joints is None or not all(isinstance(t, str) for t in joints):
        raise InputError(f"{_show(data.get('joints'))} is not a list of joint paths", path, field=field("joints"))
    if joints != [str(t) for t in tokens]:
        return None
    raw = _sequence(data["bvhChannels"])
    if raw is None or len(raw) != len(tokens):
        n = "not a list" if raw is None else f"{len(raw)} entries"
        raise InputError(f"{n} for {len(tokens)} joints", path, field=field("bvhChannels"))
    chans = [_channels(c, j, field("bvhChannels"), path) for j, c in enumerate(raw)]
    parents = _sequence(data.get("endSiteParents", []))
    if parents is None or not all(isinstance(p, int) and not isinstance(p, bool) for p in parents):
        raise InputError(f"{_show(data.get('endSiteParents'))} is not a list of joint indices", path,
                         field=field("endSiteParents"))
    bad = [p for p in parents if not 0 <= p < len(tokens)]
    if bad:
        raise InputError(f"End Site parent {bad[0]} is not a joint index (0..{len(tokens) - 1})", path,
                         field=field("endSiteParents"))
    offsets = _sequence(data.get("endSiteOffsets", []))
    try:
        offsets = np.array(offsets, dtype=float).reshape(-1, 3) if offsets is not None else None
    except (TypeError, ValueError):
        offsets = None
    if offsets is None or len(offsets) != len(parents):
        raise InputError(f"{_show(data.get('endSiteOffsets'))} is not {len(parents)} offsets (one per End Site)",
                         path, field=field("endSiteOffsets"))
    check_lengths(offsets, path, field("endSiteOffsets"))
    frame_time = data.get("frameTime")
    if frame_time is not None:
        frame_time = _custom_frame_time(frame_time, path, field("frameTime"))
    decimals = data.get("channelDecimals")
    if decimals is not None and (not isinstance(decimals, int) or isinstance(decimals, bool)
                                 or not 0 <= decimals <= MAX_DECIMALS):
        raise InputError(f"{_show(decimals)} is not a number of decimals (0..{MAX_DECIMALS})", path,
                         field=field("channelDecimals"))
    flags = {}
    for key in ("metersPerUnitAssumed", "upAxisAssumed"):
        flags[key] = data.get(key, False)
        if not isinstance(flags[key], bool):
            raise InputError(f"{_show(flags[key])} is not true or false", path, field=field(key))
    return {
        "channels": chans,
        "end_site_parents": np.array(parents, dtype=int),
        "end_site_offsets": offsets,
        "frame_time": frame_time,
        "mpu_assumed": flags["metersPerUnitAssumed"],
        "up_assumed": flags["upAxisAssumed"],
        "decimals": decimals,
    }


def _custom_frame_time(text, path, field):
    """The exact frame time we stored ("1/120"), as a Fraction within the readers' range."""
    try:
        ft = Fraction(text) if isinstance(text, str) else None
    except (ValueError, ZeroDivisionError):
        ft = None
    # Range first: Fraction("1e400") is exact, but no float shows it in a message.
    if ft is None or not MIN_FRAME_TIME <= ft <= MAX_FRAME_TIME:
        raise InputError(f"'{_show(text)}' is not a frame time of {float(MIN_FRAME_TIME):g}..{float(MAX_FRAME_TIME):g} s",
                         path, field=field)
    return ft


def read_usd(path, skeleton=None):
    """Read one animated UsdSkel Skeleton of a USD stage into a Motion.

    skeleton: prim path of the Skeleton to read (see ``list_skeletons``); default the
    first Skeleton, in stage order, that has joints and a bound animation.
    The Motion's ``meters_per_unit`` and ``up_axis`` are the stage's, except that a
    stage we wrote from a source that stated none (BVH) reads back as None while it
    still holds our defaults (0.01, "Y").

    Any stage either gives a motion that meets ``validate.check_motion`` or raises
    InputError whose one-line message names the file and the prim, attribute or key;
    USD's own diagnostics are kept off stderr.
    """
    pxr = _pxr()
    path = Path(path)
    # The reader's own warnings wait until the read has succeeded: a refusal is one line.
    with warnings.catch_warnings(record=True) as held:
        with _usd_quiet(pxr) as (diagnostics, printed):
            try:
                motion = check_motion(_read(path, skeleton, pxr, diagnostics), path)
            except pxr.Tf.ErrorException as e:  # e.g. a damaged .usdc, read lazily
                raise InputError(f"USD cannot read the stage: {_usd_messages(e)}", path) from None
            except UnicodeDecodeError:
                raise InputError("the stage holds text that is not UTF-8", path) from None
            except InputError:
                raise
            except MocapfitError as e:  # the core's own checks (Skeleton, Motion) name no file
                raise InputError(_one_line(e), path) from None
            if printed.getvalue():  # a value went missing on its way to Python
                raise InputError(f"USD gives a value Python cannot read ({_show(_one_line(printed.getvalue()), 120)})",
                                 path)
    for w in held:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    return motion


def _read(path, skeleton, pxr, diagnostics):
    UsdGeom, UsdSkel = pxr.UsdGeom, pxr.UsdSkel
    stage = _open(path, pxr)
    _, table = _skeleton_table(stage, pxr, path)
    prim, query, entry, _ = _select(table, skeleton, path)
    skel_path = entry["path"]
    usd_skel = UsdSkel.Skeleton(prim)
    tokens = [str(t) for t in query.GetJointOrder()]
    _check_joint_paths(tokens, f"{skel_path}.joints", path, pxr)
    topo = query.GetTopology()
    ok, why = topo.Validate()
    if not ok:
        raise InputError(f"invalid joint hierarchy: {_show(_one_line(why), 200)}", path, field=f"{skel_path}.joints")
    J = len(tokens)
    parents = np.array([topo.GetParent(i) for i in range(J)], dtype=int)
    _check_rest(usd_skel, tokens, skel_path, path, pxr)
    anim_query = query.GetAnimQuery()
    times, frame_time = _frame_times(stage, prim, anim_query, pxr, path, J)  # (bounds the samples read next)
    _check_animation(anim_query.GetPrim(), path, pxr)
    names = _names(usd_skel, tokens, path)
    custom = _custom(usd_skel, tokens, skel_path, path)
    diagnostics.take()  # (skinning queries of meshes warn while the cache is populated)
    world = _world_transforms(query, times, pxr, J)
    said = diagnostics.take()
    if said or world is None:
        # A problem the checks above do not know: USD's first word on it.
        raise InputError(f"UsdSkel cannot compute the joint transforms: {_show(_one_line(said[0]) if said else 'no result', 200)}",
                         path, field=skel_path)
    _check_transforms(world, skel_path, path,
                      lambda i: f"joint '{_show(tokens[i[1]])}' at time code {_tc(times[i[0]])} (in world space)")
    up = str(UsdGeom.GetStageUpAxis(stage)).upper()
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))

    if custom is not None and custom["frame_time"] is not None:
        exact = custom["frame_time"]
        if abs(float(exact) - float(frame_time)) <= 1e-4 * float(frame_time):
            frame_time = exact

    motion = None
    if custom is not None and (parents[1:] >= 0).all() and parents[0] == -1:
        motion = _read_lossless(usd_skel, query, custom, names, parents, times, frame_time, world, pxr, path)
    if motion is None:
        motion = _read_generic(query, names, parents, times, frame_time, world, custom, skel_path, path, pxr)
    if custom is not None and custom["mpu_assumed"] and mpu == DEFAULT_METERS_PER_UNIT:
        mpu = None
    if custom is not None and custom["up_assumed"] and up == "Y":
        up = None
    return motion.replace(meters_per_unit=mpu, up_axis=up if up in ("Y", "Z") else None)


def _size(positions):
    ext = positions.max(axis=-2) - positions.min(axis=-2)
    s = float(np.max(ext)) if ext.size else 0.0
    return s if s > 0 else 1.0


def _read_lossless(usd_skel, query, custom, names, parents, times, frame_time, world, pxr, path="<usd>"):
    """The motion from our stored channel values, if they agree with the animation."""
    anim_query = query.GetAnimQuery()
    attr = anim_query.GetPrim().GetAttribute(VALUES_ATTR) if anim_query else None
    if not attr or not attr.HasAuthoredValue():
        return None
    field = f"{anim_query.GetPrim().GetPath()}.{VALUES_ATTR}"
    rest = np.array(usd_skel.GetRestTransformsAttr().Get() or [])
    J = len(names)
    if rest.shape != (J, 4, 4):
        return None
    offsets = rest[:, 3, :3]
    try:
        skel = Skeleton(names, parents, offsets, custom["end_site_parents"], custom["end_site_offsets"],
                        custom["channels"])
    except MocapfitError:
        return None
    C = sum(len(c) for c in skel.channels)
    query = pxr.Usd.AttributeQuery(attr)
    values = np.empty((len(times), C))
    for i, t in enumerate(times):
        v = _typed(query.Get(t if isinstance(t, pxr.Usd.TimeCode) else pxr.Usd.TimeCode(t)), pxr.Vt.DoubleArray,
                   path, field, t)
        if v is None or len(v) != C:
            n = "no values" if v is None else f"{len(v)} values"
            raise InputError(f"{n} at time code {_tc(t)}, the channels in customData need {C}", path, field=field)
        values[i] = v
    if not np.isfinite(values).all():
        f, c = np.argwhere(~np.isfinite(values))[0]
        raise InputError(f"{float(values[f, c])!r} in channel {c + 1} at time code {_tc(times[f])} is not finite",
                         path, field=field)
    if custom["decimals"] is not None:  # whole-number frame differences of value x 10^d
        with np.errstate(over="ignore", invalid="ignore"):
            values = np.cumsum(values, axis=0) / 10.0 ** custom["decimals"]
        if not np.isfinite(values).all():
            return _disagree()
    motion = build_motion(skel, values, frame_time)
    return motion if _agrees(motion, world) else _disagree()


def _disagree():
    warnings.warn("mocapfit channel values in the USD file disagree with its animation "
                  "(edited elsewhere?); reading the animation itself", stacklevel=5)


def _agrees(motion, world):
    """Whether ``motion``'s joint world transforms are UsdSkel's ``world (F, J, 4, 4)``:
    positions to float32 precision, rotation matrices element by element within 1e-4
    (a rotation of about 1e-4 rad; float32 quaternions are good to 1e-7), compared a
    block of frames at a time. A matrix that scales or shears by more than that
    disagrees, so no polar decomposition is needed. (Written as "not <=" so that
    values too large to compare, NaN after FK, count as disagreeing.)"""
    wpos = world[..., 3, :3]
    with np.errstate(over="ignore", invalid="ignore"):
        tol = 1e-5 * _size(wpos) + 1e-6 * float(max(wpos.max(initial=0.0), -wpos.min(initial=0.0)))
        for f0 in range(0, motion.num_frames, CHUNK_FRAMES):
            f1 = f0 + CHUNK_FRAMES
            pos, rot = world_transforms(motion.skeleton, motion.translations[f0:f1], motion.rotations[f0:f1])
            w = world[f0:f1]
            if not (np.abs(pos - w[..., 3, :3]).max() <= tol
                    and np.abs(rot - np.swapaxes(w[..., :3, :3], -1, -2)).max() <= 1e-4):
                return False
    return True


def _read_generic(query, names, parents, times, frame_time, world, custom, skel_path, path, pxr):
    """A motion from UsdSkel's world joint transforms (any stage)."""
    roots = np.flatnonzero(parents < 0)
    if len(roots) > 1:
        # Our skeletons have one root: add one at the origin above the stage's roots.
        base = skel_path.rsplit("/", 1)[-1] or "Root"
        name, k = base, 1
        while name in names:
            k += 1
            name = f"{base}_{k}"
        names = [name] + list(names)
        parents = np.concatenate([[-1], np.where(parents < 0, 0, parents + 1)])
        eye = np.broadcast_to(np.eye(4), world.shape[:1] + (1, 4, 4))
        world = np.concatenate([eye, world], axis=1)
        custom = None
    trans, rot, scale_dev = _locals_from_world(parents, world)
    if scale_dev > 1e-4:
        warnings.warn(f"{path}: skeleton {skel_path} scales joints (up to {scale_dev:.3g} from 1); "
                      "joint positions are kept, the scale itself is not", stacklevel=4)
    size = _size(world[..., 3, :3])
    varying = np.abs(trans - trans[:1]).max(axis=(0, 2)) > 1e-6 * size
    rest_world = _rest_world(query, pxr)
    _check_transforms(rest_world, skel_path, path, lambda i: f"joint '{names[i[1]]}' at rest (in world space)")
    if len(roots) > 1:
        rest_world = np.concatenate([np.eye(4)[None, None], rest_world], axis=1)
    rest_trans, _, _ = _locals_from_world(parents, rest_world)
    # A joint held at its rest translation takes it from restTransforms (double
    # precision) rather than from the float32 animation.
    at_rest = np.abs(trans - rest_trans).max(axis=(0, 2)) <= 1e-6 * size
    trans = np.where(at_rest[None, :, None], rest_trans, trans)
    J = len(names)
    channels = []
    offsets = trans[0].copy()
    for j in range(J):
        if custom is not None:
            ch = tuple(custom["channels"][j])
        else:
            ch = DEFAULT_ROOT_CHANNELS if j == 0 else DEFAULT_CHANNELS
        if not any(c.endswith("rotation") for c in ch):
            ch = ch + DEFAULT_CHANNELS
        if (j == 0 or varying[j]) and not any(c.endswith("position") for c in ch):
            ch = POSITION_CHANNELS + ch
        if any(c.endswith("position") for c in ch):
            offsets[j] = rest_trans[0, j]
        channels.append(ch)
    es_par = custom["end_site_parents"] if custom is not None else np.zeros(0, int)
    es_off = custom["end_site_offsets"] if custom is not None else np.zeros((0, 3))
    skel = Skeleton(names, parents, offsets, es_par, es_off, channels)
    has_pos = skel.has_position_channels()
    trans = np.where(has_pos[None, :, None], trans, offsets[None])
    return Motion(skel, trans, rot, frame_time)
