"""Transitions between clips: ``stitch(clips, …)`` joins two or more clips on the same
skeleton into one motion whose junctions are smooth and whose planted feet stay planted
(ALGORITHM.md §7).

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

Frames: output frames are 0-based; a clip's "source" frames are 0-based frames of that
clip at the output frame rate counted from the file's first frame (the file's own
numbering when no resampling happens). Ends are exclusive.
"""

from dataclasses import dataclass, field
from fractions import Fraction
import time

import numpy as np

from . import quat
from .align import GroundTransform, pairwise_alignment, transform_from
from .analysis import body_height, up_axis_index
from .body import body_of, calibration_frames, carriage
from .constraints import Constraint, num_points, point_joint, point_name, point_offset, point_owner
from .contacts import contact_mask, foot_points, min_plant_frames
from .errors import MocapfitError
from .metrics import foot_sliding, joint_accelerations
from .resample import resample, source_frame_time

METHODS = ("warp", "crossfade")


@dataclass
class StitchResult:
    """The stitched motion and its report.

    segments: [{"clip", "src_start", "src_end", "out_start", "out_end"}] source stretches
        copied (aligned) into the output; transitions: [{"from_clip", "to_clip",
        "out_start", "out_end", "a_frame", "b_frame", ...}] blend windows; constraints:
        [{"joint", "frame", "target", "achieved", "error"}] (file units); levels: the
        fitter's per-level report (empty for crossfade); metrics: {"output": …,
        "crossfade": …, "cut": …} (see ``motion_metrics``).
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
    contacts: list = field(default_factory=list)  # [{"point", "joint", "start", "end", "position", "kind"}]
    crossfade: object = None  # the crossfade motion on the same cut points
    timings: dict = field(default_factory=dict)
    clips: list = field(default_factory=list)
    changed_frames: tuple = (0, 0)  # [lo, hi): the output frames the warp may change

    def to_dict(self):
        return {
            "method": self.method,
            "frames": int(self.motion.num_frames),
            "frame_time": str(self.motion.frame_time),
            "fps": self.motion.nominal_fps,
            "body_height": self.body_height,
            "units": self.units,
            "clips": self.clips,
            "segments": self.segments,
            "transitions": self.transitions,
            "changed_frames": [int(x) for x in self.changed_frames],
            "contacts": self.contacts,
            "constraints": self.constraints,
            "levels": self.levels,
            "metrics": self.metrics,
            "timings": self.timings,
        }


# -- helpers ------------------------------------------------------------------------

def smootherstep(x):
    """6x^5 − 15x^4 + 10x^3 on [0, 1]: zero first and second derivatives at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def prepare(motion, trim_start=0, frame_time=None):
    """A clip as stitched: resampled to ``frame_time`` (Fraction; None keeps it), then
    its first ``trim_start`` file frames dropped (at the new rate: ceil(trim·src/dst)),
    then any calibration frames still leading it (``body.calibration_frames``).
    Returns (clip, first) where ``first`` is the clip's frame 0 in the file's frame
    numbering at the clip's rate."""
    src = source_frame_time(motion)
    if frame_time is not None and Fraction(frame_time) != src:
        m = resample(motion, frame_time=frame_time)
        first = int(np.ceil(trim_start * src / Fraction(frame_time) - Fraction(1, 10**9)))
    else:
        m = motion
        first = int(trim_start)
    if first >= m.num_frames - 1:
        raise MocapfitError(f"trimming {trim_start} frames leaves fewer than 2 of {motion.num_frames}")
    # A calibration pose left at the start (a T-pose frame the trim did not remove) is
    # dropped too: its jump into the motion would be the clip's peak acceleration.
    first += calibration_frames(m[first:])
    return m[first:], first


def _blend(a_t, a_r, b_t, b_r, beta):
    """Blend (n, J, 3)/(n, J, 4) A and B frames with B's weights ``beta (n,)``."""
    t = a_t * (1.0 - beta)[:, None, None] + b_t * beta[:, None, None]
    r = quat.slerp(a_r, b_r, np.broadcast_to(beta[:, None], a_r.shape[:2]))
    return t, r


def _window_features(pos, starts, length, samples, frame_time):
    """Joint positions (Ns, N, 3) and velocities over windows ``pos[s : s+length]`` at
    ``samples`` evenly spaced frames of each window, flattened to N = samples·P points."""
    offs = np.unique(np.round(np.linspace(0, length - 1, samples)).astype(int))
    rows = np.asarray(starts)[:, None] + offs[None]  # (Ns, S)
    vel = np.gradient(pos, axis=0) / float(frame_time)
    P = pos.shape[1]
    return (pos[rows].reshape(len(starts), len(offs) * P, 3),
            vel[rows].reshape(len(starts), len(offs) * P, 3))


def find_transition(pos_a, pos_b, up, frame_time, length, a_range, b_range, samples=8,
                    velocity_seconds=0.1):
    """Best transition pair: A frame ``i`` in ``a_range`` and B frame ``j`` in ``b_range``
    (inclusive (lo, hi) pairs) whose windows ``[i, i+length)`` and ``[j, j+length)`` of
    joint positions ``pos_a (Fa, P, 3)``, ``pos_b (Fb, P, 3)`` match best after ground
    alignment, with velocities weighted by ``velocity_seconds`` squared.

    Returns ``(i, j, rms, GroundTransform)``; rms is the matched window's root mean
    square point distance (file units, velocity term included).
    """
    ia = np.arange(a_range[0], a_range[1] + 1)
    jb = np.arange(b_range[0], b_range[1] + 1)
    if len(ia) == 0 or len(jb) == 0:
        raise MocapfitError("no room to search for a transition: the clips are too short for the blend")
    fa, va = _window_features(pos_a, ia, length, samples, frame_time)
    fb, vb = _window_features(pos_b, jb, length, samples, frame_time)
    cost, theta, shift = pairwise_alignment(fa, fb, up, velocities_a=va, velocities_b=vb,
                                            velocity_weight=velocity_seconds ** 2)
    k = int(np.argmin(cost))
    a, b = np.unravel_index(k, cost.shape)
    return int(ia[a]), int(jb[b]), float(np.sqrt(cost[a, b])), transform_from(theta[a, b], shift[a, b], up)


