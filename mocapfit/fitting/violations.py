"""Whether a result kept its own limits: the constraint tolerance, the peak joint
acceleration against its sources', the plants it says it held.

Each check returns a list of violation records, plain JSON-ready dicts::

    {"limit": "constraint_tolerance" | "orientation_tolerance" | "peak_acceleration"
              | "plant_held",
     "joint": name, "frame": output frame (0-based) of the worst case,
     "amount": how far it went, "limit_value": the limit, "units": of both,
     "message": one line for a person, e.g.
        "LeftFoot frame 231: constraint error 2.31 mm > tolerance 1 mm"}

(plus what the limit needs to be read: a run's ``frames`` [first, end), a peak's
``peak`` and ``source_peak``). Lengths are in file units, or in mm in the messages when
the unit is known; accelerations in file units per second squared. Nothing here prints:
the commands log the messages (``mocapfit.cli.finish``).

``fit_violations``, ``stitch_violations`` and ``retarget_violations`` check one job's
result; the checks themselves are ``constraint_violations``,
``acceleration_violations`` and ``held_plant_violations``.
"""

import numpy as np

from mocapfit.body import calibration_frames

from .fitter import MEASURE_FRAMES, ORIENTATION_TOLERANCE_DEG, POP_WINDOW_SECONDS, default_tolerance
from .metrics import joint_accelerations

# Peak joint acceleration over the frames a job changed above this factor of its
# sources' largest peak is a pop (the project's measure: issue 21's bar).
ACCELERATION_FACTOR = 1.5
# Accelerations are measured over blocks of this many frames: a long clip never holds
# all its world positions at once.
BLOCK_FRAMES = 4096


def _length(value, meters_per_unit, body_height):
    """A length (file units) as a message says it: mm when the unit is known, else
    file units and % of the body height (when known)."""
    if meters_per_unit:
        return f"{1000.0 * value * meters_per_unit:.3g} mm"
    if body_height:
        return f"{value:.3g} units ({100.0 * value / body_height:.3g} % of body height)"
    return f"{value:.3g} units"


def _record(limit, joint, frame, amount, limit_value, units, message, **extra):
    return {"limit": limit, "joint": joint, "frame": int(frame), "amount": float(amount),
            "limit_value": float(limit_value), "units": units, "message": message, **extra}


def _runs(frames):
    """Index arrays into ``frames (N,)`` (ints), one per run of consecutive frames,
    each in frame order."""
    order = np.argsort(frames, kind="stable")
    breaks = np.flatnonzero(np.diff(frames[order]) > 1) + 1
    return np.split(order, breaks)


def _where(frame, frames):
    """"frame 12" or "frame 12 (worst of frames 10-14)" for a run [first, end)."""
    first, end = frames
    return f"frame {frame}" if end - first <= 1 else f"frame {frame} (worst of frames {first}-{end - 1})"


def _run_violations(limit, joints, frames, amounts, bad, limit_value, units, describe):
    """One record per (joint, run of consecutive frames) where ``bad (N,)`` holds, at
    the run's largest amount. joints (N,) names, frames (N,) ints, amounts (N,) floats;
    ``describe(amount)`` -> the message's "<what> <amount> > <limit>" part."""
    out = []
    for name in dict.fromkeys(joints[bad]):
        sel = np.flatnonzero(bad & (joints == name))
        for run in _runs(frames[sel]):
            rows = sel[run]
            worst = rows[np.argmax(amounts[rows])]
            span = [int(frames[rows[0]]), int(frames[rows[-1]]) + 1]
            out.append(_record(limit, str(name), frames[worst], amounts[worst], limit_value, units,
                               f"{name} {_where(int(frames[worst]), span)}: {describe(amounts[worst])}",
                               frames=span))
    return out


