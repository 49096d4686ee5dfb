"""Resampling a motion to another frame rate: slerp for rotations, lerp for translations.

Frame times are exact: the new frame time is a Fraction (1/30 for 30 fps) and each new
frame's position on the source timeline is computed in integers. A source whose frame
time is a decimal rounding of a whole frame rate (BVH ".0083333" for 120 fps) is read
at that whole rate by default (``nominal=True``), so 120 -> 30 fps takes every fourth
frame exactly instead of drifting by 2 ppm.
"""

from fractions import Fraction

import numpy as np

from . import quat
from .errors import MocapfitError
from .validate import MAX_FRAME_TIME, MAX_JOINT_FRAMES, MIN_FRAME_TIME


def _frame_time(fps=None, frame_time=None):
    if (fps is None) == (frame_time is None):
        raise MocapfitError("resample needs exactly one of fps or frame_time")
    if frame_time is not None:
        ft = Fraction(frame_time)
    else:
        f = Fraction(fps).limit_denominator(1000000)
        if f <= 0:
            raise MocapfitError(f"frame rate must be positive, got {fps}")
        ft = 1 / f
    if not MIN_FRAME_TIME <= ft <= MAX_FRAME_TIME:
        raise MocapfitError(f"a frame rate of {float(1 / ft):.6g} fps is outside "
                            f"{float(1 / MAX_FRAME_TIME):g}..{float(1 / MIN_FRAME_TIME):g} fps")
    return ft


def source_frame_time(motion, nominal=True):
    """The source's frame time as used for resampling: 1/nominal_fps when that is a
    whole rate within 0.01 % (and ``nominal``), else the file's exact frame time."""
    nf = motion.nominal_fps
    if nominal and float(nf).is_integer() and nf > 0:
        return Fraction(1, int(nf))
    return Fraction(motion.frame_time)


def sample_positions(num_frames, src_frame_time, dst_frame_time):
    """Source indices and fractions of the new frames: ``(index (G,), frac (G,))``.

    New frame k sits at time k·dst on the source timeline, i.e. at source frame
    k·dst/src = index + frac, computed exactly in integers. G = floor((F-1)·src/dst) + 1.
    """
    ratio = Fraction(dst_frame_time) / Fraction(src_frame_time)
    total = Fraction(max(num_frames - 1, 0)) / ratio
    G = int(total) + 1 if num_frames else 0
    # Exact integer arithmetic; int64 unless the numbers could overflow it.
    big = G * ratio.numerator >= 2**62 or ratio.denominator >= 2**62
    k = np.arange(G, dtype=object if big else np.int64)
    num = k * ratio.numerator
    idx = (num // ratio.denominator).astype(np.int64)
    frac = (num % ratio.denominator).astype(float) / ratio.denominator
    # The last sample may land exactly on the last frame: keep index+1 in range.
    last = num_frames - 1
    at_end = idx >= last
    idx[at_end] = last
    frac[at_end] = 0.0
    return idx, frac


def resample(motion, fps=None, frame_time=None, nominal=True):
    """The motion resampled to ``fps`` (or an exact ``frame_time``).

    Rotations (F, J, 4) are slerped and translations (F, J, 3) lerped between the two
    source frames around each new frame's time. Returns a Motion with the new exact
    frame time; ``euler_hint`` rows are kept where a new frame falls exactly on a source
    frame (NaN elsewhere). Resampling to the same rate returns the motion unchanged.
    """
    dst = _frame_time(fps, frame_time)
    src = source_frame_time(motion, nominal)
    if dst == src:
        return motion.replace(frame_time=dst) if dst != motion.frame_time else motion
    frames = int(Fraction(max(motion.num_frames - 1, 0)) * src / dst) + 1
    if frames * motion.num_joints > MAX_JOINT_FRAMES:
        raise MocapfitError(f"resampling {motion.num_frames} frames to {float(1 / dst):.6g} fps makes {frames} "
                            f"frames of {motion.num_joints} joints, beyond {MAX_JOINT_FRAMES:.0e} joint-frames")
    idx, frac = sample_positions(motion.num_frames, src, dst)
    nxt = np.minimum(idx + 1, motion.num_frames - 1)
    f = frac[:, None]
    t = motion.translations[idx] * (1.0 - f[..., None]) + motion.translations[nxt] * f[..., None]
    r0 = motion.rotations[idx]
    r1 = motion.rotations[nxt]
    rot = np.where((frac == 0)[:, None, None], r0, quat.slerp(r0, r1, np.broadcast_to(f, r0.shape[:2])))
    hint = None
    if motion.euler_hint is not None:
        hint = motion.euler_hint[idx].copy()
        hint[frac != 0] = np.nan
    return motion.replace(translations=t, rotations=quat.normalize(rot), frame_time=dst, euler_hint=hint)
