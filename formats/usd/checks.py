"""Checks of what a stage holds, made before UsdSkel computes with it (UsdSkel quietly
takes the rest pose for an animation array of the wrong length and passes NaN on) and
before any frame is made: joint paths, transforms and animation samples, the frame
times and the bounds on how many frames a read makes, and our own customData. Each
failure is an InputError whose one-line message names the prim, attribute or key."""

import warnings
from fractions import Fraction

import numpy as np

from mocapfit.errors import InputError
from mocapfit.formats.channels import CHANNEL_NAMES
from mocapfit.validate import MAX_FRAME_TIME, MAX_LENGTH, MIN_FRAME_TIME, check_frame_time, check_lengths

from .layout import CUSTOM_KEY, FORMAT_VERSION, MAX_DECIMALS
from .pxr import fetch_text, sample_rows, show, show_tc, time_samples, typed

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


def stacked(rows, vt_type, length):
    """``rows`` (pxr ``Get`` results, one per time sample) as one numpy array
    ``(S, length, ...)``, one copy from the Vt arrays, if every one is a ``vt_type`` of
    ``length`` entries; else None (the caller finds the row at fault, for its message).
    (A test of all the rows at once: per row in Python it cost a tenth of a long read.)
    The rows' buffers are joined as bytes, a quarter of the time ``np.array`` takes to
    look at each row; the array is writable (the caller's own)."""
    if not rows or set(map(type, rows)) != {vt_type} or set(map(len, rows)) != {length}:
        return None
    row = memoryview(rows[0])  # (every row has this type and length, so this shape)
    return np.frombuffer(bytearray().join(rows), np.dtype(row.format)).reshape((len(rows),) + row.shape)


def check_joint_paths(tokens, field, path, pxr):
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
            raise InputError(f"joint {i} path '{show(s)}' is not a prim path", path, field=field)
        if s in seen:
            raise InputError(f"joint path '{show(s)}' is listed twice (joints {seen[s]} and {i})", path, field=field)
        seen[s] = i


def check_transforms(m, field, path, label):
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


def check_rest(usd_skel, tokens, skel_path, path, pxr):
    """The skeleton's ``restTransforms`` ``(J, 4, 4)``: UsdSkel takes the joints an
    animation does not cover from them (and computes nothing when their count is off)."""
    field = f"{skel_path}.restTransforms"
    rest = typed(usd_skel.GetRestTransformsAttr().Get(), pxr.Vt.Matrix4dArray, path, field)
    n = 0 if rest is None else len(rest)
    if n != len(tokens):
        raise InputError(f"{n} matrices for {len(tokens)} joints", path, field=field)
    rest = np.array(rest, dtype=float).reshape(-1, 4, 4)
    check_transforms(rest, field, path, lambda i: f"joint '{show(tokens[i[0]])}'")
    return rest


