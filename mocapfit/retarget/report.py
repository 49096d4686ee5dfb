"""Measurements and reports of stitched and retargeted motions (the measures themselves
are in ``metrics``: accelerations, foot sliding).

Stitch: ``motion_metrics`` (sliding, peak acceleration over the changed frames, constraint
error), ``stitch_metrics`` (the output beside the blends of ``baselines`` and the naive
cut) and
``constraint_rows``. Retarget: ``retarget_report`` with its bone-direction, sliding, floor
and stride figures. Every constraint error is ``constraints.ConstraintSet.errors``. Positions and
errors are in file units, frames 0-based with exclusive ends.
"""

from dataclasses import dataclass, replace

import numpy as np

from mocapfit import quat
from mocapfit.body import body_height, point_name
from mocapfit.fitting import ConstraintSet, foot_sliding, joint_accelerations, joint_accelerations_at
from mocapfit.fk import points_reusing
from mocapfit.ground import FLOOR_TOLERANCE, foot_points
from mocapfit.motion import Motion

from .transfer import bone_pairs, point_map, rest_pose, transfer_rotations, unit_vectors

# Frames either side of a transition whose accelerations count as the transition's
# (seconds; at least two frames).
TRANSITION_MARGIN_SECONDS = 0.1
# Bones whose rest poses already differ by more than this (degrees) are "built
# differently": measured as the change from that angle.
BUILT_DIFFERENTLY_DEG = 1.0
# A source joint rotating less than this (degrees) over the clip does not move a bone.
STILL_JOINT_DEG = 1e-6


# -- constraints ---------------------------------------------------------------------

def constraint_rows(motion, constraints):
    """The report rows {"joint", "frame", "target", "achieved", "error"} (and the
    orientation fields of constraints with one) of ``constraints`` on ``motion``, as the
    fitter reports them (file units; ``constraints.ConstraintSet.rows``)."""
    if not constraints:
        return []
    targets = ConstraintSet(constraints, motion)
    return targets.rows(*targets.errors(motion))


# -- stitch --------------------------------------------------------------------------

def transition_margin(frame_time):
    """The frames either side of a transition whose accelerations count as the
    transition's: ``TRANSITION_MARGIN_SECONDS`` at ``frame_time`` seconds per frame, at
    least two."""
    return max(2, int(round(TRANSITION_MARGIN_SECONDS / float(frame_time))))


def widened_windows(F, windows, margin):
    """(F,) bool: the frames of the blend ``windows`` [(out_start, out_end)], each widened
    by ``margin`` frames either side; a cut (out_end == out_start) counts as its frame
    out_start, so that both frames around it are inside."""
    win = np.zeros(F, dtype=bool)
    for s, e in windows:
        win[max(0, s - margin):min(F, max(e, s + 1) + margin)] = True
    return win


def peak_over(accelerations, frames):
    """The peak joint acceleration over the frames of ``frames (F,)`` bool that have a
    central difference (1 .. F-2): accelerations (F-2, J), ``joint_accelerations``' (row
    r is frame r+1; file units/s²). 0.0 over none."""
    rows = np.flatnonzero(frames) - 1
    rows = rows[(rows >= 0) & (rows < len(accelerations))]
    return float(accelerations[rows].max()) if len(rows) else 0.0


def _peak_at(positions, frame_time, frames):
    """``peak_over`` of ``joint_accelerations(positions (F, J, 3), frame_time)`` at the
    output ``frames`` (ints), computed there alone: each frame's central difference, the
    same arithmetic (and bits) as over the whole clip."""
    f = frames[(frames >= 1) & (frames <= len(positions) - 2)]
    if not len(f):
        return 0.0
    return float(joint_accelerations_at(positions, f, frame_time).max())


def _measured_frames(F, windows, margin, changed):
    """(win, blend): (F,) bool masks of the frames whose accelerations are measured (each
    window widened by ``margin`` frames, and ``changed`` [lo, hi) with one frame either
    side) and of the blend windows' own frames (a cut: the two frames around it)."""
    win = widened_windows(F, windows, margin)
    blend = np.zeros(F, dtype=bool)
    for s, e in windows:
        blend[max(0, s - 1 if e == s else s):min(F, e if e > s else s + 1)] = True
    if changed is not None and changed[1] > changed[0]:
        # A frame's acceleration depends on its neighbours: one frame either side too.
        win[max(0, changed[0] - 1):min(F, changed[1] + 1)] = True
    return win, blend