def window_alignment(pos_a, pos_b, up, frame_time, i, j, length, samples=8, velocity_seconds=0.1):
    """The ground transform of B's window at ``j`` onto A's at ``i`` and its rms."""
    i2, j2, rms, T = find_transition(pos_a, pos_b, up, frame_time, length, (i, i), (j, j), samples,
                                     velocity_seconds)
    return rms, T


def _runs_1d(mask):
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def motion_metrics(motion, mask, foot_cols, windows, source_peak, height, frame_time,
                   constraints=None, margin=None, changed=None):
    """Quality of a stitched motion.

    mask: (F, K) output-timeline plant mask of the foot points ``foot_cols``; windows:
    [(out_start, out_end)] transitions; source_peak: the largest peak joint acceleration
    of the (prepared) source clips; changed: [lo, hi) output frames the warp may have
    changed (``StitchResult.changed_frames``). Returns sliding in % of body height per
    second over all plant steps and over the blend windows' frames (a cut: the two
    frames around it), the peak joint acceleration over every frame that differs from
    the sources -- the windows widened by ``margin`` frames (default 0.1 s) and all of
    ``changed`` -- relative to ``source_peak``, and the max constraint error (file units
    and % of body height).
    """
    F = motion.num_frames
    margin = max(2, int(round(0.1 / float(frame_time)))) if margin is None else margin
    pos = motion.world_positions(include_end_sites=True)
    joints = pos[:, :motion.num_joints]
    acc = joint_accelerations(joints, frame_time)  # (F-2, J), row r is frame r+1
    win = np.zeros(F, dtype=bool)
    blend = np.zeros(F, dtype=bool)
    for s, e in windows:
        win[max(0, s - margin):min(F, max(e, s + 1) + margin)] = True
        blend[max(0, s - 1 if e == s else s):min(F, e if e > s else s + 1)] = True
    if changed is not None and changed[1] > changed[0]:
        # A frame's acceleration depends on its neighbours: one frame either side too.
        win[max(0, changed[0] - 1):min(F, changed[1] + 1)] = True
    frames = np.flatnonzero(win)
    rows = frames - 1
    rows = rows[(rows >= 0) & (rows < len(acc))]
    peak = float(acc[rows].max()) if len(rows) else 0.0
    fpos = pos[:, foot_cols]
    out = {
        "foot_sliding_pct_height_per_s": foot_sliding(fpos, mask, frame_time, height),
        "foot_sliding_transition_pct_height_per_s": foot_sliding(fpos, mask, frame_time, height,
                                                                 np.flatnonzero(blend)),
        "peak_acceleration_transition": peak,
        "peak_acceleration_sources": float(source_peak),
        "acceleration_ratio": float(peak / source_peak) if source_peak > 0 else float("inf"),
        "transition_frames_measured": [int(frames.min()), int(frames.max()) + 1] if len(frames) else [],
    }
    if constraints:
        pts = np.array([c.point for c in constraints])
        fr = np.array([c.frame for c in constraints])
        tgt = np.array([c.position for c in constraints])
        err = np.linalg.norm(pos[fr, pts] - tgt, axis=-1)
        out["max_constraint_error"] = float(err.max())
        out["max_constraint_error_pct_height"] = float(100.0 * err.max() / height)
        out["mean_constraint_error"] = float(err.mean())
    return out


def constraint_rows(motion, constraints, names):
    """The report rows {"joint", "frame", "target", "achieved", "error"} of constraints
    on ``motion`` (file units)."""
    if not constraints:
        return []
    pos = motion.world_positions(include_end_sites=True)
    pts = np.array([c.point for c in constraints])
    fr = np.array([c.frame for c in constraints])
    tgt = np.array([c.position for c in constraints])
    ach = pos[fr, pts]
    err = np.linalg.norm(ach - tgt, axis=-1)
    return [{"joint": names[p], "frame": int(f), "target": t.tolist(), "achieved": a.tolist(), "error": float(e)}
            for p, f, t, a, e in zip(pts, fr, tgt, ach, err)]


# -- the stitch ---------------------------------------------------------------------

