"""The hierarchical motion fitting algorithm (ALGORITHM.md §5; Lee & Shin 1999).

``fit(motion, constraints)`` runs levels k = 1, 2, … with knot spacing halving per
level. At each level, every constrained frame whose constraints are not yet met is
solved by IK starting from (and staying near) the current motion m_{k-1}; its sample is
``IK pose ⊖ m_{k-1}`` at that frame, while constrained frames already met contribute a
zero sample (pinning the curve there). One BA fit of all samples gives w_k, and
m_k = m_{k-1} ⊕ w_k. It stops once every constraint holds within the tolerance, or
after ``max_levels``. Control points that no sample touches stay zero, so frames more
than two knot spans of the coarsest level from every constrained frame are left exactly
as they were.
"""

import time
from dataclasses import dataclass, field, replace

import numpy as np

from . import analysis, bspline, ik, quat
from .blend import smootherstep
from .carriage import calibration_frames, carriage
from .constraints import Constraint, ConstraintSet
from .errors import MocapfitError
from .limbs import find_limbs, limb_of_point
from .limits import Hinge, JointLimits, default_limits
from .metrics import joint_accelerations
from .topology import descendants, point_joint, point_name, rotation_chain
from .units import unit_name
from .warp import FrameEdits, Warp, WarpLevel, default_coarsest_spacing, level_spacings, levels_to_finest

ORIENTATION_TOLERANCE_DEG = 0.1
# Without a known unit the position tolerance is this fraction of the body height
# (0.05 %: about 1 mm on a person).
TOLERANCE_OF_HEIGHT = 0.0005
# The IK aims this much closer than the fit's tolerance, so that the spline's small
# approximation error still lands inside it.
IK_TOLERANCE_FRACTION = 0.1
# The exact pass counts a constrained frame as met (nothing to set) within this
# fraction of the tolerance.
EXACT_PASS_MET_FRACTION = 0.25
# Moving the root this fraction of the body height costs like turning a joint 1 radian.
ROOT_STEP_OF_HEIGHT = 0.25
# A pop: joint accelerations above this factor of the largest nearby (metrics' 1.2x).
POP_FACTOR = 1.2
# The floor of the free joints' allowance: this fraction of the clip's 99th-percentile
# joint acceleration (for joints that hardly move).
FREE_ACCELERATION_FLOOR = 0.05
# Clip-wide measures (the calibration pose, the body height, the knees' and elbows'
# bending) look at no more than this many frames (evenly spread but for the calibration
# pose, which is at the start): enough to measure a body by, and a long clip then costs
# what its constrained stretch does, not its length.
MEASURE_FRAMES = 3000
# The exact pass's pop test compares a frame with the motion within this many seconds
# of it (the whole of any clip up to this long).
POP_WINDOW_SECONDS = 10.0
# ... and the joints a frame was not asked about with what they do within this many
# seconds of it; its change fades out over as long.
FREE_WINDOW_SECONDS = 0.1


@dataclass
class FitResult:
    """motion: the fitted motion; levels: per level ``{"level", "frames_per_knot",
    "samples", "max_error", "mean_error", "max_error_pct_height", "seconds"}``;
    constraints: per constraint ``{"joint", "frame", "target", "achieved", "error"}``
    (plus orientation fields where an orientation is constrained); errors in file units."""

    motion: object
    levels: list
    constraints: list
    body_height: float
    units: str | None
    tolerance: float = None
    warp: Warp = None
    initial: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def max_error(self):
        return max((c["error"] for c in self.constraints), default=0.0)

    @property
    def satisfied(self):
        return all(c["satisfied"] for c in self.constraints)

    def to_dict(self):
        """The JSON report."""
        return {
            "levels": self.levels,
            "constraints": self.constraints,
            "body_height": self.body_height,
            "units": self.units,
            "tolerance": self.tolerance,
            "initial": self.initial,
            "max_error": self.max_error,
            "satisfied": self.satisfied,
            "seconds": self.seconds,
        }


def default_tolerance(motion, body_height=None, meters_per_unit=None):
    """1 mm in file units when the unit is known, else 0.05 % of the body height."""
    mpu = meters_per_unit if meters_per_unit is not None else motion.meters_per_unit
    if mpu:
        return 0.001 / mpu
    h = analysis.body_height(motion) if body_height is None else body_height
    return TOLERANCE_OF_HEIGHT * h