def _changed_frames(blend, changed):
    """The frame indices of the blend windows' mask ``blend (F,)`` bool and of
    ``changed`` [lo, hi) (None: none) together."""
    touched = blend.copy()
    if changed is not None:
        touched[max(0, changed[0]):max(0, changed[1])] = True
    return np.flatnonzero(touched)


@dataclass(frozen=True)
class Measure:
    """What every motion of one stitch is measured against.

    feet (K,): the plant points; windows: [(out_start, out_end)] transitions (a cut: the
    two frames around it); source_peak: the largest peak joint acceleration of the
    (prepared) source clips (file units/s²); height: body height (file units);
    frame_time: seconds; changed: None, or [lo, hi) output frames that may differ from
    the sources (``StitchResult.changed_frames``); meters_per_unit: None, or metres per
    file unit, with which ``stitch_metrics`` adds each max constraint error in mm. The
    accelerations count within ``transition_margin`` frames of each window."""

    feet: list
    windows: list
    source_peak: float
    height: float
    frame_time: object
    changed: tuple | None = None
    meters_per_unit: float | None = None


def motion_metrics(motion, mask, measure, constraints=None, positions=None, accelerations=None):
    """Quality of a stitched motion.

    mask: (F, K) bool output-timeline plant mask of the points ``measure.feet (K,)``;
    measure: a :class:`Measure`; positions: ``motion.world_positions(include_end_sites=
    True)`` when the caller has it; accelerations (F-2, J): its joints'
    ``joint_accelerations`` at ``measure.frame_time`` when the caller has them. Returns
    sliding in % of body height per second over all plant steps, over the blend
    windows' frames (a cut: the two frames around it) and over every changed frame (the
    windows and all of ``changed``), the peak joint acceleration over every frame that
    differs from the sources -- the windows widened by ``transition_margin`` frames and
    all of ``changed`` -- relative to ``source_peak``, and the max constraint error
    (file units and % of body height).
    """
    foot_cols, windows, source_peak = measure.feet, measure.windows, measure.source_peak
    height, frame_time, changed = measure.height, measure.frame_time, measure.changed
    F = motion.num_frames
    margin = transition_margin(frame_time)
    pos = motion.world_positions(include_end_sites=True) if positions is None else positions
    win, blend = _measured_frames(F, windows, margin, changed)
    frames = np.flatnonzero(win)
    peak = peak_over(accelerations, win) if accelerations is not None else \
        _peak_at(pos[:, :motion.num_joints], frame_time, frames)
    fpos = pos[:, foot_cols]
    out = {
        "foot_sliding_pct_height_per_s": foot_sliding(fpos, mask, frame_time, height),
        "foot_sliding_transition_pct_height_per_s": foot_sliding(fpos, mask, frame_time, height,
                                                                 np.flatnonzero(blend)),
        "foot_sliding_changed_pct_height_per_s": foot_sliding(fpos, mask, frame_time, height,
                                                              _changed_frames(blend, changed)),
        "peak_acceleration_transition": peak,
        "peak_acceleration_sources": float(source_peak),
        "acceleration_ratio": float(peak / source_peak) if source_peak > 0 else float("inf"),
        "transition_frames_measured": [int(frames.min()), int(frames.max()) + 1] if len(frames) else [],
    }
    if constraints:
        targets = ConstraintSet(constraints, motion)
        err = targets.position_errors(pos[targets.frames])[1]
        out["max_constraint_error"] = float(err.max())
        out["max_constraint_error_pct_height"] = float(100.0 * err.max() / height)
        out["mean_constraint_error"] = float(err.mean())
    return out


