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
triples a source used).

Reading: any UsdSkel ``Skeleton`` with a bound ``SkelAnimation``. Joint transforms come
from ``UsdSkel.Cache``/``SkelQuery`` (``ComputeJointWorldTransforms``), so animations
covering a subset of the joints or listing them in another order fall back on
``restTransforms`` by the schema's own rules, and the Skeleton prim's own transform is
baked into the root. Local rotations and translations are recovered from the world
transforms (the nearest rotation of each world matrix), so joint world positions match
UsdSkel's exactly even where the animation scales joints. When the file carries our
``customData`` and it agrees with the animation (a stage edited elsewhere may not), the
stored channel values are used and the motion equals the one written.
"""

from fractions import Fraction
from pathlib import Path
import os
import re
import tempfile
import time
import warnings

import numpy as np

from mocapfit import quat
from mocapfit.errors import InputError, MissingExtraError, MocapfitError
from mocapfit.motion import Motion
from mocapfit.skeleton import DEFAULT_CHANNELS, DEFAULT_ROOT_CHANNELS, Skeleton

from .io import atomic_output

ROOT_PATH = "/Character"
SKELETON_PATH = ROOT_PATH + "/Skeleton"
ANIMATION_PATH = SKELETON_PATH + "/Animation"
CUSTOM_KEY = "mocapfit"
VALUES_ATTR = "mocapfit:bvhChannelValues"
FORMAT_VERSION = 1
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
    order (each joint's channels in its own order), as ``bvh._build_motion`` reads them."""
    from .bvh import channel_values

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
    usd_skel.GetPrim().SetCustomDataByKey(CUSTOM_KEY, custom)

    # Consecutive quaternions in one hemisphere, so USD's interpolation between
    # samples takes the short way.
    rot = quat.make_continuous(quat.normalize(motion.rotations)).astype(np.float32)
    trans = motion.translations.astype(np.float32)
    scales = Vt.Vec3hArray.FromNumpy(np.ones((J, 3), dtype=np.float16))
    world = motion.world_positions()
    lo, hi = world.min(axis=1), world.max(axis=1)
    extents = np.stack([lo, hi], axis=1).astype(np.float32)  # (F, 2, 3)
    values = _index_order_values(motion) if lossless else None

    t_attr, r_attr, s_attr = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr(), anim.CreateScalesAttr()
    ext_attrs = [UsdGeom.Boundable(root).CreateExtentAttr(), UsdGeom.Boundable(usd_skel).CreateExtentAttr()]
    v_attr = None
    if values is not None:
        v_attr = anim.GetPrim().CreateAttribute(VALUES_ATTR, Sdf.ValueTypeNames.DoubleArray, custom=True)
        v_attr.SetDocumentation("mocapfit: each frame's BVH channel values in double precision, "
                                "joints in skeleton order (customData mocapfit.bvhChannels)")
    with Sdf.ChangeBlock():
        for f in range(F):
            t = float(f)
            t_attr.Set(Vt.Vec3fArray.FromNumpy(trans[f]), t)
            r_attr.Set(Vt.QuatfArray.FromNumpy(rot[f]), t)
            s_attr.Set(scales, t)
            ext = Vt.Vec3fArray.FromNumpy(extents[f])
            for a in ext_attrs:
                a.Set(ext, t)
            if v_attr is not None:
                v_attr.Set(Vt.DoubleArray.FromNumpy(values[f]), t)
    return stage


