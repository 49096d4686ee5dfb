"""Foot-plant detection: a foot or toe point is planted while it is near its floor level
and slow, with thresholds relative to body height, hysteresis and a minimum duration.

Points are columns of ``motion.world_positions(include_end_sites=True)``.
"""

from dataclasses import dataclass, field

import numpy as np

from .analysis import body_height, up_axis_index
from .bodymodel import body_of

# Default thresholds (fractions of body height; seconds). Chosen on CMU walks, runs and
# stand/step clips at 30 and 120 fps: stance toes sit within 0.03 h of their lowest level
# and move below 0.1 h/s; swing feet pass 0.5 h/s within a few frames of lift-off.
DEFAULTS = dict(
    height_enter=0.04,   # enter a plant below floor + 0.04 h ...
    height_exit=0.07,    # ... stay in it up to floor + 0.07 h (hysteresis)
    speed_enter=0.15,    # enter below 0.15 h per second ...
    speed_exit=0.30,     # ... stay up to 0.30 h per second
    min_duration=0.05,   # seconds; shorter candidate plants are dropped
    floor_percentile=1.0,  # a point's floor level: this percentile of its height
    smooth_seconds=1 / 30,  # speed is averaged over about this window (mocap jitter)
)
# A minimum duration that is a whole number of frames up to rounding error is that many
# frames (0.05 s at 120 fps: 6, not 7).
WHOLE_FRAME_SLACK = 1e-9


@dataclass
class Contact:
    """A foot plant: ``point`` (column of world_positions(include_end_sites=True)) is
    planted over frames ``start`` .. ``end - 1`` (end exclusive) at the world
    ``position`` (3,), the mean of its positions over those frames (file units)."""

    point: int
    start: int
    end: int
    position: np.ndarray = field(repr=False)

    @property
    def frames(self):
        return np.arange(self.start, self.end)

    def to_dict(self):
        return {"point": int(self.point), "start": int(self.start), "end": int(self.end),
                "position": [float(x) for x in self.position]}


def foot_points(skeleton):
    """Columns of ``world_positions(include_end_sites=True)`` for the feet: per side the
    ankle and every joint and End Site below it (toe, toe tip, heel), as
    :mod:`mocapfit.body` finds them (names in the usual conventions, else the
    hierarchy). Returns a sorted list of ints ([] when the skeleton has no feet)."""
    return body_of(skeleton).foot_points()


