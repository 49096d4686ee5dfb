"""Retargeting: carry a motion onto a differently built and differently named skeleton.

Three steps (Gleicher 1998; Lee & Shin 1999 §5):

1. **Rotation transfer, rest-pose aware.** For each mapped joint, the source's world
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
3. **Foot plants.** Plants detected in the source (:mod:`mocapfit.contacts`) become
   per-frame world position constraints on the corresponding target points: the
   target's own mean position over the plant plus the source's (scaled) movement
   within it, so the target slides no more than the source did. The multilevel
   fitter (:mod:`mocapfit.fitter`) enforces them; a second pass adds constraints
   wherever a target foot point still sinks below the floor more than the source's did.

Output: the target's own skeleton (names, channel orders, End Sites, offsets). Non-root
joint translations are the target's OFFSETs, also for targets with position channels
on every joint (Eyes Japan), whose channels hold exactly the OFFSET in every frame.
The source's ``euler_hint`` is dropped.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from . import quat
from .analysis import body_height, up_axis_index
from .body import body_of, carriage
from .constraints import point_joint
from .errors import MocapfitError
from .fk import world_positions, world_rotations
from .mapping import JointMap, build_map, joint_roles
from .motion import Motion


# ------------------------------------------------------------------ rest poses
@dataclass(frozen=True, eq=False)
class RestPose:
    """A skeleton's reference pose.

    local: (J, 4) local rotations; world: (J, 4) world rotations;
    points: (J+E, 3) world positions of joints and End Sites (root at the origin);
    source: what it was taken from, for reports ("offsets", "frame 0", a path).
    """

    local: np.ndarray
    world: np.ndarray
    points: np.ndarray
    source: str = "offsets"


def rest_pose(skeleton, motion=None, frame=None, label=None):
    """The rest pose of ``skeleton``: identity rotations on the offsets (``motion`` None),
    or frame ``frame`` (default 0) of ``motion``.

    ``motion`` may be on another skeleton with the same joint names (a rest-pose file):
    its local rotations are taken by name; bone vectors stay ``skeleton``'s offsets.
    """
    J = skeleton.num_joints
    if motion is None:
        local = quat.identity((J,))
        label = label or "offsets"
    else:
        frame = 0 if frame is None else int(frame)
        if not 0 <= frame < motion.num_frames:
            raise MocapfitError(f"rest frame {frame} is out of range 0..{motion.num_frames - 1}")
        names = motion.skeleton.names
        missing = [n for n in skeleton.names if n not in names]
        if missing:
            raise MocapfitError(f"the rest pose has no joint '{missing[0]}'")
        idx = [names.index(n) for n in skeleton.names]
        local = quat.normalize(motion.rotations[frame, idx])
        label = label or f"frame {frame}"
    t = skeleton.offsets.copy()
    t[0] = 0.0
    world = world_rotations(skeleton.parents, local[None])[0]
    points = world_positions(skeleton, t[None], local[None], include_end_sites=True)[0]
    return RestPose(local, world, points, label)


# ------------------------------------------------------------- bone pairs
def _first_mapped_below(skeleton, j, mapped):
    """For each child branch of joint j, the first mapped joint found going down
    (depth first through unmapped joints)."""
    out = []
    for c in skeleton.children(j):
        if mapped[c]:
            out.append(c)
        else:
            out.extend(_first_mapped_below(skeleton, c, mapped))
    return out


def bone_pairs(jmap, source_rest=None, target_rest=None, min_length=None):
    """The mapped bones: ``[(t, t_end, s, s_end)]`` point columns such that the target
    bone ``t -> t_end`` corresponds to the source bone ``s -> s_end`` (ends are joints
    or End Sites). Bones of zero length on either side (CMU's LHipJoint) are left out.
    """
    src, tgt = jmap.source, jmap.target
    source_rest = source_rest or rest_pose(src)
    target_rest = target_rest or rest_pose(tgt)
    mapped = jmap.source_of >= 0
    Jt, Js = tgt.num_joints, src.num_joints
    if min_length is None:
        scale_s = np.ptp(source_rest.points, axis=0).max()
        scale_t = np.ptp(target_rest.points, axis=0).max()
        min_length = (1e-3 * scale_s, 1e-3 * scale_t)
    out = []
    for t in range(Jt):
        if not mapped[t]:
            continue
        s = int(jmap.source_of[t])
        ends = [(c, int(jmap.source_of[c])) for c in _first_mapped_below(tgt, t, mapped)]
        if not ends:
            # A terminal joint: its End Site against the source joint's End Site.
            et, es = tgt.end_site_of(t), src.end_site_of(s)
            if et is not None and es is not None:
                ends = [(Jt + et, Js + es)]
        for te, se in ends:
            lt = np.linalg.norm(target_rest.points[te] - target_rest.points[t])
            ls = np.linalg.norm(source_rest.points[se] - source_rest.points[s])
            if lt > min_length[1] and ls > min_length[0]:
                out.append((t, te, s, se))
    return out


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _between(a, b):
    """Smallest rotations (..., 4) turning unit vectors a onto b (..., 3); for opposite
    vectors, a half turn about an axis perpendicular to a."""
    a, b = _unit(a), _unit(b)
    w = 1.0 + np.sum(a * b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    opposite = w[..., 0] < 1e-9
    if np.any(opposite):
        perp = np.cross(a, np.array([1.0, 0.0, 0.0]))
        weak = np.linalg.norm(perp, axis=-1) < 1e-6
        perp = np.where(weak[..., None], np.cross(a, np.array([0.0, 1.0, 0.0])), perp)
        axis = np.where(opposite[..., None], _unit(perp), axis)
        w = np.where(opposite[..., None], 0.0, w)
    return quat.normalize(np.concatenate([axis, w], axis=-1))


def _kabsch(a, b):
    """Rotations R (..., 4) minimising sum_k |R a_k - b_k|^2 for unit directions
    a, b (..., K, 3)."""
    h = np.einsum("...ki,...kj->...ij", a, b)  # sum_k a_k b_k^T
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    diag = np.ones(h.shape[:-1])
    diag[..., -1] = d
    r = np.swapaxes(vt, -1, -2) @ (diag[..., None] * np.swapaxes(u, -1, -2))
    return quat.from_matrix(r)


def _frame_align(skeleton, ends, bt, bs):
    """Rest alignment S for a joint with several bones (hips, chest): the rotation
    between frames built on its main bone (the one leading up the spine, else the
    longest) and the left-right vector between its sided bones, so that the spine points
    the same way and the sides stay level even where the pelvis is built differently;
    Kabsch over all bones when there is no left-right pair."""
    roles = joint_roles(skeleton)
    J = skeleton.num_joints

    def role(p):
        return roles[p] if p < J else None

    main = None
    for k, p in enumerate(ends):
        r = role(p)
        if r and r[0] is None and r[1] in ("spine", "neck", "head"):
            main = k
            break
    if main is None:
        main = int(np.argmax(np.linalg.norm(bt, axis=1)))
    left = [k for k, p in enumerate(ends) if role(p) and role(p)[0] == "L"]
    right = [k for k, p in enumerate(ends) if role(p) and role(p)[0] == "R"]
    if not left or not right:
        return _kabsch(_unit(bt), _unit(bs))

    def frame(b):
        x = _unit(b[main])
        lat = b[left[0]] - b[right[0]]
        y = lat - np.dot(lat, x) * x
        if np.linalg.norm(y) < 1e-9:
            return None
        y = _unit(y)
        return np.stack([x, y, np.cross(x, y)], axis=1)  # columns

    ft, fs = frame(bt), frame(bs)
    if ft is None or fs is None:
        return _between(bt[main], bs[main])
    return quat.from_matrix(fs @ ft.T)


# ------------------------------------------------------------- transfer
def transfer_rotations(source, jmap, source_rest=None, target_rest=None, align_bones=True):
    """Target local rotations ``(F, J_target, 4)`` reproducing the source's world bone
    directions (see the module docstring).

    source: the source Motion; jmap: a JointMap from its skeleton to the target's;
    source_rest/target_rest: RestPose (default: offsets); align_bones: apply the rest
    alignment S and the per-frame chain correction C (False: pure rest-relative copy
    of world rotation changes).
    """
    src, tgt = jmap.source, jmap.target
    if not src.same_hierarchy(source.skeleton):
        raise MocapfitError("the joint map was built for another source skeleton")
    source_rest = source_rest or rest_pose(src)
    target_rest = target_rest or rest_pose(tgt)
    F, Jt = source.num_frames, tgt.num_joints
    gs = world_rotations(src.parents, source.rotations)  # (F, Js, 4)
    ps = world_positions(src, source.translations, source.rotations, include_end_sites=True)
    ps = ps - ps[:, :1]
    delta = quat.mul(gs, quat.conj(source_rest.world)[None])  # D(t) per source joint
    pairs = bone_pairs(jmap, source_rest, target_rest) if align_bones else []
    by_joint = {}
    for t, te, s, se in pairs:
        by_joint.setdefault(t, []).append((te, se))
    gt = np.empty((F, Jt, 4))
    for t in range(Jt):
        s = int(jmap.source_of[t])
        if s < 0:
            parent = gt[:, tgt.parents[t]] if t else quat.identity((F,))
            gt[:, t] = quat.mul(parent, target_rest.local[t])
            continue
        rot = delta[:, s]
        bones = by_joint.get(t, [])
        if bones:
            bt = np.array([target_rest.points[te] - target_rest.points[t] for te, _ in bones])
            bs = np.array([source_rest.points[se] - source_rest.points[s] for _, se in bones])
            S = _between(bt[0], bs[0]) if len(bones) == 1 else _frame_align(tgt, [te for te, _ in bones], bt, bs)
            rot = quat.mul(rot, S)
            if len(bones) == 1:
                # Chains of different lengths: the target bone follows the source span.
                te, se = bones[0]
                want = ps[:, se] - ps[:, s]
                have = quat.rotate(rot, bt[0])
                ok = np.linalg.norm(want, axis=-1) > 1e-9
                corr = np.where(ok[:, None], _between(have, np.where(ok[:, None], want, have)),
                                quat.identity((F,)))
                rot = quat.mul(corr, rot)
        gt[:, t] = quat.normalize(quat.mul(rot, target_rest.world[t]))
    local = np.empty_like(gt)
    local[:, 0] = gt[:, 0]
    par = tgt.parents[1:]
    local[:, 1:] = quat.mul(quat.conj(gt[:, par]), gt[:, 1:])
    return quat.make_continuous(quat.normalize(local), axis=0)


def leg_length(skeleton, essential, side_index):
    """Mean thigh + shin length (file units) of the legs, from the rest offsets.

    essential: JointMap.essential(); side_index: 0 for source indices, 1 for target."""
    total = []
    for side in ("L", "R"):
        knee = essential[(side, "knee")][side_index]
        foot = essential[(side, "ankle")][side_index]
        thigh = np.linalg.norm(_span(skeleton, essential[(side, "hip")][side_index], knee))
        shin = np.linalg.norm(_span(skeleton, knee, foot))
        total.append(thigh + shin)
    return float(np.mean(total))


def _span(skeleton, a, b):
    """Rest vector from joint a down to its descendant b (sum of offsets, rest pose)."""
    v = np.zeros(3)
    j = b
    while j != a:
        if j < 0:
            raise MocapfitError(f"joint '{skeleton.names[b]}' is not below '{skeleton.names[a]}'")
        v = v + skeleton.offsets[j]
        j = int(skeleton.parents[j])
    return v


# ------------------------------------------------------------- point correspondence
def point_map(jmap):
    """{source point column: target point column}: mapped joints, and the End Site of
    a mapped source joint to the End Site of its target joint where both have one."""
    src, tgt = jmap.source, jmap.target
    Js, Jt = src.num_joints, tgt.num_joints
    out = {}
    for s, t in jmap.pairs:
        out[s] = t
        es, et = src.end_site_of(s), tgt.end_site_of(t)
        if es is not None and et is not None:
            out[Js + es] = Jt + et
    return out


def foot_floor(positions, points, up):
    """A floor level: the 1st percentile over frames of the lowest of ``points`` (so a
    calibration frame or two, such as CMU's T-pose frame 0, does not set it)."""
    return float(np.percentile(positions[:, points, up].min(axis=1), 1.0))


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


def retarget(source, target, jmap=None, *, source_rest=None, target_rest=None, align_bones=True,
             fit_plants=True, max_levels=7, tolerance=None, contact_thresholds=None, floor_pass=True,
             map_path=None, hands=False, on_level=None):
    """Retarget ``source`` (Motion) onto ``target`` (a Skeleton, or a Motion whose
    skeleton defines the character). Returns a :class:`RetargetResult`.

    jmap: a JointMap (default: :func:`mapping.build_map`, with ``map_path`` applied);
    source_rest/target_rest: RestPose (default: each skeleton's offsets);
    fit_plants: enforce the source's foot plants with the multilevel fitter;
    max_levels, tolerance: passed to the fitter; contact_thresholds: overrides for
    :func:`contacts.detect_contacts`; floor_pass: refit with extra constraints where a
    target foot point sinks below the floor more than the source's did;
    hands: also constrain both hands (wrists) at every frame to the source's hand
    positions relative to the hips, scaled (for contact with props or the body; arms
    of other proportions then bend to reach).
    on_level: passed to the fitter (each level's record as it finishes).
    """
    from .contacts import detect_contacts, foot_points

    tmotion = target if isinstance(target, Motion) else None
    tskel = target.skeleton if tmotion is not None else target
    # The source's legs carry the plants and the scale: one line naming what is missing.
    body_of(source.skeleton).require(("pelvis", "hip", "knee", "ankle"), "retarget: source")
    if jmap is None:
        jmap = build_map(source.skeleton, tskel, map_path)
    # A root bone above the pelvis on either side: retarget the bodies, then write the
    # target's helpers the way the target rig carries them (body.carriage).
    sb, sc = carriage(source)
    tb, tc = carriage(tmotion if tmotion is not None else Motion.rest(tskel, frame_time=source.frame_time))
    if not (sc.identity and tc.identity):
        bmap = JointMap(sb.skeleton, tb.skeleton,
                        np.array([-1 if jmap.source_of[t] < 0 or sc.body_point(int(jmap.source_of[t])) is None
                                  else sc.body_point(int(jmap.source_of[t])) for t in tc.keep]),
                        tuple(joint_roles(tb.skeleton)))
        res = retarget(sb, tb if tmotion is not None else tb.skeleton, bmap,
                       source_rest=_body_rest(source_rest, sc), target_rest=_body_rest(target_rest, tc),
                       align_bones=align_bones, fit_plants=fit_plants, max_levels=max_levels, tolerance=tolerance,
                       contact_thresholds=contact_thresholds, floor_pass=floor_pass, hands=hands,
                       on_level=on_level)
        res.body = (sb, res.motion, res.initial, bmap, list(res.contacts), list(res.constraints))
        res.motion, res.initial, res.jmap = tc.restore(res.motion), tc.restore(res.initial), jmap
        res.contacts = [replace(c, point=sc.full_point(c.point)) for c in res.contacts]
        res.constraints = [replace(c, point=tc.full_point(c.point)) for c in res.constraints]
        return res
    # Up axes (stated by a file, else from each body): a Z-up source drives a Y-up
    # target standing up in the target's world.
    tup = up_axis_index(tmotion if tmotion is not None else Motion.rest(tskel))
    sup = up_axis_index(source)
    notes = []
    if tup != sup:
        source = turn_up(source, sup, tup)
        notes.append(f"the source is {'XYZ'[sup]}-up and the target {'XYZ'[tup]}-up: the source was turned "
                     f"to {'XYZ'[tup]}-up first")
    source_rest = source_rest or rest_pose(source.skeleton)
    target_rest = target_rest or rest_pose(tskel)
    F = source.num_frames
    rotations = transfer_rotations(source, jmap, source_rest, target_rest, align_bones)

    ess = jmap.essential()
    scale = leg_length(tskel, ess, 1) / leg_length(source.skeleton, ess, 0)
    up = up_axis_index(source)
    spos = source.world_positions(include_end_sites=True)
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
    contacts = detect_contacts(source, points=sfeet, up=up, **(contact_thresholds or {}))
    shift = np.zeros(3)
    shift[up] = _root_lift(contacts, ess, spos, tpos, source_rest, target_rest, source.skeleton, tskel,
                           floor_s, floor_t, scale, up, tfeet)
    if abs(shift[up]) > 0:
        translations[:, 0] += shift
        initial = initial.replace(translations=translations)
        tpos = tpos + shift
    result = RetargetResult(initial, initial, jmap, float(scale), shift, [], [], None, floor_s, floor_t, up,
                            source_rest.source, target_rest.source, notes=notes, source_used=source)
    result.contacts = contacts
    if not fit_plants and not hands:
        return result

    pmap = point_map(jmap)
    anchors = foot_anchors(tskel, tfeet + [q for q in pmap.values() if q not in tfeet], ess)
    _, trot = initial.fk()
    constraints = []
    if fit_plants:
        constraints = plant_constraints(contacts, pmap, spos, tpos, trot, scale, anchors, source.skeleton)
        if not constraints:
            result.notes.append("no foot plants found in the source: nothing to fit")
    if hands:
        constraints = constraints + hand_constraints(jmap, spos, tpos, scale)
    result.constraints = constraints
    if not constraints:
        return result
    fitted, fit_result = _fit(initial, constraints, max_levels, tolerance, on_level)
    if floor_pass and fit_plants:
        more, changed = floor_constraints(fitted, constraints, spos, sfeet, tfeet, floor_s, floor_t, scale, up,
                                          anchors)
        if changed:
            result.floor_constraints = changed
            constraints = more
            result.constraints = constraints
            fitted, fit_result = _fit(initial, constraints, max_levels, tolerance, on_level)
    result.motion = fitted
    result.fit = fit_result
    return result


def _subtree_points(skeleton, j):
    """Point columns of joint j, the joints below it and their End Sites."""
    J = skeleton.num_joints
    below = [j]
    for k in range(j + 1, J):
        if skeleton.parents[k] in below:
            below.append(k)
    ends = [J + e for e, p in enumerate(skeleton.end_site_parents) if p in below]
    return below + ends


def _root_lift(contacts, ess, spos, tpos, source_rest, target_rest, sskel, tskel, floor_s, floor_t, scale, up,
               tfeet):
    """Vertical root offset (target units) after scaling: during the source's ankle
    plants the target's ankles stand as high above their own soles (the ankle's height
    over the lowest point of its foot in those frames) as the source's did over theirs,
    scaled.
    A clip on its own skeleton gets 0. Without ankle plants: the target's lowest foot
    level is put on the scaled floor."""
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
            hs.append(np.mean(spos[fr, a_s, up] - spos[fr][:, _subtree_points(sskel, a_s), up].min(axis=1)))
            ht.append(np.mean(tpos[fr, a_t, up] - tpos[fr][:, _subtree_points(tskel, a_t), up].min(axis=1)))
    if not frames_s:
        return floor_t - foot_floor(tpos, tfeet, up)
    a_s = np.median(np.concatenate(frames_s))
    a_t = np.median(np.concatenate(frames_t))
    return float((floor_t + np.mean(ht) - a_t) - scale * (floor_s + np.mean(hs) - a_s))


def hand_constraints(jmap, spos, tpos, scale):
    """Per-frame position constraints on the target's hands (the joints mapped from the
    source's "hand" joints): ``T_hips(f) + scale · (S_hand(f) − S_hips(f))``."""
    from .constraints import Constraint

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


def _fit(motion, constraints, max_levels, tolerance, on_level=None):
    from .fitter import fit

    res = fit(motion, constraints, max_levels=max_levels, tolerance=tolerance, on_level=on_level)
    return res.motion.replace(euler_hint=None), res


def foot_anchors(skeleton, points, essential):
    """{foot point column: its anchor joint}: the essential foot (ankle) joint at or
    above each point (toes, toe tips and heel End Sites hang from it)."""
    feet = {essential[(side, "ankle")][1] for side in ("L", "R")}
    out = {}
    for q in points:
        j = point_joint(skeleton, q)
        while j >= 0 and j not in feet:
            j = int(skeleton.parents[j])
        if j >= 0:
            out[int(q)] = j
    return out


def _mapped_ancestor(skeleton, p, pmap):
    """The nearest joint at or above point ``p`` (a joint or End Site column) that has a
    target counterpart, or None."""
    j = point_joint(skeleton, p)
    while j >= 0 and j not in pmap:
        j = int(skeleton.parents[j])
    return None if j < 0 else j


def plant_constraints(contacts, pmap, spos, tpos, trot, scale, anchors, source_skeleton):
    """Per-frame constraints on the target's feet for the source's plants.

    For a plant of source point p over frames [a, b), the target point q = pmap[p]
    should be at its own mean position over the plant plus the source's scaled movement
    within it: ``x(f) = mean(T_q) + scale · (S_p(f) − mean(S_p))`` (world, target units),
    so a clip on its own skeleton gets constraints it already meets. That goal is
    carried to the foot's anchor joint (the ankle, through the foot's rigid shape at that
    frame) as a position plus the ankle's world orientation of the unfitted motion, one
    constraint per ankle and frame (the ankle's own plant first, then toes): the foot
    keeps the source's roll while the leg reaches for it. A source point the target
    lacks (a toe, on Eyes Japan's toeless feet) is carried as a virtual point: the
    source's vector from its nearest mapped joint, scaled, fixed to that joint.
    """
    from .constraints import Constraint

    goals = {}  # (anchor, frame) -> (priority, position)
    for c in contacts:
        frames = np.arange(c.start, c.end)
        p = int(c.point)
        q = pmap.get(p)
        if q is not None and q in anchors:
            a = anchors[q]
            tq = tpos[frames, q]
            prio = 0 if q == a else 1
        else:
            # A source point the target lacks (a toe on a toeless target): a virtual
            # point, the source's vector from its nearest mapped joint, scaled.
            sa = _mapped_ancestor(source_skeleton, p, pmap)
            if sa is None or pmap[sa] not in anchors:
                continue
            a = anchors[pmap[sa]]
            tq = tpos[frames, pmap[sa]] + scale * (spos[frames, p] - spos[frames, sa])
            prio = 2
        sp = spos[frames, p]
        x = tq.mean(axis=0) + scale * (sp - sp.mean(axis=0))
        xa = x - (tq - tpos[frames, a])
        for f, xf in zip(frames.tolist(), xa):
            old = goals.get((a, f))
            if old is None or prio < old[0]:
                goals[(a, f)] = (prio, xf)
    return [Constraint(point=int(a), frame=int(f), position=np.array(x), orientation=trot[f, a].copy())
            for (a, f), (_, x) in sorted(goals.items(), key=lambda kv: (kv[0][1], kv[0][0]))]


def floor_constraints(fitted, constraints, spos, sfeet, tfeet, floor_s, floor_t, scale, up, anchors,
                      tolerance=None):
    """``constraints`` with the ankles lifted (new constraints, or raised existing ones)
    wherever a target foot point sinks below the floor more than the source's lowest
    foot point does at that frame (scaled). Returns (constraints, number changed)."""
    from .constraints import Constraint

    tpos = fitted.world_positions(include_end_sites=True)
    _, trot = fitted.fk()
    allowed = floor_t + scale * np.minimum(spos[:, sfeet, up].min(axis=1) - floor_s, 0.0)  # (F,)
    tol = 5e-4 * body_height(fitted, tpos, up) if tolerance is None else tolerance
    # Frames where the source itself is below its floor (CMU's T-pose frame 0 stands
    # on straight legs at the walk's hip height) are the source's business: no lift.
    on_floor = spos[:, sfeet, up].min(axis=1) >= floor_s - tol / max(scale, 1e-12)
    lift = {}
    for q in tfeet:
        if q not in anchors:
            continue
        depth = np.where(on_floor, allowed - tpos[:, q, up], 0.0)
        for f in np.flatnonzero(depth > tol).tolist():
            key = (anchors[q], f)
            lift[key] = max(lift.get(key, 0.0), float(depth[f]))
    if not lift:
        return constraints, 0
    out = []
    for c in constraints:
        key = (c.point, c.frame)
        if key in lift and c.position is not None:
            x = np.array(c.position, dtype=float)
            x[up] += lift.pop(key)
            c = Constraint(c.point, c.frame, x, c.orientation, c.weight)
        out.append(c)
    for (a, f), d in lift.items():
        x = tpos[f, a].copy()
        x[up] += d
        out.append(Constraint(point=int(a), frame=int(f), position=x, orientation=trot[f, a].copy()))
    changed = sum(1 for c0, c1 in zip(constraints, out) if c0 is not c1) + len(lift)
    return out, changed


# ------------------------------------------------------------- measurements
def bone_direction_errors(source, target, jmap, source_rest=None, target_rest=None):
    """Angle in degrees ``(F, B)`` between each mapped target bone's world direction and
    its source bone's, and the bone list ``[(t, t_end, s, s_end)]``."""
    pairs = bone_pairs(jmap, source_rest, target_rest)
    ps = source.world_positions(include_end_sites=True)
    pt = target.world_positions(include_end_sites=True)
    t, te, s, se = (np.array(x) for x in zip(*pairs))
    a = _unit(pt[:, te] - pt[:, t])
    b = _unit(ps[:, se] - ps[:, s])
    ang = np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))
    return ang, pairs


