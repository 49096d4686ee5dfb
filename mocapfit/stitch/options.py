"""A stitch's options: one frozen record with the defaults and the checks, read by the
stitch, the ``mocapfit stitch`` command and batch plans alike (no numpy here, so the
command line can read its defaults without loading the core)."""

import math
import numbers
from dataclasses import dataclass

from mocapfit.errors import MocapfitError
from mocapfit.records import OptionsRecord

# The blends a game or animation developer would use instead of the warp (``baselines``).
BLEND_METHODS = ("crossfade", "inertialize", "dead-blend")
METHODS = ("warp",) + BLEND_METHODS


@dataclass(frozen=True)
class StitchOptions(OptionsRecord):
    """How :func:`mocapfit.stitch.stitcher.stitch` joins its clips (lengths in seconds unless
    named otherwise; file units where a length is not in seconds).

    at: None (search every junction) or one entry per junction, each None (search) or
        ``(a_frame, b_frame)`` in file frames of the two clips (0-based, at the file's own
        rate): A plays up to a_frame, the blend starts there and B's frame b_frame is the
        first blended B frame.
    blend_seconds: length of each blend window (0: a cut); a searched junction whose best
        pose match is poor (rms above ``poor_match`` of the body height) blends longer, up
        to 4x, and its transition says so (``note``, ``blend_frames``).
    method: "warp" (crossfade then the multilevel warp fitter holding the plants), or a
        blend on the same cut and alignment filling the same window: "crossfade" (the
        plain aligned slerp blend), "inertialize" (Bollo's quintic offset decay) or
        "dead-blend" (Holden's extrapolate-and-crossfade); see ``baselines``.
    fps: output frame rate (clips are resampled to it; default the first clip's).
    trim_start: leading file frames to drop from each clip (an int, or one per clip;
        CMU files begin with a T-pose calibration frame: 1).
    up: vertical axis index (default estimated from the first clip).
    meters_per_unit: length of a file unit (default the clips' own, else unknown; the
        fitter then uses 0.05 % of body height as its tolerance).
    search_seconds: how far from A's end / B's start to look for transition frames.
    min_keep_seconds: at least this much of each clip is kept outside the blends.
    max_levels, tolerance, coarsest_frames_per_knot: passed to the fitter (max_levels None:
        down to one frame per knot at any frame rate).
    pin_seconds: neighbouring plants within this distance of the held ones are pinned at
        their own positions (default: half a coarsest knot span).
    contact_thresholds: overrides of ``contacts.DEFAULTS``.
    compare: also compute every blend's (``BLEND_METHODS``) and a plain cut's metrics on
        the same frames.
    joint_weights: the fitter's IK weights (default ``{"root_translation": 0.1}``: the
        pelvis moves ten times more freely than the fitter's default, so a held foot is
        kept within the leg's reach by shifting the body, as a person would).
    merge_fraction: A's and B's plants of a foot meeting at a junction become one held
        plant when the spots of every point planted in both are within this fraction of
        body height (default 8 %, about 14 cm on a 1.75 m body: what a knee and hip absorb
        without lurching the body); farther apart, the foot is released around the switch
        (all its points together) for as long as it needs to cross, and steps across.
    ramp_frames: beyond the first and last constrained frames the warp fades out over this
        many frames (default: half a coarsest knot span) and frames farther away are the
        (aligned) source frames unchanged (see ``confine``); the report's
        ``changed_frames`` is the [lo, hi) stretch that may differ.
    fit_options: more keyword arguments of the fitter (``FitOptions`` fields).
    poor_match: see ``blend_seconds``.
    """

    KIND = "stitch option"

    at: tuple | None = None
    blend_seconds: float = 0.25
    method: str = "warp"
    fps: object = None
    trim_start: int | tuple = 0
    up: int | None = None
    meters_per_unit: float | None = None
    search_seconds: float = 1.5
    min_keep_seconds: float = 0.25
    max_levels: int | None = None
    tolerance: float | None = None
    coarsest_frames_per_knot: int | None = None
    pin_seconds: float | None = None
    contact_thresholds: dict | None = None
    compare: bool = True
    joint_weights: dict | None = None
    merge_fraction: float = 0.08
    ramp_frames: int | None = None
    fit_options: dict | None = None
    poor_match: float = 0.25

    def __post_init__(self):
        if self.method not in METHODS:
            raise MocapfitError(f"unknown stitch method '{self.method}' (use {', '.join(METHODS)})")
        for name, low, open_low in (("blend_seconds", 0.0, False), ("search_seconds", 0.0, True),
                                    ("min_keep_seconds", 0.0, False), ("merge_fraction", 0.0, True),
                                    ("poor_match", 0.0, True)):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value)
                    and (value > low if open_low else value >= low)):
                raise MocapfitError(f"stitch option {name} must be a finite number {'>' if open_low else '>='} "
                                    f"{low:g}, got {value!r}")
        levels = self.max_levels
        if levels is not None and not (isinstance(levels, numbers.Integral) and levels >= 1):
            raise MocapfitError(f"stitch option max_levels must be a whole number >= 1, got {levels!r}")
        if self.tolerance is not None and not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise MocapfitError(f"stitch option tolerance must be a finite number > 0, got {self.tolerance!r}")
        trims = self.trim_start if isinstance(self.trim_start, (list, tuple)) else [self.trim_start]
        if not all(isinstance(t, numbers.Integral) and t >= 0 for t in trims):
            raise MocapfitError(f"stitch option trim_start must be whole numbers >= 0, got {self.trim_start!r}")
        # (lists given are kept as tuples: the record does not change under its caller)
        for name in ("at", "trim_start"):
            value = getattr(self, name)
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
