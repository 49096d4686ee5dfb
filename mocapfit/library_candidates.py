"""Candidate transitions between library clips (docs/library.md, "Candidate transitions").

Clips of one skeleton signature are compatible. Per signature and per tag, a
``scipy.spatial.cKDTree`` over the entry windows of the clips with that tag (their pose
vectors on the signature's ``PCA_DIMS`` principal axes) finds, for every window of every
clip, its nearest entries; each candidate is then scored with the stitch's own cost
(``align.pairwise_alignment`` with velocities weighted by ``MATCH_VELOCITY_SECONDS``
squared, as ``transitions.find_transition``), as an rms in body heights, and the ``k``
best per (clip, ``window_seconds`` bin of exit times, target tag) are kept.

Samples are feature samples (``FEATURE_RATE`` per second from a clip's first frame).
"""

from dataclasses import dataclass

import numpy as np

from .align import pairwise_alignment
from .library_features import FEATURE_RATE, WINDOW_SAMPLES, proportions_match
from .library_motion import MOTION_TAGS, playable_samples
from .transitions import MATCH_VELOCITY_SECONDS

PCA_DIMS = 8  # pose vectors are projected on this many principal axes for the tree
PCA_SAMPLES = 20000  # at most about this many pose vectors estimate the axes
TREE_EPS = 0.5  # approximate neighbours (within 1.5x the nearest): they are re-scored exactly
EXTRA_NEIGHBOURS = 4  # asked of the tree beyond query_factor * k (some fall to the filters)
CANONICAL_UP = 1  # features have Y up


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
    props: np.ndarray = None  # (max id + 1, n) proportions of each clip (library_features.proportions)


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
    # Per clip its proportions (rows by clip id; NaN: unknown, matches anything).
    n = max((len(features[c].proportions) for c in ids if features[c].proportions is not None), default=0)
    props = np.full((max(ids) + 1, n), np.nan)
    for c in ids:
        p = features[c].proportions
        if p is not None and len(p) == n:
            props[c] = p
    return _Group(ids, np.concatenate([features[c].positions for c in ids]),
                  np.concatenate([features[c].velocities for c in ids]), offset, dict(zip(ids, proj)),
                  np.concatenate([np.full(len(p), c) for c, p in zip(ids, proj)]),
                  np.concatenate([np.arange(len(p)) for p in proj]), np.concatenate(proj), q_ok, props)


def find_transitions(features, tags, k=4, window_seconds=1.0, blend_seconds=0.25, min_piece_seconds=0.6,
                     self_gap_seconds=1.0, query_factor=3):
    """Candidate transitions among ``features`` ({clip id: ClipFeatures}) with
    ``tags`` ({clip id: [tag, ...]}): within each skeleton signature, per target tag
    (clips without tags form the tag ""), every window of every clip asks a cKDTree of
    that tag's entry windows for its ``query_factor * k`` nearest pose vectors (one per
    target clip, the nearest), the candidates are scored with :func:`window_costs` and
    the ``k`` best are kept per (clip, ``window_seconds`` bin of the exit time, tag).
    Entries leave ``min_piece_seconds`` of the target clip; exits leave room for the
    blend (``blend_seconds``); a clip into itself jumps at least ``self_gap_seconds``.

    Returns a list of :class:`Candidate`. Cost: O(windows log windows) per signature
    and tag, linear in the number of clips for a bounded number of tags."""
    groups = {}
    for cid, f in features.items():
        if f.samples >= WINDOW_SAMPLES:
            groups.setdefault(f.signature, []).append(cid)
    out = []
    for sig, ids in groups.items():
        g = _group(features, sorted(ids), blend_seconds)
        by_tag = {}
        for c in g.ids:
            for t in (tags.get(c) or [""]):
                by_tag.setdefault(t, {})[c] = None  # every entry window of the clip
        # Trees of the motion tags too, over the entry windows whose frames carry the tag:
        # a turning clip among many straight walks has exits into its turn.
        for c in g.ids:
            flags = features[c].flags
            if flags is None or len(flags) != features[c].samples:
                continue
            for t in MOTION_TAGS:
                on = playable_samples(flags, t, FEATURE_RATE)
                if on.any():
                    by_tag.setdefault(f"motion:{t}", {})[c] = on
        for tag, members in sorted(by_tag.items()):
            near = _nearest(features, g, members, k, window_seconds, min_piece_seconds, self_gap_seconds,
                            query_factor)
            if near is None:
                continue
            a_clip, a_samp, a_bin, b_clip, b_samp = near
            cost = _rescore(g, a_clip, a_samp, a_bin, b_clip, b_samp)
            order = np.lexsort((cost, a_bin, a_clip))
            a_clip, a_samp, a_bin, b_clip, b_samp, cost = (x[order] for x in
                                                           (a_clip, a_samp, a_bin, b_clip, b_samp, cost))
            sel = _rank_in_runs(a_clip, a_bin) < k
            out += [Candidate(int(a), int(sa), int(b), int(sb), tag, float(c)) for a, sa, b, sb, c in
                    zip(a_clip[sel], a_samp[sel], b_clip[sel], b_samp[sel], cost[sel])]
    # A junction into a clip with several tags is found by each tag's tree: keep it once
    # (the first tag's, as sorted).
    seen, unique = set(), []
    for c in out:
        key = (c.from_clip, c.from_sample, c.to_clip, c.to_sample)
        if key not in seen:
            seen.add(key)
            unique.append(c)
    return unique


