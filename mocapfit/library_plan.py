"""Sequences planned on a library (docs/library.md, ``stitch --sequence``): "walk:3s,
run:2s, turn-left, walk" -> a lowest-cost path through the index (cost = the junctions'
mismatch, plus a small penalty per junction and for missing a duration) whose segments
last as asked within one gait cycle: a Dijkstra search over (segment, clip, entry
sample, samples already in the segment).

Samples are feature samples (``FEATURE_RATE`` per second from a clip's first frame);
times are seconds; "file frames" are 0-based frames of a clip at its own rate.
"""

from bisect import bisect_left
from dataclasses import dataclass
import heapq
import re
import time

import numpy as np

from .errors import MocapfitError
from .library_features import FEATURE_RATE, WHOLE_SAMPLE_SLACK
from .library_store import Library
from .library_tags import clip_matches

MAX_SEGMENTS = 64  # entries in a sequence
MAX_SEGMENT_SECONDS = 3600  # a segment's longest duration
MIN_TOLERANCE_SECONDS = 0.2  # a duration's default tolerance is a gait cycle, at least this
TOLERANCE_FLOOR = 1e-9  # samples: a zero tolerance divides the duration penalty by this


@dataclass
class Segment:
    """One entry of a sequence: clips answering ``tag`` for ``seconds``."""

    tag: str
    seconds: float = None  # None: at least ``min_seconds`` (the clip's natural length)


_DURATION = re.compile(r"^\s*(?P<v>\d+(?:\.\d*)?|\.\d+)\s*(?P<u>s|sec|secs|seconds?|ms)?\s*$", re.I)


def parse_sequence(text):
    """``"walk:3s, run:2s, turn-left, walk"`` -> [Segment]; a bad entry is one
    MocapfitError naming it."""
    out = []
    parts = [p.strip() for p in str(text).split(",")]
    if not any(parts):
        raise MocapfitError("--sequence: empty (give e.g. 'walk:3s, run:2s, turn-left')")
    for i, p in enumerate(parts):
        if not p:
            raise MocapfitError(f"--sequence: entry {i + 1} is empty")
        tag, _, dur = p.partition(":")
        tag = tag.strip()
        if not tag or not re.fullmatch(r"[\w][\w\- ]*", tag):
            raise MocapfitError(f"--sequence: entry {i + 1} '{p}': expected TAG or TAG:SECONDS (e.g. walk:3s)")
        seconds = None
        if dur.strip():
            m = _DURATION.match(dur)
            if not m:
                raise MocapfitError(f"--sequence: entry {i + 1} '{p}': '{dur.strip()}' is not a duration "
                                    "such as 3s, 2.5 or 500ms")
            seconds = float(m["v"]) / (1000.0 if (m["u"] or "").lower() == "ms" else 1.0)
            if not 0 < seconds <= MAX_SEGMENT_SECONDS:
                raise MocapfitError(f"--sequence: entry {i + 1} '{p}': a duration from 0 to "
                                    f"{MAX_SEGMENT_SECONDS} s")
        out.append(Segment(tag, seconds))
    if len(out) > MAX_SEGMENTS:
        raise MocapfitError(f"--sequence: {len(out)} entries, at most {MAX_SEGMENTS}")
    return out


@dataclass
class Plan:
    """A planned sequence: ``pieces`` [{"segment", "tag", "clip", "path", "label",
    "start_frame", "end_frame", "start_time", "end_time", "seconds"}] (file frames of
    each clip; the piece plays from start to end, the next junction's blend starts at
    end), ``junctions`` [{"from_piece", "to_piece", "from_frame", "to_frame", "cost"}],
    ``segments`` [{"tag", "requested", "planned", "tolerance", "pieces"}], ``cost``."""

    pieces: list
    junctions: list
    segments: list
    cost: float
    searched_states: int = 0
    seconds: float = 0.0

    def to_dict(self):
        return {"pieces": self.pieces, "junctions": self.junctions, "segments": self.segments,
                "cost": self.cost, "searched_states": self.searched_states, "seconds": self.seconds}


def _tolerance(feat, tolerance):
    """A duration's tolerance (seconds) in a segment ending in the clip of ``feat``:
    ``tolerance`` if given, else its gait cycle (at least MIN_TOLERANCE_SECONDS)."""
    return float(tolerance) if tolerance is not None else max(feat.gait_cycle, MIN_TOLERANCE_SECONDS)


