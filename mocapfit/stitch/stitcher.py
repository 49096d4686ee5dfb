"""Transitions between clips: ``stitch(clips, …)`` joins two or more clips on the same
skeleton into one motion whose junctions are smooth and whose planted feet stay planted
(docs/algorithm.md §7).

Per junction (clip A into clip B):
1. Transition frames ``(i, j)``: given, or the best pair with ``i`` near the end of A
   and ``j`` near the start of B, found as in Kovar et al.'s motion graphs: joint
   positions over a window starting at ``i`` (resp. ``j``), compared after the best
   ground-plane alignment, plus their velocities (``align.pairwise_alignment``, all
   pairs at once).
2. Alignment: B is moved onto A's path by that window's ground transform (a rotation
   about the vertical and a translation on the floor); where a foot is planted across
   the junction in both clips, the translation is nudged so both plants coincide.
3. The initial motion: A's frames up to ``i``, then ``n`` blend frames (A[i+p] and the
   aligned B[j+p] slerped with a C2 smootherstep weight, so pose and velocity are
   continuous), then B from ``j+n``. This is the ``crossfade`` result.
4. ``warp``: foot plants detected in each source (``contacts``) are carried into the
   output timeline in world space; plants touching a junction become position
   constraints holding one world point (the feet of a plant that spans the junction
   stay put; merge or release is decided per foot, so a rigid foot is never held at
   A's spot by one point and at B's by another), neighbouring plants are pinned where
   they are, and the multilevel warp fitter (``fitter.fit``) corrects the initial
   motion so that every one holds. The B-spline displacement is smooth (C2), so the
   junction stays continuous.

Where each step lives: 1-2 and the per-clip and per-junction records in ``transitions``,
3 here (with ``blend``), the plants of 4 in ``plants``, the report's metrics in ``report``,
the output's rows (segments, transitions with their own measures, contacts, clips) in
``results``.

Frames: output frames are 0-based; a clip's "source" frames are 0-based frames of that
clip at the output frame rate counted from the file's first frame (the file's own
numbering when no resampling happens). Ends are exclusive.
"""

import time
from dataclasses import dataclass, field, replace
from fractions import Fraction

import numpy as np

from mocapfit.body import body_height, body_of, calibration_frames, carriage, point_chains, up_axis_index
from mocapfit.errors import MocapfitError
from mocapfit.fitting import (
    FitOptions, confine, default_coarsest_spacing, default_tolerance, fit, joint_accelerations
)
from mocapfit.fk import points_reusing, world_points_and_rotations
from mocapfit.ground import (
    DOMINANT, contact_mask, drop_short_runs, foot_groups, foot_points, merge_junction_plants, min_plant_frames,
    window_mask
)
from mocapfit.resample import resample, source_frame_time
from mocapfit.retarget import Measure, constraint_rows, retarget, stitch_metrics

from . import baselines, holds
from .flight import ballistic
from .options import BLEND_METHODS, METHODS, StitchOptions
from .reframe import reframe
from .results import ClipRow, OutputSegment, Transition, measured
from .transitions import MIN_WINDOW_FRAMES as _MIN_WINDOW
from .transitions import ClipSegment, choose_junctions

# METHODS (options.py's) is public here too: the tests and benches take it with stitch.
__all__ = ["METHODS", "StitchResult", "prepare", "same_rig", "stitch"]

# --fps is read as a fraction with at most this denominator (1/29.97 s stays exact).
MAX_FPS_DENOMINATOR = 1000000
# A clip whose bones differ from clip 0's by more than this fraction of the leg length is
# another body: it is retargeted onto clip 0's skeleton first.
RETARGET_BONE_DIFFERENCE = 0.02
# Plants' slack around a junction (seconds): how far from a window A's and B's plants
# still meet, and how long a released foot is free around the dominance switch.
PLANT_SLACK_SECONDS = 0.1
# A foot released at a junction (A's spot and B's too far apart to merge) gets the time to
# cross between them from rest to rest at most this acceleration (body heights/s²).
RELEASE_ACCELERATION = 10.0
# The fitter's default IK weight of the root translation in a stitch: the pelvis moves
# ten times more freely than the fitter's own default.
ROOT_TRANSLATION_WEIGHT = 0.1
# A trimmed start that is a whole number of output frames up to rounding stays that.
TRIM_SLACK = Fraction(1, 10**9)


