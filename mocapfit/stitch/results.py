"""The stitch's output rows as frozen records (``StitchResult.clips``, ``segments``,
``transitions``, ``contacts``): read by field; ``to_dict()`` only at the JSON edge gives
the report's rows (docs/stitch.md, "The report").

Frames are output frames (0-based, ends exclusive) unless a field says a clip's; a clip's
"source" frames are its file's frames at the output rate; lengths in file units.
"""

from dataclasses import dataclass, replace

import numpy as np

from mocapfit.ground import GroundTransform
from mocapfit.retarget import peak_over, transition_margin, widened_windows


@dataclass(frozen=True)
class ClipRow:
    """One clip as the stitch took it: ``frames`` after the trim at the output rate, its
    first frame in the file's numbering at that rate, the file's own fps, and why it was
    carried onto clip 0's skeleton (``retargeted``, ``reframed``: a sentence, or None)."""

    clip: int
    frames: int
    first_file_frame_at_output_rate: int
    source_fps: float
    retargeted: str | None = None
    reframed: str | None = None

    @classmethod
    def of(cls, k, seg):
        """The row of clip ``k``, the ``transitions.ClipSegment`` ``seg``."""
        return cls(clip=k, frames=int(seg.motion.num_frames), first_file_frame_at_output_rate=int(seg.first),
                   source_fps=float(1 / seg.source_frame_time),
                   retargeted=None if seg.retargeted is None else (
                       f"bone lengths differ from clip 0's by up to {100 * seg.retargeted:.1f} % of the leg length: "
                       "retargeted onto clip 0's skeleton first"),
                   reframed=("the same bones in other joint frames than clip 0's: re-expressed in clip 0's frames "
                             "(world pose unchanged) before the blend") if seg.reframed else None)

    def to_dict(self):
        out = {"clip": self.clip, "frames": self.frames,
               "first_file_frame_at_output_rate": self.first_file_frame_at_output_rate, "source_fps": self.source_fps}
        for key in ("retargeted", "reframed"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return out


@dataclass(frozen=True)
class OutputSegment:
    """A stretch of clip ``clip`` copied (aligned) into the output: its source frames
    [src_start, src_end) played at output frames [out_start, out_end)."""

    clip: int
    src_start: int
    src_end: int
    out_start: int
    out_end: int

    def to_dict(self):
        return {"clip": self.clip, "src_start": self.src_start, "src_end": self.src_end,
                "out_start": self.out_start, "out_end": self.out_end}


@dataclass(frozen=True)
class Alignment:
    """B's ground alignment onto the output: a rotation by ``theta`` (radians) about the
    ``up`` axis (index), then ``offset`` (3 floats, file units, 0 along up)."""

    theta: float
    offset: tuple
    up: int

    @classmethod
    def of(cls, transform):
        """The record of a ``ground.GroundTransform``, bit for bit."""
        return cls(float(transform.theta), tuple(float(x) for x in transform.offset), int(transform.up))

    def transform(self):
        """The ``ground.GroundTransform`` it is (points and motions moved by it)."""
        return GroundTransform(self.theta, np.array(self.offset), self.up)

    def to_dict(self):
        return self.transform().to_dict()


@dataclass(frozen=True)
class TransitionMeasures:
    """A transition's own measures over its part of the output (the output split at the
    midpoints between transitions): ``peak_acceleration`` (file units/s²) over its blend
    widened by the report's margin and the changed frames of its part, the sources'
    peak and their ratio; the ``constraints`` in its part, their largest error (file
    units and % of body height), and whether every plant is held within ``tolerance``
    (the fitter's, file units; a blend's: the one a warp would have used)."""

    peak_acceleration: float
    peak_acceleration_sources: float
    acceleration_ratio: float
    constraints: int
    max_constraint_error: float
    max_constraint_error_pct_height: float
    plants_held: bool
    tolerance: float

    def to_dict(self):
        return {"peak_acceleration": self.peak_acceleration,
                "peak_acceleration_sources": self.peak_acceleration_sources,
                "acceleration_ratio": self.acceleration_ratio, "constraints": self.constraints,
                "max_constraint_error": self.max_constraint_error,
                "max_constraint_error_pct_height": self.max_constraint_error_pct_height,
                "plants_held": self.plants_held, "tolerance": self.tolerance}


@dataclass(frozen=True)
class Transition:
    """The blend window of junction clip ``from_clip`` (A) into ``to_clip`` (B): output
    frames [out_start, out_end) (``blend_frames`` long), A's and B's first blend frames
    in their source frames (``a_frame``, ``b_frame``), the pose match's rms (file units
    and % of body height), B's ground ``alignment`` onto the output, why the blend is
    longer than asked (``note``, or None) and, once measured, its ``measures``."""

    from_clip: int
    to_clip: int
    out_start: int
    out_end: int
    a_frame: int
    b_frame: int
    match_rms: float
    match_rms_pct_height: float
    blend_frames: int
    alignment: Alignment
    note: str | None = None
    measures: TransitionMeasures | None = None

    @classmethod
    def of(cls, k, jn, segs, height, out):
        """Junction ``k`` (a ``transitions.Junction`` between the ``ClipSegment``s
        ``segs[k]`` and ``segs[k + 1]``) starting at output frame ``out``; height: body
        height (file units)."""
        return cls(from_clip=k, to_clip=k + 1, out_start=int(out), out_end=int(out + jn.frames),
                   a_frame=int(jn.a + segs[k].first), b_frame=int(jn.b + segs[k + 1].first), match_rms=jn.rms,
                   match_rms_pct_height=100.0 * jn.rms / height, blend_frames=int(jn.frames),
                   alignment=Alignment.of(segs[k + 1].transform), note=jn.note or None)

    def to_dict(self):
        out = {"from_clip": self.from_clip, "to_clip": self.to_clip, "out_start": self.out_start,
               "out_end": self.out_end, "a_frame": self.a_frame, "b_frame": self.b_frame, "match_rms": self.match_rms,
               "match_rms_pct_height": self.match_rms_pct_height, "blend_frames": self.blend_frames,
               "alignment": self.alignment.to_dict()}
        if self.note:
            out["note"] = self.note
        if self.measures is not None:
            out["measures"] = self.measures.to_dict()
        return out


@dataclass(frozen=True)
class ContactRow:
    """A plant of point column ``point`` (of ``world_positions(include_end_sites=True)``),
    joint name ``joint``, over output frames [start, end): ``kind`` "held" (at one
    world ``position`` (3 floats, its middle frame's), "step" (a released foot's step
    between two holds) or "pinned" (where the initial motion has it; position None)."""

    point: int
    start: int
    end: int
    position: tuple | None
    kind: str
    joint: str

    def to_dict(self):
        return {"point": self.point, "start": self.start, "end": self.end,
                "position": None if self.position is None else list(self.position),
                "kind": self.kind, "joint": self.joint}


def measured(res, accelerations, tolerance):
    """``res.transitions`` (of the StitchResult ``res``) with their
    :class:`TransitionMeasures`: each over its part of the output, split at the midpoints
    between transitions; ``res``'s changed frames, constraint rows, the sources' peak (its
    output metrics') and body height go into them. accelerations (F-2, J): the output's
    joint accelerations at its frame time as written (file units/s², row r is frame
    r+1); tolerance: the plants' (file units)."""
    F = res.motion.num_frames
    margin = transition_margin(res.motion.frame_time)
    src_peak, height = res.metrics["output"]["peak_acceleration_sources"], res.body_height
    transitions = res.transitions
    mids = [0] + [(a.out_end + b.out_start) // 2 for a, b in zip(transitions, transitions[1:])] + [F]
    out = []
    for k, t in enumerate(transitions):
        part = np.zeros(F, bool)
        part[mids[k]:mids[k + 1]] = True
        peak = peak_over(accelerations, _near(part, t, margin, res.changed_frames))
        errs = [c["error"] for c in res.constraints if part[c["frame"]]]
        err = float(max(errs)) if errs else 0.0
        out.append(replace(t, measures=TransitionMeasures(
            peak_acceleration=peak, peak_acceleration_sources=src_peak,
            acceleration_ratio=peak / src_peak if src_peak > 0 else float("inf"), constraints=len(errs),
            max_constraint_error=err, max_constraint_error_pct_height=100.0 * err / height,
            plants_held=bool(err <= tolerance), tolerance=tolerance)))
    return out


def _near(part, t, margin, changed):
    """(F,) bool: the frames whose accelerations are transition ``t``'s, its blend widened
    by ``margin`` frames (as the output's metrics widen it, ``widened_windows``) and the
    frames of its part of the output (``part (F,)`` bool) that may differ from the
    sources (``changed``: [lo, hi) output frames, one frame either side too)."""
    F = len(part)
    lo_c, hi_c = changed
    win = widened_windows(F, [(t.out_start, t.out_end)], margin)
    if hi_c > lo_c:
        win[max(0, lo_c - 1):min(F, hi_c + 1)] |= part[max(0, lo_c - 1):min(F, hi_c + 1)]
    return win