def constraint_violations(rows, tolerance, meters_per_unit=None, body_height=None,
                          orientation_tolerance_deg=ORIENTATION_TOLERANCE_DEG):
    """The constraints off by more than ``tolerance`` (file units) in position, or by
    more than ``orientation_tolerance_deg`` in orientation: one record per joint and run
    of consecutive frames, naming the worst frame, so that a 100-frame miss is one line.

    rows: constraint report rows ``{"joint", "frame", "error"[, "orientation_error_deg"]}``
    (``constraints.ConstraintSet.rows``: ``FitResult.constraints``, a stitch's
    ``constraints``); frames as the rows give them (the job's output frames)."""
    if not rows:
        return []
    joints = np.array([r["joint"] for r in rows], dtype=object)
    frames = np.array([r["frame"] for r in rows], dtype=int)
    pe = np.array([r["error"] for r in rows], dtype=float)
    oe = np.array([r.get("orientation_error_deg", 0.0) for r in rows], dtype=float)
    out = _run_violations(
        "constraint_tolerance", joints, frames, pe, pe > tolerance, tolerance, "file units",
        lambda e: (f"constraint error {_length(e, meters_per_unit, body_height)} > tolerance "
                   f"{_length(tolerance, meters_per_unit, body_height)}"))
    out += _run_violations(
        "orientation_tolerance", joints, frames, oe, oe > orientation_tolerance_deg, orientation_tolerance_deg,
        "degrees", lambda e: f"orientation error {e:.3g} deg > tolerance {orientation_tolerance_deg:.3g} deg")
    return out


def peak_joint_acceleration(motion, frames=None, block=BLOCK_FRAMES, positions=None):
    """(peak, frame, joint): the largest joint acceleration magnitude of ``motion``
    (file units/s², ``metrics.joint_accelerations`` of the joints' world positions) at
    the frames where ``frames (F,) bool`` is True (None: every frame), with its frame and
    joint index; ``(0.0, -1, -1)`` when none counts. The first and last frames have no
    central difference and never count. Only the blocks of ``block`` frames holding a
    counted frame are computed. positions: None, or ``motion``'s world positions
    ``(F, J, 3)`` or with End Sites ``(F, J+E, 3)`` (file units) when the caller has
    them: read instead of computed (the same bits: FK is per frame)."""
    F = motion.num_frames
    mask = np.ones(F, dtype=bool) if frames is None else np.array(frames, dtype=bool)
    if F < 3:
        return 0.0, -1, -1
    mask[[0, -1]] = False
    todo = np.flatnonzero(mask)
    best = (0.0, -1, -1)
    k = 0
    while k < len(todo):
        lo = int(todo[k])
        hi = min(lo + block, F - 1)  # frames [lo, hi) measured: positions of lo-1 .. hi
        pos = (motion[lo - 1:hi + 1].world_positions() if positions is None
               else positions[lo - 1:hi + 1, :motion.num_joints])
        acc = joint_accelerations(pos, motion.frame_time)
        acc[~mask[lo:hi]] = -np.inf
        r, j = np.unravel_index(np.argmax(acc), acc.shape)
        if acc[r, j] > best[0]:
            best = (float(acc[r, j]), lo + int(r), int(j))
        k = int(np.searchsorted(todo, hi))
    return best


def source_peak(motion, near=None, reach_seconds=POP_WINDOW_SECONDS, positions=None):
    """(peak, calibration): a source clip's largest joint acceleration (file units/s²)
    beyond its leading calibration pose (``carriers.calibration_frames``, looked for in
    its first ``fitter.MEASURE_FRAMES`` frames as the fitter does: CMU's T-pose frame 0,
    whose jump into the motion is no measure of what the motion does), and how many
    frames that pose is. near: None (the whole clip), or frames (ints) the peak is
    taken within ``reach_seconds`` of, as the fitter judges a pop (the whole of a clip
    up to twice that long): a long clip then costs its constrained stretch. positions:
    None, or the clip's world positions with End Sites ``(F, J+E, 3)`` (file units) when
    the caller has them (no forward kinematics then)."""
    F = motion.num_frames
    calibration = calibration_frames(motion if F <= MEASURE_FRAMES else motion[:MEASURE_FRAMES],
                                     None if positions is None else positions[:MEASURE_FRAMES])
    counted = _beyond(F, calibration)
    if near is not None:
        counted &= _within(F, np.asarray(near, dtype=int), int(round(reach_seconds / float(motion.frame_time))))
    return peak_joint_acceleration(motion, counted, positions=positions)[0], calibration