def _nearest(features, g, members, k, window_seconds, min_piece_seconds, self_gap_seconds, query_factor):
    """The tree's candidates from every window of group ``g`` into the entry windows of
    clips ``members`` (one tag: {clip: (S,) bool entry samples carrying it, or None for
    all}): (a_clip, a_samp, a_bin, b_clip, b_samp), each (n,),
    sorted by A clip and exit bin, at most ``query_factor * k`` per (A clip, bin) and the
    nearest one per target clip there; None when no clip has room for an entry."""
    from scipy.spatial import cKDTree  # scipy stays lazy: `mocapfit library list` needs none of it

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
    ent_samp = np.concatenate(ent_samp)
    tree = cKDTree(np.concatenate(ent_vec))
    kq = int(min(len(ent_clip), query_factor * k + EXTRA_NEIGHBOURS))
    dist, hit = tree.query(g.q_all, k=kq, eps=TREE_EPS)
    dist, hit = dist.reshape(len(g.q_all), kq), hit.reshape(len(g.q_all), kq)
    qa = np.repeat(np.arange(len(g.q_all)), kq)
    hb = hit.ravel()
    d = dist.ravel()
    a_clip, a_samp = g.q_clip[qa], g.q_samp[qa]
    b_clip, b_samp = ent_clip[hb], ent_samp[hb]
    keep = g.q_ok[qa] & ((a_clip != b_clip) | (np.abs(a_samp - b_samp) >= self_gap_seconds * FEATURE_RATE))
    # Clips of one signature whose proportions differ beyond the tolerance are different
    # skeletons (library_features.proportions_match): never joined.
    keep &= proportions_match(g.props[a_clip], g.props[b_clip])
    a_clip, a_samp, b_clip, b_samp, d = a_clip[keep], a_samp[keep], b_clip[keep], b_samp[keep], d[keep]
    a_bin = np.floor(a_samp / (window_seconds * FEATURE_RATE)).astype(int)
    # The nearest per (A, bin, B), then query_factor*k per (A, bin) by distance.
    order = np.lexsort((d, b_clip, a_bin, a_clip))
    a_clip, a_samp, a_bin, b_clip, b_samp, d = (x[order] for x in (a_clip, a_samp, a_bin, b_clip, b_samp, d))
    first = np.ones(len(d), bool)
    first[1:] = (a_clip[1:] != a_clip[:-1]) | (a_bin[1:] != a_bin[:-1]) | (b_clip[1:] != b_clip[:-1])
    a_clip, a_samp, a_bin, b_clip, b_samp, d = (x[first] for x in (a_clip, a_samp, a_bin, b_clip, b_samp, d))
    order = np.lexsort((d, a_bin, a_clip))
    a_clip, a_samp, a_bin, b_clip, b_samp, d = (x[order] for x in (a_clip, a_samp, a_bin, b_clip, b_samp, d))
    sel = _rank_in_runs(a_clip, a_bin) < query_factor * k
    return tuple(x[sel] for x in (a_clip, a_samp, a_bin, b_clip, b_samp))


def _rescore(g, a_clip, a_samp, a_bin, b_clip, b_samp):
    """(n,) the stitch's cost (rms, body heights) of each candidate (arrays (n,) sorted by
    A clip and bin, as :func:`_nearest` returns them): one exit window of one A clip
    against all its targets in one ``pairwise_alignment`` call at a time."""
    cost = np.empty(len(a_clip))
    ga = g.offset[a_clip] + a_samp
    gb = g.offset[b_clip] + b_samp
    cuts = np.flatnonzero((np.diff(a_clip) != 0) | (np.diff(a_bin) != 0)) + 1
    for lo, hi in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(a_clip)]])):
        ua, ia = np.unique(ga[lo:hi], return_inverse=True)
        ub, ib = np.unique(gb[lo:hi], return_inverse=True)
        c = _costs(*_windows(g.allpos, g.allvel, ua), *_windows(g.allpos, g.allvel, ub))
        cost[lo:hi] = c[ia, ib]
    return cost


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
