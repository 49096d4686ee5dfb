"""The hierarchical motion fitting algorithm (docs/algorithm.md §5; Lee & Shin 1999).

``fit(motion, constraints)`` runs levels k = 1, 2, … with knot spacing halving per
level. At each level, every constrained frame whose constraints are not yet met is
solved by IK starting from (and staying near) the current motion m_{k-1}; its sample is
``IK pose ⊖ m_{k-1}`` at that frame, while constrained frames already met contribute a
zero sample (pinning the curve there). One BA fit of all samples gives w_k, and
m_k = m_{k-1} ⊕ w_k. It stops once every constraint holds within the tolerance, or
after ``max_levels``. Control points that no sample touches stay zero, so frames more
than two knot spans of the coarsest level from every constrained frame are left exactly
as they were.

Here: the loop (``fit``, ``_fit_level``), its settings (``FitOptions``: defaults and
checks in one place) and the problem fixed before the first level (``FitProblem``:
targets, tolerances, IK settings and hinge table, source rows). The optional last
per-frame pass is ``mocapfit.fitting.exact``'s. The constrained frames' world positions are kept
from level to level (``_Tracked``): forward kinematics runs once per pose a level changes.
"""

import time
from dataclasses import dataclass, field, fields, replace

import numpy as np

from mocapfit.body import body_height as analysis_body_height
from mocapfit.body import calibration_frames, carriage, point_name, rotation_chain
from mocapfit.errors import MocapfitError
from mocapfit.fk import points_reusing, same_poses, world_points_and_rotations
from mocapfit.units import unit_name

from . import bspline, ik
from .constraints import Constraint, ConstraintSet, world_rotations_at
from .exact import FREE_WINDOW_SECONDS, POP_WINDOW_SECONDS, SourceRows, exact_pass, pop_windows, region
from .limits import Hinge, JointLimits, default_limits
from .warp import Warp, WarpLevel, default_coarsest_spacing, level_spacings, levels_to_finest

ORIENTATION_TOLERANCE_DEG = 0.1
# Without a known unit the position tolerance is this fraction of the body height
# (0.05 %: about 1 mm on a person).
TOLERANCE_OF_HEIGHT = 0.0005
# The IK aims this much closer than the fit's tolerance, so that the spline's small
# approximation error still lands inside it.
IK_TOLERANCE_FRACTION = 0.1
# Moving the root this fraction of the body height costs like turning a joint 1 radian.
ROOT_STEP_OF_HEIGHT = 0.25
# Clip-wide measures (the calibration pose, the body height, the knees' and elbows'
# bending) look at no more than this many frames (evenly spread but for the calibration
# pose, which is at the start): enough to measure a body by, and a long clip then costs
# what its constrained stretch does, not its length.
MEASURE_FRAMES = 3000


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
    points: np.ndarray = None  # (F, J+E, 3) the result's world positions with End Sites, when the fit computed them all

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
    h = analysis_body_height(motion) if body_height is None else body_height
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
    J = skel.num_joints
    moves = {}  # per point: (J+1,) bool, its position's channels (a held foot is hundreds of rows)
    for p in np.unique(targets.point):
        moves[int(p)] = np.zeros(J + 1, dtype=bool)
        moves[int(p)][1 + np.asarray(rotation_chain(skel, int(p)), dtype=int)] = True
    has_p = ~np.isnan(targets.pos[:, 0])
    has_o = ~np.isnan(targets.ori[:, 0])
    per_row = np.array([moves[int(p)] for p in targets.point], dtype=bool).reshape(-1, J + 1)
    channels = np.zeros((len(targets.frames), J + 1), dtype=bool)
    np.logical_or.at(channels, targets.row[has_p], per_row[has_p])
    channels[targets.row[has_p], 0] = True
    # An orientation moves the chain and the joint itself.
    own = np.zeros_like(per_row)
    own[np.flatnonzero(has_o), 1 + targets.point[has_o]] = True
    np.logical_or.at(channels, targets.row[has_o], per_row[has_o] | own[has_o])
    return channels


