"""The fitter's optional exact pass (docs/algorithm.md §5's last per-frame pass): after the
last level, constrained frames still off by a little are set to their IK pose where that
makes no pop.

``exact_pass(current, problem, pe, oe)`` returns the ``FrameEdits`` to apply to the
fitted motion, the number of frames set and the world positions of the frames it judged.
``problem`` is the fitter's ``FitProblem`` (targets, tolerances, IK settings, source
rows, options). The state of one pass (the candidate frames, their IK poses, the region
judged and its allowances) travels in two records, ``_Candidates`` and ``_Judge``.

Every candidate constrained frame (met ones too, so that a run of them has no holes) is
set to its IK pose, and the change fades out over ``FREE_WINDOW_SECONDS`` into the
frames beyond the run (``faded``): the pose and its velocity stay continuous where a hold
starts or ends. A frame's pose is kept only if it makes no pop, judged two ways:

* the project's measure: the peak joint acceleration at it and its two neighbours stays
  within ``POP_FACTOR`` × the largest that the spline result or the source motion has
  within ``pop_window_seconds`` of it (None: in the whole clip), unless its residuals are
  all at most ``exact_pass_unseen`` × body height (too small to see, such as the
  capture's own jitter under a strict hold);
* what the frame does to the joints it was not asked about: no joint outside the limbs
  constrained at that frame may accelerate, at it or its neighbours, more than
  ``POP_FACTOR`` × the most that joint does in the spline result or the source within
  ``FREE_WINDOW_SECONDS`` (plus ``FREE_ACCELERATION_FLOOR`` of the clip's
  99th-percentile joint acceleration, for joints that hardly move). A torso step that
  meets a pinned foot by moving the pelvis in one frame (and with it the free leg) fails
  this, whatever the residual; such a frame is solved again with its constrained limbs
  alone (root, spine and every other joint held), and that pose must pass the first test
  without the ``unseen`` exemption.

Where the constraints follow a smooth path (a hold, a hand moved over a stretch of
frames) the per-frame poses follow it too and pass; a frame pulled far from its
neighbours fails and keeps the spline's smooth, slightly-off pose.
"""

from dataclasses import dataclass, replace

import numpy as np

from mocapfit import quat
from mocapfit.body import descendants, find_limbs, limb_of_point, point_joint, rotation_chain
from mocapfit.fk import points_reusing, same_poses, world_positions

from . import ik
from .blend import smootherstep
from .metrics import joint_accelerations, joint_accelerations_at
from .warp import FrameEdits

# The pass counts a constrained frame as met (nothing to set) within this fraction of
# the tolerance.
EXACT_PASS_MET_FRACTION = 0.25
# A pop: joint accelerations above this factor of the largest nearby (metrics' 1.2x).
POP_FACTOR = 1.2
# The floor of the free joints' allowance: this fraction of the clip's 99th-percentile
# joint acceleration (for joints that hardly move).
FREE_ACCELERATION_FLOOR = 0.05
# The pop test compares a frame with the motion within this many seconds of it (the
# whole of any clip up to this long).
POP_WINDOW_SECONDS = 10.0
# ... and the joints a frame was not asked about with what they do within this many
# seconds of it; its change fades out over as long.
FREE_WINDOW_SECONDS = 0.1


class SourceRows:
    """The source motion's rows by clip frame: ``rows[frames]`` equals
    ``motion[frames]`` for frames among ``kept`` (sorted; None: every frame, read from
    ``motion`` itself). A fit in place takes the rows it will compare with before its
    first change, instead of a copy of the whole clip. points: None, or the source's
    world positions with End Sites at every clip frame ``(F, J+E, 3)``, when the caller
    has them (``points_at`` then computes none)."""

    def __init__(self, motion, kept=None, points=None):
        self.kept = None if kept is None else np.asarray(kept)
        self.motion = motion if kept is None else motion[self.kept]
        self.points = points

    def __getitem__(self, frames):
        if self.kept is None:
            return rows_of(self.motion, frames)
        return rows_of(self.motion, np.searchsorted(self.kept, frames))

    def points_at(self, frames):
        """The source's world positions with End Sites at ``frames`` (n, J+E, 3)."""
        if self.points is not None:
            frames = np.asarray(frames)
            if len(frames) and frames[-1] - frames[0] + 1 == len(frames):  # one run: a view (read only here)
                return self.points[int(frames[0]):int(frames[-1]) + 1]
            return np.take(self.points, frames, axis=0)
        return self[frames].world_positions(include_end_sites=True)


