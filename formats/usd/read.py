"""Reading a motion from a UsdSkel stage (``pxr`` imported lazily).

Reading: any UsdSkel ``Skeleton`` with a bound ``SkelAnimation``. Joint transforms come
from ``UsdSkel.Cache``/``SkelQuery`` (``ComputeJointWorldTransforms``), so animations
covering a subset of the joints or listing them in another order fall back on
``restTransforms`` by the schema's own rules, and the Skeleton prim's own transform is
baked into the root. Local rotations and translations are recovered from the world
transforms (the nearest rotation of each world matrix), so joint world positions match
UsdSkel's exactly even where the animation scales joints. When the file carries our
``customData`` and it agrees with the animation (a stage edited elsewhere may not), the
stored channel values are used and the motion equals the one written. Where the
animation's own samples are the joints' whole transforms (what we write: every joint,
in the skeleton's order, every frame, unit scales, nothing moving the Skeleton prim),
the agreement is checked on them, read once and in bulk, and UsdSkel's world
transforms are not computed at all.

Every read ends in a motion that meets ``validate.check_motion`` or in an InputError
whose one-line message names the file and the prim, attribute or customData key. The
raw data is checked before UsdSkel computes with it (UsdSkel quietly takes the rest
pose for an animation array of the wrong length and passes NaN on), the number of
frames is bounded before any is made, and what USD itself prints is kept off stderr.

The checks live in ``formats.usd.checks``, the skeleton table in ``formats.usd.inspect``,
USD's diagnostics in ``formats.usd.pxr``; this module turns checked data into a motion.
"""

import warnings
from pathlib import Path

import numpy as np

from mocapfit import quat
from mocapfit.errors import InputError, MocapfitError
from mocapfit.fk import CHUNK_FRAMES, world_transforms
from mocapfit.formats.channels import build_motion
from mocapfit.motion import Motion
from mocapfit.skeleton import DEFAULT_CHANNELS, DEFAULT_ROOT_CHANNELS, Skeleton
from mocapfit.validate import check_motion

from .checks import check_animation, check_joint_paths, check_rest, check_transforms, custom_data, frame_times, stacked
from .inspect import select_skeleton, skeleton_table
from .layout import CUSTOM_KEY, DEFAULT_METERS_PER_UNIT, VALUES_ATTR
from .pxr import (
    fetch_text, load_pxr, one_line, open_stage, sample_rows, show, show_tc, typed, usd_messages, usd_quiet
)

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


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
    pxr = load_pxr()
    path = Path(path)
    # The reader's own warnings wait until the read has succeeded: a refusal is one line.
    with warnings.catch_warnings(record=True) as held:
        with usd_quiet(pxr) as (diagnostics, printed):
            try:
                motion = check_motion(_read(path, skeleton, pxr, diagnostics), path)
            except pxr.Tf.ErrorException as e:  # e.g. a damaged .usdc, read lazily
                raise InputError(f"USD cannot read the stage: {usd_messages(e)}", path) from None
            except UnicodeDecodeError:
                raise InputError("the stage holds text that is not UTF-8", path) from None
            except InputError:
                raise
            except MocapfitError as e:  # the core's own checks (Skeleton, Motion) name no file
                raise InputError(one_line(e), path) from None
            if printed.getvalue():  # a value went missing on its way to Python
                raise InputError(f"USD gives a value Python cannot read ({show(one_line(printed.getvalue()), 120)})",
                                 path)
    for w in held:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    return motion


def _read(path, skeleton, pxr, diagnostics):
    UsdGeom, UsdSkel = pxr.UsdGeom, pxr.UsdSkel
    stage = open_stage(path, pxr)
    _, table = skeleton_table(stage, pxr, path)
    prim, query, entry, _, joint_times, attr_times = select_skeleton(table, skeleton, path)
    skel_path = entry["path"]
    usd_skel = UsdSkel.Skeleton(prim)
    tokens = [str(t) for t in query.GetJointOrder()]
    check_joint_paths(tokens, f"{skel_path}.joints", path, pxr)
    topo = query.GetTopology()
    ok, why = topo.Validate()
    if not ok:
        raise InputError(f"invalid joint hierarchy: {show(one_line(why), 200)}", path, field=f"{skel_path}.joints")
    J = len(tokens)
    parents = np.array([topo.GetParent(i) for i in range(J)], dtype=int)
    check_rest(usd_skel, tokens, skel_path, path, pxr)
    anim_query = query.GetAnimQuery()
    # (bounds the samples read next)
    times, frame_time = frame_times(stage, prim, anim_query, pxr, path, J, joint_times)
    # (the animation's samples are kept only where a lossless read may compare with them)
    samples = check_animation(anim_query.GetPrim(), path, pxr,
                              keep_for=tokens if prim.HasCustomDataKey(CUSTOM_KEY) else None, attr_times=attr_times)
    names = _names(usd_skel, tokens, path)
    custom = custom_data(usd_skel, tokens, skel_path, path)
    diagnostics.take()  # (skinning queries of meshes warn while the cache is populated)
    own = _own_transforms(samples, times, prim, pxr) if custom is not None else None

    def world_transforms():
        diagnostics.take()  # (only what computing them says counts: not what reading values said before)
        world = _world_transforms(query, times, pxr, J)
        said = diagnostics.take()
        if said or world is None:
            # A problem the checks above do not know: USD's first word on it.
            raise InputError("UsdSkel cannot compute the joint transforms: "
                             f"{show(one_line(said[0]) if said else 'no result', 200)}", path, field=skel_path)
        check_transforms(world, skel_path, path, lambda i: f"joint '{show(tokens[i[1]])}' at time code "
                                                           f"{show_tc(times[i[0]])} (in world space)")
        return world

    # UsdSkel's world transforms are computed (and checked) first unless the animation's
    # own samples are the joints' transforms, which a lossless read compares with instead.
    world = world_transforms() if own is None else None
    up = str(UsdGeom.GetStageUpAxis(stage)).upper()
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))

    if custom is not None and custom["frame_time"] is not None:
        exact = custom["frame_time"]
        if abs(float(exact) - float(frame_time)) <= 1e-4 * float(frame_time):
            frame_time = exact

    motion = None
    if custom is not None and (parents[1:] >= 0).all() and parents[0] == -1:
        motion = _read_lossless(usd_skel, query, custom, names, parents, times, frame_time, pxr, path)
        if motion is not None and not (_agrees_locally(motion, own) if own is not None else _agrees(motion, world)):
            motion = _disagree(path, stacklevel=4)
    if motion is None:
        world = world_transforms() if world is None else world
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