def write_usd(motion, path, lossless=True):
    """Write ``motion`` as UsdSkel to ``path`` (.usda text, .usdc/.usd binary, .usdz
    package, by extension), atomically. ``lossless`` adds the double-precision channel
    values that make USD->BVH reproduce the source's channels to 1e-6."""
    pxr = _pxr()
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".usd", ".usda", ".usdc", ".usdz"):
        raise InputError(f"unknown USD extension '{ext}', expected .usd, .usda, .usdc or .usdz", path)
    stage = build_stage(motion, lossless=lossless)
    layer = stage.GetRootLayer()
    with atomic_output(path) as tmp:
        if ext == ".usdz":
            with tempfile.TemporaryDirectory() as d:
                inner = Path(d) / (pxr.Tf.MakeValidIdentifier(path.stem) + ".usdc")
                _export(layer, inner, path)
                # The zip entry records the file's mtime: a fixed one keeps output deterministic.
                # (zip stores local time, so 2000-01-01 00:00 in the local zone)
                stamp = time.mktime((2000, 1, 1, 0, 0, 0, 0, 0, -1))
                os.utime(inner, (stamp, stamp))
                zw = pxr.Sdf.ZipFileWriter.CreateNew(str(tmp))
                zw.AddFile(str(inner), inner.name)
                zw.Save()
        else:
            _export(layer, Path(tmp), path)


def _export(layer, target, shown):
    from pxr import Tf

    try:
        ok = layer.Export(str(target))
    except Tf.ErrorException as e:  # a full disk, a quota: USD's first message, one line
        first = re.findall(r" : '(.*?)'", " ".join(str(e).split())) or [" ".join(str(e).split())[:200]]
        raise InputError(f"USD could not write the file: {first[0]}", shown) from None
    if not ok:
        raise InputError("USD could not write the file", shown)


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
def _open(path, pxr):
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found" if not path.exists() else "not a file", path)
    try:
        stage = pxr.Usd.Stage.Open(str(path))
    except pxr.Tf.ErrorException as e:
        text = " ".join(str(e).split())
        # "Error in 'Func' at line N in file F : 'message'" -> the messages only
        msgs = re.findall(r" in file \S+ : '(.*?)'(?= Error in |$)", text) or [text[:300]]
        raise InputError(f"USD cannot open the stage: {'; '.join(msgs)}", path) from None
    if stage is None:
        raise InputError("USD cannot open the stage", path)
    return stage


def _skeleton_table(stage, pxr):
    """(cache, [(prim, query, entry dict)]) for every Skeleton prim of the stage."""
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
        joints = list(skel.GetJointsAttr().Get() or [])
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
        table.append((p, query, entry))
    return cache, table


def _select(table, skeleton, path):
    if skeleton is not None:
        want = str(skeleton)
        for row in table:
            if row[2]["path"] == want:
                e = row[2]
                if not e["joints"]:
                    raise InputError(f"skeleton {want} has no joints", path, field="--skeleton")
                if not e["readable"]:
                    raise InputError(f"skeleton {want} has no animation bound (skel:animationSource)",
                                     path, field="--skeleton")
                return row
        known = ", ".join(r[2]["path"] for r in table) or "none"
        raise InputError(f"no Skeleton prim at {want} (skeletons: {known})", path, field="--skeleton")
    for row in table:
        if row[2]["readable"]:
            return row
    if not table:
        raise InputError("no UsdSkel Skeleton in the stage, so no motion to read", path)
    why = "; ".join(
        f"{e['path']}: " + ("no joints" if not e["joints"] else "no animation bound (skel:animationSource)")
        for _, _, e in table
    )
    raise InputError(f"no animated skeleton in the stage ({why})", path)


def list_skeletons(path, skeleton=None):
    """The Skeleton prims of a USD stage, as dicts: ``path``, ``joints``, ``skel_root``,
    ``animation`` (bound SkelAnimation path or None), ``animation_joints``,
    ``time_samples``, ``start``/``end`` (time codes), ``readable`` (has joints and an
    animation) and ``selected`` (the one ``read_usd(path, skeleton)`` would read)."""
    pxr = _pxr()
    stage = _open(path, pxr)
    _, table = _skeleton_table(stage, pxr)
    entries = [e for _, _, e in table]
    try:
        _select(table, skeleton, path)[2]["selected"] = True
    except MocapfitError:
        pass
    return entries