def plan_sequence(library, sequence, *, tolerance=None, min_piece_seconds=0.6, min_seconds=1.0,
                  junction_penalty=0.02, duration_penalty=0.05, max_states=2_000_000):
    """The cheapest way through ``library`` (a :class:`Library` or path) that plays
    ``sequence`` (text or [Segment]): each segment by pieces of clips answering its tag
    (one clip, or several joined by the index's transitions when the clip is too short
    for the asked duration), consecutive segments joined by a transition into a clip of the next
    tag. Durations: a segment lasts its ``seconds`` within ``tolerance`` (default one
    gait cycle of the clip it ends in); the first segment's start and the last's end are
    free, so they are met exactly where the clips are long enough; a segment without
    a duration lasts at least ``min_seconds`` (or its clip's rest). Every piece lasts
    at least ``min_piece_seconds`` (room for the blend and the stitch's kept frames).

    Cost = sum of the junctions' costs (rms body heights) + ``junction_penalty`` per
    junction + ``duration_penalty`` x (miss / tolerance) per segment: a Dijkstra
    search over (segment, clip, entry sample, seconds already in the segment).
    Returns a :class:`Plan`; MocapfitError when no path exists (naming the segment)."""
    t0 = time.perf_counter()
    own = not isinstance(library, Library)
    lib = Library(library) if own else library
    try:
        segs = parse_sequence(sequence) if isinstance(sequence, str) else list(sequence)
        clips = {c["id"]: c for c in lib.clips() if not c["note"]}
        match = [{cid for cid, c in clips.items() if clip_matches(c, s.tag)} for s in segs]
        for i, (s, m) in enumerate(zip(segs, match)):
            if not m:
                raise MocapfitError(f"sequence: no joinable clip in {lib.path} is tagged '{s.tag}' "
                                    f"(segment {i + 1}; see mocapfit library LIB stats for the tags)")
        relevant = set().union(*match)
        feats = lib.features(relevant)
        search = _Search(segs, match, feats, _exits(lib, relevant, feats), tolerance, min_piece_seconds,
                         min_seconds, junction_penalty, duration_penalty, max_states)
        plan = search.run()
        if plan is None:
            raise MocapfitError(f"sequence: no path through {lib.path} plays "
                                f"'{', '.join(s.tag + (f':{s.seconds:g}s' if s.seconds else '') for s in segs)}' "
                                "(no transitions between clips of those tags, or clips too short for the "
                                "durations)")
        out = _plan_of(plan, segs, clips, feats, tolerance)
        out.seconds = time.perf_counter() - t0
        return out
    finally:
        if own:
            lib.close()


def _exits(lib, relevant, feats):
    """{clip: [(exit sample, to clip, entry sample, cost)] sorted} of the index's
    transitions among the clips ``relevant`` (features ``feats``)."""
    exits = {}
    for a, af, at, b, bf, bt, cost in lib.db.execute(
            "SELECT from_clip, from_frame, from_time, to_clip, to_frame, to_time, cost FROM transitions"):
        if a in relevant and b in relevant:
            fa, fb = feats[a], feats[b]
            sa = int(round((at - fa.sample_time(0)) * FEATURE_RATE))
            sb = int(round((bt - fb.sample_time(0)) * FEATURE_RATE))
            exits.setdefault(a, []).append((sa, b, sb, float(cost)))
    for a in exits:
        exits[a].sort()
    return exits


