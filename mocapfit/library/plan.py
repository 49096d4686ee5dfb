"""Sequences planned on a library (docs/library.md, ``stitch --sequence``): "walk:3s,
turn-left:90deg, walk" -> a lowest-cost path through the index whose segments play
frames carrying their tag, for their amount (seconds, degrees turned, metres
travelled), in one style and by one performer where the library allows.

Cost (``Weights``): the junctions' mismatch (rms body heights), ``junction`` per
junction, ``style`` per change of style and ``performer`` per change of performer at a
junction, ``duration`` x (miss / tolerance) per segment with an amount, ``turn`` x
(degrees / 90) turned in a walk, run or idle segment. A best-first (A*) search over
(segment, clip, entry sample, amount so far); no frame range is played twice unless
``allow_repeat``; the search is bounded in states and seconds (one error line past
them).

Samples are feature samples (``FEATURE_RATE`` per second from a clip's first frame);
times are seconds; "file frames" are 0-based frames of a clip at its own rate.
"""

import gc
import heapq
import itertools
import math
import time
from bisect import bisect_left
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np

from mocapfit.body import guess_meters_per_unit
from mocapfit.errors import MocapfitError
from mocapfit.records import OptionsRecord

from .features import FEATURE_RATE, WHOLE_SAMPLE_SLACK
from .motion import EVENT_MARGIN_SECONDS, playable_samples, tag_samples
from .sequence import MAX_SEGMENT_SECONDS, MAX_SEGMENTS, SequenceEntry, parse_sequence
from .store import Library
from .tags import canonical_tag, clip_matches, clip_styles, is_measured, known_tags, unknown_tag_message

__all__ = ["MAX_SEGMENTS", "MAX_SEGMENT_SECONDS", "Plan", "SequenceEntry", "Weights", "parse_sequence", "plan_sequence"]

TOLERANCE_CYCLES = 1.0  # a duration's default tolerance: a gait cycle ...
DURATION_FRACTION = 0.25  # ... at most this fraction of the duration asked ...
MIN_TOLERANCE_SECONDS = 0.2  # ... and at least this
TOLERANCE_FLOOR = 1e-9  # a zero tolerance divides the duration penalty by this
TURN_TOLERANCE_DEG = 15.0  # a turn's angle is met within this
DISTANCE_TOLERANCE = 0.1  # a distance is met within this fraction of it ...
MIN_DISTANCE_TOLERANCE = 0.5  # ... and at least this many metres
PERFORMER_HEIGHT_TOLERANCE = 0.02  # relative: body heights further apart are two performers
STAY_EXIT_SECONDS = 1.0  # within a segment, a piece leaves its clip this near the end of what it may play
STRAIGHT_TAGS = ("walk", "run", "idle")  # segments of these never play turning frames unless asked
MAX_STATES = 200_000  # states the search may expand ...
MAX_PLAN_SECONDS = 30.0  # ... and seconds it may take: past either, one error line
TIME_CHECK_STATES = 1000  # the clock is read every this many states
FREE_STARTS = 200  # a free start is tried at about this many samples of its stretch
ROWS_CHUNK = 20_000  # transitions' costs read from SQLite at a time
# A plan's cost terms (Plan.terms): a junction's, then a segment end's. The search keeps
# each step's amounts of them on the step, and the plan sums those.
JUNCTION_TERMS = ("junctions", "junction", "style", "performer")
END_TERMS = ("duration", "turn")
TERMS = JUNCTION_TERMS + END_TERMS
NO_JUNCTION, NO_END = (0.0,) * len(JUNCTION_TERMS), (0.0,) * len(END_TERMS)


@dataclass
class Weights:
    """The plan cost's terms (docs/library.md, "Continuity costs"): per junction
    ``junction``, per style change ``style``, per performer change ``performer``, per
    segment ``duration`` x (miss / tolerance) and, in walk, run and idle segments,
    ``turn`` x (degrees turned / 90)."""

    junction: float = 0.02
    style: float = 1.0
    performer: float = 0.5
    duration: float = 0.3
    turn: float = 0.5

    @classmethod
    def of(cls, values):
        """Weights from a dict (unknown names: one MocapfitError with the known ones)."""
        values = dict(values or {})
        bad = sorted(set(values) - set(cls.__dataclass_fields__))
        if bad:
            raise MocapfitError(f"plan weight '{bad[0]}': unknown (use {', '.join(cls.__dataclass_fields__)})")
        for k, v in values.items():
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise MocapfitError(f"plan weight '{k}': {v!r} is not a finite number >= 0")
        return cls(**{k: float(v) for k, v in values.items()})


@dataclass(frozen=True)
class PlanOptions(OptionsRecord):
    """How :func:`plan_sequence` plans (seconds unless named otherwise): ``tolerance``
    of a segment's amount (default one gait cycle, at most a quarter of the duration),
    ``min_piece_seconds`` of every piece, ``min_seconds`` of a segment without an amount,
    the cost's ``weights`` (a :class:`Weights` or a dict of its fields),
    ``allow_repeat`` (a frame range may play twice), ``meters_per_unit`` for every clip
    (default each clip's own, else the guess from its body height), and the search's
    bounds ``max_states`` and ``max_seconds``."""

    KIND = "plan option"

    tolerance: float | None = None
    min_piece_seconds: float = 0.6
    min_seconds: float = 1.0
    weights: object = None
    allow_repeat: bool = False
    meters_per_unit: float | None = None
    max_states: int = MAX_STATES
    max_seconds: float = MAX_PLAN_SECONDS

    def __post_init__(self):
        if not isinstance(self.weights, Weights):
            object.__setattr__(self, "weights", Weights.of(self.weights))