def _within(num_frames, frames, reach):
    """(F,) bool: the frames within ``reach`` frames of any of ``frames``."""
    cover = np.zeros(num_frames + 1, dtype=int)
    np.add.at(cover, np.clip(frames - reach, 0, num_frames), 1)
    np.add.at(cover, np.clip(frames + reach + 1, 0, num_frames), -1)
    return np.cumsum(cover)[:num_frames] > 0


def _beyond(num_frames, calibration):
    """(F,) bool: the frames whose acceleration does not involve a leading calibration
    pose of ``calibration`` frames (the frames after the first one after it)."""
    out = np.ones(num_frames, dtype=bool)
    out[:calibration + 1] = False
    return out


def acceleration_violations(motion, frames, reference_peak, factor=ACCELERATION_FACTOR):
    """[] or the one record of a peak joint acceleration over ``frames (F,) bool`` (the
    frames the job changed) above ``factor`` × ``reference_peak`` (its sources' largest
    peak, file units/s²), naming the joint and frame of the peak and the ratio. A
    reference of 0 (sources that never accelerate) gives no ratio and no record."""
    peak, frame, joint = peak_joint_acceleration(motion, frames)
    if not reference_peak > 0 or peak <= factor * reference_peak:
        return []
    ratio = peak / reference_peak
    name = motion.skeleton.names[joint]
    return [_record("peak_acceleration", name, frame, ratio, factor, "x the sources' peak",
                    f"{name} frame {frame}: peak acceleration {ratio:.3g}x the sources' peak > {factor:g}x",
                    peak=peak, source_peak=float(reference_peak))]


def held_plant_violations(motion, contacts, constraints, tolerance, meters_per_unit=None, body_height=None):
    """One record per held plant whose point strays from the path it is held on by more
    than ``tolerance`` (file units) at some frame of the plant, naming the frame of the
    worst: a foot that slides off its hold.

    contacts: records with the fields ``point``, ``joint``, ``start``, ``end``, ``kind``
    (a stitch's ``contacts``, ``stitch.results.ContactRow``; ``point`` a column of
    ``world_positions(include_end_sites=True)``, frames [start, end) of ``motion``);
    only ``kind == "held"`` rows count. constraints:
    the stitch's constraint rows ``{"joint", "frame", "target"}``: a held foot follows
    its sources' own path, so the spot it must be at is the target of its frame."""
    targets = {(c["joint"], int(c["frame"])): c["target"] for c in constraints if c.get("target") is not None}
    held = [c for c in contacts if c.kind == "held" and c.end > c.start]
    if not held:
        return []
    frames = np.unique(np.concatenate([np.arange(c.start, c.end) for c in held]))
    pos = motion[frames].world_positions(include_end_sites=True)
    out = []
    for c in held:
        own = [(f, targets[(c.joint, f)]) for f in range(c.start, c.end) if (c.joint, f) in targets]
        if not own:
            continue
        fr = np.array([f for f, _ in own])
        d = np.linalg.norm(pos[np.searchsorted(frames, fr), int(c.point)] - np.array([x for _, x in own]), axis=-1)
        k = int(np.argmax(d))
        if d[k] > tolerance:
            frame = int(fr[k])
            out.append(_record("plant_held", c.joint, frame, d[k], tolerance, "file units",
                               f"{c.joint} frame {frame}: held plant (frames {c.start}-{c.end - 1}) "
                               f"strays {_length(d[k], meters_per_unit, body_height)} from its hold > tolerance "
                               f"{_length(tolerance, meters_per_unit, body_height)}",
                               frames=[int(c.start), int(c.end)]))
    return out


