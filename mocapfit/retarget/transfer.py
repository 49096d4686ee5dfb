"""Rotation transfer, rest-pose aware (retarget's step 1; see :mod:`mocapfit.retarget.retargeter`):
rest poses, the mapped bone pairs, the per-joint target rotations that reproduce the
source's world bone directions, the leg length that scales the root, and the point
correspondence of a joint map.

For each mapped joint, the source's world rotation relative to its rest,
``D(t) = G_s(t) G_s^rest⁻¹``, is applied to the target joint's rest world rotation:
``G_t(t) = C(t) · D(t) · S · G_t^rest``. ``S`` (fixed) turns the target's rest bone
directions onto the source's, ``C(t)`` (per frame, single-bone joints only) is the
smallest rotation that fixes what a chain of different length leaves over. Rotations are
``(..., 4)`` quaternions (x, y, z, w); positions are in each skeleton's file units.
"""

from dataclasses import dataclass

import numpy as np

from mocapfit import quat
from mocapfit.body import joint_roles
from mocapfit.errors import MocapfitError
from mocapfit.fk import world_positions, world_rotations

# Bones shorter than this fraction of a skeleton's rest extent count as zero length.
MIN_BONE_FRACTION = 1e-3
# Vectors shorter than this (file units) or a 1 + cos below it: no direction to turn.
_DEGENERATE = 1e-9
# A vector this close to the x axis (|a × x| below it) takes y for its perpendicular.
_NEAR_AXIS = 1e-6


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
    or End Sites). Bones of zero length on either side (CMU's LHipJoint) are left out:
    ``min_length`` (source, target) in file units, default ``MIN_BONE_FRACTION`` of each
    rest pose's extent.
    """
    src, tgt = jmap.source, jmap.target
    source_rest = source_rest or rest_pose(src)
    target_rest = target_rest or rest_pose(tgt)
    mapped = jmap.source_of >= 0
    Jt, Js = tgt.num_joints, src.num_joints
    if min_length is None:
        scale_s = np.ptp(source_rest.points, axis=0).max()
        scale_t = np.ptp(target_rest.points, axis=0).max()
        min_length = (MIN_BONE_FRACTION * scale_s, MIN_BONE_FRACTION * scale_t)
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


def unit_vectors(v):
    """``v (..., 3)`` scaled to unit length along the last axis (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _between(a, b):
    """Smallest rotations (..., 4) turning unit vectors a onto b (..., 3); for opposite
    vectors, a half turn about an axis perpendicular to a."""
    a, b = unit_vectors(a), unit_vectors(b)
    w = 1.0 + np.sum(a * b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    opposite = w[..., 0] < _DEGENERATE
    if np.any(opposite):
        perp = np.cross(a, np.array([1.0, 0.0, 0.0]))
        weak = np.linalg.norm(perp, axis=-1) < _NEAR_AXIS
        perp = np.where(weak[..., None], np.cross(a, np.array([0.0, 1.0, 0.0])), perp)
        axis = np.where(opposite[..., None], unit_vectors(perp), axis)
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
    Kabsch over all bones when there is no left-right pair. ends (B,): the bones' end
    points; bt, bs (B, 3): the target's and the source's rest bone vectors. Returns a
    quaternion (4,)."""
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
        return _kabsch(unit_vectors(bt), unit_vectors(bs))

    def frame(b):
        """(3, 3) body frame (columns: along the main bone, lateral, their cross) from
        bone vectors ``b (P, 3)``, or None where they are degenerate."""
        x = unit_vectors(b[main])
        lat = b[left[0]] - b[right[0]]
        y = lat - np.dot(lat, x) * x
        if np.linalg.norm(y) < _DEGENERATE:
            return None
        y = unit_vectors(y)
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
                ok = np.linalg.norm(want, axis=-1) > _DEGENERATE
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