def stitch(clips, *, at=None, blend_seconds=0.25, method="warp", fps=None, trim_start=0,
           up=None, meters_per_unit=None, search_seconds=1.5, min_keep_seconds=0.25,
           max_levels=5, tolerance=None, coarsest_frames_per_knot=None, pin_seconds=None,
           contact_thresholds=None, compare=True, joint_weights=None, merge_fraction=0.04,
           ramp_frames=None, fit_options=None, poor_match=0.25):
    """Join ``clips`` (two or more Motions on the same joint hierarchy) in order.

    at: None (search every junction) or a list with one entry per junction, each None
        (search) or ``(a_frame, b_frame)`` in file frames of the two clips (0-based, at
        the file's own rate): A plays up to a_frame, the blend starts there and B's
        frame b_frame is the first blended B frame.
    blend_seconds: length of each blend window (0: a cut); a searched junction whose
        best pose match is poor (rms above ``poor_match`` of the body height) blends
        longer, up to 4x, and its transition says so (``note``, ``blend_frames``).
    method: "warp" (crossfade then the multilevel warp fitter holding the plants) or
        "crossfade" (the plain aligned slerp blend).
    fps: output frame rate (clips are resampled to it; default the first clip's).
    trim_start: leading file frames to drop from each clip (an int, or one per clip;
        CMU files begin with a T-pose calibration frame: 1).
    up: vertical axis index (default estimated from the first clip).
    meters_per_unit: length of a file unit (default the clips' own, else unknown; the
        fitter then uses 0.05 % of body height as its tolerance).
    search_seconds: how far from A's end / B's start to look for transition frames.
    min_keep_seconds: at least this much of each clip is kept outside the blends.
    max_levels, tolerance, coarsest_frames_per_knot: passed to the fitter.
    pin_seconds: neighbouring plants within this distance of the held ones are pinned
        at their own positions (default: half a coarsest knot span).
    ramp_frames: beyond the first and last constrained frames the warp fades out over
        this many frames (default: half a coarsest knot span) and frames farther away
        are the (aligned) source frames unchanged (see ``confine``); the report's
        ``changed_frames`` is the [lo, hi) stretch that may differ.
    contact_thresholds: overrides of ``contacts.DEFAULTS``.
    merge_fraction: A's and B's plants of a foot meeting at a junction become one held
        plant when the spots of every point planted in both are within this fraction
        of body height; farther apart, the foot is released for 0.1 s around the switch
        (all its points together) so it can step across.
    joint_weights: the fitter's IK weights (default ``{"root_translation": 0.1}``: the
        pelvis moves ten times more freely than the fitter's default, so a held foot is
        kept within the leg's reach by shifting the body, as a person would).
    compare: also compute the crossfade's and a plain cut's metrics on the same frames.
    Clips whose pelvis is not the root (a static root bone at the origin, a root bone
    carrying root motion) are stitched on their bodies (``body.carriage``): alignment,
    plants and metrics use the travelling pelvis, and the output carries the helpers the
    way clip 0 does.
    Returns a StitchResult.
    """
    t_start = time.perf_counter()
    if method not in METHODS:
        raise MocapfitError(f"unknown stitch method '{method}' (use {' or '.join(METHODS)})")
    clips = list(clips)
    if len(clips) < 2:
        raise MocapfitError("stitch needs at least two clips")
    base = clips[0]
    for k, c in enumerate(clips[1:], 1):
        if not base.skeleton.same_hierarchy(c.skeleton):
            raise MocapfitError(f"clip {k} has a different joint hierarchy from clip 0: stitch needs one skeleton")
    body_of(base.skeleton).require(("pelvis", "hip", "knee", "ankle"), "stitch")
    carried = [carriage(c, up) for c in clips]
    if not carried[0][1].identity:
        options = dict(at=at, blend_seconds=blend_seconds, method=method, fps=fps, trim_start=trim_start, up=up,
                       meters_per_unit=meters_per_unit, search_seconds=search_seconds,
                       min_keep_seconds=min_keep_seconds, max_levels=max_levels, tolerance=tolerance,
                       coarsest_frames_per_knot=coarsest_frames_per_knot, pin_seconds=pin_seconds,
                       contact_thresholds=contact_thresholds, compare=compare, joint_weights=joint_weights,
                       merge_fraction=merge_fraction, ramp_frames=ramp_frames, fit_options=fit_options,
                       poor_match=poor_match)
        res = stitch([b for b, _ in carried], **options)
        carry = carried[0][1]
        res.motion = carry.restore(res.motion)
        res.crossfade = carry.restore(res.crossfade)
        for row in res.contacts:
            row["point"] = carry.full_point(row["point"])
        return res
    trims = list(trim_start) if isinstance(trim_start, (list, tuple)) else [int(trim_start)] * len(clips)
    if len(trims) != len(clips):
        raise MocapfitError(f"trim_start has {len(trims)} entries for {len(clips)} clips")
    if fps is None:
        ft = source_frame_time(base)
    else:
        ft = 1 / Fraction(fps).limit_denominator(1000000)
    prepared, firsts, src_fts, retargeted = [], [], [], []
    for k, (c, tr) in enumerate(zip(clips, trims)):
        m, first = prepare(c, tr, ft)
        m = m.replace(frame_time=ft)
        differ = _bone_difference(base.skeleton, c.skeleton)
        if differ > 0.02:
            # Another body on the same hierarchy (another subject's capture): carried onto
            # clip 0's skeleton first (clip 0's motion as the target: its up axis and
            # root carriage), so that its feet and path fit clip 0's bones.
            from .retarget import retarget

            m = retarget(m, prepared[0], contact_thresholds=contact_thresholds).motion
            m = m.replace(frame_time=ft, meters_per_unit=c.meters_per_unit, up_axis=c.up_axis)
            retargeted.append((k, differ))
        prepared.append(m)
        firsts.append(first)
        src_fts.append(source_frame_time(c))
    skel = base.skeleton
    J = skel.num_joints
    pos0 = prepared[0].world_positions(include_end_sites=True)
    up = up_axis_index(prepared[0], pos0) if up is None else int(up)
    height = body_height(prepared[0], pos0, up)
    if meters_per_unit is None:
        meters_per_unit = base.meters_per_unit
    n = int(round(float(blend_seconds) / float(ft)))
    gap = max(1, int(round(0.1 / float(ft))))  # 0.1 s: plants' slack around a junction (frames)
    L = max(n, gap, 2)  # matching window (frames)
    search = max(int(round(search_seconds / float(ft))), 1)
    keep = max(int(round(min_keep_seconds / float(ft))), 1)
    at = [None] * (len(clips) - 1) if at is None else list(at)
    if len(at) != len(clips) - 1:
        raise MocapfitError(f"--at needs one A:B pair per junction ({len(clips) - 1}), got {len(at)}")
    feet = foot_points(skel)
    th = dict(contact_thresholds or {})

    # Per clip: world positions in its own frame and its plant mask (F_k, K).
    raw_pos, masks = [], []
    for m in prepared:
        mk, _, p = contact_mask(m, feet, up, height, **th)
        raw_pos.append(p)
        masks.append(mk)

    transforms = [GroundTransform(0.0, np.zeros(3), up)]
    cuts = []  # per junction: (i, j, rms, n, note)
    cur_start = 0
    for k in range(len(clips) - 1):
        A, B = prepared[k], prepared[k + 1]
        TA = transforms[k]
        posA = TA.apply_points(raw_pos[k][:, :J])
        posB = raw_pos[k + 1][:, :J]
        Fa, Fb = A.num_frames, B.num_frames
        later = k + 1 < len(clips) - 1  # B must leave room for the next junction

        def search_pair(nk):
            Lk = max(nk, gap, 2)
            hi_a = Fa - max(nk, Lk)
            lo_a = max(cur_start + keep, hi_a - search)
            hi_b = min(search, Fb - max(nk, Lk) - keep * (2 if later else 1))
            if hi_a < lo_a or hi_b < 0:
                return None
            return find_transition(posA, posB, up, ft, Lk, (lo_a, hi_a), (0, hi_b))

        nk, note = n, None
        if at[k] is not None:
            a_file, b_file = at[k]
            i = int(round(Fraction(a_file) * src_fts[k] / ft)) - firsts[k]
            j = int(round(Fraction(b_file) * src_fts[k + 1] / ft)) - firsts[k + 1]
            if not (cur_start < i <= Fa - max(n, 1)) or not (0 <= j <= Fb - max(n, 1) - 1):
                raise MocapfitError(
                    f"--at {a_file}:{b_file} for junction {k}: frames out of range for a blend of {n} frames "
                    f"(clip {k} has frames {firsts[k] + cur_start + 1}..{firsts[k] + Fa - max(n, 1)} usable at the "
                    f"output rate, clip {k + 1} {firsts[k + 1]}..{firsts[k + 1] + Fb - max(n, 1) - 1})")
            ii, jj = min(i, Fa - L), min(j, Fb - L)
            rms, T = window_alignment(posA, posB, up, ft, ii, jj, L)
        else:
            found = search_pair(n)
            if found is None:
                raise MocapfitError(f"clips {k} and {k + 1} are too short for a {n}-frame blend and the search")
            i, j, rms, T = found
            if n > 0 and rms > poor_match * height:
                # No pose of B is near A's: a short blend would be a visible jump. Blend
                # the same pair longer (up to 4x, as far as both clips allow).
                want = int(round(n * min(4.0, 2.0 * rms / (poor_match * height))))
                room = min(Fa - i, Fb - j - keep * (2 if later else 1))
                nk = max(n, min(want, room))
                note = (f"poor pose match ({100.0 * rms / height:.1f} % of body height rms, above "
                        f"{100.0 * poor_match:.0f} %): blended over {nk} frames instead of {n}")
        # T maps B's frame onto A's aligned world: compose with A's transform.
        T = _nudge_for_plants(T, TA, k, i, j, nk, masks, raw_pos, feet, up, gap=gap)
        transforms.append(T)
        cuts.append((i, j, rms, nk, note))
        cur_start = j + nk

    # -- assemble the initial motion (the crossfade) and the output plant mask -------
    aligned = [transforms[k].apply(m) for k, m in enumerate(prepared)]
    apos = [transforms[k].apply_points(raw_pos[k]) for k in range(len(prepared))]
    trans_parts, rot_parts, mask_parts, src_parts, hint_parts = [], [], [], [], []
    segments, transitions, windows = [], [], []
    out = 0
    s = 0
    betas = [smootherstep((np.arange(c[3]) + 1.0) / (c[3] + 1.0)) for c in cuts]
    use_hint = all(m.euler_hint is not None for m in prepared)
    for k, m in enumerate(aligned):
        e = cuts[k][0] if k < len(cuts) else m.num_frames
        segments.append({"clip": k, "src_start": int(s + firsts[k]), "src_end": int(e + firsts[k]),
                         "out_start": int(out), "out_end": int(out + e - s)})
        trans_parts.append(m.translations[s:e])
        rot_parts.append(m.rotations[s:e])
        mask_parts.append(masks[k][s:e])
        src_parts.append(apos[k][s:e][:, feet])
        if use_hint:
            h = m.euler_hint[s:e].copy()
            if transforms[k].theta != 0.0:
                h[:, 0] = np.nan  # the root's angles changed with the alignment
            hint_parts.append(h)
        out += e - s
        if k < len(cuts):
            i, j, rms, n, note = cuts[k]
            beta = betas[k]
            B = aligned[k + 1]
            t_b, r_b = _blend(m.translations[i:i + n], m.rotations[i:i + n],
                              B.translations[j:j + n], B.rotations[j:j + n], beta)
            trans_parts.append(t_b)
            rot_parts.append(r_b)
            ma, mb = masks[k][i:i + n], masks[k + 1][j:j + n]
            bdom = (beta >= 0.5)[:, None]
            mask_parts.append((ma & mb) | (ma & ~bdom) | (mb & bdom))
            src_parts.append(np.where(bdom[..., None], apos[k + 1][j:j + n][:, feet], apos[k][i:i + n][:, feet]))
            if use_hint:
                hint_parts.append(np.full((n, J, 3), np.nan))
            transitions.append({
                "from_clip": k, "to_clip": k + 1, "out_start": int(out), "out_end": int(out + n),
                "a_frame": int(i + firsts[k]), "b_frame": int(j + firsts[k + 1]),
                "match_rms": rms, "match_rms_pct_height": 100.0 * rms / height,
                "blend_frames": int(n), "alignment": transforms[k + 1].to_dict(),
            })
            if note:
                transitions[-1]["note"] = note
            windows.append((out, out + n))
            out += n
            s = j + n
    m0 = base.replace(
        skeleton=skel, translations=np.concatenate(trans_parts), rotations=np.concatenate(rot_parts),
        frame_time=ft, euler_hint=np.concatenate(hint_parts) if use_hint else None,
        meters_per_unit=meters_per_unit, up_axis=base.up_axis)
    # The shown source's foot positions (F, K, 3): A's or B's (aligned), the dominant
    # one inside a blend window.
    src_feet = np.concatenate(src_parts)
    out_mask = _junction_plants(np.concatenate(mask_parts), src_feet, windows, betas,
                                gap, merge_fraction * height,
                                _foot_groups(feet, skel))
    # Composing A's and B's masks at a window can leave slivers of a plant (a few frames
    # before a release or after the dominance switch); like the detector, drop plants
    # shorter than its minimum duration there.
    out_mask = _drop_short_runs(out_mask, windows, min_plant_frames(ft, **th), gap)

    # -- constraints: plants at the junctions held at one point, neighbours pinned ------
    spacing = coarsest_frames_per_knot or _default_spacing(m0)
    pin = int(round(pin_seconds / float(ft))) if pin_seconds is not None else int(round(spacing / 2))
    cons, contacts = _plant_constraints(m0, out_mask, feet, windows, pin, merge_fraction * height,
                                        src_feet)
    names = _point_names(skel)
    for c in contacts:
        c["joint"] = names[c["point"]]
    units = {"meters_per_unit": meters_per_unit,
             "assumed": "given" if meters_per_unit is not None else "unknown"}
    source_peak = max(float(joint_accelerations(m.world_positions()[:, :J], ft).max()) for m in aligned)

    timings = {"prepare_seconds": time.perf_counter() - t_start}
    levels = []
    if method == "warp":
        from .fitter import fit

        t0 = time.perf_counter()
        res = fit(m0, cons, max_levels=max_levels, tolerance=tolerance,
                  coarsest_frames_per_knot=spacing, meters_per_unit=meters_per_unit,
                  joint_weights={"root_translation": 0.1} if joint_weights is None else joint_weights,
                  **(fit_options or {}))
        timings["fit_seconds"] = time.perf_counter() - t0
        motion, reach = confine(m0, res.motion, [c.frame for c in cons],
                                int(round(spacing / 2)) if ramp_frames is None else int(ramp_frames))
        rep = res.to_dict()
        levels = rep.get("levels", [])
        crows = rep.get("constraints") or constraint_rows(motion, cons, names)
        if rep.get("units"):
            units["fitter"] = rep["units"]
    else:
        motion = m0
        reach = (0, 0)
        crows = constraint_rows(motion, cons, names)
    metrics = {"output": motion_metrics(motion, out_mask, feet, windows, source_peak, height, ft, cons,
                                        changed=reach)}
    if compare:
        if method != "crossfade":
            # Over the same frames as the output, so the two compare.
            metrics["crossfade"] = motion_metrics(m0, out_mask, feet, windows, source_peak, height, ft, cons,
                                                  changed=reach)
        cut, joins = _cut_motion(aligned, cuts)
        cut_windows = [(f, f) for f in joins]
        metrics["cut"] = motion_metrics(cut, np.zeros((cut.num_frames, len(feet)), bool), feet, cut_windows,
                                        source_peak, height, ft)
        metrics["cut"]["note"] = ("the naive cut: the aligned clips joined at the same frames with no blend "
                                  "(A up to the blend start, then B from its first blended frame)")
        metrics["cut"]["cut_frames"] = [int(f) for f in joins]
    if meters_per_unit:
        for v in metrics.values():
            if "max_constraint_error" in v:
                v["max_constraint_error_mm"] = 1000.0 * v["max_constraint_error"] * meters_per_unit
    timings["total_seconds"] = time.perf_counter() - t_start
    clip_info = [{"clip": k, "frames": int(p.num_frames), "first_file_frame_at_output_rate": int(firsts[k]),
                  "source_fps": float(1 / src_fts[k])} for k, p in enumerate(prepared)]
    for k, differ in retargeted:
        clip_info[k]["retargeted"] = (f"bone lengths differ from clip 0's by up to {100 * differ:.1f} % of the "
                                      "leg length: retargeted onto clip 0's skeleton first")
    if fps is None and source_frame_time(base) != base.frame_time:
        # Computed on the exact nominal rate (1/120 s); written with the first clip's own
        # frame time (".0083333"), as its file said it.
        motion = motion.replace(frame_time=base.frame_time)
    return StitchResult(motion=motion, method=method, segments=segments, transitions=transitions,
                        constraints=crows, levels=levels, metrics=metrics, body_height=height,
                        units=units, contacts=contacts, crossfade=m0, timings=timings, clips=clip_info,
                        changed_frames=reach)