def stitch_metrics(motion, blends, cut, mask, measure, constraints, known=(), accelerations=None):
    """The stitch report's metrics: {"output": …, "crossfade": …, "inertialize": …,
    "dead_blend": …, "cut": …} (``motion_metrics`` each), all over the same frames.

    motion: the output; blends: {method name: Motion} of ``baselines.METHODS`` on the
    same cut (reported under the name with "-" as "_"; empty: no comparison); cut: None,
    or the naive cut on the same frames as (motion, its first frame of each next clip,
    its sources' plant mask (F_cut, K) bool); mask (F, K) bool: the output plant mask of
    ``measure.feet (K,)``; measure: a :class:`Measure` (every blend is measured over the
    output's changed frames, so they compare; with ``meters_per_unit`` each max
    constraint error in mm too); constraints: the plant constraints. known: pairs (a
    Motion on the output's frames, its world positions with End Sites), such as the
    initial motion's: each motion's positions are then theirs where its pose is the same,
    forward kinematics only of the other frames (``fk.points_reusing``). accelerations
    (F-2, J): the output's joint accelerations at ``measure.frame_time`` when the caller
    has them (the blend that is the output, the method that ran, uses them too)."""
    def positions(m):
        return points_reusing(m, *known) if known else None

    out_pos = positions(motion)
    if out_pos is None:
        out_pos = motion.world_positions(include_end_sites=True)
    if accelerations is None:
        accelerations = joint_accelerations(out_pos[:, :motion.num_joints], measure.frame_time)
    metrics = {"output": motion_metrics(motion, mask, measure, constraints, out_pos, accelerations)}
    for name, m in blends.items():
        if m is motion:  # the method that ran: the output, measured once
            metrics[name.replace("-", "_")] = dict(metrics["output"])
        else:
            metrics[name.replace("-", "_")] = motion_metrics(m, mask, measure, constraints, positions=positions(m))
    if cut is not None:
        cut_motion, cut_joins, cut_mask = cut
        at_cut = replace(measure, windows=[(f, f) for f in cut_joins], changed=None)
        metrics["cut"] = motion_metrics(cut_motion, cut_mask, at_cut, positions=positions(cut_motion))
        metrics["cut"]["note"] = ("the naive cut: the aligned clips joined at the same frames with no blend "
                                  "(A up to the blend start, then B from its first blended frame), with the "
                                  "sources' own plants")
        metrics["cut"]["cut_frames"] = [int(f) for f in cut_joins]
    if measure.meters_per_unit:
        for v in metrics.values():
            if "max_constraint_error" in v:
                v["max_constraint_error_mm"] = 1000.0 * v["max_constraint_error"] * measure.meters_per_unit
    return metrics


# -- retarget ------------------------------------------------------------------------

def bone_direction_errors(source, target, jmap, source_rest=None, target_rest=None, positions=(None, None)):
    """Angle in degrees ``(F, B)`` between each mapped target bone's world direction and
    its source bone's (``source``, ``target``: Motions of the same F frames), and the bone
    list ``[(t, t_end, s, s_end)]`` (``transfer.bone_pairs``). positions: (source's,
    target's) world positions with End Sites, (F, Ps, 3) and (F, Pt, 3), when the caller
    has them (either None: computed)."""
    pairs = bone_pairs(jmap, source_rest, target_rest)
    ps, pt = _or_fk(source, positions[0]), _or_fk(target, positions[1])
    t, te, s, se = (np.array(x) for x in zip(*pairs))
    a = unit_vectors(pt[:, te] - pt[:, t])
    b = unit_vectors(ps[:, se] - ps[:, s])
    ang = np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))
    return ang, pairs


def _or_fk(motion, positions):
    """``positions``, or when None ``motion``'s world positions with End Sites (F, P, 3)."""
    return motion.world_positions(include_end_sites=True) if positions is None else positions


def _rest_angles(source, jmap, source_rest, target_rest, align_bones):
    """``bone_direction_errors`` (1, B) with the source standing in its rest pose."""
    rest_motion = Motion(jmap.source, np.broadcast_to(jmap.source.offsets, (1, jmap.source.num_joints, 3)),
                         source_rest.local[None], source.frame_time)
    rest_t = Motion(jmap.target, jmap.target.offsets[None],
                    transfer_rotations(rest_motion, jmap, source_rest, target_rest, align_bones),
                    source.frame_time)
    return bone_direction_errors(rest_motion, rest_t, jmap, source_rest, target_rest)[0]


def _moving_through(source, jmap, source_rest, s, se):
    """The source joints strictly between bone ``s -> se`` (point columns) that rotate
    away from their rest over the clip (an end joint's own rotation does not move it)."""
    Js = jmap.source.num_joints
    end_joint = se if se < Js else int(jmap.source.end_site_parents[se - Js])
    chain = jmap.source.chain(end_joint)
    through = chain[chain.index(s) + 1:]
    if se < Js:
        through = through[:-1]
    return [j for j in through
            if np.degrees(quat.angle_between(source.rotations[:, j], source_rest.local[j])).max() > STILL_JOINT_DEG]