@dataclass
class StitchResult:
    """The stitched motion and its report.

    segments: [``results.OutputSegment``] source stretches copied (aligned) into the
        output; transitions: [``results.Transition``] blend windows, each with its own
        ``measures``; contacts: [``results.ContactRow``]; clips: [``results.ClipRow``];
        constraints: [{"joint", "frame", "target", "achieved", "error"}] (file units; the
        fitter's rows, ``constraints.ConstraintSet.rows``); levels: the
        fitter's per-level report (empty for the blends); metrics: {"output": …,
        "crossfade": …, "inertialize": …, "dead_blend": …, "cut": …} (see
        ``report.stitch_metrics``); changed_frames: [lo, hi), the output frames that may
        differ from the (aligned) sources: the warp's reach and every blend window.
    """

    motion: object
    method: str
    segments: list
    transitions: list
    constraints: list
    levels: list
    metrics: dict
    body_height: float
    units: dict
    contacts: list = field(default_factory=list)  # [results.ContactRow]
    crossfade: object = None  # the crossfade motion on the same cut points
    timings: dict = field(default_factory=dict)
    clips: list = field(default_factory=list)
    changed_frames: tuple = (0, 0)  # [lo, hi): the output frames the warp may change
    tolerance: float = None  # the fitter's constraint tolerance (file units); None without a warp

    def to_dict(self):
        return {
            "method": self.method,
            "frames": int(self.motion.num_frames),
            "frame_time": str(self.motion.frame_time),
            "fps": self.motion.nominal_fps,
            "body_height": self.body_height,
            "units": self.units,
            "clips": [c.to_dict() for c in self.clips],
            "segments": [s.to_dict() for s in self.segments],
            "transitions": [t.to_dict() for t in self.transitions],
            "changed_frames": [int(x) for x in self.changed_frames],
            "contacts": [c.to_dict() for c in self.contacts],
            "constraints": self.constraints,
            "levels": self.levels,
            "metrics": self.metrics,
            "timings": self.timings,
            "tolerance": self.tolerance,
        }


@dataclass(frozen=True)
class _Lengths:
    """The stitch's lengths in output frames and its world: ft (Fraction, s per frame),
    n (blend), gap (plants' slack), window (matching window), search, keep (frames kept
    outside the blends), up (axis index), height (body height, file units)."""

    ft: Fraction
    n: int
    gap: int
    window: int
    search: int
    keep: int
    up: int
    height: float


# -- helpers ------------------------------------------------------------------------

def prepare(motion, trim_start=0, frame_time=None):
    """A clip as stitched: resampled to ``frame_time`` (Fraction; None keeps it), then
    its first ``trim_start`` file frames dropped (at the new rate: ceil(trim·src/dst)),
    then any calibration frames still leading it (``body.calibration_frames``).
    Returns (clip, first) where ``first`` is the clip's frame 0 in the file's frame
    numbering at the clip's rate."""
    clip, first, _, _ = _prepared(motion, trim_start, frame_time)
    return clip, first


def _prepared(motion, trim_start, frame_time, rotations=None):
    """``prepare``'s (clip, first), the clip's world positions with End Sites
    ``(F, J+E, 3)`` (file units), computed once for the calibration test and kept, and
    its world rotations ``(F, J, 4)`` of the joints ``rotations`` from the same pass
    (NaN at the others; None without them)."""
    src = source_frame_time(motion)
    if frame_time is not None and Fraction(frame_time) != src:
        m = resample(motion, frame_time=frame_time)
        first = int(np.ceil(trim_start * src / Fraction(frame_time) - TRIM_SLACK))
    else:
        m = motion
        first = int(trim_start)
    if first >= m.num_frames - 1:
        raise MocapfitError(f"trimming {trim_start} frames leaves fewer than 2 of {motion.num_frames}")
    # A calibration pose left at the start (a T-pose frame the trim did not remove) is
    # dropped too: its jump into the motion would be the clip's peak acceleration.
    pos, rot = _world(m[first:], rotations)
    calib = calibration_frames(m[first:], pos)
    return m[first + calib:], first + calib, pos[calib:], None if rot is None else rot[calib:]


