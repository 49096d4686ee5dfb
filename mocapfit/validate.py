"""The one contract every reader's result must meet before it is handed on.

A file either becomes a Motion that FK, the fitter and every writer can use (finite
values of bounded size, at least one frame, a frame time in range, a well-formed
hierarchy), or an InputError naming the file and the field. Readers call
:func:`check_motion` last; they check their own syntax (lines, prims) themselves.
"""

from fractions import Fraction

import numpy as np

from .errors import InputError

# Lengths (offsets, translations) beyond this many file units are refused: FK sums one
# per joint, and a bound far above any real capture (1e9 cm = 10,000 km) keeps every
# sum, product and written number finite.
MAX_LENGTH = 1e9
# A file unit is a length between a nanometre and a million kilometres: anything else
# (0, negative, inf, 1e-320) is a mistake, and written into USD's metersPerUnit it would
# mislead every reader of the file.
MIN_METERS_PER_UNIT = 1e-9
MAX_METERS_PER_UNIT = 1e9
# Frame times outside [1/10000 s, 10 s] are not motion capture (and 1e300 s makes no
# frame rate a USD stage can state).
MIN_FRAME_TIME = Fraction(1, 10000)
MAX_FRAME_TIME = Fraction(10)
# Joints nest at most this many levels (the root is level 1): a real rig nests tens (a
# spine, neck and finger: under 40; a long tail or tentacle a few hundred), and a bound
# far above them keeps every walk of a chain (IK, limbs, the body's roles) short.
MAX_DEPTH = 1000


def check_lengths(values, source, field):
    """InputError naming ``field`` unless every value is finite and within MAX_LENGTH."""
    a = np.asarray(values, dtype=float)
    # One pass each for max and min (NaN fails both comparisons); masks only on failure.
    if a.size == 0 or (a.max() <= MAX_LENGTH and a.min() >= -MAX_LENGTH):
        return
    bad = ~np.isfinite(a)
    if bad.any():
        raise InputError(f"non-finite value ({_first(a, bad)})", source, field=field)
    big = np.abs(a) > MAX_LENGTH
    if big.any():
        raise InputError(f"value {_first(a, big)} is beyond ±{MAX_LENGTH:g} units", source, field=field)


# Frames x joints beyond this are refused before any array is made: a motion's arrays
# take ~80 bytes per joint-frame (2.4 GB here), and a small file (joints without
# channels) or a resampling (to 100000 fps) could otherwise ask for terabytes. 10^5
# frames of 300 joints fit.
MAX_JOINT_FRAMES = 30_000_000


def meters_per_unit_ok(value):
    """True for a finite length of one file unit within [MIN, MAX]_METERS_PER_UNIT."""
    return bool(np.isfinite(value) and MIN_METERS_PER_UNIT <= value <= MAX_METERS_PER_UNIT)


def check_frame_time(frame_time, source, field="frame time"):
    """The frame time as a Fraction; InputError unless within [MIN, MAX]_FRAME_TIME."""
    try:
        ft = Fraction(frame_time)
    except (ValueError, TypeError, OverflowError, ZeroDivisionError):
        raise InputError(f"'{frame_time}' is not a frame time", source, field=field) from None
    if not MIN_FRAME_TIME <= ft <= MAX_FRAME_TIME:
        raise InputError(f"{float(ft):.10g} s is outside {float(MIN_FRAME_TIME):g}..{float(MAX_FRAME_TIME):g} s "
                         f"(a frame rate of {1 / float(MAX_FRAME_TIME):g}..{1 / float(MIN_FRAME_TIME):g} fps)",
                         source, field=field)
    return ft


def check_motion(motion, source):
    """Raise InputError (naming ``source``) unless ``motion`` meets the contract above;
    returns ``motion`` with its rotations renormalised (``motion`` itself when they are
    unit to 1e-14 already)."""
    skel = motion.skeleton
    if motion.num_frames < 1:
        raise InputError("the motion has no frames", source, field="frames")
    if any(not str(n).strip() for n in skel.names):
        j = next(i for i, n in enumerate(skel.names) if not str(n).strip())
        raise InputError(f"joint {j} has an empty name", source, field="joints")
    ends = skel.end_site_parents
    if len(ends) and (ends.min() < 0 or ends.max() >= skel.num_joints):
        raise InputError(f"an End Site's parent index is outside 0..{skel.num_joints - 1}", source,
                         field="end sites")
    if skel.num_joints > MAX_DEPTH and skel.depths().max() > MAX_DEPTH:
        j = int(skel.depths().argmax())
        raise InputError(f"joint {skel.names[j]!r} nests {skel.depths()[j]} levels deep, more than the "
                         f"{MAX_DEPTH} mocapfit reads", source, field="joints")
    check_frame_time(motion.frame_time, source)
    check_lengths(skel.offsets, source, "joint offsets")
    check_lengths(skel.end_site_offsets, source, "End Site offsets")
    check_lengths(motion.translations, source, "translations")
    mpu = motion.meters_per_unit
    if mpu is not None and not meters_per_unit_ok(mpu):
        raise InputError(f"metres per unit {mpu!r} is not a length between {MIN_METERS_PER_UNIT:g} and "
                         f"{MAX_METERS_PER_UNIT:g} m", source,
                         field="metersPerUnit")
    r = motion.rotations
    lo, hi = _squared_length_range(r)
    if 1.0 - 1e-14 <= lo and hi <= 1.0 + 1e-14:  # unit: dividing would move an ulp at most
        return motion
    n2 = np.einsum("...i,...i->...", r, r)
    if not np.isfinite(r).all():
        raise InputError(f"non-finite rotation ({_first(r, ~np.isfinite(r))})", source, field="rotations")
    if not (n2 >= 1e-12).all():
        raise InputError("a rotation quaternion has (near) zero length", source, field="rotations")
    if not (n2 <= 1e12).all():
        raise InputError("a rotation quaternion is longer than 1e6", source, field="rotations")
    return motion.replace(rotations=r / np.sqrt(n2)[..., None])


def _squared_length_range(q):
    """(min, max) squared length of quaternions ``q`` (..., 4), NaN if any is NaN; by
    cache-sized chunks, a sixth of linalg.norm's time on a long clip."""
    flat = q.reshape(-1, 4)
    lo, hi = np.inf, -np.inf
    for i in range(0, len(flat), 1 << 16):
        sq = np.square(flat[i:i + (1 << 16)])
        n2 = sq[:, 0] + sq[:, 1]
        n2 += sq[:, 2]
        n2 += sq[:, 3]
        lo, hi = np.minimum(lo, n2.min()), np.maximum(hi, n2.max())
    return lo, hi


def _first(a, mask):
    """The first offending value and where it is, for a message."""
    idx = tuple(int(i) for i in np.argwhere(mask)[0])
    return f"{float(a[idx])!r} at index {list(idx)}"