def _joint_weights(skel, joint_weights, length):
    """(J+1,) weights: slot 0 root translation, 1+j joint j. Default: 1 for rotations
    and 1/(length/4)^2 for the root translation, so that moving the root a quarter of
    the body height costs like turning a joint by one radian."""
    w = np.ones(skel.num_joints + 1)
    w[0] = 1.0 / (ROOT_STEP_OF_HEIGHT * length) ** 2
    if joint_weights is None:
        return w
    if isinstance(joint_weights, dict):
        for name, v in joint_weights.items():
            if name in ("root_translation", "_root"):
                w[0] = w[0] * float(v)
            else:
                w[1 + skel.index(name)] = float(v)
        return w
    arr = np.asarray(joint_weights, dtype=float)
    if arr.shape != (skel.num_joints + 1,):
        raise MocapfitError(f"joint_weights has shape {arr.shape}, expected ({skel.num_joints + 1},)")
    return arr


def _speaking_channels(targets):
    """(C, J+1) bool: the channels (displacement slots) each constrained frame of
    ``targets`` (a ``ConstraintSet``) speaks for: the root translation and the rotations
    that move its constrained points. Other channels get no sample there, so that
    constraints on one limb do not pin another."""
    skel = targets.skeleton
    channels = np.zeros((len(targets.frames), skel.num_joints + 1), dtype=bool)
    for c, r in zip(targets.list, targets.row):
        chain = rotation_chain(skel, c.point)
        if c.position is not None:
            channels[r, 0] = True
            channels[r, 1 + np.asarray(chain, dtype=int)] = True
        if c.orientation is not None:
            channels[r, 1 + np.asarray(list(chain) + [c.point], dtype=int)] = True
    return channels


def _frame_peaks(joint_acc, zero):
    """(F,) the largest joint acceleration at each frame, from ``_joint_acc``'s
    ``(F, J)``; 0 also where ``zero (F,) bool`` says: a leading calibration pose and the
    frame after it (``body.calibration_frames``: CMU's T-pose frame 0, whose jump into
    the motion is no measure of what the motion allows)."""
    out = joint_acc.max(axis=1) if joint_acc.shape[1] else np.zeros(len(joint_acc))
    out[zero] = 0.0
    return out


def _window_max(x, w):
    """``x (F, ...)``'s maximum over frames f-w .. f+w (clipped to the clip) at each
    frame f: by doubling, O(F log w), without scipy (whose import alone outweighs a
    short fit)."""
    x = np.asarray(x)
    n = len(x)
    if w <= 0 or n == 0:
        return x
    if w >= n - 1:
        return np.broadcast_to(x.max(axis=0), x.shape).copy()
    size = 2 * w + 1
    pad = np.concatenate([np.repeat(x[:1], w, axis=0), x, np.repeat(x[-1:], w, axis=0)])
    m, span = pad, 1  # m[i] = max(pad[i : i + span])
    while 2 * span <= size:
        m = np.maximum(m[:-span], m[span:])
        span *= 2
    return np.maximum(m[:n], m[size - span:size - span + n])


def _faded(num_frames, frames, disp, ramp):
    """The ``FrameEdits`` that apply displacement ``disp (len(frames), J+1, 3)`` at
    ``frames`` (sorted, distinct): between two set frames at most ``2·ramp + 1`` apart the
    displacement is interpolated linearly, beyond the outermost (or a wider gap) it fades
    out over ``ramp`` frames (smootherstep of the nearest set frame's), so that setting
    a frame leaves no step at the frames around it."""
    if len(frames) == 0:  # every candidate dropped: nothing to set
        return FrameEdits(np.zeros(0, dtype=int), np.zeros((0,) + disp.shape[1:]))
    frames = np.asarray(frames)
    # Only frames within ``ramp`` of a set frame change.
    t = np.unique(np.clip((frames[:, None] + np.arange(-ramp, ramp + 1)).reshape(-1), 0, num_frames - 1))
    right = np.clip(np.searchsorted(frames, t), 0, len(frames) - 1)
    left = np.clip(np.searchsorted(frames, t, side="right") - 1, 0, len(frames) - 1)
    fl, fr = frames[left], frames[right]
    inside = (fl <= t) & (t <= fr) & (fr - fl <= 2 * ramp + 1)
    span = np.maximum(fr - fl, 1)
    a = np.where(fr > fl, (t - fl) / span, 0.0)  # 0 at the left set frame, 1 at the right
    D = disp[left] * (1.0 - a)[:, None, None] + disp[right] * a[:, None, None]
    # Outside a short gap: the nearest set frame's displacement, faded.
    nearest = np.where(np.abs(t - fl) <= np.abs(fr - t), left, right)
    dist = np.abs(frames[nearest] - t)
    fade = smootherstep(1.0 - dist / (ramp + 1.0))
    D = np.where(inside[:, None, None], D, disp[nearest] * fade[:, None, None])
    return FrameEdits(t, D)