class _Search:
    """Dijkstra over states (k, clip, entry sample, samples already in segment k, flexible
    start); the goal is any state of segment K = len(segs). Heap entries are (cost,
    counter, state, back) with back = (state, action, back) the path so far; an action
    is ("piece", start, exit sample, to clip, entry sample, cost) or ("end", start, end)."""

    def __init__(self, segs, match, feats, exits, tolerance, min_piece, min_seconds, jpen, dpen, max_states):
        self.segs, self.match, self.feats, self.exits = segs, match, feats, exits
        self.tolerance, self.min_seconds, self.jpen, self.dpen = tolerance, min_seconds, jpen, dpen
        self.max_states = max_states
        self.mp = int(np.ceil(min_piece * FEATURE_RATE - WHOLE_SAMPLE_SLACK))  # samples in the shortest piece
        self.K = len(segs)
        self.heap = []
        self.counter = 0

    def target(self, k):
        """Segment ``k``'s duration in samples, or None."""
        return None if self.segs[k].seconds is None else self.segs[k].seconds * FEATURE_RATE

    def push(self, cost, state, back):
        heapq.heappush(self.heap, (cost, self.counter, state, back))
        self.counter += 1

    def run(self):
        """(cost, goal state, back, states searched) of the cheapest path, or None."""
        for c in sorted(self.match[0]):
            self.heap.append((0.0, self.counter, (0, c, 0, 0, True), None))
            self.counter += 1
        heapq.heapify(self.heap)
        seen = set()
        states = 0
        while self.heap:
            cost, _, state, back = heapq.heappop(self.heap)
            if state in seen:
                continue
            if state[0] == self.K:  # the goal
                return cost, state, back, states
            seen.add(state)
            states += 1
            if states > self.max_states:
                return None
            if state[0] == self.K - 1:
                self.finish(cost, state, back)
            self.expand(cost, state, back)
        return None

    def finish(self, cost, state, back):
        """The last segment: play on to the clip's end, or until the duration is met."""
        k, c, s_in, el, flex = state
        T = self.target(k)
        tol = _tolerance(self.feats[c], self.tolerance) * FEATURE_RATE
        avail = self.feats[c].samples - 1 - s_in
        length = avail if T is None else min(avail, int(round(T - el)))
        miss = 0.0 if T is None else abs(el + length - T)
        if length >= self.mp and miss <= tol:
            self.push(cost + self.dpen * miss / max(tol, TOLERANCE_FLOOR), (self.K, c, s_in, length, False),
                      (state, ("end", s_in, s_in + length), back))

    def expand(self, cost, state, back):
        """Every transition out of ``state``'s clip a piece's length on: staying in the
        segment, or on into the next."""
        k, c, s_in, el, flex = state
        rows = self.exits.get(c, ())
        if not rows:
            return
        S = self.feats[c].samples
        T = self.target(k)
        tol = _tolerance(self.feats[c], self.tolerance) * FEATURE_RATE
        last = S - 1
        lo = bisect_left([r[0] for r in rows], s_in + self.mp)
        for sa, b, sb, tc in rows[lo:]:
            length = sa - s_in
            start = s_in
            if flex and T is not None and length > T - el:
                start = sa - int(round(T - el))  # a free start: begin where the duration is met
                length = sa - start
            if length < self.mp:
                continue
            el2 = el + length
            step = cost + tc + self.jpen
            piece = ("piece", start, sa, b, sb, tc)
            # Stay in this segment: only where this clip cannot give the duration itself
            # (else a library of near copies offers endless cheap detours).
            if T is not None and el2 < T - tol and el + (last - s_in) < T - tol and b in self.match[k]:
                self.push(step, (k, b, sb, el2, False), (state, piece, back))
            # Or on to the next segment.
            if k + 1 < self.K and b in self.match[k + 1]:
                if T is None:
                    ok, miss = el2 >= min(self.min_seconds * FEATURE_RATE, 0.5 * S), 0.0
                else:
                    miss = abs(el2 - T)
                    ok = miss <= tol
                if ok:
                    self.push(step + self.dpen * miss / max(tol, TOLERANCE_FLOOR), (k + 1, b, sb, 0, False),
                              (state, piece, back))


def _plan_of(found, segs, clips, feats, tolerance):
    """The :class:`Plan` of the search's result ``found`` (cost, goal, back, states)."""
    cost, goal, back, states = found
    steps = []  # (state, action) from first to last
    node = back
    while node is not None:
        state, action, node = node
        steps.append((state, action))
    steps.reverse()
    pieces, junctions = [], []
    for state, action in steps:
        k, c, s_in, el, flex = state
        f = feats[c]
        if action[0] == "piece":
            _, start, sa, b, sb, tc = action
            end = sa
        else:
            _, start, end = action
        pieces.append({"segment": k, "tag": segs[k].tag, "clip": c, "path": clips[c]["path"],
                       "label": clips[c]["label"], "start_frame": int(f.sample_frame(start)),
                       "end_frame": int(f.sample_frame(end)) if action[0] == "piece" else
                       int(min(f.sample_frame(end), f.frames - 1)),
                       "start_time": float(f.sample_time(start)), "end_time": float(f.sample_time(end)),
                       "seconds": (end - start) / FEATURE_RATE})
        if action[0] == "end":
            pieces[-1]["end_frame"] = int(f.frames - 1) if end >= f.samples - 1 else pieces[-1]["end_frame"]
        if action[0] == "piece":
            junctions.append({"from_piece": len(pieces) - 1, "to_piece": len(pieces),
                              "from_clip": c, "from_frame": int(f.sample_frame(sa)),
                              "to_clip": b, "to_frame": int(feats[b].sample_frame(sb)), "cost": float(tc)})
    segments = []
    for k, s in enumerate(segs):
        ps = [p for p in pieces if p["segment"] == k]
        segments.append({"tag": s.tag, "requested": s.seconds, "planned": float(sum(p["seconds"] for p in ps)),
                         "tolerance": _tolerance(feats[ps[-1]["clip"]], tolerance),
                         "pieces": [pieces.index(p) for p in ps]})
    return Plan(pieces, junctions, segments, float(cost), states)