def _world(motion, rotations):
    """``motion``'s world positions with End Sites (F, J+E, 3), and its world rotations
    (F, J, 4) of the joints ``rotations`` (sorted, closed under parents; NaN at the
    others) from the same pass, or None without them."""
    if rotations is not None:
        return world_points_and_rotations(motion.skeleton, motion.translations, motion.rotations,
                                          rotation_joints=rotations)
    return motion.world_positions(include_end_sites=True), None


# -- the stitch ---------------------------------------------------------------------

def stitch(clips, options=None, **overrides):
    """Join ``clips`` (two or more Motions on the same joint hierarchy) in order, as
    ``options`` say (a :class:`~mocapfit.stitch.options.StitchOptions`, default its
    defaults; keyword arguments override its fields: ``stitch(clips, fps=30)``).

    Clips whose pelvis is not the root (a static root bone at the origin, a root bone
    carrying root motion) are stitched on their bodies (``body.carriage``): alignment,
    plants and metrics use the travelling pelvis, and the output carries the helpers the
    way clip 0 does. Returns a StitchResult.
    """
    res, positions, accelerations = _stitched(clips, StitchOptions.of(options, **overrides))
    return _measure_transitions(res, positions, accelerations)


def _stitched(clips, opts):
    """``stitch`` without its transitions' measures, which ``stitch`` takes once, on the
    output as returned. Returns (the StitchResult, the output's world positions
    (F, P, 3) with its joints first (file units), and None or (the frame time in seconds
    and the output's joint accelerations (F-2, J) at it, file units/s²) as its metrics
    computed them)."""
    t_start = time.perf_counter()
    clips = _checked(clips)
    carried = [carriage(c, opts.up) for c in clips]
    if not carried[0][1].identity:
        return _stitch_bodies(carried, opts)
    job = _initial(clips, opts)
    timings = {"prepare_seconds": time.perf_counter() - t_start}
    t0 = time.perf_counter()
    motion, reach, levels, crows, known, fitter_units, tolerance_used = _edited(job, opts)
    if opts.method == "warp":
        timings["fit_seconds"] = time.perf_counter() - t0
        if fitter_units:
            job.units["fitter"] = fitter_units
    windows = [jn.window for jn in job.junctions]
    reach = _changed_span(reach, windows)
    m0, segs, ft = job.m0, job.segs, job.lengths.ft
    blends = {name: motion if name == opts.method else baselines.blended(m0, [s.aligned for s in segs],
                                                                         job.junctions, name, ft)
              for name in (BLEND_METHODS if opts.compare else ())}
    cut = _cut_motion(segs, job.junctions) if opts.compare else None
    # Every motion measured is m0 but where it differs (the warp's reach, the windows,
    # flights): m0's positions, the fit's, and forward kinematics of the other frames.
    measure = Measure(job.feet, windows, job.source_peak, job.lengths.height, ft, changed=reach,
                      meters_per_unit=job.meters_per_unit)
    known = known + [(m0, job.pos0)]
    # The output's world positions and joint accelerations once: its metrics and its
    # transitions' own measures.
    positions = points_reusing(motion, *known)
    acc = joint_accelerations(positions[:, :motion.num_joints], ft)
    metrics = stitch_metrics(motion, blends, cut, job.mask, measure, job.cons,
                             known=[(motion, positions)] + known, accelerations=acc)
    timings["total_seconds"] = time.perf_counter() - t_start
    base = clips[0]
    if opts.fps is None and source_frame_time(base) != base.frame_time:
        # Computed on the exact nominal rate (1/120 s); written with the first clip's own
        # frame time (".0083333"), as its file said it.
        motion = motion.replace(frame_time=base.frame_time)
    res = StitchResult(motion=motion, method=opts.method, segments=job.segments, transitions=job.transitions,
                       constraints=crows, levels=levels, metrics=metrics, body_height=job.lengths.height,
                       units=job.units, contacts=job.contacts, crossfade=m0, timings=timings,
                       clips=[ClipRow.of(k, seg) for k, seg in enumerate(segs)], changed_frames=reach,
                       tolerance=tolerance_used)
    return res, positions, (ft, acc)