def _frame_times(stage, prim, anim_query, pxr):
    """Time codes to sample as frames, and the frame time in seconds (Fraction).

    Uniform samples at least as dense as the stage's frame rate are read as they are;
    otherwise (sparse or uneven keys) the animation is resampled at the stage's
    ``framesPerSecond`` from its first to its last sample, with USD's own interpolation.
    """
    UsdGeom = pxr.UsdGeom
    samples = set(float(t) for t in anim_query.GetJointTransformTimeSamples())
    p = prim
    while p and not p.IsPseudoRoot():  # animated transforms above the skeleton count too
        if p.IsA(UsdGeom.Xformable):
            samples.update(float(t) for t in UsdGeom.Xformable(p).GetTimeSamples())
        p = p.GetParent()
    tcps = stage.GetTimeCodesPerSecond() or 24.0
    fps = stage.GetFramesPerSecond() or tcps
    step = tcps / fps  # time codes per frame at the stage's frame rate
    tcps_f = Fraction(tcps).limit_denominator(1000)
    if not samples:
        return [pxr.Usd.TimeCode.Default()], 1 / (Fraction(fps).limit_denominator(1000))
    times = np.array(sorted(samples))
    if len(times) == 1:
        return [float(times[0])], Fraction(step).limit_denominator(1000) / tcps_f
    d = np.diff(times)
    mean = (times[-1] - times[0]) / (len(times) - 1)
    if np.abs(d - mean).max() <= 1e-6 * mean and mean <= step * (1 + 1e-6):
        return [float(t) for t in times], Fraction(mean).limit_denominator(1000) / tcps_f
    n = int(np.floor((times[-1] - times[0]) / step + 1e-6)) + 1
    return [float(times[0] + k * step) for k in range(n)], Fraction(step).limit_denominator(1000) / tcps_f


def _world_transforms(query, times, pxr):
    """UsdSkel's joint world transforms ``(F, J, 4, 4)`` (row-vector matrices)."""
    xf = pxr.UsdGeom.XformCache()
    out = []
    for t in times:
        xf.SetTime(t if isinstance(t, pxr.Usd.TimeCode) else pxr.Usd.TimeCode(t))
        out.append(np.array(query.ComputeJointWorldTransforms(xf)))
    return np.stack(out)


def _rest_world(query, pxr):
    xf = pxr.UsdGeom.XformCache()
    return np.array(query.ComputeJointWorldTransforms(xf, True))[None]


def _rotation_part(m):
    """Nearest rotations ``(..., 4)`` to the linear parts of row-vector matrices, and
    the largest deviation of their singular values from 1 (scale or shear)."""
    a = np.swapaxes(m[..., :3, :3], -1, -2)  # column-vector convention
    u, s, vt = np.linalg.svd(a)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= d[..., None]
    r = u @ vt
    return quat.from_matrix(r), float(np.abs(s - 1).max()) if s.size else 0.0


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


def _names(usd_skel, tokens):
    names = list(usd_skel.GetJointNamesAttr().Get() or [])
    if len(names) == len(tokens) and all(names) and len(set(names)) == len(names):
        return [str(n) for n in names]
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


def _custom(usd_skel, tokens):
    """Our customData if present and written for these joints in this order, else None."""
    data = usd_skel.GetPrim().GetCustomDataByKey(CUSTOM_KEY)
    if not data or "bvhChannels" not in data:
        return None
    chans = [tuple(str(c).split()) for c in data["bvhChannels"]]
    if len(chans) != len(tokens) or [str(t) for t in data.get("joints", [])] != [str(t) for t in tokens]:
        return None
    return {
        "channels": chans,
        "end_site_parents": np.array(list(data.get("endSiteParents", [])), dtype=int),
        "end_site_offsets": np.array(list(data.get("endSiteOffsets", [])), dtype=float).reshape(-1, 3),
        "frame_time": data.get("frameTime"),
        "mpu_assumed": bool(data.get("metersPerUnitAssumed", False)),
        "up_assumed": bool(data.get("upAxisAssumed", False)),
    }


