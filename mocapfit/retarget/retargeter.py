"""Retargeting: carry a motion onto a differently built and differently named skeleton.

Three steps (Gleicher 1998; Lee & Shin 1999 §5):

1. **Rotation transfer, rest-pose aware** (:mod:`mocapfit.retarget.transfer`). For each mapped joint, the source's world
   rotation relative to its rest, ``D(t) = G_s(t) G_s^rest⁻¹``, is applied to the
   target joint's rest world rotation: ``G_t(t) = C(t) · D(t) · S · G_t^rest``. ``S``
   (fixed) turns the target's rest bone directions onto the source's rest bone
   directions, so a T-pose source drives an A-pose (or arms-down) target with every
   bone pointing the same way; ``C(t)`` (per frame, single-bone joints only) is the
   smallest rotation that fixes what a chain of different length leaves over (a target
   bone spanning two source bones). Each rest pose comes from the file's offsets
   (default), from a frame, or from another file. Unmapped target joints keep their
   rest rotation relative to their parent.
2. **Proportions.** The root translation is scaled by the ratio of leg lengths
   (thigh + shin, both sides) and shifted vertically so the target's feet meet the
   scaled floor.
3. **Foot plants.** Plants detected in the source (:mod:`mocapfit.ground.contacts`) become
   per-frame world position constraints on the corresponding target points: the
   target's own mean position over the plant plus the source's (scaled) movement
   within it, so the target slides no more than the source did. The multilevel
   fitter (:mod:`mocapfit.fitting.fitter`) enforces them; a second pass adds constraints
   wherever a target foot point still sinks below the floor more than the source's did.

Output: the target's own skeleton (names, channel orders, End Sites, offsets). Non-root
joint translations are the target's OFFSETs, also for targets with position channels
on every joint (Eyes Japan), whose channels hold exactly the OFFSET in every frame.
The source's ``euler_hint`` is dropped.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from mocapfit import quat
from mocapfit.body import JointMap, body_of, build_map, carriage, joint_roles, subtree_points, up_axis_index
from mocapfit.errors import MocapfitError
from mocapfit.fitting import Constraint, FitOptions, fit
from mocapfit.fk import world_points_and_rotations
from mocapfit.ground import detect_contacts, floor_constraints, foot_anchors, foot_points, source_plant_constraints
from mocapfit.motion import Motion

from .options import RetargetOptions
from .transfer import RestPose, leg_length, point_map, rest_pose, transfer_rotations

# The floor: this percentile over frames of the lowest foot point (as contacts' default).
FLOOR_PERCENTILE = 1.0


def foot_floor(positions, points, up):
    """A floor level (file units along axis ``up``): the 1st percentile over frames of the
    lowest of ``points`` in ``positions (F, P, 3)`` (so a calibration frame or two, such
    as CMU's T-pose frame 0, does not set it)."""
    return float(np.percentile(positions[:, points, up].min(axis=1), FLOOR_PERCENTILE))


# ------------------------------------------------------------- the whole job
@dataclass
class RetargetResult:
    """motion: the retargeted motion on the target skeleton; initial: after rotation
    transfer and root scaling, before the plants were fitted; fit: the FitResult (None
    when plants were not fitted); the rest are facts for the report."""

    motion: Motion
    initial: Motion
    jmap: object
    scale: float
    root_shift: np.ndarray
    contacts: list
    constraints: list
    fit: object = None
    floor_source: float = 0.0
    floor_target: float = 0.0
    up: int = 1
    source_rest: str = "offsets"
    target_rest: str = "offsets"
    floor_constraints: int = 0
    notes: list = field(default_factory=list)
    # Where a skeleton has helpers above its pelvis: (source body motion, target body
    # motion, its initial, the body map, contacts and constraints on the bodies), which
    # report() measures; motion/initial/contacts/constraints above are on the full rigs.
    body: tuple = None
    source_used: Motion = None  # the source as retargeted (turned to the target's up axis)


def turn_up(motion, up_from, up_to):
    """The motion turned rigidly (about the origin) so that axis ``up_from`` points
    along ``up_to``: the shortest quarter turn, applied to the root's translation and
    rotation; a stated ``up_axis`` becomes ``up_to``'s."""
    a, b = np.eye(3)[up_from], np.eye(3)[up_to]
    turn = quat.exp(np.cross(a, b) * (np.pi / 2))
    t = motion.translations.copy()
    r = motion.rotations.copy()
    t[:, 0] = quat.rotate(turn, t[:, 0])
    r[:, 0] = quat.normalize(quat.mul(turn, r[:, 0]))
    return motion.replace(translations=t, rotations=r, euler_hint=None,
                          up_axis="XYZ"[up_to] if motion.up_axis else None)


def _body_rest(rest, carry):
    """A RestPose of the full skeleton as one of the carriage's body skeleton."""
    if rest is None or carry.identity:
        return rest
    keep = carry.keep
    local = rest.local[keep].copy()
    local[0] = rest.world[keep[0]]
    pts = rest.points[[carry.full_point(q) for q in range(carry.body.num_joints + len(carry.body.end_site_parents))]]
    return RestPose(local, rest.world[keep], pts - pts[0], rest.source)


def retarget(source, target, jmap=None, options=None, **overrides):
    """Retarget ``source`` (Motion) onto ``target`` (a Skeleton, or a Motion whose
    skeleton defines the character) as ``options`` say (a
    :class:`~mocapfit.retarget.options.RetargetOptions`; keyword arguments override its
    fields). jmap: a JointMap (default: :func:`mapping.build_map`, with the options'
    ``map_path`` applied). Returns a :class:`RetargetResult`.
    """
    opts = RetargetOptions.of(options, **overrides)
    tmotion = target if isinstance(target, Motion) else None
    tskel = target.skeleton if tmotion is not None else target
    # The source's legs carry the plants and the scale: one line naming what is missing.
    body_of(source.skeleton).require(("pelvis", "hip", "knee", "ankle"), "retarget: source")
    if jmap is None:
        jmap = build_map(source.skeleton, tskel, opts.map_path)
    # A root bone above the pelvis on either side: retarget the bodies, then write the
    # target's helpers the way the target rig carries them (body.carriage).
    sb, sc = carriage(source)
    tb, tc = carriage(tmotion if tmotion is not None else Motion.rest(tskel, frame_time=source.frame_time))
    if not (sc.identity and tc.identity):
        return _retarget_bodies(jmap, (sb, sc), (tb if tmotion is not None else tb.skeleton, tc), opts)
    # Up axes (stated by a file, else from each body): a Z-up source drives a Y-up
    # target standing up in the target's world.
    tup = up_axis_index(tmotion if tmotion is not None else Motion.rest(tskel))
    spos = source.world_positions(include_end_sites=True)  # once: the up axis, the floor, the plants
    sup = up_axis_index(source, spos)
    notes = []
    if tup != sup:
        source = turn_up(source, sup, tup)
        spos = source.world_positions(include_end_sites=True)
        notes.append(f"the source is {'XYZ'[sup]}-up and the target {'XYZ'[tup]}-up: the source was turned "
                     f"to {'XYZ'[tup]}-up first")
    result, spos, tpos = _initial_result((source, spos), (tskel, tmotion), jmap, opts, notes)
    if not opts.fit_plants and not opts.hands:
        return result
    return _fit_plants(result, spos, tpos, opts)


def _retarget_bodies(jmap, source_carriage, target_carriage, options):
    """``retarget`` of rigs with helpers above the pelvis: the source body ``sb`` onto the
    target body (``carriage``'s pairs (body, Carriage) of each side; the target body as
    a Motion or a Skeleton), then the target's helpers written the way its rig carries
    them. ``options``: the RetargetOptions."""
    (sb, sc), (tb, tc) = source_carriage, target_carriage
    tbs = tb.skeleton if isinstance(tb, Motion) else tb
    bmap = JointMap(sb.skeleton, tbs,
                    np.array([-1 if jmap.source_of[t] < 0 or sc.body_point(int(jmap.source_of[t])) is None
                              else sc.body_point(int(jmap.source_of[t])) for t in tc.keep]),
                    tuple(joint_roles(tbs)))
    res = retarget(sb, tb, bmap, replace(options, source_rest=_body_rest(options.source_rest, sc),
                                         target_rest=_body_rest(options.target_rest, tc), map_path=None))
    res.body = (sb, res.motion, res.initial, bmap, list(res.contacts), list(res.constraints))
    res.motion, res.initial, res.jmap = tc.restore(res.motion), tc.restore(res.initial), jmap
    res.contacts = [replace(c, point=sc.full_point(c.point)) for c in res.contacts]
    res.constraints = [replace(c, point=tc.full_point(c.point)) for c in res.constraints]
    return res


def _initial_result(posed, target, jmap, opts, notes):
    """Steps 1 and 2 and the plant detection: a RetargetResult whose motion is the
    initial one (rotations transferred, root scaled and lifted), with the source's
    contacts; and the source's and the initial motion's world positions (F, P, 3) (each
    in its file units). posed: (the source, its world positions with End Sites); target:
    (its skeleton, its Motion or None); opts: the RetargetOptions."""
    source, spos = posed
    tskel, tmotion = target
    source_rest = opts.source_rest or rest_pose(source.skeleton)
    target_rest = opts.target_rest or rest_pose(tskel)
    F = source.num_frames
    rotations = transfer_rotations(source, jmap, source_rest, target_rest, opts.align_bones)
    ess = jmap.essential()
    scale = leg_length(tskel, ess, 1) / leg_length(source.skeleton, ess, 0)
    up = up_axis_index(source, spos)
    sfeet = foot_points(source.skeleton)
    tfeet = foot_points(tskel)
    if not sfeet or not tfeet:
        raise MocapfitError("cannot find the feet of the " + ("source" if not sfeet else "target") + " skeleton")
    floor_s = foot_floor(spos, sfeet, up)
    if ess[(None, "pelvis")] != (0, 0):  # carriage() made both pelvises the root
        raise MocapfitError("retargeting needs the pelvis of each skeleton to drive the other's")
    translations = np.broadcast_to(tskel.offsets, (F, tskel.num_joints, 3)).copy()
    translations[:, 0] = scale * source.translations[:, 0]
    initial = Motion(tskel, translations, rotations, source.frame_time, euler_hint=None,
                     meters_per_unit=None if tmotion is None else tmotion.meters_per_unit,
                     up_axis=source.up_axis)
    tpos = initial.world_positions(include_end_sites=True)
    floor_t = scale * floor_s
    contacts = detect_contacts(source, points=sfeet, up=up, positions=spos, **(opts.contact_thresholds or {}))
    shift = np.zeros(3)
    shift[up] = _root_lift(contacts, ess, (spos, tpos), (source.skeleton, tskel), (floor_s, floor_t), scale, up, tfeet)
    if abs(shift[up]) > 0:
        translations[:, 0] += shift
        initial = initial.replace(translations=translations)
        tpos = tpos + shift
    result = RetargetResult(initial, initial, jmap, float(scale), shift, [], [], None, floor_s, floor_t, up,
                            source_rest.source, target_rest.source, notes=notes, source_used=source)
    result.contacts = contacts
    return result, spos, tpos


def _fit_plants(result, spos, tpos, opts):
    """Step 3: ``result`` (from ``_initial_result``; positions ``spos``, ``tpos`` (F, P, 3)
    of its source and initial motion) with the plant (and hand) constraints fitted, and
    refitted with floor constraints where a foot still sinks, as the RetargetOptions
    ``opts`` say."""
    source, initial, jmap = result.source_used, result.initial, result.jmap
    scale, up = result.scale, result.up
    sfeet, tfeet = foot_points(source.skeleton), foot_points(initial.skeleton)
    pmap = point_map(jmap)
    anchors = foot_anchors(initial.skeleton, tfeet + [q for q in pmap.values() if q not in tfeet], jmap.essential())
    ipos, trot = world_points_and_rotations(initial.skeleton, initial.translations, initial.rotations)
    constraints = []
    if opts.fit_plants:
        constraints = source_plant_constraints(result.contacts, pmap, spos, tpos, trot, scale, anchors,
                                               source.skeleton)
        if not constraints:
            result.notes.append("no foot plants found in the source: nothing to fit")
    if opts.hands:
        constraints = constraints + hand_constraints(jmap, spos, tpos, scale)
    result.constraints = constraints
    if not constraints:
        return result
    fitted, fit_result = _fit((initial, ipos), constraints, opts)
    if opts.floor_pass and opts.fit_plants:
        more, changed = floor_constraints(fitted, constraints, spos, (sfeet, tfeet),
                                          (result.floor_source, result.floor_target), scale, up, anchors)
        if changed:
            result.floor_constraints = changed
            constraints = more
            result.constraints = constraints
            fitted, fit_result = _fit((initial, ipos), constraints, opts)
    result.motion = fitted
    result.fit = fit_result
    return result


def _root_lift(contacts, ess, positions, skeletons, floors, scale, up, tfeet):
    """Vertical root offset (target units) after scaling: during the source's ankle
    plants the target's ankles stand as high above their own soles (the ankle's height
    over the lowest point of its foot in those frames) as the source's did over theirs,
    scaled. positions: (spos (F, Ps, 3), tpos (F, Pt, 3)), source and target world
    positions (each side's file units); skeletons: (source, target); floors: (source's,
    target's) floor levels; ess: ``JointMap.essential()``.
    A clip on its own skeleton gets 0. Without ankle plants: the target's lowest foot
    level is put on the scaled floor."""
    (spos, tpos), (sskel, tskel), (floor_s, floor_t) = positions, skeletons, floors
    feet = {ess[(side, "ankle")][0]: ess[(side, "ankle")][1] for side in ("L", "R")}
    frames_s, frames_t = [], []
    hs, ht = [], []
    for c in contacts:
        if int(c.point) in feet:
            a_s, a_t = int(c.point), feet[int(c.point)]
            fr = slice(c.start, c.end)
            frames_s.append(spos[fr, a_s, up])
            frames_t.append(tpos[fr, a_t, up])
            # The ankle over its sole in the planted frames themselves (a rest pose need
            # not stand upright in the world: LAFAN1's lies along X).
            hs.append(np.mean(spos[fr, a_s, up] - spos[fr][:, subtree_points(sskel, a_s), up].min(axis=1)))
            ht.append(np.mean(tpos[fr, a_t, up] - tpos[fr][:, subtree_points(tskel, a_t), up].min(axis=1)))
    if not frames_s:
        return floor_t - foot_floor(tpos, tfeet, up)
    a_s = np.median(np.concatenate(frames_s))
    a_t = np.median(np.concatenate(frames_t))
    return float((floor_t + np.mean(ht) - a_t) - scale * (floor_s + np.mean(hs) - a_s))


def hand_constraints(jmap, spos, tpos, scale):
    """Per-frame position constraints on the target's hands (the joints mapped from the
    source's "hand" joints): ``T_hips(f) + scale · (S_hand(f) − S_hips(f))``, from the
    world positions ``spos (F, Ps, 3)`` and ``tpos (F, Pt, 3)`` (each side's units)."""
    rs = joint_roles(jmap.source)
    target_of = jmap.target_of()
    out = []
    for side in ("L", "R"):
        s = next((j for j, r in enumerate(rs) if r and r[0] == side and r[1] == "wrist"), None)
        if s is None or target_of[s] < 0:
            continue
        t = int(target_of[s])
        x = tpos[:, 0] + scale * (spos[:, s] - spos[:, 0])
        out.extend(Constraint(point=t, frame=f, position=x[f].copy()) for f in range(len(x)))
    if not out:
        raise MocapfitError("hand constraints asked for, but no hand joint of the source drives the target")
    return out


def _fit(posed, constraints, opts):
    """The fitted motion (no Euler hint) and the FitResult; posed: (the motion, its world
    positions with End Sites); opts: the RetargetOptions (levels, tolerance, on_level)."""
    motion, positions = posed
    res = fit(motion, constraints, FitOptions(max_levels=opts.max_levels, tolerance=opts.tolerance),
              on_level=opts.on_level, positions=positions)
    return res.motion.replace(euler_hint=None), res