@dataclass
class Plan:
    """A planned sequence: ``pieces`` [{"segment", "tag", "clip", "path", "label",
    "start_frame", "end_frame", "start_time", "end_time", "seconds", "turn_deg",
    "metres", "style", "performer", "continues"}] (file frames of each clip; the piece
    plays from start to end, the next junction's blend starts at end; a piece that
    ``continues`` is played on by the next piece, same clip, no junction), ``junctions`` [{"from_piece",
    "to_piece", "from_frame", "to_frame", "cost", "style_change", "performer_change"}],
    ``segments`` [{"tag", "style", "unit", "amount", "planned_amount", "tolerance",
    "requested", "planned", "turn_deg", "units", "pieces"}], ``cost`` and its ``terms``."""

    pieces: list
    junctions: list
    segments: list
    cost: float
    searched_states: int = 0
    seconds: float = 0.0
    terms: dict = None
    weights: dict = None
    allow_repeat: bool = False

    def to_dict(self):
        return {"pieces": self.pieces, "junctions": self.junctions, "segments": self.segments,
                "cost": self.cost, "terms": self.terms, "weights": self.weights, "allow_repeat": self.allow_repeat,
                "searched_states": self.searched_states, "seconds": self.seconds}


def plan_sequence(library, sequence, options=None, **overrides):
    """The cheapest way through ``library`` (a :class:`Library` or path) that plays
    ``sequence`` (text or [SequenceEntry]): each segment by pieces of frames carrying its tag
    (a measured tag -- walk, run, turn-left, hop, ... -- by the frames' motion tags, a
    path word by the whole clip; walk, run and idle segments never play turning frames
    unless they ask for a turn; hop and jump segments play EVENT_MARGIN_SECONDS of
    take-off and landing around the flight, ``library.motion.playable_samples``), of its style if it names one, joined by the index's
    transitions. Amounts: seconds within ``tolerance`` (default one gait cycle, at most a
    quarter of the duration), degrees
    within TURN_TOLERANCE_DEG, metres within DISTANCE_TOLERANCE (the clips' units: the
    file's, else the guess from the body height; ``meters_per_unit`` for every clip if
    given); the first segment's start and the last's
    end are free; a segment without an amount lasts at least ``min_seconds`` (or half what
    its clip may play). Every piece lasts at least ``min_piece_seconds``. No frame range
    is played twice unless ``allow_repeat``.

    options: a :class:`PlanOptions` (keyword arguments override its fields). Cost:
    :class:`Weights` (``weights``: a Weights or a dict). Returns a :class:`Plan`;
    MocapfitError (one line) for an unknown tag (with the closest known one), when no
    path exists, or when the search passes ``max_states`` or ``max_seconds``."""
    t0 = time.perf_counter()
    opts = PlanOptions.of(options, **overrides)
    own = not isinstance(library, Library)
    lib = Library(library) if own else library
    try:
        with _collector_paused():
            return _plan(lib, sequence, opts, t0)
    finally:
        if own:
            lib.close()


def _plan(lib, sequence, opts, t0):
    """:func:`plan_sequence` on the open :class:`Library` ``lib`` with the :class:`PlanOptions`
    ``opts``, begun at ``time.perf_counter()`` ``t0``."""
    segs = parse_sequence(sequence) if isinstance(sequence, str) else list(sequence)
    rows = lib.clips()
    clips = {c["id"]: c for c in rows if not c["note"]}
    for i, s in enumerate(segs):
        for t in [s.tag] + ([s.style] if s.style else []):
            if not any(clip_matches(c, t) for c in clips.values()):
                known = known_tags(rows)  # only to say what there is
                if t in known:
                    raise MocapfitError(f"sequence: segment {i + 1}: the clips tagged '{t}' in {lib.path} "
                                        "cannot be joined (see the notes of mocapfit library LIB list)")
                raise MocapfitError(unknown_tag_message(t, known, f"sequence: segment {i + 1}"))
    # The motion of the clips some segment may play only: the plan reads no pose.
    feats = lib.features([cid for cid, c in clips.items()
                          if any(clip_matches(c, s.tag) and (not s.style or clip_matches(c, s.style))
                                 for s in segs)], poses=False)
    clips = {cid: c for cid, c in clips.items() if cid in feats}
    samples = _Samples(feats)
    plays = np.array([_plays(s, clips, samples) for s in segs])  # (K, N)
    allowed = [samples.views(p, clips) for p in plays]
    for i, (s, a) in enumerate(zip(segs, allowed)):
        if not a:
            raise MocapfitError(f"sequence: segment {i + 1} '{s.text()}': no joinable frames of {lib.path} "
                                "carry it (see mocapfit library LIB list)")
    ctx = _Context(segs, samples, plays, allowed, feats, clips, _exits(lib, samples, plays, feats), opts)
    _check_material(ctx, lib.path)
    found = _Search(ctx, opts.max_states, opts.max_seconds, t0).run()
    if found is None:
        raise MocapfitError(f"sequence: no path through {lib.path} plays "
                            f"'{', '.join(s.text() for s in segs)}' (no transitions between clips of those "
                            "tags, or too little material for the amounts"
                            + ("" if opts.allow_repeat else " without playing frames twice: --allow-repeat") + ")")
    out = _plan_of(found, ctx)
    out.seconds = time.perf_counter() - t0
    out.weights, out.allow_repeat = asdict(opts.weights), bool(opts.allow_repeat)
    return out


