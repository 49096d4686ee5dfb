"""A motion's joints re-expressed in another skeleton's joint frames, world pose unchanged.

Two rigs with the same bones can store their joints in differently turned frames (a
spine joint twisted 110°, arms whose rest axes point the other way): the same world
pose then has local rotations 90–180° apart, and a blend of those numbers whips the
limbs through poses neither clip has. ``reframe`` finds, per joint, the fixed turn R_j
that carries the motion's rest offsets of its children (and End Sites) onto the target
skeleton's, and rewrites the motion in the target's frames:

    q_j' = R_parent(j) · q_j · R_j⁻¹,   t_j' = R_parent(j) · t_j

so every joint's world position is exactly the same (its world rotation turns by R_j⁻¹,
the difference of frames) and the offsets become the target's. A blend of the result
with a clip of the target skeleton mixes rotations of one convention. A joint with one
bone (one child or End Site) has its frame fixed only up to a twist about that bone,
which the offsets cannot tell: it takes the shortest turn (world positions are exact
either way; only a blend's path through the twist depends on it).

Quaternions ``(..., 4)`` scalar last; lengths in file units.
"""

import numpy as np

from mocapfit import quat

# Offsets shorter than this fraction of the skeleton's longest one give no direction.
_TINY_OFFSET = 1e-9


def _turn(source, target):
    """(4,) the rotation that best carries vectors ``source (n, 3)`` onto ``target (n, 3)``
    (Kabsch on their directions; the shortest arc for one direction; identity for none)."""
    if len(source) == 0:
        return quat.identity()
    if len(source) == 1 or np.linalg.matrix_rank(source, tol=1e-9 * np.abs(source).max()) < 2:
        a, b = source[0], target[0]
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        axis = np.cross(a, b)
        s, c = np.linalg.norm(axis), float(np.dot(a, b))
        if s < 1e-12:
            if c > 0:
                return quat.identity()
            # Opposite directions: half a turn about any axis perpendicular to them.
            perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
            return quat.exp(np.pi * perp / np.linalg.norm(perp))
        return quat.exp(axis / s * np.arctan2(s, c))
    h = source.T @ target
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return quat.from_matrix(r)


def joint_turns(source, target):
    """(J, 4) per joint the turn R_j from ``source``'s joint frame to ``target``'s (two
    skeletons of one hierarchy), fitted on the joint's children's and End Sites' rest
    offsets."""
    J = source.num_joints
    scale = max(float(np.abs(source.offsets).max(initial=0.0)), 1.0)
    out = np.tile(quat.identity(), (J, 1))
    for j in range(J):  # joints, not frames
        kids = [c for c in source.children(j)]
        ends = np.flatnonzero(source.end_site_parents == j)
        src = np.concatenate([source.offsets[kids], source.end_site_offsets[ends]])
        tgt = np.concatenate([target.offsets[kids], target.end_site_offsets[ends]])
        keep = (np.linalg.norm(src, axis=1) > _TINY_OFFSET * scale) & (np.linalg.norm(tgt, axis=1) > _TINY_OFFSET * scale)
        out[j] = _turn(src[keep], tgt[keep])
    return out


def reframe(motion, target):
    """``motion`` (on a skeleton of ``target``'s hierarchy) with every joint expressed in
    ``target``'s frames (see the module): the same world positions, ``target``'s
    skeleton. Returns (motion, residual): the largest distance (file units) between the
    turned rest offsets and ``target``'s, 0 when the rigs differ only in their frames."""
    src = motion.skeleton
    R = joint_turns(src, target)
    parents = src.parents
    Rp = np.where((parents >= 0)[:, None], R[np.maximum(parents, 0)], quat.identity())
    turned = quat.rotate(Rp, src.offsets)
    ends = quat.rotate(R[src.end_site_parents], src.end_site_offsets) if len(src.end_site_parents) else src.end_site_offsets
    residual = max(float(np.linalg.norm(turned[1:] - target.offsets[1:], axis=1).max(initial=0.0)),
                   float(np.linalg.norm(ends - target.end_site_offsets, axis=1).max(initial=0.0)))
    out = _rewrite(motion, R)
    return out.replace(skeleton=target.replace(channels=src.channels)), residual


def _rewrite(motion, turns):
    """``motion`` with joint frames turned by ``turns (J, 4)`` (see the module's formula)."""
    parents = motion.skeleton.parents
    Rp = np.where((parents >= 0)[:, None], turns[np.maximum(parents, 0)], quat.identity())
    rot = quat.normalize(quat.mul(quat.mul(Rp[None], motion.rotations), quat.conj(turns)[None]))
    return motion.replace(translations=quat.rotate(Rp[None], motion.translations), rotations=rot, euler_hint=None)
