"""Candidate transitions between library clips (docs/library.md, "Candidate transitions").

Clips of one skeleton signature are compatible. Per signature and per tag, a
``scipy.spatial.cKDTree`` over the entry windows of the clips with that tag (their pose
vectors on the signature's ``PCA_DIMS`` principal axes) finds, for every window of every
clip, its nearest entries; each candidate is then scored with the stitch's own cost
(``align.pairwise_alignment`` with velocities weighted by ``MATCH_VELOCITY_SECONDS``
squared, as ``transitions.find_transition``), as an rms in body heights, and the ``k``
best per (clip, ``window_seconds`` bin of exit times, target tag) are kept.

At scale (:func:`search_transitions`): the queries run in chunks of whole clips (in
threads with ``SearchOptions.jobs``), each chunk's candidates are re-scored in one
vectorised pass (:func:`pair_costs`) and only the kept rows are held, as columns
(:class:`Kept`).

Samples are feature samples (``FEATURE_RATE`` per second from a clip's first frame).
"""

from dataclasses import dataclass

import numpy as np

from mocapfit.ground import pairwise_alignment
from mocapfit.stitch import MATCH_VELOCITY_SECONDS

from .features import FEATURE_RATE, WINDOW_SAMPLES, proportions_match
from .motion import MOTION_TAGS, playable_samples

PCA_DIMS = 8  # pose vectors are projected on this many principal axes for the tree
PCA_SAMPLES = 20000  # at most about this many pose vectors estimate the axes
TREE_EPS = 0.5  # approximate neighbours (within 1.5x the nearest): they are re-scored exactly
EXTRA_NEIGHBOURS = 4  # asked of the tree beyond query_factor * k (some fall to the filters)
CANONICAL_UP = 1  # features have Y up
OWN_TERMS_ROWS = 8192  # samples converted to float64 at a time for the windows' own terms


@dataclass
class Candidate:
    """A transition from clip ``from_clip`` at sample ``from_sample`` (the blend starts)
    into ``to_clip`` at ``to_sample``, found by the tree of ``to_tag``; cost: rms
    mismatch in body heights."""

    from_clip: int
    from_sample: int
    to_clip: int
    to_sample: int
    to_tag: str
    cost: float


def _windows(positions, velocities, starts):
    """(n, W*P, 3) positions and velocities of the windows of samples starting at
    ``starts (n,)`` (rows of ``positions``/``velocities (N, P, 3)``)."""
    W = WINDOW_SAMPLES
    rows = np.asarray(starts)[:, None] + np.arange(W)[None]
    n, P = len(rows), positions.shape[1]
    return (positions[rows].reshape(n, W * P, 3).astype(float),
            velocities[rows].reshape(n, W * P, 3).astype(float))


def window_costs(feat_a, sa, feat_b, sb):
    """The stitch's cost (``align.pairwise_alignment``, velocities weighted by
    ``MATCH_VELOCITY_SECONDS`` squared, as ``transitions.find_transition``) of A's
    windows starting at samples ``sa (Na,)`` against B's at ``sb (Nb,)``, as an rms in
    body heights: ``(Na, Nb)``."""
    return _costs(*_windows(feat_a.positions, feat_a.velocities, sa), *_windows(feat_b.positions, feat_b.velocities, sb))


def _costs(pa, va, pb, vb):
    """(Na, Nb) rms (body heights) of windows ``pa``, ``va (Na, N, 3)`` against ``pb``,
    ``vb (Nb, N, 3)`` (canonical positions and velocities)."""
    cost, _, _ = pairwise_alignment(pa, pb, CANONICAL_UP, velocities_a=va, velocities_b=vb,
                                    velocity_weight=MATCH_VELOCITY_SECONDS ** 2)
    return np.sqrt(cost)