def bone_table(source, target, jmap, source_rest=None, target_rest=None, align_bones=True):
    """Per mapped bone, how far its world direction is from the source's.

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
    from .constraints import point_name

    source_rest = source_rest or rest_pose(jmap.source)
    target_rest = target_rest or rest_pose(jmap.target)
    ang, pairs = bone_direction_errors(source, target, jmap, source_rest, target_rest)
    # The angles when the source stands in its own rest pose.
    rest_motion = Motion(jmap.source, np.broadcast_to(jmap.source.offsets, (1, jmap.source.num_joints, 3)),
                         source_rest.local[None], source.frame_time)
    rest_t = Motion(jmap.target, jmap.target.offsets[None],
                    transfer_rotations(rest_motion, jmap, source_rest, target_rest, align_bones),
                    source.frame_time)
    ang_rest, _ = bone_direction_errors(rest_motion, rest_t, jmap, source_rest, target_rest)
    nbones = {}
    for t, *_ in pairs:
        nbones[t] = nbones.get(t, 0) + 1
    Js = jmap.source.num_joints
    out = []
    for k, (t, te, s, se) in enumerate(pairs):
        end_joint = se if se < Js else int(jmap.source.end_site_parents[se - Js])
        chain = jmap.source.chain(end_joint)
        through = chain[chain.index(s) + 1:] if se < Js else chain[chain.index(s) + 1:]
        if se < Js:
            through = through[:-1]  # the end joint's own rotation does not move it
        moving = [j for j in through
                  if np.degrees(quat.angle_between(source.rotations[:, j], source_rest.local[j])).max() > 1e-6]
        row = {"bone": f"{jmap.target.names[t]}->{point_name(jmap.target, te)}",
               "source_bone": f"{jmap.source.names[s]}->{point_name(jmap.source, se)}"}
        rest_deg = float(ang_rest[0, k])
        if rest_deg > 1.0:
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


def floor_excess(source, target, floor_s, floor_t, scale, up, height_t):
    """Per frame, how far (target units, >= 0) the target's lowest foot point is below
    the floor beyond what the source's own lowest foot point does at that frame,
    scaled: 0 where the target stays on or above it."""
    from .contacts import foot_points

    sl = source.world_positions(include_end_sites=True)[:, foot_points(source.skeleton), up].min(axis=1)
    tl = target.world_positions(include_end_sites=True)[:, foot_points(target.skeleton), up].min(axis=1)
    allowed = floor_t + scale * np.minimum(sl - floor_s, 0.0)
    return np.maximum(allowed - tl, 0.0)


def plant_sliding(positions, contacts, frame_time, height, up, pmap=None):
    """Per plant, the mean horizontal speed of its point over the plant, in % of body
    height per second. ``pmap`` maps source point columns to the columns of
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
    """Horizontal distances between consecutive plants of the same point (file units)."""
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