def check_animation(anim_prim, path, pxr, keep_for=None, attr_times=None):
    """Every authored sample of the animation's translations, rotations and scales has
    one entry per joint of its ``joints`` and finite values of bounded size; an
    attribute with no value at all (absent, declared without one, or blocked) is
    refused: UsdSkel would quietly hold every joint at its rest pose. (UsdSkel itself
    also takes the rest pose for an array of the wrong length, with a warning on
    stderr, and passes NaN on.)

    keep_for: joint tokens (that passed ``check_joint_paths``: an animation listing the
    same is not checked again); when the animation lists exactly these, the checked
    samples are returned, ``{name: (times, array (S, n, 3 or 4))}`` (float32, float16
    for scales; times as authored, ``[None]`` for a default value only), so that a
    caller need not read them again. Else returns None.
    attr_times: the three attributes' time samples where the caller has them
    (``skeleton_table``), else listed here (``time_samples``)."""
    anim = pxr.UsdSkel.Animation(anim_prim)
    where = str(anim_prim.GetPath())
    field = f"{where}.joints"
    tokens = [str(t) for t in (typed(fetch_text(anim.GetJointsAttr().Get, path, field), pxr.Vt.TokenArray, path, field)
                               or [])]
    kept = {} if keep_for is not None and tokens == list(keep_for) else None
    if kept is None:
        check_joint_paths(tokens, f"{where}.joints", path, pxr)
    attrs = [anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()]
    for a, name in zip(attrs, ANIMATION_ATTRS):
        if not (a and a.HasValue()):
            raise InputError("no value (no time samples, no default): UsdSkel would hold every joint at its "
                             "rest pose", path, field=f"{where}.{name}")
    n = len(tokens)
    # (rotations: any finite value; USD normalises the quaternion)
    Vt = pxr.Vt
    attr_times = attr_times if attr_times is not None else [time_samples(a, pxr) for a in attrs]
    for a, own_times, name, bound, vt_type in zip(attrs, attr_times, ANIMATION_ATTRS,
                                                  (MAX_LENGTH, np.finfo(float).max, MAX_SCALE),
                                                  (Vt.Vec3fArray, Vt.QuatfArray, Vt.Vec3hArray)):
        field = f"{where}.{name}"
        read_rows = sample_rows(a, pxr)  # (finds where the values come from once, not per sample)
        times = own_times or [None]
        # Samples a block at a time (the arrays of a long animation, twice over, were
        # hundreds of MB) unless they are kept; every sample's type and length is
        # checked before any value (a value out of bounds is reported after them, the
        # first in time order).
        beyond = None
        blocks = []
        for b0 in range(0, len(times), _SAMPLE_BLOCK):
            block = times[b0:b0 + _SAMPLE_BLOCK]
            rows = read_rows(block)
            values = stacked(rows, vt_type, n)  # (S, n, 3 or 4), float32 or float16
            for t, v in zip(block, rows if values is None else ()):
                if not isinstance(v, vt_type):
                    typed(v, vt_type, path, field, t)  # (a value of another type: refused there)
                    raise InputError(f"no value at time code {show_tc(t)} (blocked)", path, field=field)
                if len(v) != n:
                    raise InputError(f"{len(v)} entries at time code {show_tc(t)} for the animation's {n} joints",
                                     path, field=field)
            if not n or beyond is not None:
                continue
            if kept is not None:
                blocks.append(values)
            # One pass each for max and min (NaN fails both); where the values are only on failure.
            if values.dtype == np.float16 and bound >= _HALF_MAX:
                if not ((values.view(np.uint16) & 0x7C00) == 0x7C00).any():  # (finite: exponent not all ones)
                    continue
            elif float(values.max()) <= bound and float(values.min()) >= -bound:  # (a float16 bound would overflow)
                continue
            bad = ~(np.abs(values.astype(float)) <= bound)
            s, j, k = np.argwhere(bad)[0]
            what = "not finite" if not np.isfinite(values[s, j, k]) else f"beyond ±{bound:g}"
            beyond = (f"{float(values[s, j, k])!r} for joint '{show(tokens[j])}' at time code "
                      f"{show_tc(block[s])} is {what}")
        if beyond is not None:
            raise InputError(beyond, path, field=field)
        if kept is not None:
            kept[name] = (times, np.concatenate(blocks) if len(blocks) != 1 else blocks[0]) if blocks else None
    if kept is None or any(v is None for v in kept.values()):
        return None
    return kept


ANIMATION_ATTRS = ("translations", "rotations", "scales")
_SAMPLE_BLOCK = 4096  # animation samples checked at once
_HALF_MAX = float(np.finfo(np.float16).max)  # (a float16 array within a larger bound need only be finite)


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


def frame_times(stage, prim, anim_query, pxr, path="<usd>", joints=1, samples=None):
    """Time codes to sample as frames, and the frame time in seconds (Fraction).

    Uniform samples at least as dense as the stage's frame rate are read as they are;
    otherwise (sparse or uneven keys) the animation is resampled at the stage's
    ``framesPerSecond`` from its first to its last sample, with USD's own interpolation.
    InputError for rates that are not positive, frame times out of range and more
    frames than READ_MAX_FRAMES / READ_MAX_JOINT_FRAMES allow (``joints`` per frame).
    samples: the animation's joint transform time samples where the caller has them
    (``skeleton_table``, which lists them faster than UsdSkel gathers them).
    """
    UsdGeom = pxr.UsdGeom
    samples = set(map(float, anim_query.GetJointTransformTimeSamples() if samples is None else samples))
    p = prim
    while p and not p.IsPseudoRoot():  # animated transforms above the skeleton count too
        if p.IsA(UsdGeom.Xformable):
            samples.update(map(float, UsdGeom.Xformable(p).GetTimeSamples()))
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
        return times.tolist(), _frame_time(mean, tcps, path, where)
    ft = _frame_time(step, tcps, path, "framesPerSecond")
    with np.errstate(over="ignore", invalid="ignore"):
        n = np.floor((times[-1] - times[0]) / step + 1e-6) + 1
    _check_frame_count(n, joints, f"resampling the keys from time code {times[0]:g} to {times[-1]:g} at {fps:g} fps",
                       path, where)
    return [float(times[0] + k * step) for k in range(int(n))], ft