def _exact_pass(current, targets, pe, oe, tol, ori_tol, limit, settings, source_rot, hinges, source, calib,
                unseen, pop_window_seconds, pop_factor=POP_FACTOR, free_window_seconds=FREE_WINDOW_SECONDS):
    """Per-frame IK at the constrained frames off by at most ``limit``; returns the
    ``FrameEdits`` to apply to ``current`` and the number of frames set. source: the
    source motion's rows by frame (``_SourceRows``); calib: how many leading frames are
    a calibration pose (``carriage.calibration_frames``).

    Every such constrained frame (met ones too, so that a run of them has no holes) is
    set to its IK pose, and the change fades out over ``free_window_seconds`` into the
    frames beyond the run (``_faded``): the pose and its velocity stay continuous where a
    hold starts or ends. A frame's pose is kept only if it makes no pop, judged two ways:

    * the project's measure: the peak joint acceleration at it and its two neighbours
      stays within ``pop_factor`` × the largest that the spline result or the ``source``
      motion has within ``pop_window_seconds`` of it (None: in the whole clip), unless
      its residuals are all at most ``unseen`` (file units: too small to see, such as
      the capture's own jitter under a strict hold);
    * what the frame does to the joints it was not asked about: no joint outside the
      limbs constrained at that frame may accelerate, at it or its neighbours, more than
      ``pop_factor`` × the most that joint does in the spline result or the source within
      ``free_window_seconds`` (plus 5 % of the clip's 99th-percentile joint acceleration,
      for joints that hardly move). A torso step that meets a pinned foot by moving the
      pelvis in one frame (and with it the free leg) fails this, whatever the residual;
      such a frame is solved again with its constrained limbs alone (root, spine and
      every other joint held), and that pose must pass the first test without the
      ``unseen`` exemption.

    Where the constraints follow a smooth path (a hold, a hand moved over a stretch of
    frames) the per-frame poses follow it too and pass; a frame pulled far from its
    neighbours fails and keeps the spline's smooth, slightly-off pose."""
    met = (pe <= EXACT_PASS_MET_FRACTION * tol) & (oe <= EXACT_PASS_MET_FRACTION * ori_tol)
    within = targets.per_frame_all(pe <= limit)
    if not (within & ~targets.per_frame_all(met)).any():
        return FrameEdits(np.zeros(0, dtype=int), np.zeros((0, current.num_joints + 1, 3))), 0  # nothing to set
    todo = np.flatnonzero(within)
    skel = current.skeleton
    F = current.num_frames
    unseen_todo = targets.per_frame_all(pe <= unseen)[todo]
    fr = targets.frames[todo]
    cons = [targets.by_frame[r] for r in todo]
    sub = current[fr]
    T, R, _ = ik.solve(sub, cons, settings, source_rotations=source_rot[todo], hinges=hinges)
    disp = sub.replace(translations=T, rotations=quat.align(R, sub.rotations)).ominus(sub)
    w, wf = _pop_windows(current, pop_window_seconds, free_window_seconds)
    # Everything below is judged on the frames near the candidates (their fades, their
    # neighbours' accelerations, the windows those are measured against): the cost
    # follows the constrained stretch, not the clip.
    region, broken = _region(fr, max(w, wf) + 3, F)
    cur_r, src_r = current[region], source[region]
    zero = broken | (region <= calib)  # no acceleration there to judge by (see _frame_peaks)
    acc_cur, acc_src = _joint_acc(cur_r, broken), _joint_acc(src_r, broken)
    allowed = pop_factor * _window_max(np.maximum(_frame_peaks(acc_cur, zero), _frame_peaks(acc_src, zero)), w)
    # Per joint: the joints outside each frame's constrained limbs.
    limbs = find_limbs(skel)
    free = np.ones((len(fr), skel.num_joints), dtype=bool)
    for i, cs in enumerate(cons):
        for c in cs:
            lb = limb_of_point(skel, c.point, limbs)
            free[i] &= ~(descendants(skel, lb[0]) if lb is not None else np.isin(
                np.arange(skel.num_joints), rotation_chain(skel, c.point) + [point_joint(skel, c.point)]))
    acc_ref = np.maximum(acc_cur, acc_src)
    # The floor: 5 % of the clip's typical large acceleration (99th percentile: a
    # calibration frame's jump, CMU's T-pose frame 0, must not set it).
    free_allowed = pop_factor * _window_max(acc_ref, wf) + FREE_ACCELERATION_FLOOR * np.percentile(acc_ref, 99)
    at = np.searchsorted(region, fr)  # the candidates' places in the region
    n = len(region)
    near = [np.maximum(at - 1, 0), at, np.minimum(at + 1, n - 1)]
    keep = np.ones(len(fr), dtype=bool)
    limb_only = np.zeros(len(fr), dtype=bool)
    while True:  # each round drops a frame or switches some to their limb pose: this ends
        edits = _faded(n, at[keep], disp[keep], wf)
        out = edits.apply(cur_r)
        acc = _joint_acc(out, broken)
        over = _frame_peaks(acc, zero) > allowed
        # Reverting a frame changes its neighbours' accelerations: judge again.
        pop = keep & (~unseen_todo | limb_only) & (over[near[0]] | over[near[1]] | over[near[2]])
        jerk = acc > free_allowed
        drags = keep & ~limb_only & np.any([(jerk[k] & free).any(axis=1) for k in near], axis=0)
        if drags.any():
            # Only the limb joints of each frame's constraints move: one IK batch with
            # per-frame weights, each frame's free joints and the root translation (slot
            # 0) held.
            rows = np.flatnonzero(drags)
            held = np.concatenate([np.ones((len(rows), 1), dtype=bool), free[rows]], axis=1)
            limb_settings = replace(settings, joint_weights=np.where(held, np.inf, settings.joint_weights))
            part = sub[rows]
            Ti, Ri, _ = ik.solve(part, [cons[i] for i in rows], limb_settings,
                                 source_rotations=source_rot[todo[rows]], hinges=hinges)
            disp[rows] = part.replace(translations=Ti, rotations=quat.align(Ri, part.rotations)).ominus(part)
            limb_only[drags] = True
            continue
        if not pop.any():
            break
        keep &= ~pop
    return FrameEdits(region[edits.frames], edits.displacement), int(keep.sum())


