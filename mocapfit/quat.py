"""Quaternion helpers, vectorised over any leading shape.

Layout: ``(..., 4)`` unit quaternions, scalar last ``(x, y, z, w)`` (scipy's).
``exp``/``log`` use full-angle rotation vectors ``(..., 3)`` in radians.
"""

import numpy as np


def _rotation():
    """scipy's ``Rotation``, imported on first use: it costs about 0.35 s, which every
    command (even ``--help``) would otherwise pay at start-up."""
    from scipy.spatial.transform import Rotation

    return Rotation


_EPS = 1e-12


def identity(shape=()):
    """Identity quaternions of the given leading shape, ``shape + (4,)``."""
    q = np.zeros(tuple(np.atleast_1d(shape)) + (4,) if shape != () else (4,))
    q[..., 3] = 1.0
    return q


def normalize(q):
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def conj(q):
    """Conjugate; the inverse of a unit quaternion."""
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


inv = conj


def mul(a, b):
    """Hamilton product ``a * b`` (apply b, then a) of quaternions ``(..., 4)``,
    broadcasting leading shapes. Written component by component into one result array
    (no stacking of temporaries: this is the IK's and FK's innermost call)."""
    a = np.asarray(a)
    b = np.asarray(b)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b, 1.0))
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def rotate(q, v):
    """Rotate vectors ``v (..., 3)`` by quaternions ``q (..., 4)``."""
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def exp(v):
    """Rotation vectors ``(..., 3)`` (radians, full angle) -> unit quaternions."""
    v = np.asarray(v, dtype=float)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a -> 1/2 - a^2/48 for small a
    small = angle < 1e-6
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([v * scale, np.cos(half)], axis=-1)


