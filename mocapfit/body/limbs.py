"""The two-bone limbs (hip-knee-ankle, shoulder-elbow-wrist) the IK solves in closed
form: from the body model where it knows both legs and both arms, else from names and
structure; and which limb can place a given point."""

import re
import weakref

import numpy as np

from .model import body_of

_HINGE_NAME = re.compile(
    r"(fore_?arm|low_?arm|lower_?arm|elbow|knee|shin|calf|low_?leg|lower_?leg|^(l|r|left|right)[_ .]?leg$)",
    re.IGNORECASE,
)


# -- the hierarchy ---------------------------------------------------------------------
def find_limbs(skel):
    """Two-bone limbs ``(upper, mid, end)`` (joint indices) of the skeleton.

    From :mod:`mocapfit.body` where it knows both legs and both arms: per limb the knee
    (elbow) as ``mid``, its parent as ``upper`` and the first joint below it at a
    distinct position as ``end``. Otherwise (a partial body, a tail, a chain of
    anonymous joints) ``_limbs_from_hierarchy``. Cached per skeleton and its body (the
    IK asks once per batch)."""
    body = body_of(skel)
    hit = _LIMBS.get(skel)
    if hit is not None and hit[0] is body:
        return list(hit[1])
    limbs = _find_limbs(skel, body)
    _LIMBS[skel] = (body, tuple(limbs))
    return list(limbs)


_LIMBS = weakref.WeakKeyDictionary()


def _find_limbs(skel, body):
    """``find_limbs`` computed, with ``body = body_of(skel)``."""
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
