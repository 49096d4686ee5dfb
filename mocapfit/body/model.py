"""The body model: :class:`Body` (the roles of one skeleton's joints and the queries on
them) and :func:`body_of`, its one cached constructor; :func:`joint_roles` per joint.
The roles are listed in :mod:`mocapfit.body` and found by :mod:`mocapfit.body.anatomy`.
"""

import weakref
from dataclasses import dataclass, field

import numpy as np

from mocapfit.errors import MocapfitError

from .anatomy import find_roles
from .naming import ARM, CENTRAL, EXAMPLES, LEG, ROLE_WORD, SIDE_WORD, SIDES
from .topology import subtree_points

# Head top above the head joint when the head has no End Site or child to mark it:
# 0.11 leg lengths (thigh + shin), the ratio of the head's End Site on CMU subject 02
# (1.63 / 14.9), CMU 131 and Eyes Japan (4.14 / 36.4) skeletons alike.
HEAD_TOP_PER_LEG = 0.11


@dataclass(frozen=True, eq=False)
class Body:
    """The roles of one skeleton's joints.

    roles: {role: joint} for "pelvis", "head" and the sided roles keyed ``(side, role)``
    ("toe_tip" a point: a joint or End Site column ``J + e``);
    chains: {"spine": (joints,), "neck": (joints,)}, root side first; joint_roles: per
    joint ``(side, role, index)`` or None (the chains' and the mapping's view);
    helpers: joints above the pelvis, root first; sides_from: "names", "geometry",
    "order" or None (no legs).
    """

    skeleton: object
    roles: dict
    chains: dict
    joint_roles: tuple
    helpers: tuple = ()
    sides_from: str = None
    notes: tuple = field(default_factory=tuple)

    def get(self, role, side=None):
        """The joint (or toe-tip point) of a role, None if unknown."""
        return self.roles.get(role if side is None else (side, role))

    @property
    def pelvis(self):
        return self.roles.get("pelvis")

    @property
    def head(self):
        return self.roles.get("head")

    def has(self, *roles):
        """True if every role is known (sided roles on both sides)."""
        return not self.missing(roles)

    def missing(self, roles):
        """Descriptions ("left knee (lower leg)", …) of the roles not found."""
        out = []
        for r in roles:
            if r in CENTRAL:
                if (r in self.chains and not self.chains[r]) or (r not in self.chains and self.roles.get(r) is None):
                    out.append(ROLE_WORD[r])
            else:
                out += [f"{SIDE_WORD[s]} {ROLE_WORD[r]}" for s in SIDES if self.roles.get((s, r)) is None]
        return out

    def require(self, roles, what):
        """Raise MocapfitError (one line) naming every role of ``roles`` not found."""
        miss = self.missing(roles)
        if miss:
            names = sorted({EXAMPLES[r] for r in roles if r in EXAMPLES and any(ROLE_WORD[r] in m for m in miss)})
            hint = f" (names like {'; '.join(names)})" if names else ""
            raise MocapfitError(f"{what}: the skeleton has no recognisable {', '.join(miss)}{hint}")
        return self

    def leg(self, side):
        """(hip, knee, ankle) joints of one side, or None."""
        j = tuple(self.roles.get((side, r)) for r in LEG)
        return None if None in j else j

    def arm(self, side):
        j = tuple(self.roles.get((side, r)) for r in ARM)
        return None if None in j else j

    def foot_points(self, side=None):
        """Points of the feet, sorted: each ankle and every joint and End Site below it
        (toes, toe tips, heels)."""
        out = []
        for s in (SIDES if side is None else (side,)):
            a = self.roles.get((s, "ankle"))
            if a is not None:
                out += subtree_points(self.skeleton, a)
        return sorted(out)

    def body_points(self):
        """Points in the pelvis's subtree (everything but helper bones), sorted."""
        p = self.pelvis
        if p is None:
            return list(range(self.skeleton.num_joints + len(self.skeleton.end_site_parents)))
        return sorted(subtree_points(self.skeleton, p))

    def head_top(self):
        """(point, None) for the head's highest marker (an End Site or child of the head,
        the longest), or (head joint, lift) where none exists: lift = the head top's
        estimated height above the head joint (file units)."""
        h = self.head
        if h is None:
            return None, None
        skel = self.skeleton
        J = skel.num_joints
        cands = [(np.linalg.norm(skel.end_site_offsets[e]), J + e) for e in range(len(skel.end_site_parents))
                 if skel.end_site_parents[e] == h]
        cands += [(np.linalg.norm(skel.offsets[c]), c) for c in skel.children(h)]
        legs = self.leg_length()
        if cands:
            d, p = max(cands)
            if d > 0.03 * (legs or d):
                return p, None
        return h, HEAD_TOP_PER_LEG * (legs or 0.0)

    def leg_length(self):
        """Mean rest thigh + shin length (file units), 0 without legs."""
        out = []
        for s in SIDES:
            lg = self.leg(s)
            if lg:
                hip, knee, ankle = lg
                out.append(_span(self.skeleton, hip, knee) + _span(self.skeleton, knee, ankle))
        return float(np.mean(out)) if out else 0.0


def _span(skel, a, b):
    """Rest distance (file units) from joint a down to joint b (a at or above b)."""
    v = np.zeros(3)
    j = b
    while j != a and j >= 0:
        v = v + skel.offsets[j]
        j = int(skel.parents[j])
    return float(np.linalg.norm(v))


_CACHE = weakref.WeakKeyDictionary()


def body_of(skeleton, pose=None):
    """The :class:`Body` of ``skeleton`` (cached per skeleton object).

    pose: optional ``(P, 3)`` world positions of one frame (all points), used for sides
    that neither names nor the rest pose settle (LAFAN1-like rigs, whose rest pose with
    identity rotations lies every bone along one axis)."""
    hit = _CACHE.get(skeleton)
    if hit is not None and (hit.sides_from != "order" or pose is None):
        return hit
    body = Body(skeleton, **find_roles(skeleton, pose))
    if pose is None or body.sides_from != "order":
        _CACHE[skeleton] = body
    return body



def joint_roles(skeleton):
    """Per joint ``(side, role, index)`` or None (see :mod:`mocapfit.body`)."""
    return body_of(skeleton).joint_roles