@dataclass(frozen=True)
class FitOptions:
    """The settings of one fit, defaults and checks in one place (``fit``'s text says
    what each does). max_levels: None or >= 1; tolerance: None or > 0 (file units);
    coarsest_frames_per_knot: None or >= 1 (frames); joint_weights: None, a dict
    {joint name: weight, "root_translation": factor} or a (J+1,) array; limits: None
    (the default hinges), False (none) or a ``limits.JointLimits``; meters_per_unit:
    None (the motion's) or > 0; orientation_tolerance_deg: > 0; method: "ba" or "lsq";
    exact_pass: bool, with exact_pass_limit and exact_pass_unseen (fractions of the
    body height, >= 0) and pop_window_seconds (None: the whole clip; else > 0);
    in_place: bool."""

    max_levels: int | None = None
    tolerance: float | None = None
    coarsest_frames_per_knot: float | None = None
    joint_weights: object = None
    limits: object = None
    meters_per_unit: float | None = None
    orientation_tolerance_deg: float = ORIENTATION_TOLERANCE_DEG
    method: str = "ba"
    exact_pass: bool = True
    exact_pass_limit: float = 0.05
    exact_pass_unseen: float = 0.005
    pop_window_seconds: float | None = POP_WINDOW_SECONDS
    in_place: bool = False

    def __post_init__(self):
        if self.method not in ("ba", "lsq"):
            raise MocapfitError(f"unknown fit method '{self.method}' (use ba or lsq)")
        if self.max_levels is not None and not int(self.max_levels) >= 1:
            raise MocapfitError(f"max_levels must be at least 1, got {self.max_levels}")
        if self.tolerance is not None and not float(self.tolerance) > 0:
            raise MocapfitError(f"tolerance must be positive, got {float(self.tolerance)}")
        for name in ("orientation_tolerance_deg", "meters_per_unit", "pop_window_seconds"):
            v = getattr(self, name)
            if v is not None and not float(v) > 0:
                raise MocapfitError(f"{name} must be positive, got {v}")
        if not (self.exact_pass_limit >= 0 and self.exact_pass_unseen >= 0):
            raise MocapfitError("exact_pass_limit and exact_pass_unseen must be at least 0")

    def to_dict(self):
        """The options as keyword arguments (``FitOptions(**d)`` gives them back)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class FitProblem:
    """What a fit solves, fixed before its first level: the ``ConstraintSet`` targets
    and their ``_speaking_channels`` (C, J+1) bool; the tolerances ``tol`` (file units)
    and ``ori_tol`` (radians); the body ``height`` (file units); the IK ``settings`` and
    ``hinges`` table (built once); the source rotations at the constrained frames
    ``source_rot (C, J, 4)`` (limits measured from the source refer to them); the
    source's rows for the exact pass (``exact.SourceRows``, with the source's world
    positions when they were given or measured: a clip up to ``MEASURE_FRAMES``) and its leading
    calibration frames ``calib``; the knot ``spacings`` of the levels; the options."""

    targets: ConstraintSet
    channels: np.ndarray
    tol: float
    ori_tol: float
    height: float
    settings: ik.Settings
    hinges: dict
    source_rot: np.ndarray
    source: SourceRows
    calib: int
    spacings: list
    options: FitOptions

    def met(self, pe, oe):
        """(N,) bool: the constraints met, from position errors (N,) file units and
        orientation errors (N,) radians."""
        return (pe <= self.tol) & (oe <= self.ori_tol)


def _problem(motion, constraints, options, positions):
    """The ``FitProblem`` of fitting ``motion`` to ``constraints`` with ``options``;
    positions: None or ``motion``'s world positions with End Sites (F, J+E, 3)."""
    F = motion.num_frames
    idx = _measured_frames(F)
    measured = motion if idx is None else motion.replace(euler_hint=None)[idx]
    if positions is None and idx is None:
        positions = motion.world_positions(include_end_sites=True)  # for the constrained frames and the exact pass too
    # The measured frames' positions: rows of the given ones where the caller has them
    # (FK is per frame: the same bits as computing them).
    measured_pos = (positions if idx is None else measured.world_positions(include_end_sites=True)
                    if positions is None else np.take(positions, idx, axis=0))
    height = analysis_body_height(measured, measured_pos)
    tol = default_tolerance(motion, height, _mpu(motion, options)) if options.tolerance is None else float(options.tolerance)
    if not tol > 0:
        raise MocapfitError(f"tolerance must be positive, got {tol}")
    ori_tol = np.radians(options.orientation_tolerance_deg)
    limits = default_limits(measured) if options.limits is None else options.limits or None
    settings = ik.Settings(tolerance=IK_TOLERANCE_FRACTION * tol, length=height,
                           orientation_tolerance=IK_TOLERANCE_FRACTION * ori_tol,
                           joint_weights=_joint_weights(motion.skeleton, options.joint_weights, height), limits=limits)
    targets = ConstraintSet(constraints, motion)
    source, calib = SourceRows(motion, points=positions), 0
    if options.exact_pass:
        # The calibration pose at the start (the exact pass judges no pop there), found
        # on the frames measured above where they are the clip, else on the first
        # MEASURE_FRAMES (rows of the given positions when there are).
        calib = (calibration_frames(measured, measured_pos) if idx is None
                 else calibration_frames(motion[:MEASURE_FRAMES],
                                         None if positions is None else positions[:MEASURE_FRAMES]))
        if options.in_place:  # what the exact pass compares with: the rows near the constrained frames
            w, wf = pop_windows(motion, options.pop_window_seconds, FREE_WINDOW_SECONDS)
            source = SourceRows(motion, region(targets.frames, max(w, wf) + 3, F)[0], positions)
    h0 = (float(options.coarsest_frames_per_knot) if options.coarsest_frames_per_knot
          else default_coarsest_spacing(F, motion.fps))
    levels = levels_to_finest(h0) if options.max_levels is None else int(options.max_levels)
    return FitProblem(targets, _speaking_channels(targets), tol, ori_tol, height, settings,
                      {} if limits is None else limits.hinge_table(), np.take(motion.rotations, targets.frames, axis=0), source,
                      calib, level_spacings(h0, levels), options)