@contextmanager
def _collector_paused():
    """Python's cyclic garbage collector paused (if it ran): a plan makes some 10^5
    tuples, none in a cycle, that each collection would walk again (40 % of the search's
    time on the bench library); they are freed by their counts as ever."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


class _Samples:
    """The samples of the clips ``feats`` laid end to end, each clip followed by a gap of
    GAP samples of none: clip c's sample s is ``first[c] + s`` of the (N,) layout
    (``first``, ``count``: (size,) int by clip id, size past the largest; ``laid[c]``: c
    is laid out). No run of samples crosses a gap, nor an event's margin
    (``playable_samples``): a segment's playable samples are found for all clips at once.
    Per sample (N,): ``clip`` its clip, ``origin`` that clip's first, ``gap`` a gap
    sample, ``flags`` the motion tag bits of a measured clip (0 elsewhere)."""

    GAP = max(1, int(round(EVENT_MARGIN_SECONDS * FEATURE_RATE)))

    def __init__(self, feats):
        ids = sorted(feats)
        counts = np.array([feats[c].samples for c in ids], int)
        starts = np.cumsum(np.r_[0, counts + self.GAP])[:-1]
        size = (ids[-1] if ids else 0) + 1
        self.first, self.count, self.laid = np.zeros(size, int), np.zeros(size, int), np.zeros(size, bool)
        self.first[ids], self.count[ids], self.laid[ids] = starts, counts, True
        self.clip = np.repeat(np.array(ids, int), counts + self.GAP)
        self.origin = self.first[self.clip]
        self.gap = np.arange(len(self.clip)) - self.origin >= self.count[self.clip]
        # A clip's frames are measured if its flags cover its samples and tag some.
        self.measured = {c for c in ids if (f := feats[c]).flags is not None and len(f.flags) == f.samples
                         and f.flags.any()}
        self.flags = np.zeros(len(self.clip), np.int32)
        for c in self.measured:
            self.flags[self.first[c]:self.first[c] + self.count[c]] = feats[c].flags

    def view(self, flat, c):
        """Clip ``c``'s (S,) part of ``flat`` (N,)."""
        return flat[self.first[c]:self.first[c] + self.count[c]]

    def views(self, flat, order):
        """{clip: (S,) view of ``flat`` (N,) bool} for the clips of ``order`` (ids, in that
        order) with some True sample there."""
        some = np.zeros(len(self.laid), bool)
        some[self.laid] = np.logical_or.reduceat(flat, self.first[self.laid])  # each clip and its gap
        return {c: self.view(flat, c) for c in order if some[c]}


def _plays(seg, clips, samples):
    """(N,) bool over the layout ``samples`` (:class:`_Samples`): the samples that may play
    segment ``seg``, of the clips of ``clips`` in its style -- by the frames' motion tags
    (a measured tag, in a measured clip; hop and jump with their take-off and landing,
    ``playable_samples``), else every sample of a clip whose path answers it; never a
    turning frame in a walk, run or idle segment."""
    t = canonical_tag(seg.tag)
    by_frames, whole = np.zeros(len(samples.laid), bool), np.zeros(len(samples.laid), bool)
    for cid, c in clips.items():
        if seg.style and seg.style.lower() not in clip_styles(c):
            continue
        if is_measured(t) and cid in samples.measured:
            by_frames[cid] = True
        elif clip_matches({"tags": c["tags"], "words": c["words"]}, seg.tag):
            whole[cid] = True
    ok = whole[samples.clip]
    if is_measured(t):
        ok = ok | (by_frames[samples.clip] & playable_samples(samples.flags, t, FEATURE_RATE))
    if t in STRAIGHT_TAGS:
        ok &= ~tag_samples(samples.flags, "turn")  # no bits outside the measured clips
    return ok & ~samples.gap


@dataclass
class _Exits:
    """The index's transitions a plan may take: (n,) arrays ``a``, ``b`` (from and to
    clip), ``sb`` (entry sample) and ``cost`` (rms body heights), sorted by (a, exit
    sample, b, sb, cost), duplicates dropped; ``enter`` (K, n) bool: the entry sample may
    play segment k. Rows of one from clip and exit sample form a group: ``exit_sample``
    (G,), ``first`` [G + 1] each group's first row, ``groups`` {from clip: (its first
    group, [its groups' exit samples])} (lists: the search bisects and slices them)."""

    a: np.ndarray
    b: np.ndarray
    sb: np.ndarray
    cost: np.ndarray
    enter: np.ndarray
    exit_sample: np.ndarray
    first: list
    groups: dict


def _exits(lib, samples, plays, feats):
    """The :class:`_Exits` of the index's transitions that some segment may take: out of
    a sample segment k plays (``plays`` (K, N) bool over the layout ``samples``) into one
    segment k or k + 1 plays (features ``feats``). The others, never taken, are dropped,
    as are rows outside their clips' samples (none in a library the index wrote)."""
    K = len(plays)
    a, at, b, bt, cost = _transitions(lib.db)
    if not len(a) == len(at) == len(b) == len(bt) == len(cost):
        # (The columns are read apart and joined by position: a short one would shift the rest.)
        raise MocapfitError(f"{lib.path}: the transitions table is damaged (columns of {len(a)}, {len(at)}, "
                            f"{len(b)}, {len(bt)} and {len(cost)} rows): index the clips again into a new file")
    if not len(a):
        return _Exits(*(np.zeros(0, int),) * 3, np.zeros(0), np.zeros((K, 0), bool), np.zeros(0, int), [0], {})
    # Per clip id, past every id of a row: samples (0 for a clip not laid out), first
    # sample in the layout, sample 0's time.
    laid = np.flatnonzero(samples.laid)
    count, first, start = np.zeros((3, max(int(a.max()), int(b.max()), *laid[-1:]) + 1))
    count[laid], first[laid] = samples.count[laid], samples.first[laid]
    start[laid] = [float(feats[c].sample_time(0)) for c in laid]
    count, first = count.astype(int), first.astype(int)
    # The samples the times were stored from (to a microsecond, 10^-5 samples).
    sa = np.rint((at - start[a]) * FEATURE_RATE).astype(int)
    sb = np.rint((bt - start[b]) * FEATURE_RATE).astype(int)
    inside = (sa >= 0) & (sa < count[a]) & (sb >= 0) & (sb < count[b])
    ga, gb = np.where(inside, first[a] + sa, 0), np.where(inside, first[b] + sb, 0)
    enter = np.r_[plays, np.zeros((1, plays.shape[1]), bool)][:, gb]  # row K: no segment
    taken = inside & np.any(plays[:, ga] & (enter[:K] | enter[1:]), axis=0)
    a, sa, b, sb, cost, enter = a[taken], sa[taken], b[taken], sb[taken], cost[taken], enter[:K, taken]
    if not len(a):
        return _Exits(a, b, sb, cost, enter, sa, [0], {})
    order = _exit_order(a, sa, b, sb, cost)
    a, sa, b, sb, cost, enter = a[order], sa[order], b[order], sb[order], cost[order], enter[:, order]
    new = np.ones(len(a), bool)
    new[1:] = (np.diff(a) != 0) | (np.diff(sa) != 0) | (np.diff(b) != 0) | (np.diff(sb) != 0) | (np.diff(cost) != 0)
    a, sa, b, sb, cost, enter = a[new], sa[new], b[new], sb[new], cost[new], enter[:, new]
    first = np.flatnonzero(np.r_[True, (np.diff(a) != 0) | (np.diff(sa) != 0)])
    exit_clip, exit_sample = a[first], sa[first]
    cuts = np.r_[0, np.flatnonzero(np.diff(exit_clip)) + 1, len(first)].tolist()
    samples_list = exit_sample.tolist()
    groups = {int(exit_clip[lo]): (lo, samples_list[lo:hi]) for lo, hi in zip(cuts[:-1], cuts[1:])}
    return _Exits(a, b, sb, cost, enter, exit_sample, first.tolist() + [len(a)], groups)