def log(q):
    """Unit quaternions ``(..., 4)`` -> rotation vectors ``(..., 3)``, angle in [0, pi]."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., 3:4] < 0, -q, q)
    u = q[..., :3]
    s = np.linalg.norm(u, axis=-1, keepdims=True)
    w = q[..., 3:4]
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-9
    # angle/s -> 2/w (w ~ 1) as s -> 0
    scale = np.where(small, 2.0 / np.where(small, w, 1.0), angle / np.where(small, 1.0, s))
    return u * scale


def align(q, ref):
    """Flip ``q`` to the hemisphere of ``ref`` (so that ``dot(q, ref) >= 0``)."""
    d = np.sum(q * ref, axis=-1, keepdims=True)
    return np.where(d < 0, -q, q)


def make_continuous(q, axis=0):
    """Flip signs along ``axis`` (frames) so consecutive quaternions share a hemisphere."""
    q = np.moveaxis(np.array(q, dtype=float), axis, 0)
    if len(q) > 1:
        d = np.sum(q[1:] * q[:-1], axis=-1) < 0
        flips = np.cumsum(d, axis=0) % 2 == 1
        q[1:][flips] *= -1.0
    return np.moveaxis(q, 0, axis)


def angle_between(a, b):
    """Rotation angle (radians) of ``a^-1 b``."""
    d = np.abs(np.sum(a * b, axis=-1))
    return 2.0 * np.arccos(np.clip(d, -1.0, 1.0))


def slerp(a, b, t):
    """Spherical interpolation from ``a`` to ``b`` at ``t`` (broadcast ``(...)``)."""
    b = align(b, a)
    t = np.asarray(t, dtype=float)[..., None]
    return normalize(mul(a, exp(t * log(mul(conj(a), b)))))


def to_matrix(q):
    """``(..., 4)`` -> ``(..., 3, 3)`` rotation matrices."""
    x, y, z, w = np.moveaxis(np.asarray(q), -1, 0)
    return np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(np.shape(q)[:-1] + (3, 3))


def from_matrix(m):
    """Rotation matrices ``(..., 3, 3)`` (orthonormal, determinant +1) -> unit
    quaternions ``(..., 4)``, their largest component positive (as scipy's).

    Shepperd's method, vectorised: each quaternion is built from the largest of its
    four squared components (read off the trace and the diagonal), which keeps the
    division well conditioned; no scipy (whose from_matrix also re-orthonormalises
    every matrix, 80 % of a USD read's rotation step, for matrices that already are)."""
    m = np.asarray(m, dtype=float)
    lead = m.shape[:-2]
    r = m.reshape(-1, 3, 3)
    m00, m11, m22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    # 4·x², 4·y², 4·z², 4·w² up to a common term: pick the largest per matrix.
    squares = np.stack([1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22], -1)
    pick = np.argmax(squares, axis=-1)
    big = np.sqrt(np.maximum(squares[np.arange(len(r)), pick], 0.0))  # 2·|largest component|
    sxy, dxy = r[:, 0, 1] + r[:, 1, 0], r[:, 1, 0] - r[:, 0, 1]
    sxz, dxz = r[:, 0, 2] + r[:, 2, 0], r[:, 0, 2] - r[:, 2, 0]
    syz, dyz = r[:, 1, 2] + r[:, 2, 1], r[:, 2, 1] - r[:, 1, 2]
    q = np.empty((len(r), 4))
    cases = (
        (big, sxy, sxz, dyz),  # x largest: x, y, z, w times 4x
        (sxy, big, syz, dxz),  # y largest
        (sxz, syz, big, dxy),  # z largest
        (dyz, dxz, dxy, big),  # w largest
    )
    for k, comps in enumerate(cases):
        rows = pick == k
        if rows.any():
            b = big[rows]
            for c, v in enumerate(comps):
                q[rows, c] = b / 2 if v is big else v[rows] / (2 * b)
    return normalize(q).reshape(lead + (4,))


# sin/cos of whole degrees, tabulated: a half-angle is split into whole degrees (table)
# and a remainder of at most half a degree (short Taylor series, error < 1e-18), which
# is several times cheaper than numpy's sin and cos and as accurate (~1e-16).
_SPAN = 1080  # whole half-angle degrees tabulated, -_SPAN .. _SPAN
_SIN_DEG = np.sin(np.arange(-_SPAN, _SPAN + 1) * (np.pi / 180.0))
_COS_DEG = np.cos(np.arange(-_SPAN, _SPAN + 1) * (np.pi / 180.0))
_CHUNK = 8192  # rotations per pass: temporaries stay in cache (and out of fresh pages)


def _half_sincos(angles_deg):
    """``sin`` and ``cos`` of half of each angle (degrees), same shape as the input."""
    h = angles_deg * 0.5
    if h.size and not (-_SPAN <= h.min() and h.max() <= _SPAN):
        h = np.remainder(h, 360.0)  # only for angles past +-2160 degrees
    n = np.rint(h)
    x = h - n
    x *= np.pi / 180.0  # |x| <= pi/360
    x2 = x * x
    sx = x2 * (1.0 / 120.0)  # sin x = x + x x2 (-1/6 + x2/120)
    sx -= 1.0 / 6.0
    sx *= x2
    sx *= x
    sx += x
    cx = x2 * (-1.0 / 720.0)  # cos x = 1 + x2 (-1/2 + x2 (1/24 - x2/720))
    cx += 1.0 / 24.0
    cx *= x2
    cx -= 0.5
    cx *= x2
    cx += 1.0
    n += _SPAN
    k = n.astype(np.intp)
    sn, cn = _SIN_DEG[k], _COS_DEG[k]
    s = sn * cx
    s += cn * sx
    cx *= cn
    sx *= sn
    cx -= sx
    return s, cx


def from_euler(angles_deg, order):
    """Intrinsic Euler angles ``(..., 3)`` in degrees, axes as in ``order`` (e.g. "ZYX",
    meaning R = Rz·Ry·Rx as BVH channels list them) -> quaternions ``(..., 4)``.

    Equals scipy's ``Rotation.from_euler(order.upper(), ..., degrees=True)`` within
    1e-15 (a test checks it) at a fraction of its cost, which matters when a BVH parse
    converts 10^5 rotations: the closed-form product of the three axis quaternions,
    with the half-angle sines and cosines from ``_half_sincos``.
    """
    a = np.asarray(angles_deg, dtype=float)
    lead = a.shape[:-1]
    if sorted(order.upper()) != ["X", "Y", "Z"]:  # proper Euler (e.g. "ZXZ"): not BVH's
        return _rotation().from_euler(order.upper(), a.reshape(-1, 3), degrees=True).as_quat().reshape(lead + (4,))
    # (rows, n, 3) without copying a strided input (e.g. BVH channel columns); chunks of rows.
    rows = a.reshape((-1,) + a.shape[-2:]) if a.ndim >= 3 else a.reshape(-1, 1, 3)
    out = np.empty(rows.shape[:2] + (4,))
    i, j, k = ("XYZ".index(axis) for axis in order.upper())
    sigma = 1.0 if (j - i) % 3 == 1 else -1.0  # e_i x e_j = sigma e_k
    step = max(1, _CHUNK // max(rows.shape[1], 1))
    for r0 in range(0, len(rows), step):
        # Axis-major and contiguous: every step below runs on flat arrays in cache.
        s, c = _half_sincos(np.ascontiguousarray(np.moveaxis(rows[r0:r0 + step], -1, 0)).reshape(3, -1))
        s1, s2, s3 = s
        c1, c2, c3 = c
        # q_i q_j = w0 + xa e_i + xb e_j + xc e_k, then times q_k = c3 + s3 e_k
        w0, xa, xb, xc = c1 * c2, s1 * c2, c1 * s2, s1 * s2
        if sigma < 0:
            xc *= -1.0
        o = out[r0:r0 + step].reshape(-1, 4)
        o[:, i] = c3 * xa + sigma * s3 * xb
        o[:, j] = c3 * xb - sigma * s3 * xa
        o[:, k] = c3 * xc + w0 * s3
        o[:, 3] = w0 * c3 - xc * s3
    return out.reshape(lead + (4,))


def _other_branch(e):
    """The second Tait-Bryan triple of the same rotation: (a+180, 180-b, c+180)."""
    o = e + np.array([180.0, 0.0, 180.0])
    o[..., 1] = 180.0 - e[..., 1]
    return o


def _nearest(canon, ref):
    """Of the triples equivalent to ``canon`` (two branches, each angle modulo 360),
    the one nearest ``ref`` (same shape)."""
    c0 = canon + 360.0 * np.round((ref - canon) / 360.0)
    other = _other_branch(canon)
    c1 = other + 360.0 * np.round((ref - other) / 360.0)
    d0 = np.abs(c0 - ref).sum(axis=-1, keepdims=True)
    d1 = np.abs(c1 - ref).sum(axis=-1, keepdims=True)
    return np.where(d1 < d0 - 1e-9, c1, c0)


def _continuous(canon):
    """Euler triples ``(F, ..., 3)`` made continuous over axis 0: the branch toggles
    where the other branch is nearer the previous frame, then angles are unwrapped."""
    if len(canon) < 2:
        return canon.copy()
    other = _other_branch(canon)

    def wrapdist(a, b):
        d = (a - b + 180.0) % 360.0 - 180.0
        return np.abs(d).sum(axis=-1)

    keep = wrapdist(canon[1:], canon[:-1])
    toggle = wrapdist(canon[1:], other[:-1]) < keep - 1e-9
    # The branch of frame f, relative to canonical, is the parity of the toggles so far.
    branch = np.concatenate([np.zeros_like(toggle[:1]), np.cumsum(toggle, axis=0) % 2 == 1])
    chosen = np.where(branch[..., None], other, canon)
    steps = np.round(np.diff(chosen, axis=0) / 360.0)
    chosen[1:] -= 360.0 * np.cumsum(steps, axis=0)
    return chosen


def _canonical_euler(q, order):
    """Unit quaternions ``(N, 4)`` -> intrinsic Euler angles ``(N, 3)`` in degrees for the
    axis order ``order`` (e.g. "ZYX": R = Rz·Ry·Rx), the triple scipy's ``as_euler``
    returns (first and last angle in (-180, 180], middle in [-90, 90]).

    For the six Tait-Bryan orders (every BVH order) this is closed form from the
    rotation matrix, without scipy (whose import costs more than writing a clip): with
    i, j, k the axes and s = +1 for a cyclic order, -1 otherwise, the middle angle is
    atan2(s·R_ik, hypot(R_ii, R_ij)) (accurate near ±90°, unlike asin), the first
    atan2(-s·R_jk, R_kk) and the last atan2(-s·R_ij, R_ii): within 1e-11 degrees of scipy's.
    Rows within 0.006° of gimbal lock (cos of the middle angle < 1e-4: the first and
    last angles lose digits there, and their split is a convention) and proper Euler
    orders ("ZXZ") are left to scipy."""
    if sorted(order) != ["X", "Y", "Z"]:
        return _scipy_euler(q, order)
    i, j, k = ("XYZ".index(axis) for axis in order)
    s = 1.0 if (j - i) % 3 == 1 else -1.0
    m = to_matrix(q)
    cos_mid = np.hypot(m[:, i, i], m[:, i, j])
    out = np.degrees(np.stack([np.arctan2(-s * m[:, j, k], m[:, k, k]),
                               np.arctan2(s * m[:, i, k], cos_mid),
                               np.arctan2(-s * m[:, i, j], m[:, i, i])], axis=-1))
    locked = cos_mid < 1e-4
    if locked.any():
        out[locked] = _scipy_euler(q[locked], order)
    return out


def _scipy_euler(q, order):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal-lock warning: the triple is still valid
        return _rotation().from_quat(q).as_euler(order, degrees=True)


def to_euler(q, order, hint_deg=None):
    """Quaternions ``(F, ..., 4)`` -> intrinsic Euler angles ``(F, ..., 3)`` in degrees.

    Rows (axis 0, frames) are chosen continuous over frames: no +-180 flips, angles
    unwrapped past +-180 where the motion goes there; the first row is scipy's
    canonical triple. Where ``hint_deg`` (same shape, NaN = no hint) is given, the
    triple nearest the hint is taken instead, and rows without one continue from the
    row before them. This is how a BVH read keeps its source's exact channel values.
    """
    q = np.asarray(q, dtype=float)
    lead = q.shape[:-1]
    canon = _canonical_euler(q.reshape(-1, 4), order.upper()).reshape(lead + (3,))
    if canon.ndim == 1:
        return canon if hint_deg is None else _nearest(canon, np.asarray(hint_deg, float))
    cont = _continuous(canon)
    if hint_deg is None:
        return cont
    hint = np.asarray(hint_deg, dtype=float)
    have = ~np.isnan(hint).any(axis=-1)
    out = np.where(have[..., None], _nearest(canon, np.where(have[..., None], hint, canon)), cont)
    # Re-anchor each run of unhinted frames (per trailing index) on the frame before it.
    flat_have = have.reshape(len(have), -1)
    flat_out = out.reshape(len(out), -1, 3)
    for col in np.flatnonzero(~flat_have.all(axis=0)):
        h = flat_have[:, col]
        starts = np.flatnonzero(~h & np.concatenate([[True], h[:-1]]))
        for s in starts:
            if s == 0:
                continue
            e = s + np.argmax(h[s:]) if h[s:].any() else len(h)
            run = flat_out[s:e, col]
            first = _nearest(run[0], flat_out[s - 1, col])
            if np.abs((first - run[0] + 180.0) % 360.0 - 180.0).max() > 1e-6:
                run = _other_branch(run)
            run = run + 360.0 * np.round((first - run[0]) / 360.0)
            flat_out[s:e, col] = run
    return flat_out.reshape(out.shape)
