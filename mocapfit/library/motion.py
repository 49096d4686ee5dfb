"""Tags of library clips from their motion, per 0.1 s window (docs/library.md, "Motion
tags"): what the body does, measured from the body model, not read from the file name.

Per feature sample (``FEATURE_RATE``, 10 Hz; a sample stands for the 0.1 s window
around it) a bit mask of ``MOTION_TAGS``:

- speed class, exactly one of ``idle`` / ``walk`` / ``run``: the pelvis's ground speed
  over ``SPEED_WINDOW_SECONDS`` (a step: the sway within a step cancels), in body
  heights per second, against ``IDLE_SPEED`` and ``RUN_SPEED``; a stretch of repeated
  flight phases (``RUN_STRIDE_SECONDS`` apart at most, at ``RUN_FLIGHT_SPEED`` or
  faster) is a run whatever its speed (jog, dash). Class runs shorter than
  ``MIN_CLASS_SECONDS`` take their neighbour's class (no flicker);
- ``turn-left`` / ``turn-right``: the pelvis heading (the hip-to-hip line on the floor)
  changes faster than ``TURN_RATE_DEG`` per second over ``TURN_WINDOW_SECONDS`` (one gait
  cycle: the walk's sway cancels); left is counter-clockwise seen from above;
- ``hop`` / ``jump``: flight, no foot in contact (``contacts.contact_mask``) for at least
  ``MIN_FLIGHT_SECONDS`` while the lowest foot point rises ``FLIGHT_LIFT`` body heights
  (a foot sliding on the floor is not a flight) -- a flight not part of a running gait;
  ``jump`` when it lasts ``JUMP_FLIGHT_SECONDS`` or more (an apex of g t²/8 ≈ 0.2 m),
  else ``hop``. A sample is in flight when most of its window is;
- ``start`` / ``stop``: the ramp from idle up to ``RAMP_REACH`` of the following
  locomotion's median speed (and down into idle), at most ``RAMP_MAX_SECONDS``;
- ``crouch`` / ``kneel`` / ``crawl``: the pelvis lower than ``analysis.STANDING_PELVIS``
  leg lengths above the floor (what the analysis calls not standing): ``crawl`` with the
  trunk more than ``CRAWL_TILT_DEG`` from vertical, ``kneel`` with a knee within
  ``KNEE_FLOOR`` leg lengths of the floor, else ``crouch``.

Every threshold is relative to the body (heights, leg lengths) or in seconds: a
child's walk and a giant's are both walks. Along with the mask, per sample: the
heading (radians, unwrapped, counter-clockwise seen from above, averaged over
``TURN_WINDOW_SECONDS`` so a step's sway cancels) and the pelvis's travel on the floor
(body heights, cumulative): what the planner turns and measures by.
"""

import numpy as np

from mocapfit.body import STANDING_PELVIS
from mocapfit.ground import DEFAULTS as CONTACT_DEFAULTS
from mocapfit.ground import contact_mask, min_plant_frames, runs

MOTION_TAGS = ("idle", "walk", "run", "turn-left", "turn-right", "hop", "jump", "start", "stop", "crouch",
               "kneel", "crawl")
BIT = {t: 1 << i for i, t in enumerate(MOTION_TAGS)}
SPEED_CLASSES = ("idle", "walk", "run")