@dataclass
class _Group:
    """The clips ``ids`` of one signature: every sample in one array (a window is rows
    ``offset[c] + s ...``), pose vectors on the principal axes."""

    ids: list
    allpos: np.ndarray  # (N, P, 3) canonical positions of every sample
    allvel: np.ndarray  # (N, P, 3) their velocities
    offset: np.ndarray  # (max id + 1,) first row of each clip
    proj_of: dict  # clip -> (windows, PCA_DIMS) projected pose vectors
    q_clip: np.ndarray  # (Q,) clip of every window (the queries)
    q_samp: np.ndarray  # (Q,) its first sample
    q_all: np.ndarray  # (Q, PCA_DIMS) its projected pose
    q_ok: np.ndarray  # (Q,) bool: an exit there leaves the blend's frames of A
    body: np.ndarray = None  # (max id + 1,) each clip's proportions class (rows of match)
    match: np.ndarray = None  # (B, B) bool: whether two classes' proportions match (proportions_match)
    own: np.ndarray = None  # (N,) per window start: its own terms of the pair cost (_own_terms)
    sums: np.ndarray = None  # (N,) complex: its ground sum
    points: int = 0  # points of a window (WINDOW_SAMPLES * P)


def _group(features, ids, blend_seconds):
    """The :class:`_Group` of clips ``ids`` (sorted) of ``features``."""
    poses = [features[c].pose for c in ids]
    # Principal axes of the signature's pose vectors: a tree in a few dimensions.
    stack = np.concatenate(poses).astype(float)
    mean = stack.mean(axis=0)
    sub = stack[:: max(1, len(stack) // PCA_SAMPLES)] - mean
    _, vecs = np.linalg.eigh(sub.T @ sub)
    axes = vecs[:, ::-1][:, :PCA_DIMS]
    offset = np.zeros(max(ids) + 1, dtype=int)
    offset[ids] = np.cumsum([0] + [features[c].samples for c in ids[:-1]])
    proj = [(p.astype(float) - mean) @ axes for p in poses]
    q_ok = np.concatenate([np.arange(len(p)) * (1.0 / FEATURE_RATE) + blend_seconds
                           <= (features[c].samples - 1) / FEATURE_RATE for c, p in zip(ids, proj)])
    # Per clip its proportions (NaN: unknown, matches anything), as a class of equal
    # proportions: the match is decided once per pair of classes.
    n = max((len(features[c].proportions) for c in ids if features[c].proportions is not None), default=0)
    classes, body = {}, np.zeros(max(ids) + 1, int)
    for c in ids:
        p = features[c].proportions
        row = np.asarray(p, float) if p is not None and len(p) == n else np.full(n, np.nan)
        body[c] = classes.setdefault(row.tobytes(), len(classes))
    rows = np.array([np.frombuffer(b) for b in classes], float).reshape(len(classes), n)
    match = proportions_match(rows[:, None], rows[None, :])
    allpos = np.concatenate([features[c].positions for c in ids])
    allvel = np.concatenate([features[c].velocities for c in ids])
    starts = np.concatenate([np.arange(features[c].samples) < len(p) for c, p in zip(ids, proj)])
    return _Group(ids, allpos, allvel, offset, dict(zip(ids, proj)),
                  np.concatenate([np.full(len(p), c) for c, p in zip(ids, proj)]),
                  np.concatenate([np.arange(len(p)) for p in proj]), np.concatenate(proj), q_ok, body, match,
                  *_own_terms(allpos, allvel, starts))


@dataclass(frozen=True)
class SearchOptions:
    """How :func:`search_transitions` searches: ``k`` kept per (clip, ``window_seconds``
    bin of exit times, target tag); entries leave ``min_piece_seconds`` of the target
    clip, exits room for the blend (``blend_seconds``); a clip into itself jumps at
    least ``self_gap_seconds``; the tree is asked ``query_factor * k`` neighbours per
    window; ``jobs`` threads search chunks of about ``chunk_windows`` query windows (the
    tree, the sorts and the re-scoring run in numpy and scipy without the GIL)."""

    k: int = 4
    window_seconds: float = 1.0
    blend_seconds: float = 0.25
    min_piece_seconds: float = 0.6
    self_gap_seconds: float = 1.0
    query_factor: int = 3
    jobs: int = 1
    chunk_windows: int = 4096


@dataclass
class Kept:
    """Kept transitions as columns, each (n,): from clip id and sample (the blend
    starts), to clip id and sample, ``tag`` (index into ``tags``, the tag whose tree
    found it), ``cost`` (rms mismatch in body heights)."""

    from_clip: np.ndarray
    from_sample: np.ndarray
    to_clip: np.ndarray
    to_sample: np.ndarray
    tag: np.ndarray
    cost: np.ndarray
    tags: list

    def __len__(self):
        return len(self.cost)

    def candidates(self):
        """The rows as :class:`Candidate` objects (small libraries, tests)."""
        return [Candidate(int(a), int(sa), int(b), int(sb), self.tags[t], float(c)) for a, sa, b, sb, t, c in
                zip(self.from_clip, self.from_sample, self.to_clip, self.to_sample, self.tag, self.cost)]


def find_transitions(features, tags, k=4, window_seconds=1.0, blend_seconds=0.25, min_piece_seconds=0.6,
                     self_gap_seconds=1.0, query_factor=3):
    """:func:`search_transitions` with these :class:`SearchOptions`, as a list of
    :class:`Candidate` (for a small library: a large one keeps the columns)."""
    opts = SearchOptions(k, window_seconds, blend_seconds, min_piece_seconds, self_gap_seconds, query_factor)
    return search_transitions(features, tags, opts).candidates()


def search_transitions(features, tags, options=SearchOptions()):
    """Candidate transitions among ``features`` ({clip id: ClipFeatures}) with
    ``tags`` ({clip id: [tag, ...]}): within each skeleton signature, per target tag
    (clips without tags form the tag ""; each motion tag's tree holds the entry windows
    whose frames carry it), every window of every clip asks a cKDTree of that tag's
    entry windows for its ``query_factor * k`` nearest pose vectors (one per target
    clip, the nearest), the candidates are scored with the stitch's cost
    (:func:`pair_costs`, as :func:`window_costs`) and the ``k`` best are kept per
    (clip, ``window_seconds`` bin of the exit time, tag); a junction found by several
    tags' trees is kept once, the first tag's (as sorted). Options: :class:`SearchOptions`.

    Memory: the signature's features, its trees, one chunk of queries per thread and
    the kept rows. Returns :class:`Kept`, rows by signature, tag, clip, exit bin, cost."""
    groups = {}
    for cid, f in features.items():
        if f.samples >= WINDOW_SAMPLES:
            groups.setdefault(f.signature, []).append(cid)
    names, parts = [], []
    for sig, ids in groups.items():
        g = _group(features, sorted(ids), options.blend_seconds)
        for tag, members in sorted(_tag_members(features, g, tags).items()):
            if tag not in names:
                names.append(tag)
            for part in _search_tag(features, g, members, options):
                parts.append((*part, np.full(len(part[0]), names.index(tag), np.int32)))
    cols = [np.concatenate([p[i] for p in parts]) if parts else np.zeros(0, int) for i in range(6)]
    a_clip, a_samp, b_clip, b_samp, cost, tag = cols
    # One junction found by the trees of several of B's tags: the first row (first tag).
    order = np.lexsort((b_samp, b_clip, a_samp, a_clip))
    first = np.ones(len(order), bool)
    if len(order):
        first[1:] = ((np.diff(a_clip[order]) != 0) | (np.diff(a_samp[order]) != 0) |
                     (np.diff(b_clip[order]) != 0) | (np.diff(b_samp[order]) != 0))
    keep = np.sort(order[first])
    return Kept(a_clip[keep], a_samp[keep], b_clip[keep], b_samp[keep], tag[keep].astype(np.int32),
                cost[keep].astype(float), names)


def _tag_members(features, g, tags):
    """{tag: {clip: (S,) bool entry samples carrying it, or None for all}} of group ``g``:
    every path tag (clips without tags: ""), and every motion tag over the entry windows
    whose frames carry it (a turning clip among many straight walks has exits into its
    turn)."""
    by_tag = {}
    for c in g.ids:
        for t in (tags.get(c) or [""]):
            by_tag.setdefault(t, {})[c] = None
    for c in g.ids:
        flags = features[c].flags
        if flags is None or len(flags) != features[c].samples:
            continue
        for t in MOTION_TAGS:
            on = playable_samples(flags, t, FEATURE_RATE)
            if on.any():
                by_tag.setdefault(f"motion:{t}", {})[c] = on
    return by_tag


def _search_tag(features, g, members, options):
    """The kept rows (a_clip, a_samp, b_clip, b_samp, cost) of one tag's tree, one tuple
    per chunk of A clips, in clip order (``options.jobs`` threads)."""
    from scipy.spatial import cKDTree  # scipy stays lazy: `mocapfit library list` needs none of it

    entries = _entries(features, g, members, options.min_piece_seconds)
    if entries is None:
        return []
    tree = cKDTree(entries[2])
    chunks = _chunks(g.q_clip, options.chunk_windows)

    def one(span):
        near = _nearest(g, tree, entries, span, options)
        a_clip, a_samp, a_bin, b_clip, b_samp = near
        cost = pair_costs(g, g.offset[a_clip] + a_samp, g.offset[b_clip] + b_samp)
        order = np.lexsort((cost, a_bin, a_clip))
        sel = order[_rank_in_runs(a_clip[order], a_bin[order]) < options.k]
        return a_clip[sel], a_samp[sel], b_clip[sel], b_samp[sel], cost[sel]

    if options.jobs > 1 and len(chunks) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(options.jobs) as ex:
            return list(ex.map(one, chunks))
    return [one(c) for c in chunks]


def _entries(features, g, members, min_piece_seconds):
    """(clip (n,), sample (n,), projected pose (n, PCA_DIMS)) of the entry windows of
    ``members`` (:func:`_tag_members`) that leave ``min_piece_seconds`` of their clip;
    None if there are none."""
    ent_clip, ent_samp, ent_vec = [], [], []
    for c, on in members.items():
        f = features[c]
        n = len(f.pose)
        room = (f.samples - 1 - np.arange(n)) / FEATURE_RATE >= min_piece_seconds
        if on is not None:
            room &= on[:n]
        idx = np.flatnonzero(room)
        ent_clip.append(np.full(len(idx), c))
        ent_samp.append(idx)
        ent_vec.append(g.proj_of[c][idx])
    ent_clip = np.concatenate(ent_clip)
    if not len(ent_clip):
        return None
    return ent_clip, np.concatenate(ent_samp), np.concatenate(ent_vec)


def _chunks(q_clip, size):
    """[(lo, hi)] spans of the query rows ``q_clip (Q,)`` (sorted by clip), about
    ``size`` rows each, cut between clips only (a clip's exit bins are ranked whole)."""
    starts = np.flatnonzero(np.r_[True, q_clip[1:] != q_clip[:-1]])
    out, lo = [], 0
    for s in starts[1:]:
        if s - lo >= size:
            out.append((lo, int(s)))
            lo = int(s)
    out.append((lo, len(q_clip)))
    return out


def _nearest(g, tree, entries, span, options):
    """The tree's candidates from the windows ``span`` ((lo, hi) query rows) of group
    ``g`` into ``entries`` (:func:`_entries`): (a_clip, a_samp, a_bin, b_clip, b_samp),
    each (n,), sorted by A clip and exit bin, at most ``query_factor * k`` per (A clip,
    bin) and the nearest one per target clip there (ties by target clip, then tree
    order)."""
    ent_clip, ent_samp, _ = entries
    lo, hi = span
    q = lo + np.flatnonzero(g.q_ok[lo:hi])  # an exit without room for the blend asks nothing
    kq = int(min(len(ent_clip), options.query_factor * options.k + EXTRA_NEIGHBOURS))
    dist, hit = tree.query(g.q_all[q], k=kq, eps=TREE_EPS)
    d, hb = dist.reshape(len(q), kq).ravel(), hit.reshape(len(q), kq).ravel()
    qa = np.repeat(q, kq)
    a_clip, a_samp = g.q_clip[qa], g.q_samp[qa]
    b_clip, b_samp = ent_clip[hb], ent_samp[hb]
    keep = (a_clip != b_clip) | (np.abs(a_samp - b_samp) >= options.self_gap_seconds * FEATURE_RATE)
    # Clips of one signature whose proportions differ beyond the tolerance are different
    # skeletons (library_features.proportions_match): never joined.
    keep &= g.match[g.body[a_clip], g.body[b_clip]]
    a_clip, a_samp, b_clip, b_samp, d = a_clip[keep], a_samp[keep], b_clip[keep], b_samp[keep], d[keep]
    a_bin = np.floor(a_samp / (options.window_seconds * FEATURE_RATE)).astype(int)
    # Rows come by (A clip, sample), so (A clip, bin) runs are contiguous: one run id
    # stands for both keys in the sorts.
    run = np.cumsum(np.r_[False, (a_clip[1:] != a_clip[:-1]) | (a_bin[1:] != a_bin[:-1])]) if len(d) else a_clip
    # The nearest per (A, bin, B), then query_factor*k per (A, bin) by distance.
    pair = run.astype(np.int64) * (int(g.offset.shape[0]) + 1) + b_clip
    order = np.lexsort((d, pair))
    first = order[np.r_[True, pair[order][1:] != pair[order][:-1]]] if len(d) else order
    order = first[np.lexsort((d[first], run[first]))]
    sel = order[_rank_in_runs(run[order]) < options.query_factor * options.k]
    return a_clip[sel], a_samp[sel], a_bin[sel], b_clip[sel], b_samp[sel]


def pair_costs(g, ga, gb):
    """(n,) the stitch's cost (rms, body heights) of each window pair: windows starting
    at rows ``ga (n,)`` and ``gb (n,)`` of group ``g``'s samples. The sums of
    ``align.pairwise_alignment`` (velocities weighted by ``MATCH_VELOCITY_SECONDS``
    squared) for one pair each: the windows' own terms come from ``g.own``, the cross
    terms are summed here one window sample at a time (float64)."""
    lam = MATCH_VELOCITY_SECONDS ** 2
    up, x, z = CANONICAL_UP, (CANONICAL_UP + 1) % 3, (CANONICAL_UP + 2) % 3
    n = len(ga)
    dot, cross = np.zeros((n, 3)), np.zeros(n)  # Σ a_c b_c per axis; Σ Im(z_a conj z_b), lam-weighted
    for t in range(WINDOW_SAMPLES):
        for arr, wt in ((g.allpos, 1.0), (g.allvel, lam)):
            a, b = arr[ga + t].astype(float), arr[gb + t].astype(float)
            d = np.einsum("npc,npc->nc", a, b)
            c = np.einsum("np,np->n", a[..., z], b[..., x]) - np.einsum("np,np->n", a[..., x], b[..., z])
            dot += wt * d
            cross += wt * c
    own, s = g.own[ga] + g.own[gb], g.sums[ga] * np.conj(g.sums[gb]) / g.points
    S = (dot[:, x] + dot[:, z] + 1j * cross) - s
    total = own - 2.0 * np.abs(S) - 2.0 * dot[:, up]
    return np.sqrt(np.maximum(total, 0.0) / g.points)


def _own_terms(pos, vel, starts_ok):
    """Per window start (rows of ``pos``/``vel (N, P, 3)``): (own (N,), sums (N,)
    complex, points): the pair cost's terms of one window alone (its squared ground
    spread, heights and velocities, lam-weighted) and its complex ground sum; rows where
    ``starts_ok (N,)`` is False are 0."""
    lam = MATCH_VELOCITY_SECONDS ** 2
    x, z = (CANONICAL_UP + 1) % 3, (CANONICAL_UP + 2) % 3
    W, N = WINDOW_SAMPLES, len(pos)
    sq, zs = np.empty(N), np.empty(N, complex)
    for lo in range(0, N, OWN_TERMS_ROWS):  # float64 a block at a time: the group stays float32
        p, v = pos[lo:lo + OWN_TERMS_ROWS].astype(float), vel[lo:lo + OWN_TERMS_ROWS].astype(float)
        sq[lo:lo + len(p)] = (p ** 2).sum(axis=(1, 2)) + lam * (v ** 2).sum(axis=(1, 2))  # per sample, every axis
        zs[lo:lo + len(p)] = p[..., x].sum(1) + 1j * p[..., z].sum(1)
    rows = np.minimum(np.arange(N)[:, None] + np.arange(W), N - 1)
    win_sq, win_s = sq[rows].sum(1), zs[rows].sum(1)
    points = W * pos.shape[1]
    own = np.where(starts_ok, win_sq - np.abs(win_s) ** 2 / points, 0.0)
    return own, np.where(starts_ok, win_s, 0.0), points


def _rank_in_runs(*keys):
    """Position of each row within its run of equal ``keys`` ((n,) arrays, rows sorted
    by them)."""
    n = len(keys[0])
    if n == 0:
        return np.zeros(0, int)
    new = np.ones(n, bool)
    new[1:] = np.any([k[1:] != k[:-1] for k in keys], axis=0)
    start = np.maximum.accumulate(np.where(new, np.arange(n), 0))
    return np.arange(n) - start