def rows_of(motion, frames):
    """``motion[frames]`` for sorted distinct ``frames``: a view when they are one run
    (a region covering the clip is its arrays, not a copy of them)."""
    frames = np.asarray(frames)
    if len(frames) and frames[-1] - frames[0] + 1 == len(frames):
        return motion[int(frames[0]):int(frames[-1]) + 1]
    return motion[frames]


def pop_windows(motion, pop_window_seconds, free_window_seconds=FREE_WINDOW_SECONDS):
    """The pass's two half-windows in frames: the pop test's (the whole clip for None)
    and the free joints'."""
    ft = float(motion.frame_time)
    w = motion.num_frames if pop_window_seconds is None else max(1, int(round(pop_window_seconds / ft)))
    return w, max(1, int(round(free_window_seconds / ft)))


def region(frames, reach, num_frames):
    """The frames within ``reach`` of any of ``frames`` (sorted): (n,) clip frames and
    (n,) bool, True where a region frame lacks a clip neighbour in the region (no central
    difference there)."""
    lo = np.maximum(np.asarray(frames) - reach, 0)
    hi = np.minimum(np.asarray(frames) + reach, num_frames - 1)
    cover = np.zeros(num_frames + 1, dtype=int)
    np.add.at(cover, lo, 1)
    np.add.at(cover, hi + 1, -1)
    frames_in = np.flatnonzero(np.cumsum(cover)[:num_frames] > 0)
    broken = np.ones(len(frames_in), dtype=bool)
    if len(frames_in) > 2:
        broken[1:-1] = (frames_in[2:] - frames_in[1:-1] != 1) | (frames_in[1:-1] - frames_in[:-2] != 1)
    return frames_in, broken


def window_max(x, w):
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


def faded(num_frames, frames, disp, ramp):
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


def frame_peaks(joint_acc, zero):
    """(F,) the largest joint acceleration at each frame, from ``joint_acc``'s
    ``(F, J)``; 0 also where ``zero (F,) bool`` says: a leading calibration pose and the
    frame after it (``body.calibration_frames``: CMU's T-pose frame 0, whose jump into
    the motion is no measure of what the motion allows)."""
    out = joint_acc.max(axis=1) if joint_acc.shape[1] else np.zeros(len(joint_acc))
    out[zero] = 0.0
    return out


def joint_acc(motion, zero, points):
    """(F, J) each joint's acceleration magnitude (file units/s²) on ``motion``
    (consecutive clip frames, except where ``zero (F,) bool`` says: frames whose
    neighbours are not in ``motion``, set to 0), 0 at the two end frames, which have no
    central difference. points: ``motion``'s world positions with End Sites (F, J+E, 3)."""
    acc = joint_accelerations(points[:, :motion.num_joints], motion.frame_time)
    out = np.zeros((motion.num_frames, motion.num_joints))
    if len(acc):
        out[1:-1] = acc
        out[zero] = 0.0
    return out


@dataclass
class _Candidates:
    """The constrained frames the pass may set: their rows among the targets' frames
    ``todo (n,)``, clip frames ``fr (n,)``, constraints ``cons``, current poses ``sub``,
    IK displacements ``disp (n, J+1, 3)`` (replaced where a frame is solved again with
    its limbs alone), ``unseen (n,)`` bool (every residual too small to see) and
    ``free (n, J)`` bool (the joints outside the frame's constrained limbs)."""

    todo: np.ndarray
    fr: np.ndarray
    cons: list
    sub: object
    disp: np.ndarray
    unseen: np.ndarray
    free: np.ndarray