IDLE_SPEED = 0.15  # body heights/s (0.25 m/s at 1.7 m): slower is standing, shifting weight
RUN_SPEED = 1.3  # body heights/s (2.2 m/s at 1.7 m): faster is a run (brisk walks reach ~1.2)
SPEED_WINDOW_SECONDS = 0.6  # the ground speed is measured over about one step
MIN_CLASS_SECONDS = 0.3  # a shorter stretch of one speed class takes its neighbour's
TURN_RATE_DEG = 30.0  # degrees/s: a 90° turn within 3 s; a straight walk's sway stays below 10
TURN_WINDOW_SECONDS = 1.0  # about one gait cycle, so the sway of the hips cancels
MIN_FLIGHT_SECONDS = CONTACT_DEFAULTS["min_duration"]  # the detector's shortest plant: shorter gaps are noise
FLIGHT_LIFT = 0.05  # body heights the lowest foot point rises in a flight (a run's: 0.06-0.1)
JUMP_FLIGHT_SECONDS = 0.4  # flights this long or longer are jumps (apex g t²/8 ≈ 0.2 m)
RUN_STRIDE_SECONDS = 0.8  # flights at most this far apart are the strides of a run (~0.35 s)
RUN_FLIGHT_SPEED = 0.8  # body heights/s: repeated flights at this speed or faster are a run
RAMP_REACH = 0.8  # a start ramp ends at this fraction of the locomotion's median speed
RAMP_MAX_SECONDS = 2.0  # and lasts at most this long (likewise a stop)
MIN_LOCOMOTION_SECONDS = 0.5  # a walk or run shorter than this has no start or stop ramp
CRAWL_TILT_DEG = 60.0  # trunk (pelvis to head) this far from vertical, low: crawling
KNEE_FLOOR = 0.15  # leg lengths: a knee this close to the floor, low: kneeling
EVENT_TAGS = ("hop", "jump")  # brief events: played with their take-off and landing ...
EVENT_MARGIN_SECONDS = 0.3  # ... this long either side of the flight


def tag_samples(flags, tag):
    """(S,) bool: the samples of ``flags (S,)`` carrying ``tag`` (a motion tag, or
    "turn" for either side)."""
    flags = np.asarray(flags)
    if tag == "turn":
        return (flags & (BIT["turn-left"] | BIT["turn-right"])) != 0
    return (flags & BIT[tag]) != 0


def playable_samples(flags, tag, rate):
    """(S,) bool: the samples a piece playing ``tag`` may use: those carrying it, and for
    a brief event (hop, jump) EVENT_MARGIN_SECONDS of take-off and landing either side
    (``rate``: samples per second)."""
    ok = tag_samples(flags, tag)
    if tag not in EVENT_TAGS or not len(ok):
        return ok
    n = int(round(EVENT_MARGIN_SECONDS * rate))
    c = np.concatenate([[0], np.cumsum(ok)])
    S = len(ok)
    lo = np.maximum(np.arange(S) - n, 0)
    hi = np.minimum(np.arange(S) + n, S - 1) + 1
    return (c[hi] - c[lo]) > 0


def tag_runs(flags):
    """{tag: [(first sample, last sample), ...]} of every motion tag present in ``flags
    (S,)``, runs in order."""
    out = {}
    for t in MOTION_TAGS:
        s, e = runs(tag_samples(flags, t))
        if len(s):
            out[t] = [(int(a), int(b) - 1) for a, b in zip(s, e)]
    return out


def tag_seconds(flags, rate):
    """{tag: seconds} of the motion tags present in ``flags (S,)``."""
    flags = np.asarray(flags, np.int64)
    counts = ((flags[:, None] >> np.arange(len(MOTION_TAGS))) & 1).sum(axis=0)  # samples carrying each bit
    return {t: float(n / rate) for t, n in zip(MOTION_TAGS, counts) if n}


def _centred_change(x, w):
    """(S, ...) ``x[s + w] - x[s - w]`` with indices clamped, and the spans (S,) in samples."""
    S = len(x)
    hi = np.minimum(np.arange(S) + w, S - 1)
    lo = np.maximum(np.arange(S) - w, 0)
    return x[hi] - x[lo], np.maximum(hi - lo, 1)


def _local_line(x, w):
    """(S,) ``x (S,)`` smoothed by a straight line fitted over samples ``s - w .. s + w``
    (fewer at the ends) and read at ``s``: a steady turn is kept to its ends, the sway
    about it averaged out."""
    S = len(x)
    if S < 3:
        return x
    t = np.arange(S, dtype=float)
    c = [np.concatenate([[0.0], np.cumsum(v)]) for v in (np.ones(S), t, t * t, x, t * x)]
    lo = np.maximum(np.arange(S) - w, 0)
    hi = np.minimum(np.arange(S) + w, S - 1) + 1
    n, st, stt, sx, stx = ((v[hi] - v[lo]) for v in c)
    den = n * stt - st * st
    slope = np.where(den > 0, (n * stx - st * sx) / np.where(den > 0, den, 1.0), 0.0)
    return sx / n + slope * (t - st / n)


