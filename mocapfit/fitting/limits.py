"""Type-1 (anatomical) constraints: joint angle bounds and hinges that must not bend backwards.

* An **angle bound** keeps a joint's local rotation within ``max_angle`` radians of a
  reference: the rest pose (identity) or the source motion's pose at the same frame.
* A **hinge** (knee, elbow) is a limb ``(upper, mid, end)``: the bend at ``mid`` between
  the bones ``upper→mid`` and ``mid→end``, signed about a reference axis fixed in
  ``upper``'s frame, must stay in ``[0, pi]`` (0 = straight; negative = bent backwards).
  The axis is the source motion's own typical bend axis.

The limits document (the ``"limits"`` object of a constraints file, degrees)::

    {"limits": {"LeftArm": {"max_angle": 60, "from": "source"},
                "Spine":   {"max_angle": 20}},           # "from" defaults to "rest"
     "hinges": true}                                     # default true: knees/elbows
"""

from dataclasses import dataclass, field

import numpy as np

from mocapfit import quat
from mocapfit.body import find_limbs
from mocapfit.errors import InputError, MocapfitError


@dataclass
class Hinge:
    """A limb whose middle joint bends one way. upper/mid/end are joint indices with
    ``parents[mid] == upper`` and ``parents[end] == mid``; axis (3,) is the bend axis
    in ``upper``'s frame (unit)."""

    upper: int
    mid: int
    end: int
    axis: np.ndarray


@dataclass
class JointLimits:
    """max_angle: (J,) radians (inf = unbounded); from_source: (J,) bool, True where the
    bound is measured from the source pose rather than the rest pose; hinges: list of
    Hinge."""

    max_angle: np.ndarray
    from_source: np.ndarray
    hinges: list = field(default_factory=list)

    @classmethod
    def none(cls, num_joints):
        return cls(np.full(num_joints, np.inf), np.zeros(num_joints, dtype=bool), [])

    @property
    def bounded(self):
        return np.flatnonzero(np.isfinite(self.max_angle))

    def hinge_table(self):
        """{(upper, mid, end): axis (3,)} of the hinges: what the IK's limb solve reads."""
        return {(h.upper, h.mid, h.end): h.axis for h in self.hinges}


def bend_angle(skeleton, rotations, hinge):
    """Signed bend (F,) radians of ``hinge`` for local rotations (F, J, 4): the angle
    from the upper bone's direction to the lower bone's about the hinge axis."""
    u1 = skeleton.offsets[hinge.mid]
    u2 = quat.rotate(rotations[:, hinge.mid], skeleton.offsets[hinge.end])
    # Both in upper's frame: the mid joint sits at offset u1, its child at u1 + q_mid u2.
    cr = quat.cross(u1, u2)
    return np.arctan2(cr @ hinge.axis, u2 @ u1)


def find_hinges(motion, min_bend_deg=10.0):
    """Hinges of every two-bone limb of the skeleton (see ``limbs.find_limbs``), with
    each axis the mean bend axis of the source frames bent more than ``min_bend_deg``."""
    skel = motion.skeleton
    out = []
    for upper, mid, end in find_limbs(skel):
        if skel.parents[mid] != upper or skel.parents[end] != mid:
            continue
        u1 = skel.offsets[mid]
        u2 = quat.rotate(motion.rotations[:, mid], skel.offsets[end])
        cr = np.cross(np.broadcast_to(u1, u2.shape), u2)
        sin = np.linalg.norm(cr, axis=-1) / max(np.linalg.norm(u1) * np.linalg.norm(skel.offsets[end]), 1e-12)
        bent = sin > np.sin(np.radians(min_bend_deg))
        if bent.any():
            # Sign-consistent mean: orient every frame's axis like the largest bend's.
            axes = cr[bent] / np.linalg.norm(cr[bent], axis=-1, keepdims=True)
            ref = axes[np.argmax(sin[bent])]
            axes = np.where((axes @ ref)[:, None] < 0, -axes, axes)
            axis = axes.mean(axis=0)
        else:
            # Never bent in the source: any axis across the upper bone.
            axis = np.cross(u1, [1.0, 0.0, 0.0] if abs(u1[0]) < 0.9 * np.linalg.norm(u1) else [0.0, 0.0, 1.0])
        axis = axis - (axis @ u1) / max(u1 @ u1, 1e-24) * u1
        out.append(Hinge(upper, mid, end, axis / np.linalg.norm(axis)))
    return out