@dataclass(frozen=True)
class _Judge:
    """What the candidates are judged on, the frames near them only (the cost follows
    the constrained stretch, not the clip): ``frames (n,)`` clip frames, ``broken``
    and ``zero (n,)`` bool (no central difference; no acceleration to judge by),
    ``current`` the spline result there, ``points`` its world positions with End
    Sites and ``acc (n, J)`` its ``joint_acc``, ``allowed (n,)`` the pop test's peak, ``free_allowed (n, J)`` the free joints'
    allowance, ``at (c,)`` the candidates' places and ``near`` theirs and their
    neighbours', ``ramp`` the fade in frames."""

    frames: np.ndarray
    broken: np.ndarray
    zero: np.ndarray
    current: object
    points: np.ndarray
    acc: np.ndarray
    allowed: np.ndarray
    free_allowed: np.ndarray
    at: np.ndarray
    near: list
    ramp: int


def _free_joints(skel, cons):
    """(n, J) bool: per candidate frame, the joints outside the limbs its constraints
    ``cons`` (a list per frame) are on."""
    limbs = find_limbs(skel)
    held = {}  # per point: (J,) bool, the joints its constraint holds to its limb

    def of(p):
        if p not in held:
            lb = limb_of_point(skel, p, limbs)
            held[p] = (descendants(skel, lb[0]) if lb is not None else np.isin(
                np.arange(skel.num_joints), rotation_chain(skel, p) + [point_joint(skel, p)]))
        return held[p]

    free = np.ones((len(cons), skel.num_joints), dtype=bool)
    for i, cs in enumerate(cons):
        for c in cs:
            free[i] &= ~of(c.point)
    return free


def _ik_displacement(problem, part, cons, rows, settings):
    """``IK pose ⊖ part`` (len(rows), J+1, 3) of the poses ``part`` at the targets'
    frame ``rows`` with constraints ``cons``."""
    T, R, _ = ik.solve(part, cons, settings, source_rotations=problem.source_rot[rows], hinges=problem.hinges,
                       errors=False)
    return part.replace(translations=T, rotations=quat.align(R, part.rotations)).ominus(part)


def _candidates(current, problem, pe, within):
    """The ``_Candidates`` at the targets' frames ``within`` (C,) bool."""
    targets = problem.targets
    todo = np.flatnonzero(within)
    fr = targets.frames[todo]
    cons = [targets.by_frame[r] for r in todo]
    sub = current[fr]
    unseen = targets.per_frame_all(pe <= problem.options.exact_pass_unseen * problem.height)[todo]
    return _Candidates(todo, fr, cons, sub, _ik_displacement(problem, sub, cons, todo, problem.settings), unseen,
                       _free_joints(current.skeleton, cons))


def _judge(current, problem, cand, known):
    """The ``_Judge`` of the candidates ``cand`` on the spline result ``current``;
    known: ``fk.points_reusing`` references of it (rows numbered by clip frame)."""
    w, wf = pop_windows(current, problem.options.pop_window_seconds)
    frames, broken = region(cand.fr, max(w, wf) + 3, current.num_frames)
    cur_r, src_r = rows_of(current, frames), problem.source[frames]
    src_points = problem.source.points_at(frames)
    cur_points = points_reusing(cur_r, (src_r, src_points, frames), *known, frames=frames)
    zero = broken | (frames <= problem.calib)  # no acceleration there to judge by (see frame_peaks)
    acc_src = joint_acc(src_r, broken, src_points)
    # The spline result's accelerations: the source's but near the frames it changed.
    moved = np.flatnonzero(~same_poses(cur_r.translations, cur_r.rotations, src_r.translations, src_r.rotations))
    acc_cur = _acc_near(cur_points, acc_src, moved, broken, current.frame_time)
    allowed = POP_FACTOR * window_max(np.maximum(frame_peaks(acc_cur, zero), frame_peaks(acc_src, zero)), w)
    acc_ref = np.maximum(acc_cur, acc_src)
    # The floor: 5 % of the clip's typical large acceleration (99th percentile: a
    # calibration frame's jump, CMU's T-pose frame 0, must not set it).
    free_allowed = POP_FACTOR * window_max(acc_ref, wf) + FREE_ACCELERATION_FLOOR * np.percentile(acc_ref, 99)
    at = np.searchsorted(frames, cand.fr)  # the candidates' places in the region
    n = len(frames)
    near = [np.maximum(at - 1, 0), at, np.minimum(at + 1, n - 1)]
    return _Judge(frames, broken, zero, cur_r, cur_points, acc_cur, allowed, free_allowed, at, near, wf)


