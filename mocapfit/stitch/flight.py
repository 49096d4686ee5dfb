"""Flight across a junction: where no foot touches the floor, the body is ballistic.

A blend of two flights (A's jump and B's) mixes two parabolas with the window's C² weight,
which is no parabola: the body would float or sink against gravity. ``ballistic`` puts
the root's height back on one parabola over each flight of the output that a transition
window touches: the parabola with the sources' own curvature (their gravity, in file
units per frame², measured on their flights) through the flight's first and last frames.
Only what the blend added is taken out (the sources' own deviation from their fitted
parabolas, capture noise, stays), so a clip joined to itself in mid-air is unchanged.

Frames are output frames, 0-based, ends exclusive; heights in file units.
"""

import numpy as np

from mocapfit.ground import runs

# A flight shorter than this many frames is not fitted (a parabola needs a few samples).
MIN_FLIGHT_FRAMES = 5


def _parabola(t, y):
    """(a, b, c) of the least-squares parabola ``a t² + b t + c`` through ``y (T,)`` at
    frames ``t (T,)``."""
    return np.polyfit(np.asarray(t, dtype=float), y, 2)


def _flights(mask):
    """(starts, ends) of the runs of frames without any plant in ``mask (F, K)`` at least
    ``MIN_FLIGHT_FRAMES`` long."""
    s, e = runs(~mask.any(axis=1))
    keep = e - s >= MIN_FLIGHT_FRAMES
    return s[keep], e[keep]


def ballistic(motion, out_mask, junctions, sides, up, constrained=()):
    """``motion`` with its root's height on one parabola over every flight that touches a
    junction's window, and the [lo, hi) output frames it changed (``(0, 0)`` for none).

    out_mask (F, K) bool: the output plant mask; junctions: the stitch's ``Junction``
    records; sides: per junction its (A, B) segments (``aligned``, ``mask``); up:
    vertical axis index; constrained: output frames that carry a constraint (a foot let
    go of a hold is eased out over a few free frames): a flight holding one is left as
    it is, so every constraint the fit met stays met. For an output flight [s, e) (no
    foot planted) overlapping a
    window: Y(t) = (1−β) pA(t) + β pB(t) blends the parabolas fitted to A's and B's own
    flights at their frames of output frame t (β: B's weight, 0 before the window, 1
    after); P is the parabola of the two sources' mean curvature through Y(s) and
    Y(e−1); the root height moves by P − Y, zero at both ends of the flight."""
    F = motion.num_frames
    flying = ~out_mask.any(axis=1)
    starts, ends = runs(flying)
    busy = np.zeros(F, dtype=bool)
    busy[np.asarray(list(constrained), dtype=int)] = True
    t_root = motion.translations
    changed = []
    # Each segment's own flights, found once (a middle clip is B of one junction and A of
    # the next; a junction may touch several output flights): id(segment) -> (starts, ends).
    own = {}

    def flights_of(seg):
        if id(seg) not in own:
            own[id(seg)] = _flights(seg.mask)
        return own[id(seg)]

    for jn, (A, B) in zip(junctions, sides):
        ws, we = jn.window
        for s, e in zip(starts, ends):
            if e - s < MIN_FLIGHT_FRAMES or e < ws or s > we or busy[s:e].any():
                continue
            t = np.arange(s, e)
            fa, fb = jn.a + t - ws, jn.b + t - ws
            run_a, run_b = _run_at(flights_of(A), fa), _run_at(flights_of(B), fb)
            if run_a is None or run_b is None:
                continue
            fit_a, fit_b = _fits(A, B, run_a, run_b, jn.a - jn.b, up)
            beta = np.concatenate([[0.0], jn.beta, [1.0]]) if jn.frames else np.array([0.0, 1.0])
            bt = beta[np.clip(t - ws + 1, 0, len(beta) - 1)]
            Y = (1.0 - bt) * np.polyval(fit_a, fa) + bt * np.polyval(fit_b, fb)
            curv = 0.5 * (fit_a[0] + fit_b[0])
            u = (t - s).astype(float)
            T = float(e - 1 - s)
            P = Y[0] + (Y[-1] - Y[0]) * u / T + curv * u * (u - T)
            if not changed:
                t_root = t_root.copy()
            t_root[s:e, 0, up] += P - Y
            changed.append((int(s), int(e)))
    if not changed:
        return motion, (0, 0)
    lo, hi = min(s for s, _ in changed), max(e for _, e in changed)
    return motion.replace(translations=t_root), (lo, min(hi, F))


def _run_at(flights, frames):
    """The segment's own flight (start, end) that holds one of ``frames`` (its frames of
    a flight of the output), or None; flights: the segment's ``_flights`` (starts, ends),
    each (N,) frames."""
    s, e = flights
    inside = (s[:, None] <= frames[None]) & (frames[None] < e[:, None])  # (flights, frames)
    hit = np.flatnonzero(inside.any(axis=1))
    return (int(s[hit[0]]), int(e[hit[0]])) if len(hit) else None


def _fits(A, B, run_a, run_b, shift, up):
    """The parabolas (a, b, c) of A's and B's root heights over their flights
    ``run_a``/``run_b`` (their own frames), each in its own frame numbering. Where the
    two flights share enough output frames (A's frame f is B's f - ``shift``) both are
    fitted on those frames alone, so that two copies of one flight (a clip joined to
    itself) get the same parabola and nothing changes."""
    lo, hi = max(run_a[0], run_b[0] + shift), min(run_a[1], run_b[1] + shift)
    if hi - lo >= MIN_FLIGHT_FRAMES:
        ta, tb = (lo, hi), (lo - shift, hi - shift)
    else:
        ta, tb = run_a, run_b
    return (_parabola(np.arange(*ta), A.aligned.translations[ta[0]:ta[1], 0, up]),
            _parabola(np.arange(*tb), B.aligned.translations[tb[0]:tb[1], 0, up]))