def _measure_transitions(res, positions, accelerations=None):
    """``res`` (a StitchResult) with each transition's ``measures`` over its part of the
    output (``results.measured``); positions (F, P, 3): the output's world positions (file
    units, joints first); accelerations: None, or (frame time, the output's joint
    accelerations (F-2, J) at it). The measures use the output's frame time as written:
    the accelerations given when they are at it, else their own."""
    tol = res.tolerance
    if tol is None:
        # A blend, which aims at no target, is judged by the tolerance a warp would use.
        tol = default_tolerance(res.motion, res.body_height, res.units.get("meters_per_unit"))
    ft = res.motion.frame_time
    if accelerations is not None and float(accelerations[0]) == float(ft):
        acc = accelerations[1]  # joint_accelerations reads float(frame_time): the same bits
    else:
        # The metrics' exact rate (1/120 s) against the file's ".0083333" s as written.
        acc = joint_accelerations(positions[:, :res.motion.num_joints], ft)
    res.transitions = measured(res, acc, tol)
    return res


@dataclass
class _Job:
    """A stitch up to its edit: the prepared segments (``segs``), lengths, plant points
    (``feet``), junctions, the initial motion ``m0`` with its world positions ``pos0``
    (F, P, 3) and, for the warp, world rotations ``rot0`` (F, J, 4) of the feet chains
    (NaN at the other joints; else None), the output
    plant ``mask`` (F, K), the report's segments and transitions,
    the constraints (``cons``) and contact rows, the coarsest knot ``spacing`` (frames),
    the units, the sources' peak joint acceleration (file units/s²)."""

    segs: list
    lengths: _Lengths
    feet: list
    junctions: list
    m0: object
    pos0: np.ndarray
    rot0: np.ndarray
    mask: np.ndarray
    segments: list
    transitions: list
    cons: list
    contacts: list
    spacing: int
    meters_per_unit: float | None
    units: dict
    source_peak: float


def _initial(clips, opts):
    """The stitch's work before the edit: the clips prepared at the output rate, their
    plants, the junctions chosen, the initial motion (the aligned crossfade) and the
    constraints of the plants at the junctions. Returns a :class:`_Job`."""
    base = clips[0]
    trim = opts.trim_start
    trims = list(trim) if isinstance(trim, (list, tuple)) else [int(trim)] * len(clips)
    if len(trims) != len(clips):
        raise MocapfitError(f"trim_start has {len(trims)} entries for {len(clips)} clips")
    ft = source_frame_time(base) if opts.fps is None else 1 / Fraction(opts.fps).limit_denominator(MAX_FPS_DENOMINATOR)
    feet = foot_points(base.skeleton)
    # The warp's constraints are on the feet: their chains' world rotations, for its fit.
    chains = point_chains(base.skeleton, feet) if opts.method == "warp" else None
    segs = _prepare_segments(clips, trims, ft, opts.contact_thresholds, chains)
    # Each clip's world positions once (``_prepare_segments``): its lengths (the
    # first's), plants and source peak.
    lengths = _lengths(segs[0].motion, ft, opts.up, opts.blend_seconds, opts.search_seconds, opts.min_keep_seconds,
                       segs[0].positions)
    meters_per_unit = base.meters_per_unit if opts.meters_per_unit is None else opts.meters_per_unit
    at = [None] * (len(clips) - 1) if opts.at is None else list(opts.at)
    if len(at) != len(clips) - 1:
        raise MocapfitError(f"--at needs one A:B pair per junction ({len(clips) - 1}), got {len(at)}")
    th = dict(opts.contact_thresholds or {})
    for seg in segs:
        # The skeleton's height, not the clip's measured one: plants must not depend on
        # where a clip is cut (contacts.contact_mask).
        seg.mask, _, _ = contact_mask(seg.motion, feet, lengths.up, positions=seg.positions, **th)
    junctions = choose_junctions(segs, at, feet, lengths, opts.poor_match)
    # The initial motion's world positions (and, for the warp, rotations) once: the
    # fitter's source, every motion the report measures but where it differs from m0.
    m0, (pos0, rot0), mask, src_feet, segments, transitions = _assemble(segs, junctions, feet, lengths, base,
                                                                        meters_per_unit, chains)
    release = _release_frames(lengths.height, ft)
    mask = _output_mask(mask, src_feet, junctions, feet, base.skeleton,
                        (lengths.gap, opts.merge_fraction * lengths.height, min_plant_frames(ft, **th)), release)
    # Constraints: plants at the junctions held at one point, neighbours pinned.
    spacing = opts.coarsest_frames_per_knot or _default_spacing(m0)
    pin = int(round(opts.pin_seconds / float(ft))) if opts.pin_seconds is not None else int(round(spacing / 2))
    cons, contacts = holds.junction_constraints(m0, mask, feet, junctions,
                                                 [(segs[k], segs[k + 1]) for k in range(len(junctions))],
                                                 pin, lengths.up, release)
    units = {"meters_per_unit": meters_per_unit,
             "assumed": "given" if meters_per_unit is not None else "unknown"}
    J = base.skeleton.num_joints
    source_peak = max(float(joint_accelerations(s.aligned_positions[:, :J], ft).max()) for s in segs)
    return _Job(segs, lengths, feet, junctions, m0, pos0, rot0, mask, segments, transitions, cons, contacts, spacing,
                meters_per_unit, units, source_peak)


