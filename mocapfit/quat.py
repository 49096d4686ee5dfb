"""Quaternion helpers, vectorised over any leading shape.

Layout: ``(..., 4)`` unit quaternions, scalar last ``(x, y, z, w)`` (scipy's).
``exp``/``log`` use full-angle rotation vectors ``(..., 3)`` in radians.
Euler angles (BVH channels) are format code: ``mocapfit.formats.channels``.
"""

import numpy as np


def norm(v, keepdims=False):
    """Euclidean lengths of ``v (..., n)`` over the last axis, ``(...)`` (or ``(..., 1)``
    with keepdims): ``np.linalg.norm(v, axis=-1)``'s arithmetic, bit for bit, without its
    per-call overhead (the IK calls it thousands of times on arrays of a few frames)."""
    v = np.asarray(v)
    if v.shape[-1] in (3, 4) and v.size >= NORM_SUM_SIZE:
        # The same sums in the same order (numpy adds fewer than 8 terms left to right),
        # component by component: a reduce over an axis of 3 or 4 runs about 10 ns per
        # element, this a few times faster on a clip's arrays.
        out = np.sqrt(dot(v, v))
        return out[..., None] if keepdims else out
    return np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=keepdims))


# Arrays of at least this many elements take norm's component sums (below it, its
# extra calls cost more than the reduce).
NORM_SUM_SIZE = 512


def cross(a, b):
    """Cross products ``a x b`` of vectors ``(..., 3)``, broadcasting leading shapes:
    ``np.cross``'s products and differences, bit for bit, without its per-call overhead."""
    a, b = np.asarray(a), np.asarray(b)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def identity(shape=()):
    """Identity quaternions of the given leading shape, ``shape + (4,)``."""
    q = np.zeros(tuple(np.atleast_1d(shape)) + (4,) if shape != () else (4,))
    q[..., 3] = 1.0
    return q


def normalize(q):
    """``q (..., 4)`` scaled to unit length (x, y, z, w)."""
    return q / norm(q, keepdims=True)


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
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def exp(v):
    """Rotation vectors ``(..., 3)`` (radians, full angle) -> unit quaternions."""
    v = np.asarray(v, dtype=float)
    angle = norm(v, keepdims=True)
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
    s = norm(u, keepdims=True)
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


def dot(a, b):
    """Dot products over the last axis of ``a`` and ``b`` (..., n), in their dtype: the
    terms summed left to right, component by component (``np.sum``'s sums for n < 8, the
    same bits, with no temporary of the arrays' size)."""
    s = a[..., 0] * b[..., 0]
    for k in range(1, a.shape[-1]):
        s += a[..., k] * b[..., k]
    return s


def continuity_signs(q, axis=0):
    """1.0 or -1.0 for each quaternion of ``q (..., 4)`` (the shape without the last
    axis): the sign it takes so that consecutive ones along ``axis`` (frames) share a
    hemisphere, the first keeping its own. ``make_continuous`` multiplies by them; a
    product by -1 or 1 is exact, so it may as well follow a cast to float32."""
    q = np.asarray(q, dtype=float)
    axis = axis % q.ndim
    q = np.moveaxis(q, axis, 0)
    signs = np.ones(q.shape[:-1])
    if len(q) > 1:
        # The dot products as np.sum makes them (left to right), component by component:
        # no temporary of the whole array's size, and the same signs.
        signs[1:][np.cumsum(dot(q[1:], q[:-1]) < 0, axis=0) % 2 == 1] = -1.0
    return np.moveaxis(signs, 0, axis)


def make_continuous(q, axis=0):
    """Flip signs along ``axis`` (frames) so consecutive quaternions share a hemisphere."""
    q = np.asarray(q, dtype=float)
    return q * continuity_signs(q, axis)[..., None]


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