def _edited(judge, out, rows):
    """World positions with End Sites (n, J+E, 3) and ``joint_acc`` (n, J) of ``out``, the
    judged frames with only ``rows`` changed: the judged ones elsewhere, computed at the
    rows (and, for the accelerations, their neighbours) only: the same arithmetic per
    frame as on the whole region, so the same bits."""
    points = judge.points.copy()
    if not len(rows):
        return points, judge.acc.copy()
    points[rows] = world_positions(out.skeleton, out.translations[rows], out.rotations[rows], True)
    return points, _acc_near(points, judge.acc, rows, judge.broken, out.frame_time)


def _acc_near(points, acc, rows, broken, frame_time):
    """``joint_acc`` (n, J) of the region whose world positions with End Sites are
    ``points (n, J+E, 3)``, from ``acc`` (n, J), the same region's before only the rows
    ``rows`` changed: recomputed at them and their neighbours (the same arithmetic per
    frame, so the same bits); broken (n,) bool as for ``joint_acc``."""
    acc = acc.copy()
    n, J = acc.shape
    near = np.unique(np.clip(rows[:, None] + np.arange(-1, 2), 1, n - 2)) if n > 2 else rows[:0]
    if len(near):
        acc[near] = joint_accelerations_at(points[:, :J], near, frame_time)
        acc[broken] = 0.0
    return acc


def _solve_limbs_alone(problem, cand, rows):
    """Solve the candidates ``rows`` again with only their constrained limbs free: one IK
    batch with per-frame weights, each frame's free joints and the root translation
    (slot 0) held; their displacements replaced in ``cand``."""
    settings = problem.settings
    held = np.concatenate([np.ones((len(rows), 1), dtype=bool), cand.free[rows]], axis=1)
    limb_settings = replace(settings, joint_weights=np.where(held, np.inf, settings.joint_weights))
    cand.disp[rows] = _ik_displacement(problem, cand.sub[rows], [cand.cons[i] for i in rows], cand.todo[rows],
                                       limb_settings)


def exact_pass(current, problem, pe, oe, known=()):
    """Per-frame IK at the constrained frames off by at most ``exact_pass_limit`` × body
    height (see the module's text). known: references of ``current``'s world positions
    where the caller has them (``fk.points_reusing``'s, rows numbered by clip frame).
    Returns (the ``FrameEdits`` to apply to ``current``, the number of frames set, and
    the reference ``(motion, points, frames)`` of the frames judged once the edits are
    applied: their poses, world positions with End Sites (n, J+E, 3) and clip frames; or
    None when there is nothing to set)."""
    targets, tol, ori_tol = problem.targets, problem.tol, problem.ori_tol
    met = (pe <= EXACT_PASS_MET_FRACTION * tol) & (oe <= EXACT_PASS_MET_FRACTION * ori_tol)
    within = targets.per_frame_all(pe <= problem.options.exact_pass_limit * problem.height)
    if not (within & ~targets.per_frame_all(met)).any():
        return FrameEdits(np.zeros(0, dtype=int), np.zeros((0, current.num_joints + 1, 3))), 0, None
    cand = _candidates(current, problem, pe, within)
    judge = _judge(current, problem, cand, known)
    keep = np.ones(len(cand.fr), dtype=bool)
    limb_only = np.zeros(len(cand.fr), dtype=bool)
    near = judge.near
    while True:  # each round drops a frame or switches some to their limb pose: this ends
        edits = faded(len(judge.frames), judge.at[keep], cand.disp[keep], judge.ramp)
        out = edits.apply(judge.current)
        points, acc = _edited(judge, out, edits.frames)
        over = frame_peaks(acc, judge.zero) > judge.allowed
        # Reverting a frame changes its neighbours' accelerations: judge again.
        pop = keep & (~cand.unseen | limb_only) & (over[near[0]] | over[near[1]] | over[near[2]])
        jerk = acc > judge.free_allowed
        drags = keep & ~limb_only & np.any([(jerk[k] & cand.free).any(axis=1) for k in near], axis=0)
        if drags.any():
            _solve_limbs_alone(problem, cand, np.flatnonzero(drags))
            limb_only[drags] = True
            continue
        if not pop.any():
            break
        keep &= ~pop
    return FrameEdits(judge.frames[edits.frames], edits.displacement), int(keep.sum()), (out, points, judge.frames)
