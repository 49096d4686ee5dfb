"""The stage ``write_usd`` exports, built in memory (``pxr`` imported lazily).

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

Kept apart from the export (``formats.usd.export``) because the export child process
builds the same stage: one function makes the bytes, wherever it runs.
"""

import numpy as np

from mocapfit import quat
from mocapfit.errors import MocapfitError
from mocapfit.formats.channels import channel_values
from mocapfit.motion import Motion

from .layout import (
    ANIMATION_PATH, CUSTOM_KEY, DEFAULT_METERS_PER_UNIT, FORMAT_VERSION, MAX_DECIMALS, ROOT_PATH, SKELETON_PATH,
    VALUES_ATTR
)
from .pxr import load_pxr


def joint_paths(skeleton):
    """UsdSkel joint paths (tokens) for a skeleton, in its joint order.

    Each name is made a valid identifier (``Tf.MakeValidIdentifier``: ``mixamorig:Hips``
    -> ``mixamorig_Hips``) and, where two siblings would collide, suffixed ``_2``, ``_3``...
    """
    Tf = load_pxr().Tf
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
    values, order = channel_values(motion, exact_hints=True)
    widths = [len(skel.channels[j]) for j in order]
    starts = dict(zip(order, np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(int)))
    cols = [np.arange(starts[j], starts[j] + len(skel.channels[j])) for j in range(skel.num_joints)]
    cols = np.concatenate(cols).astype(int) if cols else np.zeros(0, int)
    # (the hints where they are, as the source's own numbers: exact, and short in .usda text)
    return values if np.array_equal(cols, np.arange(values.shape[1])) else values[:, cols]  # (BVH's order: as is)


def _extents(points):
    """Per frame, the lowest and highest coordinates of ``points (F, N, 3)``: ``(F, 2, 3)``
    float32. (One point at a time: a reduction over the middle axis costs five times more.)"""
    lo = points[:, 0].copy()
    hi = lo.copy()
    for n in range(1, points.shape[1]):
        np.minimum(lo, points[:, n], out=lo)
        np.maximum(hi, points[:, n], out=hi)
    return np.stack([lo, hi], axis=1).astype(np.float32)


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
            k = part * scale
            np.rint(k, out=k)  # (in place: each array of a clip's size costs its page faults)
            if not (max(k.max(), -k.min()) < 2.0**52 and np.array_equal(k / scale, part)):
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
    pxr = load_pxr()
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
            values = np.empty_like(ints)
            values[0] = ints[0]
            np.subtract(ints[1:], ints[:-1], out=values[1:])
            values += 0.0  # (no -0, which .usdc keeps as 0)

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
    unit = quat.normalize(motion.rotations)
    rot = unit.astype(np.float32)  # (make_continuous's bits: its flips are exact, after the cast too)
    rot *= quat.continuity_signs(unit).astype(np.float32)[..., None]
    trans = motion.translations.astype(np.float32)
    scales = Vt.Vec3hArray.FromNumpy(np.ones((J, 3), dtype=np.float16))
    extents = _extents(motion.world_positions())  # (F, 2, 3)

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
    if v_attr is not None:
        columns.append((v_attr, Vt.DoubleArray.FromNumpy, values))
    times = [float(f) for f in range(F)]
    with Sdf.ChangeBlock():
        for attr, make, data in columns:
            where = attr.GetPath()
            for t, row in zip(times, data):
                set_sample(where, t, make(row))
        # (the SkelRoot's and the Skeleton's extents: one Vt array per frame for both)
        root_ext, skel_ext = (a.GetPath() for a in ext_attrs)
        make = Vt.Vec3fArray.FromNumpy
        for t, row in zip(times, extents):
            box = make(row)
            set_sample(root_ext, t, box)
            set_sample(skel_ext, t, box)
        where = s_attr.GetPath()
        for t in times:
            set_sample(where, t, scales)
    return stage
