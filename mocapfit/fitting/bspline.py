"""Uniform cubic B-splines over a frame range and the BA fit (docs/algorithm.md §2–§3).

A curve over frames ``0 .. num_frames-1`` with knot spacing ``h`` (frames per knot,
any positive number, need not be an integer) has ``m = ceil((num_frames-1)/h)``
intervals and ``m + 3`` control points ``b_-1 .. b_m+1``, stored as array rows
``0 .. m+2``. At frame t, with ``i = floor(t/h) - 1`` and ``s = t/h - floor(t/h)``::

    w(t) = B0(s) b_i + B1(s) b_{i+1} + B2(s) b_{i+2} + B3(s) b_{i+3}

Control points and values may carry any trailing shape (e.g. ``(J+1, 3)`` for a whole
displacement), so one call handles every joint's 3-vector at once.

Public primitives:

* ``evaluate(control, spacing, num_frames)`` -> ``(F, ...)`` values at every frame;
* ``fit_ba(sample_frames, sample_values, spacing, num_frames)`` -> control points by the
  paper's BA rule (local, linear, exact for one isolated sample);
* ``fit_lsq(...)`` -> control points by (damped) global least squares;
* ``fit_multilevel(...)`` -> coarse-to-fine BA of the residual (Lee, Wolberg & Shin).
"""

import math

import numpy as np


def num_control(spacing, num_frames):
    """Control point count ``m + 3`` of a curve over ``num_frames`` frames."""
    if not spacing > 0:
        raise ValueError(f"knot spacing must be positive, got {spacing}")
    m = max(1, math.ceil((max(num_frames, 1) - 1) / spacing - 1e-9))
    return m + 3


def basis(s):
    """The four cubic B-spline weights ``(..., 4)`` at local parameters ``s`` in [0, 1]."""
    s = np.asarray(s, dtype=float)
    s2 = s * s
    s3 = s2 * s
    return np.stack([(1 - s) ** 3, 3 * s3 - 6 * s2 + 4, -3 * s3 + 3 * s2 + 3 * s + 1, s3], axis=-1) / 6.0


def locate(frames, spacing, num_frames):
    """Row of the first control point (``i + 1`` in the §2 indexing, shape like
    ``frames``) and the basis weights ``(..., 4)`` for each (possibly fractional) frame."""
    t = np.asarray(frames, dtype=float) / spacing
    m = num_control(spacing, num_frames) - 3
    cell = np.clip(np.floor(t), 0, m - 1)  # the last frame (t = m) uses cell m-1 at s = 1
    return cell.astype(int), basis(t - cell)


def basis_matrix(frames, spacing, num_frames):
    """Sparse ``(len(frames), n_control)`` matrix A with ``A @ control = values``."""
    import scipy.sparse as sp  # only the least-squares fit and tests need a matrix

    frames = np.asarray(frames, dtype=float).reshape(-1)
    first, w = locate(frames, spacing, num_frames)
    rows = np.repeat(np.arange(len(frames)), 4)
    cols = (first[:, None] + np.arange(4)).reshape(-1)
    return sp.csr_matrix((w.reshape(-1), (rows, cols)), shape=(len(frames), num_control(spacing, num_frames)))


def evaluate(control, spacing, num_frames, frames=None):
    """Curve values at ``frames`` (default every frame ``0 .. num_frames-1``).

    control: ``(n_control, ...)``; returns ``(len(frames), ...)``."""
    control = np.asarray(control, dtype=float)
    if frames is None:
        frames = np.arange(num_frames)
    first, w = locate(frames, spacing, num_frames)
    out = w[..., 0, None] * control[first].reshape(first.shape + (-1,))
    for k in range(1, 4):
        out = out + w[..., k, None] * control[first + k].reshape(first.shape + (-1,))
    return out.reshape(np.shape(first) + control.shape[1:])


def fit_ba(sample_frames, sample_values, spacing, num_frames, weights=None):
    """Control points ``(n_control, ...)`` fitted to scattered samples by BA (§3).

    sample_frames: (S,) frames (repeats allowed); sample_values: (S, ...) values;
    weights: optional sample confidences, (S,) or broadcastable to ``sample_values``
    (e.g. (S, J+1, 1): per sample and joint slot; 0 = this sample says nothing about
    that channel). Each sample proposes ``phi_ck = w_ck x_c / sum_a w_ca^2`` for its four
    control points and each control point takes the confidence-weighted mean
    ``b_j = sum_c conf_c w_cj^2 phi_cj / sum_c conf_c w_cj^2`` (0 where no sample
    touches it). Vectorised: two sparse products over all samples and channels."""
    sample_frames = np.asarray(sample_frames, dtype=float).reshape(-1)
    values = np.asarray(sample_values, dtype=float)
    S = len(sample_frames)
    n = num_control(spacing, num_frames)
    trail = values.shape[1:]
    if S == 0:
        return np.zeros((n,) + trail)
    X = values.reshape(S, -1)
    first, w = locate(sample_frames, spacing, num_frames)
    norm2 = np.sum(w * w, axis=1)
    # Only the control rows the samples touch (lo .. lo+r-1) are computed: the rest stay
    # zero, so the cost follows the samples, not the clip.
    cols = (first[:, None] + np.arange(4)).reshape(-1)
    lo = int(cols.min())
    r = int(cols.max()) - lo + 1
    cols = cols - lo
    # Sums over the samples of each control row, in sample order (``_row_sums``: no
    # sparse matrix, so the fit needs no scipy import).
    phi = (w * w * w / norm2[:, None]).reshape(-1, 1)  # (4S, 1), sample-major
    w2 = (w * w).reshape(-1, 1)
    if weights is None:
        Y, conf = X, None
    else:
        conf = np.asarray(weights, dtype=float)
        conf = conf.reshape(conf.shape + (1,) * (values.ndim - conf.ndim))
        conf = np.broadcast_to(conf, values.shape).reshape(S, -1)
        Y = conf * X
    num = _row_sums(cols, phi * np.repeat(Y, 4, axis=0), r)
    den = _row_sums(cols, w2 if conf is None else w2 * np.repeat(conf, 4, axis=0), r)
    good = den > 0
    control = np.zeros((n, X.shape[1]))
    control[lo:lo + r] = np.where(good, num / np.where(good, den, 1.0), 0.0)
    return control.reshape((n,) + trail)


