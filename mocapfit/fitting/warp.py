"""The multilevel displacement map: m_g = (((m0 ⊕ w1) ⊕ w2) … ⊕ wg) (docs/algorithm.md §4).

Each level is a uniform cubic B-spline displacement ``(F, J+1, 3)`` (slot 0 root
translation, slot 1+j joint j's rotation vector; see ``mocapfit/__init__.py``) with its
own knot spacing, faded out by a locality window beyond three knot spans of the
constrained frames. The fitter's optional last per-frame pass is a ``FrameEdits`` layer
on top. Rotations do not commute, so layers are composed in order, not summed; a
layer changes only the frames it reaches (``frames_changed``), exactly none else.
"""

from dataclasses import dataclass, field

import numpy as np

from . import bspline
from .blend import smootherstep

# A level's locality window: 1 within this many knot spans of a constrained frame ...
WINDOW_FULL_SPANS = 2.0
# ... 0 beyond this many (a C² ramp between).
WINDOW_ZERO_SPANS = 3.0


def default_coarsest_spacing(num_frames, fps, seconds=0.5):
    """Frames per knot of the coarsest level: the power of two nearest ``seconds`` of
    motion (16 at 30 fps, 64 at 120 fps: the paper's choice for short clips), at most
    the clip's length so that the curve still has interior knots."""
    target = max(1.0, seconds * (fps or 30.0))
    h = 2.0 ** round(np.log2(target))
    while h > 1 and h > (num_frames - 1) / 2:
        h /= 2
    return float(max(h, 1.0))


def levels_to_finest(coarsest, finest=1.0):
    """How many levels, knot spacing halving from ``coarsest`` frames per knot, it takes
    to reach ``finest`` (one frame per knot): 5 from 16 (30 fps), 7 from 64 (120 fps).
    Levels count in frames, not seconds, so every frame rate ends as fine."""
    return max(1, int(np.ceil(np.log2(max(coarsest, finest) / finest) - 1e-9)) + 1)


def default_levels(num_frames, fps):
    """The fitter's default number of levels for a clip of ``num_frames`` at ``fps``:
    from the default coarsest spacing down to one frame per knot."""
    return levels_to_finest(default_coarsest_spacing(num_frames, fps))


def level_spacings(coarsest, levels, finest=1.0):
    """Knot spacings halving per level: coarsest, coarsest/2, … (never below ``finest``)."""
    return [max(coarsest / 2 ** k, finest) for k in range(levels)]


def frame_distance(frames, at):
    """(len(at),) distance in frames from each frame of ``at`` to the nearest of
    ``frames`` (sorted, distinct; inf when there are none)."""
    at = np.asarray(at)
    if len(frames) == 0:
        return np.full(len(at), np.inf)
    i = np.clip(np.searchsorted(frames, at), 1, len(frames)) if len(frames) > 1 else np.ones(len(at), int)
    lo = frames[np.maximum(i - 1, 0)]
    hi = frames[np.minimum(i, len(frames) - 1)]
    return np.minimum(np.abs(at - lo), np.abs(at - hi)).astype(float)


def locality_window(distance, spacing):
    """Weights (like ``distance``): 1 within two knot spans of a constrained frame, 0
    beyond three, a C² ramp (smootherstep) between: a level's B-spline reaches up to
    four spans from a sample but is tiny past two, and this keeps frames further than
    three spans exactly as they were."""
    span = WINDOW_ZERO_SPANS - WINDOW_FULL_SPANS
    return smootherstep(np.clip((WINDOW_ZERO_SPANS - np.asarray(distance, dtype=float) / spacing) / span, 0.0, 1.0))


def _apply_rows(motion, frames, displacement, in_place=False):
    """``motion`` with ``displacement (len(frames), J+1, 3)`` applied (⊕) at ``frames``
    only: a new motion (the other frames copied untouched), or ``motion`` itself with its
    arrays changed at those frames when ``in_place`` (no copy of a long clip)."""
    if len(frames) == 0:
        return motion
    part = motion[frames].oplus(displacement)
    if in_place:
        t, r = motion.translations, motion.rotations
    else:
        t, r = motion.translations.copy(), motion.rotations.copy()
    t[frames] = part.translations
    r[frames] = part.rotations
    return motion if in_place else motion.replace(translations=t, rotations=r)