def _bone_difference(a, b):
    """The largest difference between two same-hierarchy skeletons' bone offsets, as a
    fraction of ``a``'s leg length (0 for the same bones)."""
    legs = body_of(a).leg_length() or float(np.linalg.norm(a.offsets, axis=1).sum()) or 1.0
    d = np.linalg.norm(a.offsets[1:] - b.offsets[1:], axis=1)
    return float(d.max(initial=0.0) / legs)


def _default_spacing(motion):
    from .warp import default_coarsest_spacing

    return default_coarsest_spacing(motion.num_frames, motion.fps)


def _point_names(skel):
    return [point_name(skel, p) for p in range(num_points(skel))]


def _nudge_for_plants(T, TA, k, i, j, n, masks, raw_pos, feet, up, gap=0):
    """Shift B's ground transform so that feet planted at the junction in both clips
    land on the same spot: for every foot point with a plant of A touching A's blend
    frames ``[i, i+n)`` (within ``gap`` frames) and a plant of B touching B's
    ``[j, j+n)``, the difference of the two plants' mean positions; B moves on the
    floor by the mean of those differences."""
    ma, mb = masks[k], masks[k + 1]
    diffs = []
    for q in range(len(feet)):
        sa, ea = _runs_1d(ma[:, q])
        sb, eb = _runs_1d(mb[:, q])
        ta = [(s, e) for s, e in zip(sa, ea) if s < i + max(n, 1) + gap and e > i - gap]
        tb = [(s, e) for s, e in zip(sb, eb) if s < j + max(n, 1) + gap and e > j - gap]
        if not ta or not tb:
            continue
        (a0, a1), (b0, b1) = ta[-1], tb[0]  # A's last and B's first plant there
        pa = TA.apply_points(raw_pos[k][a0:a1, feet[q]].mean(axis=0))
        pb = T.apply_points(raw_pos[k + 1][b0:b1, feet[q]].mean(axis=0))
        diffs.append(pa - pb)
    if not diffs:
        return T
    d = np.mean(diffs, axis=0)
    d[up] = 0.0
    return GroundTransform(T.theta, T.offset + d, T.up)