def _edited(job, opts):
    """The edit of the initial motion: the warp (the fit to the constraints, confined,
    then flights made ballistic) or a blend on the same cut. Returns (motion, reach
    (lo, hi) frames it changed, the fitter's levels, constraint rows, motions with their
    known positions [(motion, (F, P, 3))], the fitter's units note or None, the fitter's
    tolerance or None)."""
    m0, segs, ft = job.m0, job.segs, job.lengths.ft
    if opts.method != "warp":
        motion = baselines.blended(m0, [s.aligned for s in segs], job.junctions, opts.method, ft)
        return motion, (0, 0), [], constraint_rows(motion, job.cons), [], None, None
    weights = {"root_translation": ROOT_TRANSLATION_WEIGHT} if opts.joint_weights is None else opts.joint_weights
    motion, reach, levels, crows, fitter_units, tolerance_used, known = _warp(
        (m0, job.pos0, job.rot0), job.cons, job.spacing, opts.ramp_frames, max_levels=opts.max_levels,
        tolerance=opts.tolerance, coarsest_frames_per_knot=job.spacing, meters_per_unit=job.meters_per_unit,
        joint_weights=weights, **(opts.fit_options or {}))
    sides = [(segs[k], segs[k + 1]) for k in range(len(job.junctions))]
    motion, flown = ballistic(motion, job.mask, job.junctions, sides, job.lengths.up, [c.frame for c in job.cons])
    if flown != (0, 0):
        reach = (min(reach[0], flown[0]), max(reach[1], flown[1])) if reach != (0, 0) else flown
    return motion, reach, levels, crows, known, fitter_units, tolerance_used


def _output_mask(mask, src_feet, junctions, feet, skeleton, lengths, release):
    """The output plant mask ``(F, K)`` bool from the sources' (``_assemble``): A's and
    B's plants of each foot merged or released at every junction, then the slivers that
    composing them can leave (a few frames before a release or after the dominance
    switch) dropped, as the detector drops plants shorter than ``min_len`` frames.
    src_feet (F, K, 3): the shown source's foot positions (file units); lengths: (gap
    frames, merge_distance file units, min_len frames); release: ``_release_frames``, how
    long a released foot is free to cross from A's spot to B's."""
    gap, merge_distance, min_len = lengths
    windows = [jn.window for jn in junctions]
    mask = merge_junction_plants(mask, src_feet, windows, [jn.beta for jn in junctions], gap,
                                        merge_distance, foot_groups(feet, skeleton), release)
    return drop_short_runs(mask, windows, min_len, gap)


def _release_frames(height, ft):
    """The frames a foot needs to move a distance ``d`` (file units) from rest to rest at
    most ``RELEASE_ACCELERATION`` body heights/s² (a quintic's peak acceleration is
    5.77 d / T²), as a function of d; height: file units; ft: seconds per frame."""
    return lambda d: int(round(np.sqrt(5.77 * d / (RELEASE_ACCELERATION * height)) / float(ft)))