def _row_sums(rows, values, num_rows):
    """(num_rows, D) per row the sum of the rows of ``values (N, D)`` whose index in
    ``rows (N,)`` it is, added in their order: ``np.add.at``'s sums bit for bit (one
    ``np.bincount`` over the flattened cells, which is many times faster)."""
    D = values.shape[1]
    cells = (np.asarray(rows)[:, None] * D + np.arange(D)).reshape(-1)
    return np.bincount(cells, weights=np.ascontiguousarray(values).reshape(-1), minlength=num_rows * D).reshape(num_rows, D)


def fit_lsq(sample_frames, sample_values, spacing, num_frames, damping=1e-9, weights=None):
    """Control points minimising ``sum_c conf_c |w(t_c) - x_c|^2 + damping |b|^2``
    (global least squares; the damping keeps untouched control points at 0)."""
    sample_frames = np.asarray(sample_frames, dtype=float).reshape(-1)
    values = np.asarray(sample_values, dtype=float)
    S = len(sample_frames)
    n = num_control(spacing, num_frames)
    if S == 0:
        return np.zeros((n,) + values.shape[1:])
    import scipy.sparse as sp  # the optional "lsq" method only: the BA fit needs no scipy
    import scipy.sparse.linalg as spla

    A = basis_matrix(sample_frames, spacing, num_frames)
    conf = np.ones(S) if weights is None else np.asarray(weights, dtype=float).reshape(S)
    AtW = A.T.multiply(conf[None, :]).tocsr()
    M = (AtW @ A + damping * sp.identity(n)).tocsc()
    rhs = AtW @ values.reshape(S, -1)
    return spla.splu(M).solve(rhs).reshape((n,) + values.shape[1:])


def fit_multilevel(sample_frames, sample_values, coarsest_spacing, num_frames, levels):
    """Coarse-to-fine BA: level k (spacing ``coarsest / 2^k``) fits the residual left by
    the levels before it. Returns a list of ``(spacing, control)`` whose evaluations sum
    to the approximation (for vector data, where levels simply add)."""
    frames = np.asarray(sample_frames, dtype=float)
    resid = np.array(sample_values, dtype=float)
    out = []
    for k in range(levels):
        h = coarsest_spacing / 2 ** k
        c = fit_ba(frames, resid, h, num_frames)
        resid = resid - evaluate(c, h, num_frames, frames)
        out.append((h, c))
    return out


def support_frames(control_rows, spacing, num_frames):
    """(n,) sorted frames whose value depends on any of the given control rows (nonzero
    control points): the frames a sparse warp can change, found from the rows' knot
    cells alone (cost follows the
    rows, not the clip)."""
    rows = np.unique(np.asarray(control_rows, dtype=int).reshape(-1))
    if len(rows) == 0:
        return np.zeros(0, dtype=int)
    m = num_control(spacing, num_frames) - 3
    # Row r is weighted in cells r-3 .. r; cell c holds frames t with clip(floor(t/h), 0, m-1) == c.
    cells = np.unique(np.clip((rows[:, None] - np.arange(4)).reshape(-1), 0, m - 1))
    cells = cells[(cells >= rows.min() - 3) & (cells <= rows.max())]
    lo = np.where(cells == 0, 0, np.ceil(cells * spacing - 1e-9 * spacing)).astype(int)
    hi = np.where(cells == m - 1, num_frames - 1, np.ceil((cells + 1) * spacing - 1e-9 * spacing) - 1).astype(int)
    lo, hi = np.maximum(lo, 0), np.minimum(hi, num_frames - 1)
    keep = hi >= lo
    lo, hi = lo[keep], hi[keep]
    if len(lo) == 0:
        return np.zeros(0, dtype=int)
    counts = hi - lo + 1
    frames = np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
    frames = np.unique(frames)
    # The cell boundaries above use floor(t/h); confirm them on the candidates' neighbours.
    first, _ = locate(frames, spacing, num_frames)
    touched = np.zeros(m + 3, dtype=bool)
    touched[rows] = True
    return frames[touched[first] | touched[first + 1] | touched[first + 2] | touched[first + 3]]