def _pop_windows(motion, pop_window_seconds, free_window_seconds):
    """The exact pass's two half-windows in frames: the pop test's (the whole clip for
    None) and the free joints' (see ``_exact_pass``)."""
    ft = float(motion.frame_time)
    w = motion.num_frames if pop_window_seconds is None else max(1, int(round(pop_window_seconds / ft)))
    return w, max(1, int(round(free_window_seconds / ft)))


class _SourceRows:
    """The source motion's rows by clip frame: ``rows[frames]`` equals
    ``motion[frames]`` for frames among ``kept`` (sorted; None: every frame, read from
    ``motion`` itself). A fit in place takes the rows it will compare with before its
    first change, instead of a copy of the whole clip."""

    def __init__(self, motion, kept=None):
        self.kept = None if kept is None else np.asarray(kept)
        self.motion = motion if kept is None else motion[self.kept]

    def __getitem__(self, frames):
        if self.kept is None:
            return self.motion[frames]
        return self.motion[np.searchsorted(self.kept, frames)]


def _measured(motion):
    """``motion`` itself, or for a clip over ``MEASURE_FRAMES`` that many of its frames
    evenly spread: what clip-wide measures (the body height) look at."""
    F = motion.num_frames
    if F <= MEASURE_FRAMES:
        return motion
    return motion.replace(euler_hint=None)[np.unique(np.linspace(0, F - 1, MEASURE_FRAMES).astype(int))]