class _Tracked:
    """The world positions (and rotations) of a fit's constrained frames, kept from one
    measurement to the next: forward kinematics runs only on the frames whose pose a
    level (or the exact pass) changed, bit for bit what a full computation gives. A
    level's measurement computes the joints the constraints read (``targets.joints``)
    and nothing else; the rows measured whole (the source's given positions, the exact
    pass's) are the ones offered to others (``known``)."""

    def __init__(self, targets, positions=None, rotations=None):
        self.targets = targets
        self.rows_o = np.zeros(len(targets.frames), dtype=bool)
        self.rows_o[targets.row[~np.isnan(targets.ori[:, 0])]] = True
        self.sub = self.points = self.rotations = None
        self.whole = np.zeros(len(targets.frames), dtype=bool)  # rows whose points are all computed
        self.given = None if positions is None else np.take(positions, targets.frames, axis=0)
        self.given_rotations = None if rotations is None else np.take(rotations, targets.frames, axis=0)

    def known(self):
        """The reference of the positions kept (``fk.points_reusing``'s, rows numbered
        by clip frame): the last motion measured at the constrained frames, at the rows
        measured whole."""
        if self.sub is None or not self.whole.any():
            return ()
        rows = np.flatnonzero(self.whole)
        return ((self.sub[rows], self.points[rows], self.targets.frames[rows]),)

    def errors(self, motion, known=()):
        """``ConstraintSet.errors`` of ``motion`` (the fitted motion, on the targets'
        skeleton); known: ``fk.points_reusing`` references of its positions."""
        sub = motion[self.targets.frames]
        if self.sub is None:
            if self.given is not None and self.given_rotations is not None:
                self.points, self.rotations, self.whole[:] = self.given, self.given_rotations, True
            else:
                self.points, self.rotations, self.whole[:] = self._measure(sub, self.rows_o, self.given, known)
        else:
            changed = ~same_poses(sub.translations, sub.rotations, self.sub.translations, self.sub.rotations)
            if changed.any():
                pts, rots, whole = self._measure(sub[changed], self.rows_o[changed], None, known,
                                                 self.targets.frames[changed])
                self.points[changed] = pts
                self.whole[changed] = whole
                if rots is not None:  # (None: no row has an orientation target, nor had)
                    self.rotations[changed] = rots
        self.sub = sub
        return self.targets.errors(motion, self.points, self.rotations)

    def _measure(self, sub, rows_o, given, known, frames=None):
        """Positions (n, P, 3), world rotations (n, J, 4) (None: no orientation target)
        and whether the positions are whole (else those of ``targets.joints`` alone, NaN
        elsewhere) of the poses ``sub`` at clip ``frames``; rows_o (n,) bool: the rows
        with an orientation target; given: their positions when known, else ``known``'s
        where they are there."""
        joints = self.targets.joints
        if given is None and not known:
            points, rotations = world_points_and_rotations(sub.skeleton, sub.translations, sub.rotations, joints)
            return points, (rotations if rows_o.any() else None), len(joints) == sub.num_joints
        if given is None:
            given = points_reusing(sub, *known, frames=frames)
        if not rows_o.any():
            return given, None, True
        rows = np.flatnonzero(rows_o)
        return given, world_rotations_at(sub.skeleton, sub.rotations[rows], rows, len(rows_o), joints), True