def _warp(initial, cons, spacing, ramp_frames, **fit_args):
    """The warp: ``fitter.fit`` of the initial motion to the constraints (``fit_args``),
    confined to the constrained stretch with a ramp of ``ramp_frames`` (default half the
    coarsest knot ``spacing``, frames). initial: (m0, its world positions with End Sites
    (F, J+E, 3), its world rotations (F, J, 4)). Returns (motion, changed frames [lo, hi), the fitter's levels, the
    constraint rows, the fitter's units, its tolerance in file units, and [(the fitted
    motion, its positions)] when the fit has them all, else [])."""
    m0, pos0, rot0 = initial
    on_level = fit_args.pop("on_level", None)  # the stitch's fit_options may carry the progress callback
    res = fit(m0, cons, FitOptions(**fit_args), on_level=on_level, positions=pos0, rotations=rot0)
    motion, reach = confine(m0, res.motion, [c.frame for c in cons],
                            int(round(spacing / 2)) if ramp_frames is None else int(ramp_frames))
    rep = res.to_dict()
    crows = rep.get("constraints") or constraint_rows(motion, cons)
    known = [] if res.points is None else [(res.motion, res.points)]
    return motion, reach, rep.get("levels", []), crows, rep.get("units"), res.tolerance, known


def _checked(clips):
    """``clips`` as a list, refused unless they are two or more on one joint hierarchy
    with legs (the method is the options record's to check)."""
    clips = list(clips)
    if len(clips) < 2:
        raise MocapfitError("stitch needs at least two clips")
    for k, c in enumerate(clips[1:], 1):
        if not same_rig(clips[0].skeleton, c.skeleton):
            raise MocapfitError(f"clip {k} has a different joint hierarchy from clip 0: stitch needs one skeleton")
    body_of(clips[0].skeleton).require(("pelvis", "hip", "knee", "ankle"), "stitch")
    return clips


def same_rig(a, b):
    """True when two skeletons are one rig for the stitch: the same joint names and
    parents, or the same parents and End Sites with every body role (pelvis, legs, arms,
    spine, head) on the same joints, the other names spelled otherwise (CMU files of two
    subjects name the finger joints 'LeftHandIndex1' or 'LFingers'). The output takes
    clip 0's names."""
    if a.same_hierarchy(b):
        return True
    if not (np.array_equal(a.parents, b.parents) and np.array_equal(a.end_site_parents, b.end_site_parents)):
        return False
    ra, rb = body_of(a), body_of(b)
    return bool(ra.roles) and ra.roles == rb.roles and ra.chains == rb.chains


def _stitch_bodies(carried, options):
    """``_stitched`` of clips whose pelvis is not the root: the bodies (``carriage``'s
    pairs (body motion, Carriage) per clip) stitched, then the output carrying the
    helpers the way clip 0 does. ``options``: the StitchOptions. Returns as
    ``_stitched`` does: the positions are the output's joints' (F, J, 3), and no
    accelerations (the bodies' are not the output's)."""
    res, _, _ = _stitched([b for b, _ in carried], options)
    carry = carried[0][1]
    res.motion = carry.restore(res.motion)
    res.crossfade = carry.restore(res.crossfade)
    res.contacts = [replace(c, point=carry.full_point(c.point)) for c in res.contacts]
    # The transitions are measured (once, by ``stitch``) over the output as returned,
    # helpers included: its joints' positions.
    return res, res.motion.world_positions(), None