def _region(frames, reach, num_frames):
    """The frames within ``reach`` of any of ``frames`` (sorted): (n,) clip frames and
    (n,) bool, True where a region frame lacks a clip neighbour in the region (no central
    difference there)."""
    lo = np.maximum(np.asarray(frames) - reach, 0)
    hi = np.minimum(np.asarray(frames) + reach, num_frames - 1)
    cover = np.zeros(num_frames + 1, dtype=int)
    np.add.at(cover, lo, 1)
    np.add.at(cover, hi + 1, -1)
    region = np.flatnonzero(np.cumsum(cover)[:num_frames] > 0)
    broken = np.ones(len(region), dtype=bool)
    if len(region) > 2:
        broken[1:-1] = (region[2:] - region[1:-1] != 1) | (region[1:-1] - region[:-2] != 1)
    return region, broken


def _joint_acc(motion, zero):
    """(F, J) each joint's acceleration magnitude (file units/s²) on ``motion``
    (consecutive clip frames, except where ``zero (F,) bool`` says: frames whose
    neighbours are not in ``motion``, set to 0), 0 at the two end frames, which have no
    central difference."""
    acc = joint_accelerations(motion.world_positions(), motion.frame_time)
    out = np.zeros((motion.num_frames, motion.num_joints))
    if len(acc):
        out[1:-1] = acc
        out[zero] = 0.0
    return out