def bone_table(source, target, jmap, source_rest=None, target_rest=None, align_bones=True, positions=(None, None)):
    """Per mapped bone, how far its world direction is from the source's (positions: as
    for ``bone_direction_errors``).

    Returns a list of dicts: ``bone`` ("Joint->Child" in target names), ``source_bone``,
    ``kind`` and ``max_deg``/``mean_deg`` over frames of the measure that fits it:

    * "aligned": the target bone points like the source's in the rest poses; measure =
      the angle between the two world directions.
    * "built differently" (e.g. Eyes Japan's level hip joints against CMU's, which sit
      below the hips): ``rest_deg`` is the angle the two rest poses already differ by
      after the best alignment of the joint's frame; measure = how far the angle moves
      from it (|angle − rest_deg|).
    * "spans": the source bone runs through joints the target lacks (CMU's LowerBack
      under Eyes Japan's rigid Hips->Chest) on a joint with several bones, which follow
      the joint and cannot follow that extra rotation; ``through`` names them and
      ``through_max_deg`` is their largest rotation, the deviation it explains.
    """
    source_rest = source_rest or rest_pose(jmap.source)
    target_rest = target_rest or rest_pose(jmap.target)
    ang, pairs = bone_direction_errors(source, target, jmap, source_rest, target_rest, positions)
    ang_rest = _rest_angles(source, jmap, source_rest, target_rest, align_bones)
    nbones = {}
    for t, *_ in pairs:
        nbones[t] = nbones.get(t, 0) + 1
    out = []
    for k, (t, te, s, se) in enumerate(pairs):
        moving = _moving_through(source, jmap, source_rest, s, se)
        row = {"bone": f"{jmap.target.names[t]}->{point_name(jmap.target, te)}",
               "source_bone": f"{jmap.source.names[s]}->{point_name(jmap.source, se)}"}
        rest_deg = float(ang_rest[0, k])
        if rest_deg > BUILT_DIFFERENTLY_DEG:
            m = np.abs(ang[:, k] - rest_deg)
            row.update(kind="built differently", rest_deg=rest_deg)
        elif moving and nbones[t] > 1:
            m = ang[:, k]
            rot = np.degrees(np.max([quat.angle_between(source.rotations[:, j], source_rest.local[j])
                                     for j in moving], axis=0))
            row.update(kind="spans", through=[jmap.source.names[j] for j in moving],
                       through_max_deg=float(rot.max()))
        else:
            m = ang[:, k]
            row.update(kind="aligned")
        row.update(max_deg=float(m.max()), mean_deg=float(m.mean()))
        out.append(row)
    return out


def floor_excess(source, target, floor_s, floor_t, scale, up, height_t=None, positions=(None, None)):
    """(F,) per frame, how far (target units, >= 0) the target's lowest foot point is
    below the floor beyond what the source's own lowest foot point does at that frame,
    scaled: 0 where the target stays on or above it. floor_s, floor_t: floor levels
    (each side's units); scale: target units per source unit; height_t: not used (the
    tests' calls pass the target's body height); positions: as for
    ``bone_direction_errors``."""
    sl = _or_fk(source, positions[0])[:, foot_points(source.skeleton), up].min(axis=1)
    tl = _or_fk(target, positions[1])[:, foot_points(target.skeleton), up].min(axis=1)
    allowed = floor_t + scale * np.minimum(sl - floor_s, 0.0)
    return np.maximum(allowed - tl, 0.0)


def plant_sliding(positions, contacts, frame_time, height, up, pmap=None):
    """(N,) per plant of ``contacts``, the mean horizontal speed of its point over the
    plant, in % of body height per second. positions (F, P, 3): world (file units);
    height: file units; ``pmap`` maps source point columns to the columns of
    ``positions`` (plants of unmapped points give NaN)."""
    dt = float(frame_time)
    horiz = [a for a in range(3) if a != up]
    out = []
    for c in contacts:
        q = int(c.point) if pmap is None else pmap.get(int(c.point))
        if q is None or c.end - c.start < 2:
            out.append(np.nan)
            continue
        p = positions[c.start:c.end, q][:, horiz]
        speed = np.linalg.norm(np.diff(p, axis=0), axis=-1) / dt
        out.append(100.0 * float(speed.mean()) / height)
    return np.array(out)


def stride_lengths(positions, contacts, up, pmap=None):
    """Horizontal distances (file units) between consecutive plants of the same point:
    an array; positions (F, P, 3) world; ``pmap`` as for ``plant_sliding``."""
    horiz = [a for a in range(3) if a != up]
    by_point = {}
    for c in contacts:
        q = int(c.point) if pmap is None else pmap.get(int(c.point))
        if q is None:
            continue
        by_point.setdefault(q, []).append(positions[c.start:c.end, q][:, horiz].mean(axis=0))
    out = []
    for q, centres in by_point.items():
        centres = np.array(centres)
        if len(centres) > 1:
            out.extend(np.linalg.norm(np.diff(centres, axis=0), axis=-1).tolist())
    return np.array(out)