def _plant_constraints(m0, out_mask, feet, windows, pin, merge_distance=np.inf, source_feet=None):
    """Constraints for the fitter on the initial motion's timeline. ``source_feet (F,
    K, 3)``: the shown source's foot positions, for judging whether a plant strays
    (inside a blend window the initial motion's feet slide by the blend itself).

    Plants (runs of ``out_mask``) that touch a transition window (or a cut) are held at
    one world point each (see ``_rigid_targets``). Other plants within ``pin``
    frames of those are pinned frame by frame at the initial motion's own positions.
    Returns (constraints, contact report rows)."""
    F = m0.num_frames
    pos = m0.world_positions(include_end_sites=True)
    in_win = np.zeros(F, dtype=bool)
    win_id = np.full(F, -1)
    for w, (s, e) in enumerate(windows):
        lo, hi = max(0, s - 1), min(F, e + 1)
        in_win[lo:hi] = True
        win_id[s:e] = w
    runs = []
    for q in range(len(feet)):
        starts, ends = _runs_1d(out_mask[:, q])
        runs += [(q, int(s), int(e)) for s, e in zip(starts, ends)]
    # A plant touching a window is held, and so is every plant of the same foot that
    # overlaps it in time (transitively): one rigid foot gets one set of targets.
    group = _foot_groups(feet, m0.skeleton)
    hold = [bool(in_win[s:e].any()) for q, s, e in runs]
    changed = True
    while changed:
        changed = False
        for a, (qa, sa, ea) in enumerate(runs):
            if hold[a]:
                continue
            for b, (qb, sb, eb) in enumerate(runs):
                if hold[b] and group[qa] == group[qb] and sa < eb and sb < ea:
                    hold[a] = changed = True
                    break
    held = [r for r, h in zip(runs, hold) if h]
    others = [r for r, h in zip(runs, hold) if not h]
    rows = []
    targets, refs = _rigid_targets(held, pos[:, feet], feet, m0.skeleton, merge_distance, source_feet)
    spans = []
    for (q, s, e), target in zip(held, targets):
        rows.append({"point": int(feet[q]), "start": s, "end": e, "position": target.tolist(), "kind": "held"})
        spans.append((s, e))
    pinned = []
    if spans:
        zone_lo = min(s for s, _ in spans) - pin
        zone_hi = max(e for _, e in spans) + pin
        pinned = [(q, s, e) for q, s, e in others if e > zone_lo and s < zone_hi]
        for q, s, e in pinned:
            rows.append({"point": int(feet[q]), "start": s, "end": e, "position": None, "kind": "pinned"})
    cons = _foot_constraints(m0, pos, feet, group, held, targets, refs, pinned)
    rows.sort(key=lambda r: (r["start"], r["point"]))
    return cons, rows


