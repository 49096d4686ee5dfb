"""Skeleton queries, one home: the points (joints, then End Sites), chains and
descendants, and the two-bone limbs the IK solves.

"Points" are the columns of ``motion.world_positions(include_end_sites=True)``: joints
``0..J-1``, then End Sites ``J..J+E-1`` in skeleton order, named ``"<Joint>_End"``.
"""

import re

import numpy as np

from .body import body_of
from .errors import MocapfitError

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


def point_names(skeleton):
    """Names of all the points, in column order (``point_name`` of each)."""
    return [point_name(skeleton, i) for i in range(num_points(skeleton))]


_HINGE_NAME = re.compile(
    r"(fore_?arm|low_?arm|lower_?arm|elbow|knee|shin|calf|low_?leg|lower_?leg|^(l|r|left|right)[_ .]?leg$)",
    re.IGNORECASE,
)


# -- the hierarchy ---------------------------------------------------------------------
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


def find_limbs(skel):
    """Two-bone limbs ``(upper, mid, end)`` (joint indices) of the skeleton.

    From :mod:`mocapfit.body` where it knows both legs and both arms: per limb the knee
    (elbow) as ``mid``, its parent as ``upper`` and the first joint below it at a
    distinct position as ``end``. Otherwise (a partial body, a tail, a chain of
    anonymous joints) ``_limbs_from_hierarchy``."""
    body = body_of(skel)
    zero = np.linalg.norm(skel.offsets, axis=1) < 1e-9
    found = []
    for side in ("L", "R"):
        for lb in (body.leg(side), body.arm(side)):
            if lb is None:
                break
            m = lb[1]
            end = m
            while True:
                kids = [c for c in skel.children(end) if c in skel.chain(lb[2])]
                if not kids:
                    break
                end = kids[0]
                if not zero[end]:
                    break
            if end != m and not zero[m]:
                found.append((int(skel.parents[m]), m, end))
    if len(found) == 4:
        return sorted(found, key=lambda lb: lb[1])
    return _limbs_from_hierarchy(skel)


def _limbs_from_hierarchy(skel):
    """Two-bone limbs ``(upper, mid, end)`` from names and structure alone.

    ``mid`` is a knee or elbow: a joint named like one (ForeArm, LowArm, Knee, Shin,
    Leg, ...) with a nonzero bone from its parent; else, structurally, the second of the
    joints with distinct positions along an unbranched chain hanging off a branching
    joint (so zero-length joints such as CMU's LHipJoint/LeftShoulder are skipped).
    ``upper`` is the joint above it at a distinct position, ``end`` the first joint below
    it at a distinct position."""
    J = skel.num_joints
    zero = np.linalg.norm(skel.offsets, axis=1) < 1e-9
    nchild = np.bincount(skel.parents[1:], minlength=J)
    limbs = []

    def first_below(m):
        k = m
        while True:
            kids = skel.children(k)
            if not kids:
                return None
            k = max(kids, key=lambda c: np.linalg.norm(skel.offsets[c]))
            if not zero[k]:
                return k

    def above(m):
        # The joint whose rotation swings the upper bone (it sits at the bone's root).
        return int(skel.parents[m])

    for m in range(1, J):
        if _HINGE_NAME.search(skel.names[m]) and not zero[m] and not re.search("up", skel.names[m], re.I):
            end = first_below(m)
            if end is not None:
                limbs.append((above(m), m, end))
    named = {m for _, m, _ in limbs}
    # Structural rule for chains without a named hinge.
    for start in range(1, J):
        if nchild[skel.parents[start]] < 2 and skel.parents[start] != 0:
            continue
        chain, k = [], start
        while True:
            if not zero[k]:
                chain.append(k)
            kids = skel.children(k)
            if len(kids) != 1 or len(chain) >= 3:
                break
            k = kids[0]
        if len(chain) >= 3 and chain[1] not in named and not any(chain[1] in (u, e) for u, _, e in limbs):
            limbs.append((chain[0], chain[1], chain[2]))
    return limbs


def limb_of_point(skel, point, limbs=None):
    """The limb ``(upper, mid, end)`` whose two-bone solve can place ``point``, or None:
    ``mid`` must turn the point and ``end`` must be on its chain (the point is then
    rigid in ``mid``'s frame when the joints below ``mid`` keep their local rotations)."""
    limbs = find_limbs(skel) if limbs is None else limbs
    J = skel.num_joints
    owner_chain = skel.chain(point) if point < J else skel.chain(int(skel.end_site_parents[point - J]))
    best = None
    for lb in limbs:
        u, m, e = lb
        if m in owner_chain and e in owner_chain and (point >= J or point != m) and m != point:
            if best is None or m > best[1]:
                best = lb
    return best
