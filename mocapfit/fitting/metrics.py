"""Motion quality measures on known inputs: accelerations, foot sliding, errors."""

import numpy as np


def joint_accelerations(positions, frame_time):
    """Magnitude of each joint's world acceleration by central differences.

    positions: (F, P, 3) world positions (file units); frame_time: seconds.
    Returns (F-2, P) in file units per second squared; row i is frame i+1.
    """
    dt = float(frame_time)
    acc = (positions[2:] - 2.0 * positions[1:-1] + positions[:-2]) / (dt * dt)
    return np.linalg.norm(acc, axis=-1)


def joint_accelerations_at(positions, frames, frame_time):
    """``joint_accelerations`` at the given frames alone: (n, P) for ``frames (n,)`` ints,
    each 1 .. F-2 (it and its two neighbours read). The same arithmetic per frame as over
    the whole clip, so the same bits."""
    f = np.asarray(frames)
    return joint_accelerations(np.stack([positions[f - 1], positions[f], positions[f + 1]]), frame_time)[0]


def peak_acceleration(positions, frame_time, frames=None):
    """Largest joint acceleration magnitude, over all frames or the given frame indices
    (frames whose central difference exists: 1 .. F-2)."""
    acc = joint_accelerations(positions, frame_time)
    if frames is not None:
        rows = np.asarray(frames) - 1
        rows = rows[(rows >= 0) & (rows < len(acc))]
        acc = acc[rows]
    return float(acc.max()) if acc.size else 0.0


def foot_sliding(positions, mask, frame_time, height, frames=None):
    """Mean speed of planted points, in % of body height per second.

    positions: (F, K, 3) world positions of the K foot points (file units); mask:
    (F, K) bool, True where a point is planted; height: body height (file units).
    A step t -> t+1 counts when the point is planted at both frames (and, with
    ``frames``, when t or t+1 is among those frame indices). Returns 0.0 when no step
    counts. Speeds are |p(t+1) − p(t)| / frame_time.
    """
    positions = np.asarray(positions, dtype=float)
    mask = np.asarray(mask, dtype=bool)
    if len(positions) < 2:
        return 0.0
    step = np.linalg.norm(positions[1:] - positions[:-1], axis=-1) / float(frame_time)  # (F-1, K)
    both = mask[1:] & mask[:-1]
    if frames is not None:
        sel = np.zeros(len(positions), dtype=bool)
        f = np.asarray(frames, dtype=int)
        sel[f[(f >= 0) & (f < len(positions))]] = True
        both &= (sel[1:] | sel[:-1])[:, None]
    if not both.any():
        return 0.0
    return float(100.0 * step[both].mean() / height)


def acceleration_ratio(positions, frame_time, frames, reference_peak):
    """Peak joint acceleration over ``frames`` divided by ``reference_peak`` (e.g. the
    largest peak of the source clips), both in file units per second squared."""
    peak = peak_acceleration(positions, frame_time, frames)
    return float(peak / reference_peak) if reference_peak > 0 else float("inf")