def report(result, source):
    """JSON-ready summary of a retarget: map, scale, plants, constraints, fit levels and
    the measured bone-direction, sliding, floor and stride figures."""
    if result.body is not None:
        sb, motion_b, initial_b, bmap, contacts_b, constraints_b = result.body
        inner = replace(result, motion=motion_b, initial=initial_b, jmap=bmap, contacts=contacts_b,
                        constraints=constraints_b, body=None)
        out = report(inner, sb)
        out["map"] = result.jmap.to_dict()
        return out
    if result.source_used is not None:
        source = result.source_used
    jmap = result.jmap
    motion = result.motion
    up = result.up
    spos = source.world_positions(include_end_sites=True)
    tpos = motion.world_positions(include_end_sites=True)
    hs, ht = body_height(source, spos, up), body_height(motion, tpos, up)
    bones = bone_table(source, motion, jmap)
    ang0, _ = bone_direction_errors(source, result.initial, jmap)
    pmap = point_map(jmap)
    used = [c for c in result.contacts if int(c.point) in pmap]
    slide_s = plant_sliding(spos, used, source.frame_time, hs, up)
    slide_t = plant_sliding(tpos, used, source.frame_time, ht, up, pmap)
    excess = floor_excess(source, motion, result.floor_source, result.floor_target, result.scale, up, ht)
    stride_s = stride_lengths(spos, used, up)
    stride_t = stride_lengths(tpos, used, up, pmap)
    out = {
        "map": jmap.to_dict(),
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
            "frames_beyond_source": int(np.count_nonzero(excess > 5e-4 * ht)),
        },
        "stride": {
            "source_mean": float(stride_s.mean()) if stride_s.size else None,
            "target_mean": float(stride_t.mean()) if stride_t.size else None,
            "ratio": float(stride_t.mean() / stride_s.mean()) if stride_s.size and stride_t.size else None,
        },
        "notes": list(result.notes),
    }
    if result.fit is not None:
        fit = result.fit.to_dict()
        out["levels"] = fit.get("levels", [])
        errs = [c.get("error", 0.0) for c in fit.get("constraints", [])]
        out["max_constraint_error"] = float(max(errs)) if errs else 0.0
    return out