def _read_lossless(usd_skel, query, custom, names, parents, times, frame_time, pxr, path="<usd>"):
    """The motion from our stored channel values (whether they agree with the animation
    is the caller's to check), or None where the stage holds none usable."""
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
    rows = sample_rows(attr, pxr)(times)  # (float times or Usd.TimeCodes)
    values = stacked(rows, pxr.Vt.DoubleArray, C)  # (F, C)
    for t, v in zip(times, rows if values is None else ()):
        if not (isinstance(v, pxr.Vt.DoubleArray) and len(v) == C):
            v = typed(v, pxr.Vt.DoubleArray, path, field, t)
            n = "no values" if v is None else f"{len(v)} values"
            raise InputError(f"{n} at time code {show_tc(t)}, the channels in customData need {C}", path, field=field)
    if not np.isfinite(values).all():
        f, c = np.argwhere(~np.isfinite(values))[0]
        raise InputError(f"{float(values[f, c])!r} in channel {c + 1} at time code {show_tc(times[f])} is not finite",
                         path, field=field)
    if custom["decimals"] is not None:  # whole-number frame differences of value x 10^d
        with np.errstate(over="ignore", invalid="ignore"):
            values = np.cumsum(values, axis=0, out=values)  # (in place: values is this read's own array)
            values /= 10.0 ** custom["decimals"]
        if not np.isfinite(values).all():
            return _disagree(path)
    return build_motion(skel, values, frame_time)


def _disagree(path, stacklevel=5):
    warnings.warn(f"{path}: mocapfit channel values in the USD file disagree with its animation "
                  "(edited elsewhere?); reading the animation itself", stacklevel=stacklevel)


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


_HALF_ONE = np.array(1.0, np.float16).view(np.uint16)


def _own_transforms(samples, times, skel_prim, pxr):
    """The animation's samples as the joints' local transforms, ``(translations (F, J, 3),
    rotations (F, J, 4))`` float32 at ``times``, where they are exactly what UsdSkel
    composes (``samples`` from ``check_animation``: the animation lists the skeleton's
    joints in its order, so no rest transform stands in; each attribute sampled at
    every one of ``times`` and nowhere else; unit scales; no transform on the Skeleton
    prim or above it). Else None: only UsdSkel's own world transforms tell."""
    if samples is None:
        return None
    want = [] if isinstance(times[0], pxr.Usd.TimeCode) else times  # (a default time: no samples)
    if any((got if got != [None] else []) != want for got, _ in samples.values()):
        return None
    if not (samples["scales"][1].view(np.uint16) == _HALF_ONE).all():  # (half floats compared as bits: 4x faster)
        return None
    p = skel_prim
    while p and not p.IsPseudoRoot():
        if p.IsA(pxr.UsdGeom.Xformable) and pxr.UsdGeom.Xformable(p).GetOrderedXformOps():
            return None
        p = p.GetParent()
    return samples["translations"][1], samples["rotations"][1]


def _agrees_locally(motion, own):
    """Whether ``motion``'s local transforms are the animation's own ``(translations,
    rotations)`` (float32, from ``_own_transforms``): translations within 1e-6 of the
    largest (16 float32 steps), unit quaternions within 1e-5 element by element up to
    sign (a rotation of 2e-5 rad; float32 quaternions are good to 1e-7), compared a
    block of frames at a time, in float32. (Written as "not <=" so that NaN
    counts as disagreeing.)"""
    trans, rot = own
    with np.errstate(over="ignore", invalid="ignore"):
        tol = 1e-6 * float(max(trans.max(initial=0.0), -trans.min(initial=0.0)))
        for f0 in range(0, motion.num_frames, CHUNK_FRAMES):
            f1 = f0 + CHUNK_FRAMES
            # (in float32: a float64 - float32 difference casts element by element, ten times slower)
            d = motion.translations[f0:f1].astype(np.float32)
            d -= trans[f0:f1]
            if not max(d.max(initial=0.0), -d.min(initial=0.0)) <= tol:
                return False
            q = rot[f0:f1]
            n = quat.norm(q)  # (UsdSkel normalises them)
            # |q / n - s m| <= 1e-5 with s the sign of q.m  <=>  |q - s n m| <= 1e-5 n
            d = motion.rotations[f0:f1].astype(np.float32)
            d *= np.copysign(n, quat.dot(q, d))[..., None]  # (a third of einsum's time)
            d -= q
            np.abs(d, out=d)
            if not d.max(initial=0.0) <= 1e-5 * n.min(initial=1.0):  # (all at once: n is about 1)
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
    check_transforms(rest_world, skel_path, path, lambda i: f"joint '{names[i[1]]}' at rest (in world space)")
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
    names = [str(n) for n in (typed(fetch_text(usd_skel.GetJointNamesAttr().Get, path, field), Vt.TokenArray, path, field)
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
