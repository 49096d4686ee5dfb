"""The multilevel displacement map: m_g = (((m0 ⊕ w1) ⊕ w2) … ⊕ wg) (ALGORITHM.md §4).

Each level is a uniform cubic B-spline displacement ``(F, J+1, 3)`` (slot 0 root
translation, slot 1+j joint j's rotation vector; see ``mocapfit/__init__.py``) with its
own knot spacing. Rotations do not commute, so levels are composed in order, not summed.
"""

from dataclasses import dataclass, field

import numpy as np

from . import bspline


def default_coarsest_spacing(num_frames, fps, seconds=0.5):
    """Frames per knot of the coarsest level: the power of two nearest ``seconds`` of
    motion (16 at 30 fps, 64 at 120 fps: the paper's choice for short clips), at most
    the clip's length so that the curve still has interior knots."""
    target = max(1.0, seconds * (fps or 30.0))
    h = 2.0 ** round(np.log2(target))
    while h > 1 and h > (num_frames - 1) / 2:
        h /= 2
    return float(max(h, 1.0))


def level_spacings(coarsest, levels, finest=1.0):
    """Knot spacings halving per level: coarsest, coarsest/2, … (never below ``finest``)."""
    return [max(coarsest / 2 ** k, finest) for k in range(levels)]


@dataclass
class WarpLevel:
    """One level: knot spacing (frames per knot) and control points ``(n_control, J+1, 3)``."""

    spacing: float
    control: np.ndarray

    def displacement(self, num_frames):
        """The level's displacement ``(num_frames, J+1, 3)``."""
        return bspline.evaluate(self.control, self.spacing, num_frames)


@dataclass
class Warp:
    """A stack of levels applied in order to a base motion."""

    levels: list = field(default_factory=list)

    def add(self, spacing, control):
        self.levels.append(WarpLevel(float(spacing), np.asarray(control, dtype=float)))
        return self

    def apply(self, motion, upto=None):
        """``(((m ⊕ w1) ⊕ w2) … )`` over the first ``upto`` levels (all by default)."""
        out = motion
        for lv in self.levels[:upto]:
            out = out.oplus(lv.displacement(motion.num_frames))
        return out

    def changed_frames(self, num_frames):
        """(F,) bool: frames some level's nonzero control points can reach."""
        mask = np.zeros(num_frames, dtype=bool)
        for lv in self.levels:
            rows = np.flatnonzero(np.any(lv.control.reshape(len(lv.control), -1) != 0, axis=1))
            if len(rows):
                mask |= bspline.support(rows, lv.spacing, num_frames)
        return mask


def fit_level(motion, sample_frames, sample_displacements, spacing, method="ba"):
    """One level's B-spline fitted to displacement samples ``(S, J+1, 3)`` at frames (S,)."""
    fit = bspline.fit_ba if method == "ba" else bspline.fit_lsq
    return WarpLevel(float(spacing), fit(sample_frames, sample_displacements, spacing, motion.num_frames))