def _foot_constraints(m0, pos, feet, group, held, targets, refs, pinned):
    """Per-frame constraints that pose each constrained foot rigidly.

    For every frame where some point of a foot is held or pinned, every point of that
    foot gets a position constraint and every joint of it an orientation constraint, all
    from one rigid foot pose, so the targets never disagree with the bone lengths: the
    highest held point sits on its target; a segment with a held point below its joint
    keeps its orientation at the plant's reference frame (the foot flat as it landed);
    other segments keep the initial motion's orientation at that frame (the heel rolls
    as captured). Pinned frames take the initial motion's own pose (already met).
    A foot whose points are not a parent-child chain falls back to position-only
    constraints of the planted points."""
    skel = m0.skeleton
    J = skel.num_joints
    F = m0.num_frames
    _, wq = m0.fk()
    cons = []
    for g in sorted(set(int(x) for x in group)):
        ks = [k for k in range(len(feet)) if group[k] == g]
        chain = sorted(ks, key=lambda k: len(skel.chain(point_joint(skel, feet[k]))) + (feet[k] >= J))
        pts = [int(feet[k]) for k in chain]
        direct = (all(point_owner(skel, pts[i + 1]) == pts[i] for i in range(len(pts) - 1))
                  and all(p < J for p in pts[:-1]))
        offs = [point_offset(skel, p) for p in pts]
        held_at = np.zeros((F, len(pts)), dtype=bool)
        tgt = np.full((F, len(pts), 3), np.nan)
        ref = np.full(F, -1)
        for (q, s, e), x, r in zip(held, targets, refs):
            if q in chain:
                i = chain.index(q)
                held_at[s:e, i] = True
                tgt[s:e, i] = x
                ref[s:e] = r
        pin_at = np.zeros(F, dtype=bool)
        for q, s, e in pinned:
            if q in chain:
                pin_at[s:e] = True
        pin_at &= ~held_at.any(axis=1)
        # flat[t, i]: segment i lies on the floor at t (a held point at or below its joint
        # and one strictly below it).
        first_held = np.where(held_at.any(axis=1), np.argmax(held_at, axis=1), len(pts))
        below = np.zeros_like(held_at)
        for i in range(len(pts)):
            below[:, i] = held_at[:, i + 1:].any(axis=1)
        flat = (first_held[:, None] <= np.arange(len(pts))[None]) & below
        # Reference frames must be known wherever a flat frame is used.
        for t in np.flatnonzero(held_at.any(axis=1) | pin_at):
            if pin_at[t]:
                P = pos[t, pts]
                Q = [wq[t, p] for p in pts[:-1]] + ([wq[t, pts[-1]]] if pts[-1] < J else [])
            elif not direct:
                for i in np.flatnonzero(held_at[t]):
                    cons.append(Constraint(pts[i], int(t), tgt[t, i].copy()))
                continue
            else:
                H = np.flatnonzero(held_at[t])
                h = int(H[0])
                r = int(ref[t])
                Q = []
                for i in range(len(pts)):
                    if pts[i] >= J:
                        continue
                    if i >= h and (H > i).any():
                        # Flat on the floor (a held point lies below the joint): as at the
                        # reference frame.
                        Q.append(wq[r, pts[i]])
                        continue
                    # Rolling (heel strike, heel off): the captured rotation since the
                    # nearest flat frame, applied to the reference orientation, so the
                    # orientation is continuous where the foot stops or starts rolling.
                    f = _nearest_flat(flat[:, i], t)
                    if f is None:
                        Q.append(wq[t, pts[i]])
                    else:
                        delta = quat.mul(quat.conj(wq[f, pts[i]]), wq[t, pts[i]])
                        Q.append(quat.normalize(quat.mul(wq[int(ref[f]), pts[i]], delta)))
                P = np.empty((len(pts), 3))
                P[h] = tgt[t, h]
                for i in range(h, len(pts) - 1):
                    P[i + 1] = P[i] + quat.rotate(Q[i], offs[i + 1])
                for i in range(h - 1, -1, -1):
                    P[i] = P[i + 1] - quat.rotate(Q[i], offs[i + 1])
            for i, p in enumerate(pts):
                ori = Q[i] if (i < len(Q) and p < J) else None
                cons.append(Constraint(p, int(t), np.array(P[i], dtype=float),
                                       None if ori is None else np.array(ori, dtype=float)))
    cons.sort(key=lambda c: (c.frame, c.point))
    return cons


