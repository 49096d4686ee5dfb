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


def peak_acceleration(positions, frame_time, frames=None):
    """Largest joint acceleration magnitude, over all frames or the given frame indices
    (frames whose central difference exists: 1 .. F-2)."""
    acc = joint_accelerations(positions, frame_time)
    if frames is not None:
        rows = np.asarray(frames) - 1
        rows = rows[(rows >= 0) & (rows < len(acc))]
        acc = acc[rows]
    return float(acc.max()) if acc.size else 0.0