def _retarget_figures(result, source, spos, tpos, hs, ht):
    """The measured parts of ``retarget_report``: bone directions, sliding, floor, stride;
    spos (F, Ps, 3), tpos (F, Pt, 3): source and target world positions, hs, ht: their
    body heights (each side's file units). Returns (the plants used, the figures)."""
    up = result.up
    # The source's and the output's world positions are the report's (one FK each); only
    # the initial motion's are computed here.
    bones = bone_table(source, result.motion, result.jmap, positions=(spos, tpos))
    ang0, _ = bone_direction_errors(source, result.initial, result.jmap, positions=(spos, None))
    pmap = point_map(result.jmap)
    used = [c for c in result.contacts if int(c.point) in pmap]
    slide_s = plant_sliding(spos, used, source.frame_time, hs, up)
    slide_t = plant_sliding(tpos, used, source.frame_time, ht, up, pmap)
    excess = floor_excess(source, result.motion, result.floor_source, result.floor_target, result.scale, up,
                          positions=(spos, tpos))
    stride_s = stride_lengths(spos, used, up)
    stride_t = stride_lengths(tpos, used, up, pmap)
    return used, {
        "bone_direction_deg": {
            "transfer_max_aligned": float(max([ang0[:, k].max() for k, b in enumerate(bones)
                                                if b["kind"] == "aligned"], default=0.0)),
            "max_aligned": float(max([b["max_deg"] for b in bones if b["kind"] == "aligned"], default=0.0)),
            "bones": bones,
        },
        "sliding_pct_height_per_s": {
            "source_mean": float(np.nanmean(slide_s)) if len(slide_s) else 0.0,
            "target_mean": float(np.nanmean(slide_t)) if len(slide_t) else 0.0,
            "worst_excess": float(np.nanmax(slide_t - slide_s)) if len(slide_t) else 0.0,
        },
        "below_floor_pct_height": {
            "max_beyond_source": float(100.0 * excess.max() / ht) if excess.size else 0.0,
            "frames_beyond_source": int(np.count_nonzero(excess > FLOOR_TOLERANCE * ht)),
        },
        "stride": {
            "source_mean": float(stride_s.mean()) if stride_s.size else None,
            "target_mean": float(stride_t.mean()) if stride_t.size else None,
            "ratio": float(stride_t.mean() / stride_s.mean()) if stride_s.size and stride_t.size else None,
        },
    }


def retarget_report(result, source):
    """JSON-ready summary of a retarget (a RetargetResult of ``source``): map, scale,
    plants, constraints, fit levels and the measured bone-direction, sliding, floor and
    stride figures."""
    if result.body is not None:
        sb, motion_b, initial_b, bmap, contacts_b, constraints_b = result.body
        inner = replace(result, motion=motion_b, initial=initial_b, jmap=bmap, contacts=contacts_b,
                        constraints=constraints_b, body=None)
        out = retarget_report(inner, sb)
        out["map"] = result.jmap.to_dict()
        return out
    if result.source_used is not None:
        source = result.source_used
    up = result.up
    spos = source.world_positions(include_end_sites=True)
    tpos = result.motion.world_positions(include_end_sites=True)
    hs, ht = body_height(source, spos, up), body_height(result.motion, tpos, up)
    used, figures = _retarget_figures(result, source, spos, tpos, hs, ht)
    out = {
        "map": result.jmap.to_dict(),
        "source_rest": result.source_rest,
        "target_rest": result.target_rest,
        "scale": result.scale,
        "root_shift": [float(x) for x in result.root_shift],
        "body_height": {"source": hs, "target": ht},
        "floor": {"source": result.floor_source, "target": result.floor_target},
        "plants": len(result.contacts),
        "plants_used": len(used),
        "constraints": len(result.constraints),
        "floor_constraints": result.floor_constraints,
        **figures,
        "notes": list(result.notes),
    }
    if result.fit is not None:
        fit = result.fit.to_dict()
        out["levels"] = fit.get("levels", [])
        errs = [c.get("error", 0.0) for c in fit.get("constraints", [])]
        out["max_constraint_error"] = float(max(errs)) if errs else 0.0
    return out