def _transitions(db):
    """Every transition of the library connection ``db``, in rowid order: from clip, from
    time, to clip, to time (seconds, to the microsecond) and cost, (n,) arrays. The
    integers come as one text a column (SQLite writes them, numpy reads them: no Python
    object per row), the costs as numbers (exact), ROWS_CHUNK rows at a time: 0.32 s
    against 0.40 s for the five columns' rows on the bench library's 433,449. Both
    statements scan the table (NOT INDEXED: a covering index would hand its column over
    in its own order) in one read transaction."""
    micro = "CAST(round({} * 1000000) AS INTEGER)"
    with _snapshot(db):
        n, *text = db.execute(f"SELECT count(*), group_concat(from_clip), group_concat({micro.format('from_time')}), "
                              f"group_concat(to_clip), group_concat({micro.format('to_time')}) "
                              "FROM transitions NOT INDEXED").fetchone()
        cursor, cost = db.execute("SELECT cost FROM transitions NOT INDEXED"), [np.zeros(0)]
        while rows := cursor.fetchmany(ROWS_CHUNK):  # the rows' tuples live a chunk long
            cost.append(np.fromiter(itertools.chain.from_iterable(rows), float, len(rows)))
    a, at, b, bt = (np.fromstring(t, np.int64, sep=",") if n else np.zeros(0, np.int64) for t in text)
    return a, at / 1e6, b, bt / 1e6, np.concatenate(cost)


@contextmanager
def _snapshot(db):
    """A read transaction on ``db`` (unless one is open): its statements read one state
    of the library, whoever writes to it meanwhile."""
    if db.in_transaction:
        yield
        return
    db.execute("BEGIN")
    try:
        yield
    finally:
        db.commit()


def _exit_order(a, sa, b, sb, cost):
    """The order of exits sorted by (a, sa, b, sb, cost), (n,) int arrays but ``cost``:
    one packed int64 key where it fits (twice as fast as a five-key lexsort), the same
    order."""
    n_clip = int(max(a.max(), b.max())) + 1
    n_samp = int(max(sa.max(), sb.max(), 0)) + 1
    if min(sa.min(), sb.min()) < 0 or float(n_clip * n_samp) ** 2 >= 2.0 ** 62:
        return np.lexsort((cost, sb, b, sa, a))
    key = ((a.astype(np.int64) * n_samp + sa) * n_clip + b) * n_samp + sb
    return np.lexsort((cost, key))