def fit(motion, constraints, options=None, *, on_level=None, positions=None, rotations=None, **settings):
    """Fit ``motion`` to ``constraints`` (a list of ``constraints.Constraint``) with
    ``options`` (a ``FitOptions``; keyword ``settings`` override its fields, e.g.
    ``fit(m, cons, max_levels=3)``). Returns a ``FitResult``.

    max_levels: at most this many levels (None: as many as it takes the knot spacing,
    halving per level, to reach one frame per knot, ``warp.levels_to_finest``: 5 at
    30 fps, 7 at 120 fps). tolerance: position error (file units) that counts as met;
    None: 1 mm when ``meters_per_unit`` (or ``motion.meters_per_unit``) is known, else
    0.05 % of the estimated body height. coarsest_frames_per_knot: knot spacing of
    level 1 (default: about 0.5 s, a power of two). joint_weights: None, a dict
    {joint name: weight, "root_translation": factor} or a (J+1,) array (see
    ``_joint_weights``); larger moves less. limits: a ``limits.JointLimits`` (default:
    knees and elbows are hinges that never bend backwards), or False for none. method:
    "ba" (the paper's) or "lsq" for each level's B-spline fit. exact_pass: after the last
    level, constrained frames still off by at most ``exact_pass_limit`` × body height are
    set to their IK pose where that makes no pop (``mocapfit.fitting.exact``): the capture's
    jitter and targets that change faster than the finest knot spacing can follow are
    met exactly this way; frames off by at most ``exact_pass_unseen`` × body height
    (about 8 mm for a person) are always set. pop_window_seconds: a frame's IK pose
    counts as a pop when it raises the joint accelerations above 1.2× the largest of the
    spline result or the source within this many seconds of it (default 10 s: for clips
    up to that long the whole clip; longer clips are judged locally, which keeps the
    pass's cost to the constrained stretch); None: the whole clip however long.
    in_place: True lets the result reuse ``motion``'s arrays, changed where the warp
    reaches, instead of a copy of them (for a long clip that copy is the one cost of the
    fit that grows with its length); ``motion`` then no longer holds the source. The
    result is the same either way.

    on_level: None, or a callable given each level's record (the dict that lands in
    ``FitResult.levels``) as soon as that level is done, for live progress. positions,
    rotations: None, or ``motion``'s world positions with End Sites (F, J+E, 3) and world
    rotations (F, J, 4), of the constrained chains at least, as the caller has them.

    A motion whose pelvis is not its root (a static root bone at the origin, a root bone
    carrying root motion) is fitted on its body (``body.carriage``): the helpers keep
    their values frame by frame and the pelvis's local transform takes the change."""
    options = replace(options or FitOptions(), **settings) if settings else (options or FitOptions())
    body_motion, carry = carriage(motion)
    if not carry.identity:
        return _fit_body(motion, body_motion, carry, constraints, options, on_level)
    t_start = time.perf_counter()
    problem = _problem(motion, constraints, options, positions)
    targets, F = problem.targets, motion.num_frames
    tracked = _Tracked(targets, problem.source.points, rotations)
    warp, levels = Warp(), []
    current = motion  # until a level changes it; then (unless in place) one copy, changed level by level
    got, pe, oe = tracked.errors(current) if len(targets.list) else (np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    initial = {"max_error": float(pe.max(initial=0.0)), "mean_error": float(pe.mean()) if len(pe) else 0.0}
    last = len(problem.spacings) - 1
    for k, h in enumerate(problem.spacings):  # docs/algorithm.md §5, level by level
        if not len(targets.list) or problem.met(pe, oe).all():
            break
        t0 = time.perf_counter()
        level, samples = _fit_level(current, problem, pe, oe, h)
        warp.levels.append(level)
        if current is motion and not options.in_place:
            current = motion.replace(translations=motion.translations.copy(), rotations=motion.rotations.copy())
        changed = level.frames_changed(F)
        level.apply(current, in_place=True, frames=changed)  # m_k = m_{k-1} ⊕ w_k
        got, pe, oe = tracked.errors(current)
        levels.append(_level_record(k, h, samples, problem, (pe, oe), changed))
        if not (options.exact_pass and k == last):  # the last level's record waits for the exact pass
            _done(levels[-1], t0, on_level)
    points = None
    if options.exact_pass and len(levels) == len(problem.spacings) and len(levels):
        edits, n_exact, judged = exact_pass(current, problem, pe, oe, tracked.known())
        edits.apply(current, in_place=True)
        got, pe, oe = tracked.errors(current, () if judged is None else (judged,))
        if n_exact:
            warp.levels.append(edits)
            levels[-1].update({"spline_max_error": levels[-1]["max_error"], "exact_pass_frames": n_exact,
                               **_error_fields(pe, oe, problem.height)})
        if judged is not None and len(judged[2]) == F:
            points = judged[1]
        _done(levels[-1], t0, on_level)
    return FitResult(motion=current, levels=levels, constraints=targets.rows(got, pe, oe, problem.tol, problem.ori_tol),
                     body_height=float(problem.height), units=unit_name(_mpu(motion, options)),
                     tolerance=float(problem.tol), warp=warp, initial=initial, seconds=time.perf_counter() - t_start,
                     points=points)


def _mpu(motion, options):
    """The fit's meters per file unit (None: unknown)."""
    return options.meters_per_unit if options.meters_per_unit is not None else motion.meters_per_unit


def _done(record, t0, on_level):
    """A level's record finished: its seconds since ``t0``, then ``on_level``."""
    record["seconds"] = time.perf_counter() - t0
    if on_level is not None:
        on_level(record)


def _fit_level(current, problem, pe, oe, spacing):
    """One level of docs/algorithm.md §5 from m_{k-1} = ``current``: IK at the constrained
    frames not yet met (starting from, and staying near, their current poses), samples
    ``IK pose ⊖ m_{k-1}`` there and zero at the frames already met (pinning the curve),
    one BA (or least-squares) fit of them all with knot ``spacing`` (frames). Returns
    the ``WarpLevel`` w_k (windowed to the constrained frames) and the number of IK
    samples."""
    targets = problem.targets
    todo = np.flatnonzero(~targets.per_frame_all(problem.met(pe, oe)))
    frames = targets.frames[todo]
    sub = current[frames]
    T, R, _ = ik.solve(sub, [targets.by_frame[r] for r in todo], problem.settings,
                       source_rotations=problem.source_rot[todo], hinges=problem.hinges, errors=False)
    samples = np.zeros((len(targets.frames), current.num_joints + 1, 3))
    samples[todo] = sub.replace(translations=T, rotations=R).ominus(sub)
    F = current.num_frames
    if problem.options.method == "ba":
        control = bspline.fit_ba(targets.frames, samples, spacing, F, weights=problem.channels[:, :, None])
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


def _level_record(k, spacing, samples, problem, errors, changed):
    """The report of level k+1 (``FitResult.levels``) but its ``seconds``, filled in
    when the level is done (the last one after the exact pass). errors: (position,
    orientation) errors (N,) after the level; changed: the frames it changed."""
    record = {"level": k + 1, "frames_per_knot": float(spacing), "samples": int(samples),
              "zero_samples": int(len(problem.targets.frames) - samples)}
    record.update(_error_fields(*errors, problem.height))
    record["frames_changed"] = int(len(changed))
    return record


def _measured_frames(num_frames):
    """The frames clip-wide measures (the body height) look at: None (every frame) for
    a clip of up to ``MEASURE_FRAMES``, else that many of its frames evenly spread
    ``(MEASURE_FRAMES,)`` (sorted)."""
    if num_frames <= MEASURE_FRAMES:
        return None
    return np.unique(np.linspace(0, num_frames - 1, MEASURE_FRAMES).astype(int))


def _fit_body(motion, body_motion, carry, constraints, options, on_level):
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
    joint_weights, limits = options.joint_weights, options.limits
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
    res = fit(body_motion, cons, replace(options, joint_weights=joint_weights, limits=limits, in_place=True),
              on_level=on_level)
    res.motion = carry.restore(res.motion, same_frames=True)
    res.points = None  # the body's points, not the full skeleton's
    return res
