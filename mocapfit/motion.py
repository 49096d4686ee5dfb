"""A motion: a skeleton, per-frame local joint transforms and an exact frame time."""

from dataclasses import dataclass, replace
from fractions import Fraction

import numpy as np

from . import quat
from .errors import MocapfitError
from .fk import forward_kinematics, world_positions
from .skeleton import Skeleton


@dataclass(frozen=True, eq=False)
class Motion:
    """m(t) = (p(t), q^1(t) ... q^n(t)) sampled at F frames.

    skeleton: the joint tree.
    translations: (F, J, 3) local joint translations in file units; row 0 of the joint
        axis is the root translation p(t); for joints without position channels it
        equals the skeleton offset.
    rotations: (F, J, 4) local joint rotations, unit quaternions (x, y, z, w).
    frame_time: seconds per frame as an exact Fraction (e.g. 83333/10000000 for the
        BVH text ".0083333"), so it never drifts.
    euler_hint: optional (F, J, 3) Euler angles in degrees, in each joint's BVH
        channel order, that the BVH writer matches when choosing among equivalent
        angle triples (NaN rows: no hint). Set by the BVH reader so that a file reads
        back to its own channel values; format metadata, never used in computation.
    meters_per_unit: length of one file unit in metres, or None when unknown (BVH).
    up_axis: "Y" or "Z" when known from the source, else None.
    """

    skeleton: Skeleton
    translations: np.ndarray
    rotations: np.ndarray
    frame_time: Fraction
    euler_hint: np.ndarray = None
    meters_per_unit: float = None
    up_axis: str = None

    def __post_init__(self):
        t = np.asarray(self.translations, dtype=float)
        r = np.asarray(self.rotations, dtype=float)
        J = self.skeleton.num_joints
        if t.ndim != 3 or t.shape[1:] != (J, 3) or r.shape != t.shape[:2] + (4,):
            raise MocapfitError(
                f"motion arrays have shapes {t.shape} and {r.shape}, expected (F, {J}, 3) and (F, {J}, 4)"
            )
        object.__setattr__(self, "translations", t)
        object.__setattr__(self, "rotations", r)
        object.__setattr__(self, "frame_time", Fraction(self.frame_time))
        if self.euler_hint is not None:
            object.__setattr__(self, "euler_hint", np.asarray(self.euler_hint, dtype=float))

    def __repr__(self):
        # A summary: the dataclass default would print every array (megabytes for a clip).
        units = "units unknown" if self.meters_per_unit is None else f"{self.meters_per_unit:g} m/unit"
        return (f"<Motion {self.num_frames} frames x {self.num_joints} joints at {self.nominal_fps:g} fps "
                f"({self.duration:.3f} s), {units}, up {self.up_axis or 'unknown'}>")

    # -- basic properties -------------------------------------------------------------
    @property
    def num_frames(self):
        return self.translations.shape[0]

    @property
    def num_joints(self):
        return self.skeleton.num_joints

    @property
    def fps(self):
        """Frames per second as a float (1 / frame_time)."""
        return float(1 / self.frame_time) if self.frame_time else 0.0

    @property
    def nominal_fps(self):
        """The frame rate a person would name: 120 for a frame time of 0.0083333 s.

        Rounds 1/frame_time to the nearest integer when within 0.01 %, else returns it.
        """
        f = self.fps
        r = round(f)
        return float(r) if r and abs(f - r) <= 1e-4 * r else f

    @property
    def duration(self):
        """Seconds from the first to the last frame."""
        return float(max(self.num_frames - 1, 0) * self.frame_time)

    @property
    def root_positions(self):
        """(F, 3) root translation p(t)."""
        return self.translations[:, 0]

    def replace(self, **changes):
        return replace(self, **changes)

    def __getitem__(self, frames):
        """Frames by a slice or index array; keeps every per-frame array in step."""
        if isinstance(frames, (int, np.integer)):
            frames = slice(frames, frames + 1 if frames != -1 else None)
        hint = None if self.euler_hint is None else self.euler_hint[frames]
        return replace(self, translations=self.translations[frames],
                       rotations=self.rotations[frames], euler_hint=hint)

    # -- displacements (docs/algorithm.md §1) ---------------------------------------
    def oplus(self, displacement):
        """m ⊕ w: ``displacement (F, J+1, 3)``, slot 0 added to the root translation,
        slot 1+j applied as ``q_j · exp(v_j)``."""
        d = np.asarray(displacement, dtype=float)
        if d.shape != (self.num_frames, self.num_joints + 1, 3):
            raise MocapfitError(f"displacement shape {d.shape}, expected {(self.num_frames, self.num_joints + 1, 3)}")
        t = self.translations.copy()
        t[:, 0] += d[:, 0]
        r = quat.normalize(quat.mul(self.rotations, quat.exp(d[:, 1:])))
        return replace(self, translations=t, rotations=r)

    def ominus(self, base):
        """m ⊖ base: the displacement ``(F, J+1, 3)`` with ``base ⊕ (m ⊖ base) = m``."""
        if base.num_frames != self.num_frames or base.num_joints != self.num_joints:
            raise MocapfitError("⊖ needs motions of the same frame and joint counts")
        d = np.empty((self.num_frames, self.num_joints + 1, 3))
        d[:, 0] = self.translations[:, 0] - base.translations[:, 0]
        q = quat.align(self.rotations, base.rotations)
        d[:, 1:] = quat.log(quat.mul(quat.conj(base.rotations), q))
        return d

    # -- kinematics -------------------------------------------------------------------
    def fk(self):
        """World joint positions ``(F, J, 3)`` and rotations ``(F, J, 4)``."""
        return forward_kinematics(self.skeleton, self.translations, self.rotations)

    def world_positions(self, include_end_sites=False):
        """World positions ``(F, J, 3)``, or ``(F, J+E, 3)`` with End Sites appended."""
        return world_positions(self.skeleton, self.translations, self.rotations, include_end_sites)

    @classmethod
    def rest(cls, skeleton, frames=1, frame_time=Fraction(1, 30)):
        """The skeleton's rest pose (identity rotations, offsets) held for ``frames``."""
        t = np.broadcast_to(skeleton.offsets, (frames, skeleton.num_joints, 3)).copy()
        return cls(skeleton, t, quat.identity((frames, skeleton.num_joints)), frame_time)