def _prepare_segments(clips, trims, ft, contact_thresholds, rotations=None):
    """A ClipSegment per clip: ``prepare``d at frame time ``ft`` (Fraction, s) with its trim;
    a clip of another body on the same hierarchy carried onto clip 0's skeleton first
    (clip 0's motion as the target: its up axis and root carriage), so that its feet and
    path fit clip 0's bones. With ``rotations`` (joints) each segment keeps their world
    rotations too (the warp's fit reads the feet's)."""
    base = clips[0]
    segs = []
    for c, tr in zip(clips, trims):
        m, first, pos, rot = _prepared(c, tr, ft, rotations)
        m = m.replace(frame_time=ft)
        differ = _bone_difference(base.skeleton, c.skeleton)
        retargeted, reframed = None, False
        if differ > RETARGET_BONE_DIFFERENCE:
            # The same bones in other joint frames (a twisted spine, flipped arm axes):
            # the clip re-expressed in clip 0's frames, world pose unchanged, so the
            # blend mixes rotations of one convention; other bones are retargeted.
            m2, residual = reframe(m, base.skeleton)
            if residual <= RETARGET_BONE_DIFFERENCE * _leg_length(base.skeleton):
                m, differ, reframed, pos = m2, 0.0, True, None
        if differ > RETARGET_BONE_DIFFERENCE:
            m = retarget(m, segs[0].motion, contact_thresholds=contact_thresholds).motion
            m = m.replace(frame_time=ft, meters_per_unit=c.meters_per_unit, up_axis=c.up_axis)
            retargeted, pos = differ, None
        segs.append(ClipSegment(m, first, source_frame_time(c), retargeted, reframed=reframed))
        segs[-1].positions, segs[-1].rotations = _world(m, rotations) if pos is None else (pos, rot)
    return segs


def _lengths(first, ft, up, blend_seconds, search_seconds, min_keep_seconds, pos0):
    """The stitch's _Lengths at ``ft`` (Fraction, s per frame); ``first``: the first
    prepared clip, which gives the up axis (unless ``up`` is given) and the body height;
    pos0 (F, P, 3): its world positions with End Sites (file units)."""
    up = up_axis_index(first, pos0) if up is None else int(up)
    n, gap, window = _window_frames(blend_seconds, ft)
    return _Lengths(ft=ft, n=n, gap=gap, window=window,
                    search=max(int(round(search_seconds / float(ft))), 1),
                    keep=max(int(round(min_keep_seconds / float(ft))), 1),
                    up=up, height=body_height(first, pos0, up))


def _window_frames(blend_seconds, ft):
    """(blend frames, plants' slack frames, matching window frames) at ``ft`` s/frame."""
    n = int(round(float(blend_seconds) / float(ft)))
    gap = max(1, int(round(PLANT_SLACK_SECONDS / float(ft))))
    return n, gap, max(n, gap, _MIN_WINDOW)


def match_window_frames(blend_seconds, frame_time):
    """The frames of the window a junction's poses are matched over (and that B must
    have beyond its transition frame), for a blend of ``blend_seconds`` at
    ``frame_time`` seconds per frame: the longest of the blend, the plants' slack and
    ``transitions.MIN_WINDOW_FRAMES``."""
    return _window_frames(blend_seconds, frame_time)[2]