def runs(mask):
    """Start and end (exclusive) indices of the runs of True in ``mask (F,)`` bool.
    Returns (starts, ends), two int arrays of equal length, in order."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))  # (F+1,): +1 at a run start, -1 after its end
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def column_runs(mask):
    """``runs`` of each column of ``mask (F, K)`` bool: a list of K (starts, ends)."""
    mask = np.asarray(mask, dtype=bool)
    return [runs(mask[:, k]) for k in range(mask.shape[1])]  # a handful of points, not frames


def min_plant_frames(frame_time, **thresholds):
    """The shortest plant the detector keeps, in frames: ``min_duration`` (DEFAULTS,
    or as overridden) at ``frame_time`` seconds per frame, at least one."""
    th = {**DEFAULTS, **thresholds}
    return max(1, int(np.ceil(th["min_duration"] / (float(frame_time) or 1.0) - WHOLE_FRAME_SLACK)))


def contact_mask(motion, points=None, up=None, height=None, positions=None, **thresholds):
    """Per-frame plant state ``(F, K) bool`` of the K ``points``, the points list and the
    world positions ``(F, P, 3)`` (file units) it was judged on.

    points: point columns (default ``foot_points``); up: vertical axis index; height:
    body height (file units); positions: ``motion.world_positions(include_end_sites=True)``
    when the caller has it already.

    A frame is in a plant when it lies in a run of frames that meet the loose (exit)
    condition and that contains at least one frame meeting the strict (enter) condition
    (hysteresis, computed run-wise so it is vectorised), and the run lasts at least
    ``min_duration`` seconds. ``thresholds`` override DEFAULTS.
    """
    unknown = set(thresholds) - set(DEFAULTS)
    if unknown:
        raise TypeError(f"unknown contact thresholds: {', '.join(sorted(unknown))}")
    th = {**DEFAULTS, **thresholds}
    pos_all = motion.world_positions(include_end_sites=True) if positions is None else positions
    up = up_axis_index(motion, pos_all) if up is None else up
    height = body_height(motion, pos_all, up) if height is None else float(height)
    points = foot_points(motion.skeleton) if points is None else [int(p) for p in points]
    F = pos_all.shape[0]
    if not points or F == 0:
        return np.zeros((F, len(points)), dtype=bool), points, pos_all
    P = pos_all[:, points]  # (F, K, 3)
    dt = float(motion.frame_time) or 1.0
    vel = np.gradient(P, axis=0) / dt if F > 1 else np.zeros_like(P)
    speed = np.linalg.norm(vel, axis=-1)  # (F, K) units/s
    w = max(1, int(round(th["smooth_seconds"] / dt)))
    if w > 1 and F >= w:
        # Box filter along frames for all points at once (edge values repeated).
        pad = np.pad(speed, ((w // 2, w - 1 - w // 2), (0, 0)), mode="edge")
        c = np.cumsum(np.vstack([np.zeros((1, speed.shape[1])), pad]), axis=0)
        speed = (c[w:] - c[:-w]) / w
    y = P[..., up]
    floor = np.percentile(y, th["floor_percentile"], axis=0)  # (K,)
    rel_h = (y - floor) / height
    rel_v = speed / height
    strict = (rel_h <= th["height_enter"]) & (rel_v <= th["speed_enter"])
    loose = (rel_h <= th["height_exit"]) & (rel_v <= th["speed_exit"])
    min_len = min_plant_frames(dt, **thresholds)
    mask = np.zeros_like(loose)
    cs = np.vstack([np.zeros((1, len(points)), dtype=int), np.cumsum(strict, axis=0)])
    for k, (starts, ends) in enumerate(column_runs(loose)):
        has_strict = cs[ends, k] - cs[starts, k] > 0
        keep = has_strict & (ends - starts >= min_len)
        for s, e in zip(starts[keep], ends[keep]):
            mask[s:e, k] = True
    return mask, points, pos_all


def contacts_from_mask(mask, points, positions):
    """Contacts for the runs of a plant mask ``(F, K)``; ``positions (F, P, 3)`` world.
    Each contact's position is the mean of its point's positions over the run."""
    out = []
    for k, (starts, ends) in enumerate(column_runs(mask)):
        p = int(points[k])
        for s, e in zip(starts, ends):
            out.append(Contact(p, int(s), int(e), positions[s:e, p].mean(axis=0)))
    out.sort(key=lambda c: (c.start, c.point))
    return out


def detect_contacts(motion, points=None, up=None, height=None, **thresholds):
    """Foot plants of ``motion``: a list of Contact sorted by start frame, then point.

    points: columns of ``world_positions(include_end_sites=True)`` to examine (default
        ``foot_points(motion.skeleton)``); up: vertical axis index (default estimated);
    height: body height in file units (default estimated); thresholds: see DEFAULTS.
    """
    mask, points, pos = contact_mask(motion, points, up, height, **thresholds)
    return contacts_from_mask(mask, points, pos)


def contact_positions_mask(contacts, num_frames, points):
    """The (F, K) bool mask of a list of contacts over ``points`` (inverse of
    contacts_from_mask's grouping)."""
    index = {int(p): k for k, p in enumerate(points)}
    mask = np.zeros((num_frames, len(points)), dtype=bool)
    for c in contacts:
        mask[c.start:c.end, index[c.point]] = True
    return mask
