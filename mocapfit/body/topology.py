"""Skeleton queries from the hierarchy alone: the points (joints, then End Sites),
chains, descendants and subtrees (``limbs.py`` adds the two-bone limbs, which need the
body model).

"Points" are the columns of ``motion.world_positions(include_end_sites=True)``: joints
``0..J-1``, then End Sites ``J..J+E-1`` in skeleton order, named ``"<Joint>_End"``.
"""

import numpy as np

from mocapfit.errors import MocapfitError
from mocapfit.fk import ancestors

END_SUFFIX = "_End"


def num_points(skeleton):
    """How many points: joints plus End Sites."""
    return skeleton.num_joints + len(skeleton.end_site_parents)


def point_name(skeleton, index):
    """Name of point ``index``: the joint name, or ``"<Joint>_End"`` for an End Site."""
    J = skeleton.num_joints
    index = int(index)
    if 0 <= index < J:
        return skeleton.names[index]
    if J <= index < num_points(skeleton):
        parent = int(skeleton.end_site_parents[index - J])
        name = skeleton.names[parent] + END_SUFFIX
        # A joint with two End Sites (rare) gets a numeric suffix on the second.
        siblings = np.flatnonzero(skeleton.end_site_parents == parent)
        k = int(np.flatnonzero(siblings == index - J)[0])
        return name if k == 0 else f"{name}{k + 1}"
    raise MocapfitError(f"point index {index} out of range 0..{num_points(skeleton) - 1}")


def point_index(skeleton, name):
    """Column of the point called ``name`` (joint name, or ``"<Joint>_End"``).

    Raises MocapfitError naming ``name`` if the skeleton has no such point."""
    if name in skeleton.names:
        return skeleton.names.index(name)
    for e in range(len(skeleton.end_site_parents)):
        if point_name(skeleton, skeleton.num_joints + e) == name:
            return skeleton.num_joints + e
    raise MocapfitError(f"unknown joint '{name}' (joints are {', '.join(skeleton.names)}; "
                        f"End Sites are named '<Joint>{END_SUFFIX}')")


def point_owner(skeleton, index):
    """The joint whose frame a point's position is fixed in: a joint's own position is
    fixed in its parent's frame (-1 for the root), an End Site's in its joint's."""
    J = skeleton.num_joints
    if index < J:
        return int(skeleton.parents[index])
    return int(skeleton.end_site_parents[index - J])


def point_offset(skeleton, index):
    """(3,) the point's rest offset in ``point_owner``'s frame (file units)."""
    J = skeleton.num_joints
    return skeleton.offsets[index] if index < J else skeleton.end_site_offsets[index - J]


def point_joint(skeleton, index):
    """The joint a point is on: the joint itself, or the joint an End Site hangs from."""
    J = skeleton.num_joints
    return int(index) if index < J else int(skeleton.end_site_parents[index - J])


def point_chains(skeleton, points):
    """(n,) sorted ints: the joints the points ``points`` are on and every joint above
    them, up to the root: what forward kinematics of those points alone computes."""
    return ancestors(skeleton.parents, sorted({point_joint(skeleton, int(p)) for p in points}))


def point_names(skeleton):
    """Names of all the points, in column order (``point_name`` of each)."""
    return [point_name(skeleton, i) for i in range(num_points(skeleton))]


def descendants(skel, j):
    """(J,) bool: j and every joint below it."""
    mask = np.zeros(skel.num_joints, dtype=bool)
    mask[j] = True
    for k in range(j + 1, skel.num_joints):
        if mask[skel.parents[k]]:
            mask[k] = True
    return mask


def rotation_chain(skel, point):
    """Joints whose rotation moves ``point`` (a column of the world points), root first."""
    J = skel.num_joints
    if point < J:
        return skel.chain(point)[:-1]
    return skel.chain(int(skel.end_site_parents[point - J]))


def subtree_points(skeleton, j):
    """Point columns of joint j, the joints below it and their End Sites: a list of int,
    joints ascending, then End Site columns ``J + e``."""
    below = descendants(skeleton, j)
    ends = [skeleton.num_joints + e for e, p in enumerate(skeleton.end_site_parents) if below[p]]
    return np.flatnonzero(below).tolist() + ends