def _junction_plants(mask, src_feet, windows, beta, gap, merge_distance, group=None):
    """The output plant mask around the junctions, so that every foot has one spot.
    ``beta``: per window, B's blend weights ``(n_w,)``.

    mask (F, K): plants from the sources (inside a window: the dominant source's, or
    both's); src_feet (F, K, 3): the shown source's foot positions; group (K,): the foot
    of each point (``_foot_groups``; default: every point on its own). The decision is
    made per foot, for all its points (ankle, toe, toe tip) together, because the foot
    is rigid. Where A's plants of a foot and B's meet at a window (runs within ``gap``
    frames of it, through the dominance switch or on either side of it), the foot
    merges when every point planted on both sides has its A spot (at its last A frame)
    and its B spot (at its first B frame) within ``merge_distance``: gaps of at most
    ``gap`` frames between a point's A and B runs are filled. Otherwise the foot is
    released: every run of it through the switch is cut for ``gap`` frames around the
    switch, so the foot steps from A's spot to B's and never holds A's point at one
    spot and B's point at another in the same frames (A's other runs end before the
    switch, B's begin at it or later)."""
    F, K = mask.shape
    group = np.arange(K) if group is None else np.asarray(group)
    out = mask.copy()
    for w, (s, e) in enumerate(windows):
        n = e - s
        c = s + (int(np.argmax(beta[w] >= 0.5)) if n else 0)  # first B-dominant frame
        lo, hi = max(0, s - gap), min(F, e + gap)
        for g in np.unique(group):
            qs = [int(q) for q in np.flatnonzero(group == g)]
            a_side, b_side = {}, {}  # q -> (start, end) of A's last / B's first run
            for q in qs:
                starts, ends = _runs_1d(out[lo:hi, q])
                starts, ends = starts + lo, ends + lo
                a_runs = [(r0, r1) for r0, r1 in zip(starts, ends) if r0 < c]
                b_runs = [(r0, r1) for r0, r1 in zip(starts, ends) if r1 > c]
                if a_runs:
                    a_side[q] = a_runs[-1]
                if b_runs:
                    b_side[q] = b_runs[0]
            both = [q for q in qs if q in a_side and q in b_side]
            if not both:
                continue
            # A's spot of a point: at its last A-planted frame (before the switch); B's:
            # at its first B-planted frame (from the switch on).
            d = [np.linalg.norm(src_feet[min(a_side[q][1], c) - 1, q] - src_feet[max(b_side[q][0], c), q])
                 for q in both]
            if max(d) > merge_distance:
                # Only a run through the switch holds A's and B's spots in the same
                # frames (other A runs end before the switch, B runs start after it).
                through = [q for q in a_side if a_side[q] == b_side.get(q)]
                out[max(0, c - gap // 2 - 1):min(F, c + (gap + 1) // 2), through] = False
                continue
            for q in both:
                (a0, a1), (b0, b1) = a_side[q], b_side[q]
                if (a0, a1) != (b0, b1) and b0 - a1 <= gap:
                    out[a1:b0, q] = True
    return out


def _drop_short_runs(mask, windows, min_len, gap):
    """``mask (F, K)`` without the runs shorter than ``min_len`` frames that touch a
    window widened by ``gap`` frames (elsewhere the detector already dropped them)."""
    out = mask.copy()
    F = len(mask)
    near = np.zeros(F, dtype=bool)
    for s, e in windows:
        near[max(0, s - gap):min(F, max(e, s + 1) + gap)] = True
    for q in range(mask.shape[1]):
        for s, e in zip(*_runs_1d(mask[:, q])):
            if e - s < min_len and near[s:e].any():
                out[s:e, q] = False
    return out


def _nearest_flat(col, t):
    """The frame nearest ``t`` where ``col (F,)`` is True; None if there is none."""
    idx = np.flatnonzero(col)
    if len(idx) == 0:
        return None
    return int(idx[np.argmin(np.abs(idx - t))])


def _foot_groups(feet, skeleton):
    """(K,) group id per foot point: points on one foot (ankle, toe, toe tip: each an
    ancestor of the next) share the id of the topmost of them."""
    fset = {int(p): k for k, p in enumerate(feet)}
    group = np.arange(len(feet))
    for k, p in enumerate(feet):
        j = point_joint(skeleton, p)
        while j >= 0:
            if j in fset and j != p:
                group[k] = fset[j]
            j = int(skeleton.parents[j])
    return group


def _rigid_targets(held, foot_pos, feet, skeleton, merge_distance=np.inf, stray_pos=None):
    """One world target (3,) and one reference frame per held plant ``(q, start, end)``,
    consistent with one rigid foot: the points of a foot whose plants overlap in time
    all take their positions at one reference frame, the middle one of the frames where
    most of them are planted. A plant not planted at that frame takes its position at
    its own frame nearest to it. ``foot_pos (F, K, 3)``. A plant strays from its
    component's spot when its point drifts by more than ``merge_distance`` during the
    plant, or when its spot (at its own frame nearest the reference) lies farther than
    that from where the foot's pose at the reference frame puts the point (the foot
    pivoted in between, e.g. about the heel, then planted its toe elsewhere): a
    straying plant gets its own reference, as holding it at the component's would pose
    the foot as at the reference while the point sits at its own spot. This is judged
    on ``stray_pos`` (default ``foot_pos``): the captured feet, not the crossfade's,
    whose planted feet slide through a blend window; a split plant overlapping the
    others in time would get targets the rigid foot cannot meet at once (its target
    jumps where the other points' plants begin)."""
    group = _foot_groups(feet, skeleton)
    out = [None] * len(held)
    refs = [None] * len(held)
    by_group = {}
    for n, (q, s, e) in enumerate(held):
        by_group.setdefault(int(group[q]), []).append(n)
    F = len(foot_pos)
    for members in by_group.values():
        members.sort(key=lambda n: held[n][1])
        comp, end = [], -1
        comps = []
        for n in members:  # components of plants overlapping in time
            q, s, e = held[n]
            if comp and s >= end:
                comps.append(comp)
                comp, end = [], -1
            comp.append(n)
            end = max(end, e)
        if comp:
            comps.append(comp)
        while comps:
            comp = comps.pop(0)
            count = np.zeros(F, dtype=int)
            for n in comp:
                count[held[n][1]:held[n][2]] += 1
            # The middle of the frames where most of the foot is planted: holding the
            # foot there departs least from the captured (slightly drifting) plant, so
            # the leg stays within reach at both ends.
            best = np.flatnonzero(count == count.max())
            r = int(best[len(best) // 2])
            keep, split = [], []
            for n in comp:
                q, s, e = held[n]
                sp = foot_pos if stray_pos is None else stray_pos
                own = min(max(r, s), e - 1)
                # Far: the point drifts from its spot during the plant, or its spot is
                # not where the foot's pose at the reference frame puts it (the foot
                # pivoted between this plant and the reference).
                far = max(np.linalg.norm(sp[s:e, q] - sp[own, q], axis=-1).max(),
                          np.linalg.norm(sp[own, q] - sp[r, q])) > merge_distance
                (split if far and len(comp) > 1 else keep).append(n)
            if not keep:  # every plant strays: the longest keeps the reference
                longest = max(comp, key=lambda n: held[n][2] - held[n][1])
                keep, split = [longest], [n for n in comp if n != longest]
            for n in keep:
                q, s, e = held[n]
                out[n] = foot_pos[min(max(r, s), e - 1), q].copy()
                refs[n] = r
            # Plants that stray from this spot (the foot pivoted or stepped while
            # another of its points stayed down) get their own reference each.
            comps = [[n] for n in split] + comps
    return out, refs


def _cut_motion(aligned, cuts):
    """The naive cut on the same frames: A up to (not including) i, then aligned B from
    j, no blend. Returns (motion, joins): joins are the cut motion's first frame of
    each next clip (its timeline is shorter than the blended one by the blend frames)."""
    parts, joins = [], []
    s, out = 0, 0
    for k, m in enumerate(aligned):
        e = cuts[k][0] if k < len(cuts) else m.num_frames
        parts.append(m[s:e])
        out += e - s
        if k < len(cuts):
            joins.append(out)
            s = cuts[k][1]
    t = np.concatenate([p.translations for p in parts])
    r = np.concatenate([p.rotations for p in parts])
    return aligned[0].replace(translations=t, rotations=r, euler_hint=None), joins


def confine(initial, fitted, frames, ramp):
    """The fitted motion kept to the stretch the constraints need: frames from the first
    to the last constrained frame are ``fitted``'s, frames farther than ``ramp`` from
    them are ``initial``'s exactly, and in between the displacement ``fitted ⊖ initial``
    fades out with a C2 smootherstep weight (so the joins stay smooth in pose, velocity
    and acceleration). The fitter's own locality reaches three coarsest knot spans past
    the last constraint; this bounds the change by ``ramp`` frames, so that the output
    away from a transition is its source clips' frames unchanged.

    Returns (motion, (lo, hi)): the changed frames are ``[lo, hi)`` at most."""
    F = initial.num_frames
    if len(frames) == 0:
        return initial, (0, 0)
    c_lo, c_hi = int(np.min(frames)), int(np.max(frames))
    t = np.arange(F)
    dist = np.maximum(c_lo - t, t - c_hi).clip(min=0)
    w = smootherstep(1.0 - dist / max(ramp, 1)) if ramp > 0 else (dist == 0).astype(float)
    d = fitted.ominus(initial) * w[:, None, None]
    out = initial.oplus(d)
    tr, rot = out.translations, out.rotations
    full = w >= 1.0
    tr[full], rot[full] = fitted.translations[full], fitted.rotations[full]
    none = w <= 0.0
    tr[none], rot[none] = initial.translations[none], initial.rotations[none]
    lo, hi = max(0, c_lo - ramp), min(F, c_hi + ramp + 1)
    return out.replace(translations=tr, rotations=rot), (lo, hi)
