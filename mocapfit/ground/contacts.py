"""Foot-plant detection: a foot or toe point is planted while it is near its floor level
and slow, with thresholds relative to body height, hysteresis and a minimum duration.

Points are columns of ``motion.world_positions(include_end_sites=True)``.
"""

from dataclasses import dataclass, field

import numpy as np

from mocapfit.body import body_height, body_of, rest_height, up_axis_index

# Default thresholds (fractions of body height; seconds). Chosen on CMU walks, runs and
# stand/step clips at 30 and 120 fps: stance soles sit within 0.03 h of the floor and stance
# points move below 0.1 h/s; swing feet pass 0.5 h/s within a few frames of lift-off.
DEFAULTS = dict(
    height_enter=0.04,   # enter a plant with the foot's sole below floor + 0.04 h ...
    height_exit=0.07,    # ... stay in it up to floor + 0.07 h (hysteresis)
    speed_enter=0.15,    # enter below 0.15 h per second ...
    speed_exit=0.30,     # ... stay up to 0.30 h per second
    min_duration=0.05,   # seconds; shorter candidate plants are dropped
    hold_seconds=0.05,   # a loose frame joins a plant within this time of a strict frame
    floor_percentile=1.0,  # without a slow frame, the floor: this percentile of the lowest sole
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


def contact_mask(motion, points=None, up=None, height=None, positions=None, floor=None, **thresholds):
    """Per-frame plant state ``(F, K) bool`` of the K ``points``, the points list and the
    world positions ``(F, P, 3)`` (file units) it was judged on.

    points: point columns (default ``foot_points``); up: vertical axis index; height:
    body height (file units; default ``analysis.rest_height``, the bones', else
    ``body_height``); positions:
    ``motion.world_positions(include_end_sites=True)`` when the caller has it already;
    floor: the floor's height (file units; default ``_floor``: the median sole of the
    stance frames).

    A point is planted where its foot is down and the point itself is slow: the foot's
    sole (its lowest point at that frame) near the floor and the point's speed low. A
    frame meeting the strict (enter) condition is planted, and so are the frames of the
    same run of the loose (exit) condition within ``hold_seconds`` of one (hysteresis);
    runs shorter than ``min_duration`` are dropped. Every test looks at the frame and a
    few frames around it only (the speed's box filter, the hysteresis reach), so the same
    frames get the same plants wherever a clip is cut, beyond that reach from the cut
    (the default height is the skeleton's, the default floor a median of stance frames).
    ``thresholds`` override DEFAULTS.
    """
    unknown = set(thresholds) - set(DEFAULTS)
    if unknown:
        raise TypeError(f"unknown contact thresholds: {', '.join(sorted(unknown))}")
    th = {**DEFAULTS, **thresholds}
    pos_all = motion.world_positions(include_end_sites=True) if positions is None else positions
    up = up_axis_index(motion, pos_all) if up is None else up
    if height is None:
        height = rest_height(motion.skeleton) or body_height(motion, pos_all, up)
    height = float(height)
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
    sole = _sole_heights(P[..., up], _feet_of(motion.skeleton, points))  # (F, K)
    if floor is None:
        floor = _floor(sole.min(axis=1), (speed / height <= th["speed_enter"]).any(axis=1),
                       th["floor_percentile"])
    rel_h = (sole - float(floor)) / height
    rel_v = speed / height
    strict = (rel_h <= th["height_enter"]) & (rel_v <= th["speed_enter"])
    loose = (rel_h <= th["height_exit"]) & (rel_v <= th["speed_exit"])
    reach = int(round(th["hold_seconds"] / dt))
    mask = loose & (_frames_to_strict(strict, loose) <= reach)
    min_len = min_plant_frames(dt, **thresholds)
    for k, (starts, ends) in enumerate(column_runs(mask)):
        for s, e in zip(starts, ends):
            if e - s < min_len:
                mask[s:e, k] = False
    return mask, points, pos_all


def _floor(lowest, slow, percentile):
    """The floor's height (file units) from the lowest sole per frame ``lowest (F,)`` and
    ``slow (F,)`` bool (some foot point slow: the stance frames): their median (the
    ``percentile`` of all frames when none is slow). A median of the many stance frames
    moves far less than the plant thresholds when a clip is cut elsewhere (no plant of
    240 random cuts of four CMU and Eyes Japan clips changes); a low percentile of all
    frames moves with whichever frames are the lowest."""
    if not slow.any():
        return float(np.percentile(lowest, percentile))
    return float(np.median(lowest[slow]))


def _feet_of(skeleton, points):
    """(K,) foot id of each of ``points``: 0 for the left foot's points, 1 for the right's
    (``body.foot_points``), 2 + k for a point on neither (a foot of its own)."""
    b = body_of(skeleton)
    left, right = set(b.foot_points("L")), set(b.foot_points("R"))
    return np.array([0 if p in left else 1 if p in right else 2 + k for k, p in enumerate(points)])


def _sole_heights(y, feet):
    """(F, K) the height of each point's foot sole: the lowest of that foot's points at
    each frame, from heights ``y (F, K)`` (file units) and foot ids ``feet (K,)``."""
    out = np.empty_like(y)
    for f in np.unique(feet):  # two feet, not frames
        cols = feet == f
        out[:, cols] = y[:, cols].min(axis=1, keepdims=True)
    return out


def _frames_to_strict(strict, loose):
    """(F, K) frames from each frame to the nearest strict frame within the same run of
    ``loose`` (both (F, K) bool; a strict frame is loose), ``F + 1`` where there is none:
    the latest strict frame at or before each frame and the earliest at or after it,
    kept where no frame between them is outside the loose run."""
    F = strict.shape[0]
    big = F + 1

    def latest(s, l):
        t = np.arange(len(s))[:, None]
        last = np.maximum.accumulate(np.where(s, t, -1), axis=0)  # (F, K), -1: none yet
        breaks = np.cumsum(~l, axis=0)  # frames outside the loose runs so far
        same_run = (last >= 0) & (breaks == np.take_along_axis(breaks, np.maximum(last, 0), axis=0))
        return np.where(same_run, t - last, big)

    return np.minimum(latest(strict, loose), latest(strict[::-1], loose[::-1])[::-1])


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


def detect_contacts(motion, points=None, up=None, height=None, floor=None, **thresholds):
    """Foot plants of ``motion``: a list of Contact sorted by start frame, then point.

    points: columns of ``world_positions(include_end_sites=True)`` to examine (default
        ``foot_points(motion.skeleton)``); up: vertical axis index (default estimated);
    height: body height in file units (default estimated); thresholds: see DEFAULTS.
    """
    mask, points, pos = contact_mask(motion, points, up, height, floor=floor, **thresholds)
    return contacts_from_mask(mask, points, pos)
