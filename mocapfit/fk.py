"""Forward kinematics, vectorised over frames (a short loop over joints)."""

import numpy as np

from . import quat


def _chain(parents, translations, rotations):
    """World positions (F, J, 3) and world rotation matrices (F, J, 3, 3)."""
    J = translations.shape[1]
    # Joint-major contiguous copies: each joint's (F, 3, 3) block is one matmul operand.
    local_m = np.ascontiguousarray(np.moveaxis(quat.to_matrix(rotations), 1, 0))
    local_t = np.ascontiguousarray(np.moveaxis(translations, 1, 0))[..., None]
    world_m = np.empty_like(local_m)
    world_p = np.empty_like(local_t)
    world_m[0] = local_m[0]
    world_p[0] = local_t[0]
    for j in range(1, J):
        p = parents[j]
        np.matmul(world_m[p], local_m[j], out=world_m[j])
        world_p[j] = world_p[p] + world_m[p] @ local_t[j]
    return np.moveaxis(world_p[..., 0], 0, 1), np.moveaxis(world_m, 0, 1)


def world_rotations(parents, rotations):
    """World rotations (F, J, 4): each joint's local rotation composed down its chain."""
    out = np.empty_like(rotations)
    out[:, 0] = rotations[:, 0]
    for j in range(1, rotations.shape[1]):
        out[:, j] = quat.mul(out[:, parents[j]], rotations[:, j])
    return out


def forward_kinematics(skeleton, translations, rotations):
    """World transforms of every joint.

    translations: (F, J, 3) local translations; rotations: (F, J, 4) local unit
    quaternions (x, y, z, w). Returns world positions (F, J, 3) and world rotations
    (F, J, 4). Joint j's world rotation is R_parent · r_j and its position
    P_parent + R_parent · t_j.
    """
    world_p, _ = _chain(skeleton.parents, translations, rotations)
    return world_p, world_rotations(skeleton.parents, rotations)


def world_positions(skeleton, translations, rotations, include_end_sites=False):
    """World positions (F, J, 3), or (F, J+E, 3) with the End Sites appended."""
    world_p, world_m = _chain(skeleton.parents, translations, rotations)
    if not include_end_sites or len(skeleton.end_site_parents) == 0:
        return world_p
    par = skeleton.end_site_parents
    ends = world_p[:, par] + np.einsum("feab,eb->fea", world_m[:, par], skeleton.end_site_offsets)
    return np.concatenate([world_p, ends], axis=1)


def end_site_positions(skeleton, world_pos, world_rot):
    """World positions (F, E, 3) of the End Sites given joint world transforms."""
    par = skeleton.end_site_parents
    if len(par) == 0:
        return np.zeros(world_pos.shape[:1] + (0, 3))
    return world_pos[:, par] + quat.rotate(world_rot[:, par], skeleton.end_site_offsets[None])