def _assemble(segs, junctions, feet, lengths, base, meters_per_unit, rotations=None):
    """The initial motion (the crossfade): each aligned segment's stretch, then the blend
    window of each junction (sets ``Junction.window``). rotations: None, or the joints
    whose world rotations the segments carry (``rotations``, NaN at the others) and the
    windows get.

    Returns (m0, (its world positions with End Sites (F, P, 3), its world rotations
    (F, J, 4) or None), mask (F, K) bool, src_feet (F, K, 3), segments, transitions): the
    world positions and rotations are the aligned segments' (moved rigidly by their
    transforms) but in the blend windows, where forward kinematics computes them; the
    sources' plant mask on the output timeline (inside a window ``window_mask``), the
    shown source's foot positions (A's or B's, aligned, the dominant one inside a
    window; file units) and the report rows."""
    J = base.skeleton.num_joints
    trans, rots, masks, src, hints = [], [], [], [], []
    points, world_q = [], []  # per stretch: the aligned segment's rows, or a window's (n,)
    segments, transitions = [], []
    use_hint = all(s.motion.euler_hint is not None for s in segs)
    out, s = 0, 0
    for k, seg in enumerate(segs):
        m = seg.aligned
        e = junctions[k].a if k < len(junctions) else m.num_frames
        segments.append(OutputSegment(clip=k, src_start=int(s + seg.first), src_end=int(e + seg.first),
                                      out_start=int(out), out_end=int(out + e - s)))
        trans.append(m.translations[s:e])
        rots.append(m.rotations[s:e])
        masks.append(seg.mask[s:e])
        src.append(seg.aligned_positions[s:e][:, feet])
        points.append(seg.aligned_positions[s:e])
        world_q.append(None if seg.rotations is None else seg.transform.apply_rotations(seg.rotations[s:e]))
        if use_hint:
            h = m.euler_hint[s:e].copy()
            if seg.transform.theta != 0.0:
                h[:, 0] = np.nan  # the root's angles changed with the alignment
            hints.append(h)
        out += e - s
        if k == len(junctions):
            break
        jn, nxt = junctions[k], segs[k + 1]
        i, j, n, beta = jn.a, jn.b, jn.frames, jn.beta
        # The window by the aligned crossfade, the baselines' own window function.
        t_b, r_b = baselines.crossfade_window(m, i, nxt.aligned, j, beta, lengths.ft)
        trans.append(t_b)
        rots.append(r_b)
        window_points, window_q = _world(seg.aligned.replace(translations=t_b, rotations=r_b, euler_hint=None),
                                         rotations)
        points.append(window_points)
        world_q.append(window_q)
        bdom = (beta >= DOMINANT)[:, None]
        masks.append(window_mask(seg.mask[i:i + n], nxt.mask[j:j + n], bdom))
        src.append(np.where(bdom[..., None], nxt.aligned_positions[j:j + n][:, feet],
                            seg.aligned_positions[i:i + n][:, feet]))
        if use_hint:
            hints.append(np.full((n, J, 3), np.nan))
        transitions.append(Transition.of(k, jn, segs, lengths.height, out))
        jn.window = (out, out + n)
        out += n
        s = j + n
    m0 = base.replace(
        skeleton=base.skeleton, translations=np.concatenate(trans), rotations=np.concatenate(rots),
        frame_time=lengths.ft, euler_hint=np.concatenate(hints) if use_hint else None,
        meters_per_unit=meters_per_unit, up_axis=base.up_axis)
    world = (np.concatenate(points), None if any(q is None for q in world_q) else np.concatenate(world_q))
    return m0, world, np.concatenate(masks), np.concatenate(src), segments, transitions


def _leg_length(skeleton):
    """The skeleton's leg length (file units; the sum of its bones without legs, else 1):
    the scale bone differences are judged by."""
    return body_of(skeleton).leg_length() or float(np.linalg.norm(skeleton.offsets, axis=1).sum()) or 1.0


def _bone_difference(a, b):
    """The largest difference between two same-hierarchy skeletons' bone offsets, as a
    fraction of ``a``'s leg length (0 for the same bones)."""
    d = np.linalg.norm(a.offsets[1:] - b.offsets[1:], axis=1)
    return float(d.max(initial=0.0) / _leg_length(a))


def _default_spacing(motion):
    """The fitter's default coarsest knot spacing (frames) for ``motion``."""
    return default_coarsest_spacing(motion.num_frames, motion.fps)



def _changed_span(reach, windows):
    """[lo, hi): the output frames that may differ from the aligned sources, the warp's
    ``reach`` [lo, hi) and every blend window (out_start, out_end) together."""
    spans = [tuple(reach)] * (reach[1] > reach[0]) + [w for w in windows if w[1] > w[0]]
    if not spans:
        return (0, 0)
    return (min(a for a, _ in spans), max(b for _, b in spans))


def _cut_motion(segs, junctions):
    """The naive cut on the same frames: A up to (not including) its first blend frame,
    then aligned B from its first blend frame, no blend (``segs``: the aligned
    Segments). Returns (motion, joins, mask): joins are the cut motion's first frame of
    each next clip (its timeline is shorter than the blended one by the blend frames),
    mask (F_cut, K) bool the sources' plant masks on those frames."""
    parts, masks, joins = [], [], []
    s, out = 0, 0
    for k, seg in enumerate(segs):
        m = seg.aligned
        e = junctions[k].a if k < len(junctions) else m.num_frames
        parts.append(m[s:e])
        masks.append(seg.mask[s:e])
        out += e - s
        if k < len(junctions):
            joins.append(out)
            s = junctions[k].b
    t = np.concatenate([p.translations for p in parts])
    r = np.concatenate([p.rotations for p in parts])
    return segs[0].aligned.replace(translations=t, rotations=r, euler_hint=None), joins, np.concatenate(masks)