def fit(motion, constraints, *, max_levels=None, tolerance=None, coarsest_frames_per_knot=None,
        joint_weights=None, limits=None, meters_per_unit=None, orientation_tolerance_deg=ORIENTATION_TOLERANCE_DEG,
        method="ba", exact_pass=True, exact_pass_limit=0.05, exact_pass_unseen=0.005, pop_window_seconds=POP_WINDOW_SECONDS,
        on_level=None, in_place=False):
    """Fit ``motion`` to ``constraints`` (a list of ``constraints.Constraint``).

    max_levels: at most this many levels (None: as many as it takes the knot spacing,
    halving per level, to reach one frame per knot, ``warp.levels_to_finest``: 5 at
    30 fps, 7 at 120 fps). tolerance: position error (file units) that
    counts as met; None: 1 mm when ``meters_per_unit`` (or ``motion.meters_per_unit``) is
    known, else 0.05 % of the estimated body height. coarsest_frames_per_knot: knot
    spacing of level 1 (default: about 0.5 s, a power of two). joint_weights: None, a
    dict {joint name: weight, "root_translation": factor} or a (J+1,) array (see
    ``_joint_weights``); larger moves less. limits: a ``limits.JointLimits`` (default:
    knees and elbows are hinges that never bend backwards), or False for none.
    method: "ba" (the paper's) or "lsq" for each level's B-spline fit.
    exact_pass: after the last level, constrained frames still off by at most
    ``exact_pass_limit`` × body height are set to their IK pose (ALGORITHM.md §5's
    optional last per-frame pass) where that makes no pop (see ``_exact_pass``): the
    capture's frame-to-frame jitter and constraint targets that change faster than
    the finest knot spacing can follow are met exactly this way; frames off by at most
    ``exact_pass_unseen`` × body height (about 8 mm for a person) are always set, the
    others only where the pass makes no pop. pop_window_seconds: a frame's IK pose
    counts as a pop when it raises the joint accelerations above 1.2× the largest of the
    spline result or the source within this many seconds of it (default
    ``POP_WINDOW_SECONDS``, 10 s: for clips up to that long the whole clip, the project's
    measure of a pop, ``metrics.peak_acceleration`` at most 1.2× the source's; longer
    clips are judged locally, which keeps the pass's cost to the constrained stretch);
    None: the whole clip however long. 0.1 is stricter: no sharper motion than nearby.
    on_level: None, or a callable given each level's record (the dict that lands in
    ``FitResult.levels``) as soon as that level is done, for live progress.
    in_place: True lets the result reuse ``motion``'s arrays, changed where the warp
    reaches, instead of a copy of them: for a long clip that copy is the one cost of
    the fit that grows with its length (0.87 GB at 500k frames of 31 joints), and it
    halves the memory. ``motion`` then no longer holds the source (keep a copy to
    replay ``FitResult.warp`` on). The result is the same either way.

    A motion whose pelvis is not its root (a static root bone at the origin, a root bone
    carrying root motion) is fitted on its body (``body.carriage``): the helpers keep
    their values frame by frame and the pelvis's local transform takes the change."""
    body_motion, carry = carriage(motion)
    if not carry.identity:
        return _fit_body(motion, body_motion, carry, constraints, joint_weights, limits,
                         dict(max_levels=max_levels, tolerance=tolerance,
                              coarsest_frames_per_knot=coarsest_frames_per_knot,
                              meters_per_unit=meters_per_unit, orientation_tolerance_deg=orientation_tolerance_deg,
                              method=method, exact_pass=exact_pass, exact_pass_limit=exact_pass_limit,
                              exact_pass_unseen=exact_pass_unseen, pop_window_seconds=pop_window_seconds,
                              on_level=on_level))
    t_start = time.perf_counter()
    skel = motion.skeleton
    F = motion.num_frames
    measured = _measured(motion)
    measured_pos = measured.world_positions(include_end_sites=True)
    height = analysis.body_height(measured, measured_pos)
    mpu = meters_per_unit if meters_per_unit is not None else motion.meters_per_unit
    tol = default_tolerance(motion, height, mpu) if tolerance is None else float(tolerance)
    if not tol > 0:
        raise MocapfitError(f"tolerance must be positive, got {tol}")
    ori_tol = np.radians(orientation_tolerance_deg)
    h0 = float(coarsest_frames_per_knot) if coarsest_frames_per_knot else default_coarsest_spacing(F, motion.fps)
    if limits is None:
        limits = default_limits(measured)
    elif limits is False:
        limits = None
    hinges = {} if limits is None else {(h.upper, h.mid, h.end): h.axis for h in limits.hinges}
    settings = ik.Settings(tolerance=IK_TOLERANCE_FRACTION * tol, length=height,
                           orientation_tolerance=IK_TOLERANCE_FRACTION * ori_tol,
                           joint_weights=_joint_weights(skel, joint_weights, height), limits=limits)
    targets = ConstraintSet(constraints, motion)
    channels = _speaking_channels(targets)
    # Limits measured from the source pose refer to the source at the same frame.
    source_rot = motion.rotations[targets.frames]
    source = _SourceRows(motion)
    if exact_pass:
        # The calibration pose at the start (the exact pass judges no pop there), found
        # on the frames measured above where they are the clip.
        calib = (calibration_frames(measured, measured_pos) if measured is motion
                 else calibration_frames(motion[:MEASURE_FRAMES]))
        if in_place:  # what the exact pass compares with: the rows near the constrained frames
            w, wf = _pop_windows(motion, pop_window_seconds, FREE_WINDOW_SECONDS)
            source = _SourceRows(motion, _region(targets.frames, max(w, wf) + 3, F)[0])
    warp = Warp()
    # Until a level changes it; then (unless in place) one copy, changed level by level.
    current = motion
    levels = []
    got, pe, oe = targets.errors(current) if len(targets.list) else (np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    initial = {"max_error": float(pe.max(initial=0.0)), "mean_error": float(pe.mean()) if len(pe) else 0.0}
    spacings = level_spacings(h0, levels_to_finest(h0) if max_levels is None else int(max_levels))
    last = len(spacings) - 1
    for k, h in enumerate(spacings):  # ALGORITHM.md §5, level by level
        if not len(targets.list) or ((pe <= tol) & (oe <= ori_tol)).all():
            break
        t0 = time.perf_counter()
        level, samples = _fit_level(current, targets, channels, pe, oe, tol, ori_tol, h, settings, source_rot,
                                     hinges, method)
        warp.levels.append(level)
        if current is motion and not in_place:
            current = motion.replace(translations=motion.translations.copy(), rotations=motion.rotations.copy())
        level.apply(current, in_place=True)  # m_k = m_{k-1} ⊕ w_k
        got, pe, oe = targets.errors(current)
        levels.append(_level_record(k, h, samples, targets, pe, oe, height, level, F))
        if not (exact_pass and k == last):  # the last level's record waits for the exact pass
            levels[-1]["seconds"] = time.perf_counter() - t0
            if on_level is not None:
                on_level(levels[-1])
    if exact_pass and len(levels) == len(spacings) and len(levels):
        edits, n_exact = _exact_pass(current, targets, pe, oe, tol, ori_tol, exact_pass_limit * height,
                                     settings, source_rot, hinges, source, calib, exact_pass_unseen * height,
                                     pop_window_seconds=pop_window_seconds)
        edits.apply(current, in_place=True)
        got, pe, oe = targets.errors(current)
        record = levels[-1]
        if n_exact:
            warp.levels.append(edits)
            record.update({"spline_max_error": record["max_error"], "exact_pass_frames": n_exact,
                           **_error_fields(pe, oe, height)})
        record["seconds"] = time.perf_counter() - t0
        if on_level is not None:
            on_level(record)
    return FitResult(motion=current, levels=levels, constraints=targets.rows(got, pe, oe, tol, ori_tol),
                     body_height=float(height), units=unit_name(mpu), tolerance=float(tol), warp=warp,
                     initial=initial, seconds=time.perf_counter() - t_start)


def _fit_level(current, targets, channels, pe, oe, tol, ori_tol, spacing, settings, source_rot, hinges, method):
    """One level of ALGORITHM.md §5 from m_{k-1} = ``current``: IK at the constrained
    frames not yet met (starting from, and staying near, their current poses), samples
    ``IK pose ⊖ m_{k-1}`` there and zero at the frames already met (pinning the curve),
    one BA (or least-squares) fit of them all. Returns the ``WarpLevel`` w_k (windowed to
    the constrained frames) and the number of IK samples. targets: the
    ``ConstraintSet``; channels: its ``_speaking_channels`` (C, J+1) bool."""
    met = (pe <= tol) & (oe <= ori_tol)
    todo = np.flatnonzero(~targets.per_frame_all(met))
    frames = targets.frames[todo]
    sub = current[frames]
    T, R, _ = ik.solve(sub, [targets.by_frame[r] for r in todo], settings,
                       source_rotations=source_rot[todo], hinges=hinges)
    samples = np.zeros((len(targets.frames), current.num_joints + 1, 3))
    samples[todo] = sub.replace(translations=T, rotations=R).ominus(sub)
    F = current.num_frames
    if method == "ba":
        control = bspline.fit_ba(targets.frames, samples, spacing, F, weights=channels[:, :, None])
    else:
        control = bspline.fit_lsq(targets.frames, samples, spacing, F)
    return WarpLevel(float(spacing), control, targets.frames), len(todo)


def _error_fields(pe, oe, height):
    """The error fields of a level record: position errors (N,) file units, orientation
    errors (N,) radians."""
    return {
        "max_error": float(pe.max()),
        "mean_error": float(pe.mean()),
        "max_error_pct_height": float(100.0 * pe.max() / height) if height > 0 else 0.0,
        "max_orientation_error_deg": float(np.degrees(oe.max())),
    }


def _level_record(k, spacing, samples, targets, pe, oe, height, level, num_frames):
    """The report of level k+1 (``FitResult.levels``) but its ``seconds``, filled in
    when the level is done (the last one after the exact pass)."""
    record = {"level": k + 1, "frames_per_knot": float(spacing), "samples": int(samples),
              "zero_samples": int(len(targets.frames) - samples)}
    record.update(_error_fields(pe, oe, height))
    record["frames_changed"] = int(len(level.frames_changed(num_frames)))
    return record


def _fit_body(motion, body_motion, carry, constraints, joint_weights, limits, options):
    """``fit`` on the body of a motion with helper joints above its pelvis: constraints
    and weights carried to the body's joints, the result put back on the full skeleton
    with the helpers' own values."""
    skel = motion.skeleton
    cons = []
    for c in constraints:
        q = carry.body_point(c.point)
        if q is None:
            raise MocapfitError(f"joint '{point_name(skel, c.point)}' is a helper bone above the pelvis "
                                "(it is carried through unchanged): constrain a joint of the body")
        cons.append(Constraint(q, c.frame, c.position, c.orientation, c.weight))
    if joint_weights is not None and not isinstance(joint_weights, dict):
        arr = np.asarray(joint_weights, dtype=float)
        if arr.shape != (skel.num_joints + 1,):
            raise MocapfitError(f"joint_weights has shape {arr.shape}, expected ({skel.num_joints + 1},)")
        joint_weights = np.concatenate([arr[:1], arr[1 + carry.keep]])
    if limits not in (None, False):
        to_body = {int(j): k for k, j in enumerate(carry.keep)}
        limits = JointLimits(limits.max_angle[carry.keep], limits.from_source[carry.keep],
                             [Hinge(to_body[h.upper], to_body[h.mid], to_body[h.end], h.axis)
                              for h in limits.hinges if {h.upper, h.mid, h.end} <= set(to_body)])
    # The body motion is the fit's own (new arrays): no second copy of it.
    res = fit(body_motion, cons, joint_weights=joint_weights, limits=limits, in_place=True, **options)
    res.motion = carry.restore(res.motion, same_frames=True)
    return res