@dataclass
class WarpLevel:
    """One level: knot spacing (frames per knot), control points ``(n_control, J+1, 3)``
    and the constrained frames ``(C,)`` (sorted) whose locality window bounds it (None:
    no window, the bare spline)."""

    spacing: float
    control: np.ndarray
    window_frames: np.ndarray = None

    def frames_changed(self, num_frames):
        """(n,) sorted frames the level's nonzero control points reach (within the
        window: only the rows that weigh on it are read, so that a windowed level costs
        what its constrained frames do, not the length of the clip)."""
        c = self.control.reshape(len(self.control), -1)
        rows = np.arange(len(c)) if self.window_frames is None else self._window_rows(num_frames)
        return bspline.support_frames(rows[np.any(c[rows], axis=1)], self.spacing, num_frames)

    def _window_rows(self, num_frames):
        """(n,) sorted control rows that weigh on a frame inside the locality window:
        row r weighs on knot cells r-3 .. r, and the frames within ``WINDOW_ZERO_SPANS``
        of a window frame lie within as many cells of its own (one more row either side
        against rounding); the other rows reach only frames the window sets to zero."""
        first, _ = bspline.locate(self.window_frames, self.spacing, num_frames)
        reach = int(np.ceil(WINDOW_ZERO_SPANS)) + 1
        rows = (np.asarray(first).reshape(-1, 1) + np.arange(-reach, reach + 4)).reshape(-1)
        return np.unique(np.clip(rows, 0, len(self.control) - 1))

    def displacement(self, num_frames, frames=None):
        """The level's displacement ``(len(frames), J+1, 3)`` (every frame by default)."""
        frames = np.arange(num_frames) if frames is None else np.asarray(frames)
        d = bspline.evaluate(self.control, self.spacing, num_frames, frames)
        if self.window_frames is not None:
            d = d * locality_window(frame_distance(self.window_frames, frames), self.spacing)[:, None, None]
        return d

    def apply(self, motion, in_place=False, frames=None):
        """``motion ⊕ w`` on the frames the level reaches (see ``_apply_rows``); frames:
        its ``frames_changed`` when the caller has them."""
        frames = self.frames_changed(motion.num_frames) if frames is None else frames
        if len(frames) == 0:
            return motion
        return _apply_rows(motion, frames, self.displacement(motion.num_frames, frames), in_place)


@dataclass
class FrameEdits:
    """Per-frame displacements: ``displacement (len(frames), J+1, 3)`` at ``frames``
    (sorted, distinct), e.g. the fitter's exact pass."""

    frames: np.ndarray
    displacement: np.ndarray

    def frames_changed(self, num_frames):
        """(n,) the frames set (``num_frames`` is for the same call as ``WarpLevel``'s)."""
        return np.asarray(self.frames)

    def apply(self, motion, in_place=False):
        """``motion`` with the edits applied (⊕) at their frames (see ``_apply_rows``)."""
        return _apply_rows(motion, self.frames, self.displacement, in_place)


@dataclass
class Warp:
    """A stack of layers (``WarpLevel``, ``FrameEdits``) applied in order to a base motion."""

    levels: list = field(default_factory=list)

    def add(self, spacing, control, window_frames=None):
        """Append a B-spline level; returns the warp."""
        self.levels.append(WarpLevel(float(spacing), np.asarray(control, dtype=float), window_frames))
        return self

    def apply(self, motion, upto=None):
        """``(((m ⊕ w1) ⊕ w2) … )`` over the first ``upto`` layers (all by default)."""
        out = motion
        for layer in self.levels[:upto]:
            out = layer.apply(out)
        return out

    def changed_frames(self, num_frames):
        """(F,) bool: frames some layer can change."""
        mask = np.zeros(num_frames, dtype=bool)
        for layer in self.levels:
            mask[layer.frames_changed(num_frames)] = True
        return mask