def _fill_short(cls, min_len):
    """``cls (S,)`` ints with runs shorter than ``min_len`` samples given the class of the
    run before them (the next one's at the start)."""
    cls = cls.copy()
    if len(cls) == 0:
        return cls
    for _ in range(3):  # a few passes: filling one short run can make another long enough
        change = np.flatnonzero(np.diff(cls)) + 1
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [len(cls)]])
        short = (ends - starts) < min_len
        if not short.any() or short.all():
            break
        for i in np.flatnonzero(short):  # runs of a clip, a handful: not a per-frame loop
            src = i - 1 if i > 0 else i + 1
            while 0 <= src < len(starts) and short[src]:
                src += -1 if i > 0 else 1
            if 0 <= src < len(starts):
                cls[starts[i]:ends[i]] = cls[starts[src]]
    return cls


def _flights(motion, first, up, height, body, pos):
    """Flight runs of the frames after the calibration pose: [(start, end)] file frames
    (end exclusive) where no foot is in contact for at least MIN_FLIGHT_SECONDS and the
    lowest foot point rises FLIGHT_LIFT body heights."""
    feet = body.foot_points()
    if not feet or motion.num_frames - first < 2:
        return []
    mask, _, _ = contact_mask(motion[first:], feet, up, height, positions=pos[first:])
    low = pos[first:, feet, up].min(axis=1)
    s, e = runs(~mask.any(axis=1))
    min_len = min_plant_frames(motion.frame_time, min_duration=MIN_FLIGHT_SECONDS)
    out = []
    for a, b in zip(s, e):  # flight runs: a handful per clip
        if b - a >= min_len and (low[a:b].max() - low[a:b].min()) >= FLIGHT_LIFT * height:
            out.append((int(a) + first, int(b) + first))
    return out


def motion_tracks(posed, up, height, body, samples):
    """Per feature sample: (flags (S,) int32 bit masks of MOTION_TAGS, heading (S,)
    radians unwrapped (counter-clockwise seen from above), travel (S,) cumulative pelvis
    ground path in body heights).

    posed: (the motion, ``pos (F, J+E, 3)`` its world points, file units); ``up``,
    ``height`` (file units), ``body``: the motion's; samples: (first, fr, pts, joints,
    rate): the calibration frames skipped, ``fr (S,)`` each sample's file frame, ``pts
    (S, P, 3)`` the canonical body points ``joints (P,)`` (Y up, floor 0, body heights)
    at the samples, samples per second."""
    (motion, pos), (first, fr, pts, joints, rate) = posed, samples
    col = {j: i for i, j in enumerate(joints)}
    S = len(fr)
    g = pts[:, col[body.pelvis], [0, 2]].astype(float)  # (S, 2) pelvis on the floor
    across = pts[:, col[body.get("hip", "L")], [0, 2]] - pts[:, col[body.get("hip", "R")], [0, 2]]
    # The angle of the hip line about +Y: a left turn (counter-clockwise seen from above
    # in a right-handed Y-up frame) takes +Z towards +X, so atan2(x, z) grows.
    raw = np.unwrap(np.arctan2(across[:, 0], across[:, 1]).astype(float))
    # Averaged over a gait cycle: the hips' sway within a step (±10° in a walk) cancels,
    # so that what a piece turns is what its path turns.
    heading = _local_line(raw, max(1, int(round(TURN_WINDOW_SECONDS / 2 * rate))))
    steps = np.linalg.norm(np.diff(g, axis=0), axis=1)
    travel = np.concatenate([[0.0], np.cumsum(steps)])
    flags = np.zeros(S, np.int32)
    if S == 0:
        return flags, heading, travel
    dt = 1.0 / rate
    w = max(1, int(round(SPEED_WINDOW_SECONDS / 2 / dt)))
    d, span = _centred_change(g, w)
    speed = np.linalg.norm(d, axis=1) / (span * dt)
    # Flights, and which are a run's strides.
    ft = float(motion.frame_time)
    flights = _flights(motion, first, up, height, body, pos)
    t_sample = fr * ft
    run_gait = np.zeros(S, bool)
    in_flight = {"hop": np.zeros(S, bool), "jump": np.zeros(S, bool)}
    half = 0.5 / rate
    for i, (a, b) in enumerate(flights):  # per flight, a handful per clip
        ta, tb = a * ft, b * ft
        # The flights are in order: a stride's neighbours are the flights just before and after.
        near = [(c, e) for c, e in flights[max(0, i - 1):i] + flights[i + 1:i + 2]
                if c * ft - tb <= RUN_STRIDE_SECONDS and ta - e * ft <= RUN_STRIDE_SECONDS]
        win = (t_sample >= ta - half) & (t_sample < tb + half)
        fast = speed[win].mean() >= RUN_FLIGHT_SPEED if win.any() else False
        if near and fast:
            lo = min([ta] + [c * ft for c, _ in near])
            hi = max([tb] + [e * ft for _, e in near])
            run_gait |= (t_sample >= lo - half) & (t_sample < hi + half)
            continue
        # Most of the sample's window in flight: overlap of [t - half, t + half) and [ta, tb).
        overlap = np.clip(np.minimum(t_sample + half, tb) - np.maximum(t_sample - half, ta), 0, None)
        kind = "jump" if tb - ta >= JUMP_FLIGHT_SECONDS else "hop"
        in_flight[kind] |= overlap >= half
    cls = np.where(speed < IDLE_SPEED, 0, np.where(speed < RUN_SPEED, 1, 2))
    cls[run_gait & (speed >= IDLE_SPEED)] = 2
    cls = _fill_short(cls, max(1, int(round(MIN_CLASS_SECONDS * rate))))
    for i, t in enumerate(SPEED_CLASSES):
        flags[cls == i] |= BIT[t]
    for t, m in in_flight.items():
        flags[m] |= BIT[t]
    # Turns.
    w = max(1, int(round(TURN_WINDOW_SECONDS / 2 / dt)))
    dh, span = _centred_change(raw, w)
    rate_deg = np.degrees(dh) / (span * dt)
    flags[rate_deg >= TURN_RATE_DEG] |= BIT["turn-left"]
    flags[rate_deg <= -TURN_RATE_DEG] |= BIT["turn-right"]
    _ramps(flags, cls, speed, rate)
    _postures(flags, pts, col, body, height, rate)
    return flags, heading, travel