class _Context:
    """What the search reads: segments, per clip the samples each may play, progress
    measures, styles and performers, the exits, the options."""

    def __init__(self, segs, samples, plays, allowed, feats, clips, exits, options):
        self.segs, self.allowed, self.feats, self.clips, self.exits = segs, allowed, feats, clips, exits
        self.tolerance, self.min_seconds = options.tolerance, options.min_seconds
        self.tols = {}  # (k, clip) -> tol(k, clip)
        self.w, self.allow_repeat = options.weights, options.allow_repeat
        meters_per_unit = options.meters_per_unit
        # samples in the shortest piece
        self.mp = int(np.ceil(options.min_piece_seconds * FEATURE_RATE - WHOLE_SAMPLE_SLACK))
        self.K = len(segs)
        # run_end[k][c][s]: the last sample of the run of playable samples holding s (-1
        # where not playable); longest[k]: the most samples a run holds.
        self.run_end, self.longest = [], []
        for ok, al in zip(plays, allowed):
            ends = _run_ends(ok)  # in the layout: no run crosses a gap
            local = np.where(ok, ends - samples.origin, -1)
            self.run_end.append({c: samples.view(local, c) for c in al})
            self.longest.append(int(np.max((ends - np.arange(len(ok)))[ok])) + 1)
        self.style = {c: clip_styles(clips[c]) for c in feats}
        self.mpu, self.units = {}, {}
        for c, f in feats.items():
            if meters_per_unit:
                self.mpu[c], self.units[c] = float(meters_per_unit), f"{meters_per_unit:g} m per unit (as given)"
            elif f.meters_per_unit:
                self.mpu[c], self.units[c] = float(f.meters_per_unit), f"{f.units} (the file's)"
            elif f.height:
                mpu, name = guess_meters_per_unit(f.height)
                self.mpu[c], self.units[c] = mpu, f"{name} (guessed from the body height)"
            else:
                self.mpu[c], self.units[c] = None, "unknown"
        sign = {"turn-left": 1.0, "turn-right": -1.0}
        self.turn_sign = [sign.get(canonical_tag(s.tag)) for s in segs]  # None: either way ("turn")
        self.straight = [canonical_tag(s.tag) in STRAIGHT_TAGS for s in segs]  # turns cost there
        # Per clip id: its style, skeleton (numbered) and body height (0: none), so that
        # every exit's junction is judged in one pass.
        size = max(feats) + 1
        self.style_id, self.skeleton_id, self.height = np.zeros(size, int), np.zeros(size, int), np.zeros(size)
        styles, skeletons = {}, {}
        for c, f in feats.items():
            self.style_id[c] = styles.setdefault(self.style[c], len(styles))
            self.skeleton_id[c] = skeletons.setdefault(f.signature, len(skeletons))
            self.height[c] = f.height or 0.0
        # Per exit row, lists as the search reads them one by one: to clip, entry sample,
        # cost, whether the junction changes style / performer, per segment whether the
        # entry plays it.
        self.to_clip, self.to_sample, self.costs = exits.b.tolist(), exits.sb.tolist(), exits.cost.tolist()
        self.style_change = (self.style_id[exits.a] != self.style_id[exits.b]).tolist()
        self.performer_change = (~self.same_performer(exits.a, exits.b)).tolist()
        self.entering = exits.enter.tolist()

    def target(self, k):
        return self.segs[k].amount

    def tol(self, k, c):
        """Segment ``k``'s tolerance in its unit, in a segment ending in clip ``c``."""
        if (k, c) not in self.tols:  # the search asks for it per exit sample
            s = self.segs[k]
            if s.unit == "deg":
                self.tols[k, c] = TURN_TOLERANCE_DEG
            elif s.unit == "m":
                self.tols[k, c] = max(MIN_DISTANCE_TOLERANCE, DISTANCE_TOLERANCE * s.amount)
            else:
                self.tols[k, c] = _tolerance(self.feats[c], self.tolerance, s.amount)
        return self.tols[k, c]

    def progress(self, k, c, a, b):
        """What samples ``a`` -> ``b`` (ints or arrays) of clip ``c`` add to segment ``k``:
        seconds, degrees turned (signed by the tag's side) or metres travelled."""
        unit = self.segs[k].unit
        f = self.feats[c]
        if unit == "deg":
            d = np.degrees(f.heading[b].astype(float) - f.heading[a])
            sign = self.turn_sign[k]
            return d * sign if sign is not None else np.abs(d)
        if unit == "m":
            return (f.travel[b].astype(float) - f.travel[a]) * f.height * (self.mpu[c] or np.nan)
        return (np.asarray(b) - np.asarray(a)) / FEATURE_RATE

    def turned(self, c, a, b):
        """Degrees the pelvis heading turns from sample ``a`` to ``b`` of clip ``c``: a
        float for ints, float64 (n,) for (n,) arrays."""
        f = self.feats[c]
        if f.heading is None or not len(f.heading):
            d = np.zeros(np.broadcast(a, b).shape)
        else:
            d = np.degrees(f.heading[b] - f.heading[a]).astype(float)  # in float32, as stored
        return float(d) if d.ndim == 0 else d

    def same_performer(self, a, b):
        """Whether clips ``a`` and ``b`` (ids, or (n,) arrays of them) are one performer:
        one skeleton, body heights within PERFORMER_HEIGHT_TOLERANCE where both have one
        (bool, or (n,) bool)."""
        same = self.skeleton_id[a] == self.skeleton_id[b]
        ha, hb = self.height[a], self.height[b]
        both = same & (ha != 0) & (hb != 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(both, np.abs(ha / hb - 1.0) <= PERFORMER_HEIGHT_TOLERANCE, same)


def _run_ends(ok):
    """(S,) for each sample the last sample of the run of True in ``ok`` holding it (-1
    where ``ok`` is False)."""
    S = len(ok)
    # The first False at or after each sample, minus one.
    nxt = np.minimum.accumulate(np.where(~ok, np.arange(S), S)[::-1])[::-1] if S else np.zeros(0, int)
    return np.where(ok, nxt - 1, -1)


def _tolerance(feat, tolerance, seconds=None):
    """A duration's tolerance (seconds) in a segment ending in the clip of ``feat``:
    ``tolerance`` if given, else TOLERANCE_CYCLES of its gait cycle, at most
    DURATION_FRACTION of the duration ``seconds`` asked, at least MIN_TOLERANCE_SECONDS."""
    if tolerance is not None:
        return float(tolerance)
    tol = TOLERANCE_CYCLES * feat.gait_cycle
    if seconds:
        tol = min(tol, DURATION_FRACTION * seconds)
    return max(tol, MIN_TOLERANCE_SECONDS)


def _check_material(ctx, path):
    """One line when a segment's amount cannot be met without playing frames twice: the
    library holds less of it than asked (the search would only wander)."""
    if ctx.allow_repeat:
        return
    for k, s in enumerate(ctx.segs):
        if s.amount is None or s.unit == "deg":
            continue
        have = 0.0
        for c, ok in ctx.allowed[k].items():
            idx = np.flatnonzero(ok)
            if s.unit == "s":
                have += len(idx) / FEATURE_RATE
            else:
                have += float(np.nansum(np.where(ok[1:] & ok[:-1], ctx.progress(k, c, np.arange(len(ok) - 1),
                                                                               np.arange(1, len(ok))), 0.0)))
        need = s.amount - max(ctx.tol(k, c) for c in ctx.allowed[k])
        if have < need:
            unit = "s" if s.unit == "s" else " m"
            raise MocapfitError(f"sequence: segment {k + 1} '{s.text()}': {path} holds {have:.1f}{unit} of frames "
                                f"for it, {s.amount:g}{unit} asked (no frame is played twice unless --allow-repeat)")


class _Search:
    """Best-first (A*) search over states (k, clip, entry sample, amount bucket, free
    start), the bucket ``key``'s (a node's state holds 0 in its place); heap entries (f, counter, g, state key, node) with node = (state, amount so
    far, degrees turned so far in the segment, back), back = (node, action) the path so
    far; an action is ("piece", start, exit sample, to clip, entry sample, junction cost,
    terms), ("carry", start, sample, terms) (the clip plays on into the next segment) or
    ("end", start, end, terms), ``terms`` the amounts (TERMS) the step adds to the cost.
    The goal is any state of segment K. A state is expanded once, from the first node of
    its key (:meth:`key`) popped."""

    def __init__(self, ctx, max_states, max_seconds, t0):
        self.c, self.max_states, self.max_seconds, self.t0 = ctx, max_states, max_seconds, t0
        self.heap, self.counter = [], itertools.count()
        self.least = {}  # key -> the least f a node of it was pushed at
        self.buckets = {}  # amount so far -> its key's bucket
        self.h_entry = [self.h(k, 0.0) for k in range(ctx.K)]  # h on entering segment k

    def h(self, k, el):
        """A lower bound of the cost left from segment ``k`` with ``el`` of its amount
        played: a junction into every later segment, and within a timed segment one per
        longest stretch still needed."""
        ctx = self.c
        n = ctx.K - 1 - k
        s = ctx.segs[k]
        if s.unit == "s":
            left = s.amount * FEATURE_RATE - el * FEATURE_RATE
            n += max(0, math.ceil(left / ctx.longest[k] - WHOLE_SAMPLE_SLACK) - 1)
        return ctx.w.junction * max(n, 0)

    def push(self, g, k, node):
        """Push ``node``, entering segment ``k`` at cost ``g`` so far (if :meth:`fresh`)."""
        f, key = g + self.h_entry[k], self.key(node[0], node[1])
        if self.fresh(key, f):
            self.put(f, g, key, node)

    def fresh(self, key, f):
        """Whether a node of ``key`` at ``f`` (cost with the heuristic) is worth pushing:
        not if one of its key was pushed at ``f`` or less -- that one comes off the heap
        first (ties go by push order), and this one would be dropped as seen."""
        if f >= self.least.get(key, np.inf):
            return False
        self.least[key] = f
        return True

    def put(self, f, g, key, node):
        """Push ``node`` (of ``key``) at cost ``g`` so far, ``f`` with the heuristic."""
        heapq.heappush(self.heap, (f, next(self.counter), g, key, node))

    def key(self, state, el):
        """The search state of a node of ``state`` and amount so far ``el``: (segment,
        clip, entry sample, amount to 0.1, free start)."""
        bucket = self.buckets.get(el)
        if bucket is None:  # the amounts recur, and round() is most of a key's cost
            bucket = self.buckets[el] = round(el, 1)
        return state[0], state[1], state[2], bucket, state[4]

    def run(self):
        """(cost, goal node, states searched) of the cheapest path found, or None."""
        ctx = self.c
        for cid, ok in sorted(ctx.allowed[0].items()):
            for s in np.flatnonzero(ok & np.concatenate([[True], ~ok[:-1]])):  # each stretch's first sample
                self.push(0.0, 0, ((0, cid, int(s), 0, True), 0.0, 0.0, None))
        seen = set()
        states = 0
        while self.heap:
            _, _, g, key, node = heapq.heappop(self.heap)
            state = node[0]
            if state[0] == ctx.K:
                return g, node, states
            if key in seen:
                continue
            seen.add(key)
            states += 1
            if states > self.max_states or (states % TIME_CHECK_STATES == 0 and
                                            time.perf_counter() - self.t0 > self.max_seconds):
                raise MocapfitError(
                    f"sequence: no plan within {states - 1} states and {time.perf_counter() - self.t0:.1f} s "
                    "(the segments are too long or too many for this library: ask for less)")
            if ctx.run_end[state[0]][state[1]][state[2]] < state[2] + self._min_len(node):
                continue  # too short a stretch for any piece (the played frames only shorten it)
            played = self._played(node)
            if state[0] == ctx.K - 1:
                self.finish(g, node, played)
            self.expand(g, node, played)
        return None

    def _played(self, node):
        """{clip: [(start, end)]} samples the path to ``node`` played (empty with
        allow_repeat)."""
        out = {}
        if self.c.allow_repeat:
            return out
        back = node[3]
        while back is not None:
            prev, action = back
            c = prev[0][1]
            # A piece the next one carries on from ends a sample before that one begins.
            out.setdefault(c, []).append((action[1], action[2] - (action[0] == "carry")))
            back = prev[3]
        return out

    def _limit(self, played, c, s_in, k):
        """The last sample clip ``c`` may play from ``s_in`` in segment ``k``: its
        playable stretch, stopped before a range already played."""
        end = int(self.c.run_end[k][c][s_in])
        for a, b in played.get(c, ()):
            if b >= s_in and a <= end:
                if a <= s_in:
                    return -1  # s_in itself was played
                end = min(end, a - 1)
        return end

    def _end_terms(self, k, c, miss, turned):
        """The cost terms (duration, turn) (END_TERMS) of segment ``k`` ending in clip
        ``c``: ``miss`` of its amount (in its unit), ``turned`` degrees in it."""
        ctx = self.c
        timed = ctx.segs[k].amount is not None
        duration = ctx.w.duration * miss / max(ctx.tol(k, c), TOLERANCE_FLOOR) if timed else 0.0
        return duration, ctx.w.turn * abs(turned) / 90.0 if ctx.straight[k] else 0.0

    def _junction_terms(self, k, k2, tc, style_change, performer_change):
        """The cost terms (junctions, junction, style, performer) (JUNCTION_TERMS) of a
        junction of mismatch ``tc`` from segment ``k`` into segment ``k2`` that changes
        style and/or performer (bools, ``_Context.style_change``, ``performer_change``)."""
        ctx = self.c
        styled = ctx.segs[k].style or ctx.segs[k2].style
        style = ctx.w.style if style_change and not styled else 0.0
        return tc, ctx.w.junction, style, ctx.w.performer if performer_change else 0.0

    def _starts(self, k, c, s_in, e, el, flex):
        """The first sample of each piece to ends ``e`` ((n,) ints): ``s_in``, or with a
        free start the one after which the piece meets segment ``k``'s amount best, the
        latest of the best (the shortest piece)."""
        ctx = self.c
        T = ctx.target(k)
        start = np.full(len(e), s_in)
        if not flex or T is None:
            return start
        free = e - s_in > ctx.mp
        if not free.any():
            return start
        ends = e[free][:, None]
        cand = np.arange(s_in, int(ends.max()) - ctx.mp + 1)[None, :]  # (1, W): every start of every piece
        valid = cand <= ends - ctx.mp
        miss = np.abs(el + ctx.progress(k, c, cand, ends) - T)
        valid &= ~np.isnan(miss)
        miss = np.where(valid, miss, np.inf)
        best = valid & (miss <= miss.min(axis=1, keepdims=True) + 1e-9)
        start[free] = cand[0, cand.shape[1] - 1 - np.argmax(best[:, ::-1], axis=1)]
        return start

    def finish(self, g, node, played):
        """The last segment: play on to the end of the stretch, or until the amount is met."""
        ctx = self.c
        state, el, turned, back = node
        k, c, s_in, _, flex = state
        end = self._limit(played, c, s_in, k)
        mp = self._min_len(node)
        if end < s_in + mp:
            return
        T = ctx.target(k)
        if T is None:
            start, stop = s_in, end
            miss = 0.0
        else:
            # Every end (and with a free start every start, a few hundred at most): the
            # pair that meets the amount best, the earliest start and shortest piece first.
            ends = np.arange(s_in + mp, end + 1)
            starts = np.arange(s_in, end - mp + 1)[::max(1, (end - s_in) // FREE_STARTS)] if flex else \
                np.array([s_in])
            p = ctx.progress(k, c, starts[:, None], ends[None, :])
            miss_all = np.where(ends[None, :] - starts[:, None] >= mp, np.abs(el + p - T), np.inf)
            miss_all = np.where(np.isfinite(miss_all), miss_all, np.inf)
            i, j = np.unravel_index(int(np.argmin(miss_all)), miss_all.shape)
            if not miss_all[i, j] <= ctx.tol(k, c):
                return
            start, stop, miss = int(starts[i]), int(ends[j]), float(miss_all[i, j])
        end_terms = self._end_terms(k, c, miss, turned + ctx.turned(c, start, stop))
        self.push(g + sum(end_terms), ctx.K - 1, ((ctx.K, c, s_in, 0, False), 0.0, 0.0,
                                                  (node, ("end", start, stop, NO_JUNCTION + end_terms))))

    def _min_len(self, node):
        """The shortest piece from ``node``, in samples: ``mp`` (room for a junction's blend
        and the frames the stitch keeps), or one sample for a piece the one before plays
        on into (no junction: the clip goes on)."""
        back = node[3]
        return 1 if back is not None and back[1][0] == "carry" else self.c.mp

    def _pieces(self, node, e, mp):
        """Pieces from the node's entry to samples ``e`` ((n,) ints) of its clip: (start,
        amount so far after it, degrees turned so far, ok), (n,) arrays; not ok where the
        piece is shorter than ``mp`` samples or has no measure."""
        ctx = self.c
        state, el, turned, _ = node
        k, c, s_in, _, flex = state
        start = self._starts(k, c, s_in, e, el, flex)
        p = ctx.progress(k, c, start, e)
        return start, el + p, turned + ctx.turned(c, start, e), (e - start >= mp) & np.isfinite(p)

    def _done(self, k, c, s_in, start, e, el2):
        """(ok, miss): whether a segment ``k`` whose last piece plays ``start..e`` of clip
        ``c`` (entered at ``s_in``), ``el2`` of the amount played, may end there."""
        ctx = self.c
        T = ctx.target(k)
        if T is None:
            S = ctx.run_end[k][c][s_in] - s_in + 1
            return e - start >= min(ctx.min_seconds * FEATURE_RATE, 0.5 * S), 0.0
        miss = abs(el2 - T)
        return miss <= ctx.tol(k, c), miss

    def carry_on(self, g, node, end):
        """On into the next segment without a junction: the clip plays on where its frames
        carry the next segment's tag (an idle that starts walking, a walk that stops)."""
        ctx = self.c
        (k, c, s_in, _, _), el = node[0], node[1]
        if k + 1 >= ctx.K or c not in ctx.allowed[k + 1]:
            return
        T = ctx.target(k)
        meet = None
        if T is not None and ctx.segs[k].unit == "s":
            meet = s_in + int(round((T - el) * FEATURE_RATE))
        # The next segment may begin right after this one's stretch ends (idle, then walk).
        nxt = ctx.allowed[k + 1][c]
        mp = self._min_len(node)
        e = _switches(nxt, s_in + mp, min(end + 1, len(nxt) - 1), meet)
        if not len(e):
            return
        for e, start, el2, t2, ok in zip(e.tolist(), *[x.tolist() for x in self._pieces(node, e, mp)]):
            done, miss = self._done(k, c, s_in, start, e, el2) if ok else (False, 0.0)
            if not done:
                continue
            end_terms = self._end_terms(k, c, miss, t2)
            self.push(g + sum(end_terms), k + 1, ((k + 1, c, e, 0, False), 0.0, 0.0,
                                                  (node, ("carry", start, e, NO_JUNCTION + end_terms))))

    def expand(self, g, node, played):
        """Every transition out of the node's clip a piece's length on: staying in the
        segment, or on into the next. The pieces to the clip's exit samples (~5 a state)
        are measured together (numpy); each sample is judged, and the exits of those
        that may stay or go on are pushed in their order, in Python: a state's ~40 exits
        are too few for numpy's per-call cost to pay."""
        ctx, ex = self.c, self.c.exits
        k, c, s_in, _, _ = node[0]
        end = self._limit(played, c, s_in, k)
        mp = self._min_len(node)
        if end < s_in + mp:
            return
        self.carry_on(g, node, end)
        if c not in ex.groups:
            return
        first, at = ex.groups[c]
        lo, hi = first + bisect_left(at, s_in + mp), first + bisect_left(at, end + 1)
        if lo >= hi:
            return
        pieces = zip(range(lo, hi), at[lo - first:hi - first],
                     *[x.tolist() for x in self._pieces(node, ex.exit_sample[lo:hi], mp)])
        T = ctx.target(k)
        stay_from, tol = end - STAY_EXIT_SECONDS * FEATURE_RATE, ctx.tol(k, c)
        to_clip, to_sample, costs = ctx.to_clip, ctx.to_sample, ctx.costs
        within = ctx.entering[k]
        across = ctx.entering[k + 1] if k + 1 < ctx.K else None
        for j, sa, start, el2, t2, ok in pieces:
            if not ok:
                continue
            # Stay in this segment: from near the end of what this clip may play, into a
            # clip that may play on (a long segment played by several clips).
            stay = T is not None and el2 < T - tol and sa >= stay_from
            # Or on to the next segment.
            on, miss = self._done(k, c, s_in, start, sa, el2) if across is not None else (False, 0.0)
            if not (stay or on):
                continue
            f_stay = self.h(k, el2) if stay else None
            end_terms = self._end_terms(k, c, miss, t2) if on else None
            for r in range(ex.first[j], ex.first[j + 1]):
                stays, goes_on = stay and within[r], on and across[r]
                if not (stays or goes_on):
                    continue
                b, sb, tc = to_clip[r], to_sample[r], costs[r]
                if not ctx.allow_repeat and _inside(played, b, sb, c, start, sa):
                    continue
                if stays:
                    junction = self._junction_terms(k, k, tc, ctx.style_change[r], ctx.performer_change[r])
                    g2 = g + sum(junction)
                    state = (k, b, sb, 0, False)
                    key = self.key(state, el2)
                    if self.fresh(key, g2 + f_stay):
                        self.put(g2 + f_stay, g2, key, (state, el2, t2,
                                                        (node, ("piece", start, sa, b, sb, tc, junction + NO_END))))
                if goes_on:
                    junction = self._junction_terms(k, k + 1, tc, ctx.style_change[r], ctx.performer_change[r])
                    g2 = g + sum(junction) + sum(end_terms)
                    state = (k + 1, b, sb, 0, False)
                    key = self.key(state, 0.0)
                    if self.fresh(key, g2 + self.h_entry[k + 1]):
                        self.put(g2 + self.h_entry[k + 1], g2, key, (state, 0.0, 0.0,
                                                                     (node, ("piece", start, sa, b, sb, tc,
                                                                             junction + end_terms))))


def _switches(ok_next, lo, hi, meet):
    """Samples in ``lo..hi`` ((n,) ints, sorted) where a piece may hand over to the next
    segment in the same clip: where the next segment's playable stretches (``ok_next
    (S,)`` bool) begin, and ``meet`` (the sample the amount is met at, or None) if
    playable there."""
    idx = np.arange(lo, hi + 1)
    if not len(idx):
        return idx
    starts = idx[ok_next[idx] & ~ok_next[idx - 1]] if lo > 0 else idx[ok_next[idx] & np.concatenate(
        [[True], ~ok_next[idx[1:] - 1]])]
    if meet is not None and lo <= meet <= hi and ok_next[meet]:
        starts = np.union1d(starts, [meet])
    return starts


def _inside(played, b, sb, c, start, sa):
    """True if entry sample ``sb`` of clip ``b`` lies in a range already played (those of
    ``played`` or the piece ``start..sa`` of clip ``c`` about to be)."""
    if b == c and start <= sb <= sa:
        return True
    return any(a <= sb <= e for a, e in played.get(b, ()))


def _plan_of(found, ctx):
    """The :class:`Plan` of the search's result ``found`` (cost, goal node, states)."""
    cost, goal, states = found
    steps = []  # (state, action) from first to last
    back = goal[3]
    while back is not None:
        prev, action = back
        steps.append((prev[0], action))
        back = prev[3]
    steps.reverse()
    feats, clips, segs = ctx.feats, ctx.clips, ctx.segs
    pieces, junctions = [], []
    terms = dict.fromkeys(TERMS, 0.0)
    for n, (state, action) in enumerate(steps):
        # The amounts the search added to the cost at this step: the cost is their sum.
        for name, amount in zip(TERMS, action[-1]):
            terms[name] += amount
        k, c, s_in, _, _ = state
        f = feats[c]
        start, end = action[1], action[2]
        last = action[0] == "end"
        carry = action[0] == "carry"
        end_frame = int(min(f.sample_frame(end), f.frames - 1))
        if last and end >= f.samples - 1:
            end_frame = int(f.frames - 1)
        pieces.append({"segment": k, "tag": segs[k].tag, "clip": c, "path": clips[c]["path"],
                       "label": clips[c]["label"], "start_frame": int(f.sample_frame(start)), "end_frame": end_frame,
                       "start_time": float(f.sample_time(start)), "end_time": float(f.sample_time(end)),
                       "seconds": (end - start) / FEATURE_RATE, "turn_deg": ctx.turned(c, start, end),
                       "metres": _metres(ctx, c, start, end), "style": "/".join(ctx.style[c]) or None,
                       "performer": f"{f.signature}@{f.height:.4g}" if f.height else f.signature,
                       "continues": carry})
        if not last and not carry:
            _, _, sa, b, sb, tc, _ = action
            sc = ctx.style[c] != ctx.style[b]
            pc = not ctx.same_performer(c, b)
            junctions.append({"from_piece": n, "to_piece": n + 1, "from_clip": c, "from_frame": int(f.sample_frame(sa)),
                              "to_clip": b, "to_frame": int(feats[b].sample_frame(sb)), "cost": float(tc),
                              "style_change": (f"{'/'.join(ctx.style[c]) or 'neutral'} -> "
                                               f"{'/'.join(ctx.style[b]) or 'neutral'}") if sc else None,
                              "performer_change": bool(pc)})
    segments = []
    for k, s in enumerate(segs):
        idx = [i for i, p in enumerate(pieces) if p["segment"] == k]
        ps = [pieces[i] for i in idx]
        last_clip = ps[-1]["clip"]
        planned = {"s": sum(p["seconds"] for p in ps), "m": sum(p["metres"] or 0.0 for p in ps),
                   "deg": sum(p["turn_deg"] for p in ps) * (ctx.turn_sign[k] or 1.0)}
        if s.unit == "deg" and ctx.turn_sign[k] is None:
            planned["deg"] = abs(sum(p["turn_deg"] for p in ps))
        turned = float(sum(p["turn_deg"] for p in ps))
        tol = ctx.tol(k, last_clip) if s.amount is not None else None
        segments.append({"tag": s.tag, "style": s.style, "unit": s.unit, "amount": s.amount,
                         "planned_amount": float(planned[s.unit]) if s.unit else None, "tolerance": tol,
                         "requested": s.seconds, "planned": float(planned["s"]),
                         "tolerance_seconds": _tolerance(feats[last_clip], ctx.tolerance, s.seconds),
                         "turn_deg": turned, "metres": float(planned["m"]),
                         "units": ctx.units[last_clip] if s.unit == "m" else None, "pieces": idx})
    return Plan(pieces, junctions, segments, float(cost), states, terms=terms)


def _metres(ctx, c, a, b):
    """Metres the pelvis travels on the floor from sample ``a`` to ``b`` of clip ``c``
    (None without units)."""
    f = ctx.feats[c]
    if ctx.mpu.get(c) is None or f.travel is None or not len(f.travel):
        return None
    return float((f.travel[b] - f.travel[a]) * f.height * ctx.mpu[c])