def read_usd(path, skeleton=None):
    """Read one animated UsdSkel Skeleton of a USD stage into a Motion.

    skeleton: prim path of the Skeleton to read (see ``list_skeletons``); default the
    first Skeleton, in stage order, that has joints and a bound animation.
    The Motion's ``meters_per_unit`` and ``up_axis`` are the stage's, except that a
    stage we wrote from a source that stated none (BVH) reads back as None while it
    still holds our defaults (0.01, "Y").
    """
    pxr = _pxr()
    UsdGeom, UsdSkel = pxr.UsdGeom, pxr.UsdSkel
    path = Path(path)
    stage = _open(path, pxr)
    _, table = _skeleton_table(stage, pxr)
    prim, query, entry = _select(table, skeleton, path)
    usd_skel = UsdSkel.Skeleton(prim)
    topo = query.GetTopology()
    ok, why = topo.Validate()
    if not ok:
        raise InputError(f"skeleton {entry['path']} has an invalid joint hierarchy: {why}", path)
    tokens = list(query.GetJointOrder())
    J = len(tokens)
    parents = np.array([topo.GetParent(i) for i in range(J)], dtype=int)
    times, frame_time = _frame_times(stage, prim, query.GetAnimQuery(), pxr)
    world = _world_transforms(query, times, pxr)
    up = str(UsdGeom.GetStageUpAxis(stage)).upper()
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    names = _names(usd_skel, tokens)
    custom = _custom(usd_skel, tokens)

    if custom is not None and custom["frame_time"]:
        try:
            exact = Fraction(str(custom["frame_time"]))
            if abs(float(exact) - float(frame_time)) <= 1e-4 * float(frame_time):
                frame_time = exact
        except (ValueError, ZeroDivisionError):
            pass

    motion = None
    if custom is not None and (parents[1:] >= 0).all() and parents[0] == -1:
        motion = _read_lossless(usd_skel, query, custom, names, parents, times, frame_time, world, pxr)
    if motion is None:
        motion = _read_generic(query, names, parents, times, frame_time, world, custom, entry["path"], path, pxr)
    if custom is not None and custom["mpu_assumed"] and mpu == DEFAULT_METERS_PER_UNIT:
        mpu = None
    if custom is not None and custom["up_assumed"] and up == "Y":
        up = None
    return motion.replace(meters_per_unit=mpu, up_axis=up if up in ("Y", "Z") else None)


def _size(positions):
    ext = positions.max(axis=-2) - positions.min(axis=-2)
    s = float(np.max(ext)) if ext.size else 0.0
    return s if s > 0 else 1.0


def _read_lossless(usd_skel, query, custom, names, parents, times, frame_time, world, pxr):
    """The motion from our stored channel values, if they agree with the animation."""
    from .bvh import _build_motion

    anim_query = query.GetAnimQuery()
    attr = anim_query.GetPrim().GetAttribute(VALUES_ATTR) if anim_query else None
    if not attr or not attr.HasAuthoredValue():
        return None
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
    rows = []
    for t in times:
        v = attr.Get(t if isinstance(t, pxr.Usd.TimeCode) else pxr.Usd.TimeCode(t))
        if v is None or len(v) != C:
            return None
        rows.append(np.array(v, dtype=float))
    values = np.stack(rows) if rows else np.zeros((len(times), C))
    motion = _build_motion(skel, values, frame_time)
    # Agreement with what UsdSkel computes: positions to float32 precision, rotations
    # to well within a float32 quaternion's error.
    pos, rot = motion.fk()
    wpos = world[..., 3, :3]
    wrot, _ = _rotation_part(world)
    size = _size(wpos)
    tol = 1e-5 * size + 1e-6 * float(np.abs(wpos).max())
    if np.abs(pos - wpos).max() > tol or quat.angle_between(rot, wrot).max() > 1e-4:
        warnings.warn("mocapfit channel values in the USD file disagree with its animation "
                      "(edited elsewhere?); reading the animation itself", stacklevel=3)
        return None
    return motion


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
                      "joint positions are kept, the scale itself is not", stacklevel=3)
    size = _size(world[..., 3, :3])
    varying = np.abs(trans - trans[:1]).max(axis=(0, 2)) > 1e-6 * size
    rest_world = _rest_world(query, pxr)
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