def _ramps(flags, cls, speed, rate):
    """Mark start and stop ramps in ``flags`` around each walk or run stretch that
    follows (precedes) idle: samples below RAMP_REACH of its median speed."""
    moving = cls > 0
    s, e = runs(moving)
    reach_max = int(round(RAMP_MAX_SECONDS * rate))
    for a, b in zip(s, e):  # locomotion stretches, a handful per clip
        if b - a < MIN_LOCOMOTION_SECONDS * rate:
            continue
        top = RAMP_REACH * np.median(speed[a:b])
        if a > 0:  # idle before it: a start
            slow = speed[a:min(b, a + reach_max)] < top
            n = int(np.argmin(slow)) if not slow.all() else len(slow)
            flags[a:a + n] |= BIT["start"]
        if b < len(cls):  # idle after it: a stop
            slow = speed[max(a, b - reach_max):b][::-1] < top
            n = int(np.argmin(slow)) if not slow.all() else len(slow)
            flags[b - n:b] |= BIT["stop"]


def _postures(flags, pts, col, body, height, rate):
    """Mark crouch, kneel and crawl in ``flags`` from the canonical points ``pts``."""
    legs = body.leg_length() / height if height else 0.0
    if not legs:
        return
    pel = pts[:, col[body.pelvis]]
    low = pel[:, 1] < STANDING_PELVIS * legs
    if body.head is not None and body.head in col:
        trunk = pts[:, col[body.head]] - pel
        n = np.maximum(np.linalg.norm(trunk, axis=1), 1e-12)
        tilted = trunk[:, 1] < np.cos(np.radians(CRAWL_TILT_DEG)) * n
    else:
        tilted = np.zeros(len(pts), bool)
    knees = [col[k] for k in (body.get("knee", "L"), body.get("knee", "R")) if k is not None and k in col]
    kneel = (pts[:, knees, 1].min(axis=1) < KNEE_FLOOR * legs) if knees else np.zeros(len(pts), bool)
    flags[low & tilted] |= BIT["crawl"]
    flags[low & ~tilted & kneel] |= BIT["kneel"]
    flags[low & ~tilted & ~kneel] |= BIT["crouch"]