def _sequence(value):
    """``value`` as a list if it is an array or list (a Vt array, not a string), else None."""
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or not hasattr(value, "__getitem__"):
        return None
    return list(value)


def _channels(text, j, field, path):
    """One joint's BVH channel list from its customData entry, by the BVH reader's rules."""
    if not isinstance(text, str):
        raise InputError(f"joint {j}: {show(text)} is not a channel list", path, field=field)
    chans = []
    for c in text.split():
        if c.lower() not in CHANNEL_NAMES:
            raise InputError(f"joint {j}: '{show(c)}' is not a channel name (Xposition ... Zrotation)",
                             path, field=field)
        chans.append(CHANNEL_NAMES[c.lower()])
    rot = [c for c in chans if c.endswith("rotation")]
    pos = [c for c in chans if c.endswith("position")]
    if len(rot) not in (0, 3) or len(pos) not in (0, 3) or len(set(chans)) != len(chans):
        raise InputError(f"joint {j} has channels '{show(text)}', expected 0 or 3 distinct position and "
                         "0 or 3 distinct rotation channels", path, field=field)
    return tuple(chans)


def custom_data(usd_skel, tokens, skel_path="", path="<usd>"):
    """Our customData if present and written for these joints in this order, else None.

    Data written for other joints (another tool renamed or reordered them) is not
    applied; data that is malformed (wrong types, unknown channels, End Sites on no
    joint, a frame time out of range) raises InputError naming the key.
    """
    base = f"{skel_path} customData {CUSTOM_KEY}"
    data = fetch_text(lambda: usd_skel.GetPrim().GetCustomDataByKey(CUSTOM_KEY), path, base)
    if data is None:
        return None
    if not isinstance(data, dict):
        raise InputError(f"{show(data)} is not a dictionary", path, field=base)
    if "bvhChannels" not in data:
        return None

    def field(key):
        return f"{base}.{key}"

    version = data.get("version", FORMAT_VERSION)
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise InputError(f"{show(version)} is not a format version", path, field=field("version"))
    if version > FORMAT_VERSION:
        warnings.warn(f"{path}: {base} was written by a newer mocapfit (format {version}, this one reads "
                      f"{FORMAT_VERSION}); reading the stage without it", stacklevel=4)
        return None
    joints = _sequence(data.get("joints", []))
    if joints is None or not all(isinstance(t, str) for t in joints):
        raise InputError(f"{show(data.get('joints'))} is not a list of joint paths", path, field=field("joints"))
    if joints != [str(t) for t in tokens]:
        return None
    raw = _sequence(data["bvhChannels"])
    if raw is None or len(raw) != len(tokens):
        n = "not a list" if raw is None else f"{len(raw)} entries"
        raise InputError(f"{n} for {len(tokens)} joints", path, field=field("bvhChannels"))
    chans = [_channels(c, j, field("bvhChannels"), path) for j, c in enumerate(raw)]
    parents = _sequence(data.get("endSiteParents", []))
    if parents is None or not all(isinstance(p, int) and not isinstance(p, bool) for p in parents):
        raise InputError(f"{show(data.get('endSiteParents'))} is not a list of joint indices", path,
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
        raise InputError(f"{show(data.get('endSiteOffsets'))} is not {len(parents)} offsets (one per End Site)",
                         path, field=field("endSiteOffsets"))
    check_lengths(offsets, path, field("endSiteOffsets"))
    frame_time = data.get("frameTime")
    if frame_time is not None:
        frame_time = _custom_frame_time(frame_time, path, field("frameTime"))
    decimals = data.get("channelDecimals")
    if decimals is not None and (not isinstance(decimals, int) or isinstance(decimals, bool)
                                 or not 0 <= decimals <= MAX_DECIMALS):
        raise InputError(f"{show(decimals)} is not a number of decimals (0..{MAX_DECIMALS})", path,
                         field=field("channelDecimals"))
    flags = {}
    for key in ("metersPerUnitAssumed", "upAxisAssumed"):
        flags[key] = data.get(key, False)
        if not isinstance(flags[key], bool):
            raise InputError(f"{show(flags[key])} is not true or false", path, field=field(key))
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
        raise InputError(f"'{show(text)}' is not a frame time of {float(MIN_FRAME_TIME):g}..{float(MAX_FRAME_TIME):g} s",
                         path, field=field)
    return ft