def _dilated(mask):
    """``mask (F,) bool`` and the frames next to it: a frame's acceleration depends on
    its neighbours, so a changed frame changes theirs too."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    return out


def _sorted(violations):
    return sorted(violations, key=lambda v: (v["frame"], v["limit"], v["joint"]))


def fit_violations(result, peak_and_calibration, meters_per_unit=None):
    """The limits of a fit (``fitter.FitResult``): every constraint within the fit's
    tolerance, and the peak joint acceleration over the frames the warp changed (and
    their neighbours) at most ``ACCELERATION_FACTOR`` × the source clip's largest peak.
    peak_and_calibration: ``source_peak`` of the source near the constrained frames,
    measured before the fit (a fit in place no longer has the source); meters_per_unit:
    for the messages (None: file units)."""
    peak, calibration = peak_and_calibration
    F = result.motion.num_frames
    out = constraint_violations(result.constraints, result.tolerance, meters_per_unit, result.body_height)
    if result.warp is not None:
        changed = _dilated(result.warp.changed_frames(F)) & _beyond(F, calibration)
        out += acceleration_violations(result.motion, changed, peak)
    return _sorted(out)


def stitch_tolerance(result, tolerance=None):
    """The constraint tolerance (file units) a stitch's fitter used (``result.tolerance``),
    else ``tolerance`` as given, else the fitter's default for the stitch's unit and
    body height."""
    if getattr(result, "tolerance", None) is not None:
        return float(result.tolerance)
    if tolerance is not None:
        return float(tolerance)
    return default_tolerance(result.motion, result.body_height, result.units.get("meters_per_unit"))


def stitch_violations(result, tolerance=None):
    """The limits of a stitch (``stitch.StitchResult``). Every method: the peak joint
    acceleration over every frame the output changed (the transition windows and
    ``changed_frames``, and their neighbours) at most ``ACCELERATION_FACTOR`` × the
    sources' largest peak (the report's ``peak_acceleration_sources``). The warp also
    promises its plants: every constraint within the fitter's tolerance
    (``stitch_tolerance``) and every held plant's point still within it of its hold."""
    motion = result.motion
    F = motion.num_frames
    mpu = result.units.get("meters_per_unit")
    changed = np.zeros(F, dtype=bool)
    lo, hi = result.changed_frames
    changed[lo:hi] = True
    for t in result.transitions:
        s, e = t.out_start, t.out_end
        changed[max(0, s - 1 if e == s else s):max(e, s + 1)] = True  # a cut: the frames around it
    out = acceleration_violations(motion, _dilated(changed), result.metrics["output"]["peak_acceleration_sources"])
    if result.method == "warp":
        tol = stitch_tolerance(result, tolerance)
        out += constraint_violations(result.constraints, tol, mpu, result.body_height)
        out += held_plant_violations(motion, result.contacts, result.constraints, tol, mpu, result.body_height)
    return _sorted(out)


def retarget_violations(result, meters_per_unit=None):
    """The limits of a retarget (``retarget.RetargetResult``): the plant (and hand)
    constraints within the fitter's tolerance, and the target's peak joint acceleration
    (every frame is new, but for the source's calibration pose) at most
    ``ACCELERATION_FACTOR`` × the source's largest peak (``source_peak``) scaled to the
    target by the leg length ratio. meters_per_unit: the target's, for the messages."""
    out = []
    if result.fit is not None:
        out += constraint_violations(result.fit.constraints, result.fit.tolerance, meters_per_unit,
                                     result.fit.body_height)
    peak, calibration = source_peak(result.source_used)
    out += acceleration_violations(result.motion, _beyond(result.motion.num_frames, calibration),
                                   result.scale * peak)
    return _sorted(out)