def default_limits(motion):
    """No angle bounds; hinges (knees, elbows) from the source motion."""
    lim = JointLimits.none(motion.num_joints)
    lim.hinges = find_hinges(motion)
    return lim


def from_spec(motion, spec, source="constraints"):
    """JointLimits of a constraints document's ``"limits"``/``"hinges"`` fields."""
    lim = JointLimits.none(motion.num_joints)
    entries = spec.get("limits", {}) if isinstance(spec, dict) else {}
    if not isinstance(entries, dict):
        raise InputError("expected an object {joint: {max_angle, from}}", source, field="limits")
    for name, e in entries.items():
        where = f"limits.{name}"
        try:
            j = motion.skeleton.index(name)
        except MocapfitError as err:
            raise InputError(str(err), source, field=where) from None
        if not isinstance(e, dict) or "max_angle" not in e:
            raise InputError('expected {"max_angle": degrees, "from": "rest"|"source"}', source, field=where)
        a = e["max_angle"]
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not 0 <= a <= 180:
            raise InputError(f"max_angle must be degrees in [0, 180], got {a!r}", source, field=f"{where}.max_angle")
        ref = e.get("from", "rest")
        if ref not in ("rest", "source"):
            raise InputError(f'from must be "rest" or "source", got {ref!r}', source, field=f"{where}.from")
        unknown = set(e) - {"max_angle", "from"}
        if unknown:
            raise InputError(f"unknown field(s) {', '.join(sorted(unknown))}", source, field=where)
        lim.max_angle[j] = np.radians(a)
        lim.from_source[j] = ref == "source"
    hinges = spec.get("hinges", True) if isinstance(spec, dict) else True
    if not isinstance(hinges, bool):
        raise InputError(f"expected true or false, got {hinges!r}", source, field="hinges")
    if hinges:
        lim.hinges = find_hinges(motion)
    return lim


def clamp_angles(rotations, limits, source_rotations=None):
    """Local rotations (F, J, 4) with every bounded joint pulled back onto its bound:
    ``q = q_ref exp(min(|v|, max) v/|v|)``, ``v = log(q_ref^-1 q)``."""
    idx = limits.bounded
    if len(idx) == 0:
        return rotations
    ref = quat.identity(rotations.shape[:1] + (len(idx),))
    src = limits.from_source[idx]
    if src.any():
        if source_rotations is None:
            raise MocapfitError("a joint limit from the source pose needs the source rotations")
        ref[:, src] = source_rotations[:, idx[src]]
    q = quat.align(rotations[:, idx], ref)
    v = quat.log(quat.mul(quat.conj(ref), q))
    ang = quat.norm(v, keepdims=True)
    over = ang > limits.max_angle[idx][:, None]
    if not over.any():
        return rotations
    scale = np.where(over, limits.max_angle[idx][:, None] / np.maximum(ang, 1e-300), 1.0)
    out = rotations.copy()
    out[:, idx] = quat.normalize(quat.mul(ref, quat.exp(v * scale)))
    return out


def clamp_hinges(skeleton, rotations, hinges):
    """Local rotations with every hinge bent backwards rotated back to straight
    (about its axis, in the upper joint's frame)."""
    out = rotations
    for h in hinges:
        phi = bend_angle(skeleton, out, h)
        back = phi < 0
        if back.any():
            if out is rotations:
                out = rotations.copy()
            fix = quat.exp(-phi[back, None] * h.axis)
            out[back, h.mid] = quat.normalize(quat.mul(fix, out[back, h.mid]))
    return out


def enforce(skeleton, rotations, limits, source_rotations=None):
    """Both kinds of limit on local rotations (F, J, 4)."""
    if limits is None:
        return rotations
    out = clamp_angles(rotations, limits, source_rotations)
    return clamp_hinges(skeleton, out, limits.hinges)


def violations(skeleton, rotations, limits, source_rotations=None):
    """Largest excess (radians) over any angle bound and largest backward bend of any
    hinge: ``(angle_excess, hinge_backward)``, both >= 0."""
    ex = 0.0
    idx = limits.bounded
    if len(idx):
        ref = quat.identity(rotations.shape[:1] + (len(idx),))
        src = limits.from_source[idx]
        if src.any():
            ref[:, src] = source_rotations[:, idx[src]]
        ang = quat.angle_between(ref, rotations[:, idx])
        ex = float(max(0.0, (ang - limits.max_angle[idx]).max()))
    back = 0.0
    for h in limits.hinges:
        back = max(back, float(max(0.0, -bend_angle(skeleton, rotations, h).min())))
    return ex, back
