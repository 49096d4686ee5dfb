"""Ground-plane alignment: a rotation about the vertical axis and a translation on the
floor plane that carries one motion (or point cloud) onto another.

Ground coordinates are handled as complex numbers ``a + i·b`` on the two horizontal axes
``a = (up+1) % 3``, ``b = (up+2) % 3`` (a cyclic order, so a rotation by theta about the
up axis is multiplication by ``exp(i·theta)``). The least-squares alignment of two
weighted point clouds then has a closed form (Kovar, Gleicher & Pighin, "Motion Graphs",
SIGGRAPH 2002), which vectorises over every pair of candidate windows as matrix products.
"""

from dataclasses import dataclass

import numpy as np

from mocapfit import quat


@dataclass
class GroundTransform:
    """p -> R_up(theta) · p + offset, with ``offset`` (3,) zero along the up axis."""

    theta: float
    offset: np.ndarray
    up: int

    def rotation(self):
        """The unit quaternion (4,) of R_up(theta)."""
        axis = np.zeros(3)
        axis[self.up] = 1.0
        return quat.exp(axis * self.theta)

    def apply_points(self, p):
        """Transform world points ``(..., 3)``."""
        return quat.rotate(self.rotation(), np.asarray(p, dtype=float)) + self.offset

    def apply_rotations(self, q):
        """Turn world rotations ``(..., 4)`` (x, y, z, w): ``R q``."""
        return quat.mul(self.rotation(), np.asarray(q, dtype=float))

    def apply(self, motion):
        """The motion moved rigidly on the ground: root translation ``R p + offset`` and
        root rotation ``R q`` (the root's parent is the world), all else unchanged."""
        r = self.rotation()
        t = motion.translations.copy()
        q = motion.rotations.copy()
        t[:, 0] = quat.rotate(r, t[:, 0]) + self.offset
        q[:, 0] = quat.normalize(quat.mul(r, q[:, 0]))
        return motion.replace(translations=t, rotations=q)

    def to_dict(self):
        return {"theta_degrees": float(np.degrees(self.theta)),
                "offset": [float(x) for x in self.offset], "up_axis": "XYZ"[self.up]}


def _ground(points, up):
    """Complex ground coordinates ``(..., N)`` and heights ``(..., N)`` of points (..., N, 3)."""
    a, b = (up + 1) % 3, (up + 2) % 3
    return points[..., a] + 1j * points[..., b], points[..., up]


def pairwise_alignment(windows_a, windows_b, up, weights=None, velocities_a=None,
                       velocities_b=None, velocity_weight=0.0):
    """Best ground alignment of every window of B onto every window of A, vectorised.

    windows_a: (Na, N, 3) point clouds (e.g. joint positions over a window of frames,
        flattened to N points); windows_b: (Nb, N, 3) the corresponding points of B.
    weights: (N,) point weights (default 1).
    velocities_a/_b: optional (Na, N, 3) / (Nb, N, 3) point velocities (units per
        second) compared after the rotation; ``velocity_weight`` (seconds squared)
        converts their squared difference into squared distance.
    Returns ``cost (Na, Nb)`` (weighted mean squared distance after alignment, file
    units squared, velocity term included), ``theta (Na, Nb)`` and complex ground
    ``shift (Na, Nb)`` such that B's ground point z' maps to exp(i·theta)·z' + shift.
    """
    wa = np.asarray(windows_a, dtype=float)
    wb = np.asarray(windows_b, dtype=float)
    N = wa.shape[1]
    w = np.ones(N) if weights is None else np.asarray(weights, dtype=float)
    W = w.sum()
    za, ya = _ground(wa, up)
    zb, yb = _ground(wb, up)
    sa = za @ w  # (Na,) weighted sums
    sb = zb @ w
    # S = Σ w z conj(z') − (Σ w z)(Σ w conj z')/W : the rotation's complex correlation.
    S = (za * w) @ np.conj(zb).T - np.outer(sa, np.conj(sb)) / W
    const = ((np.abs(za) ** 2) @ w - np.abs(sa) ** 2 / W)[:, None] + \
            ((np.abs(zb) ** 2) @ w - np.abs(sb) ** 2 / W)[None, :]
    # Heights are not moved by a ground transform: Σ w (y − y')².
    vert = ((ya ** 2) @ w)[:, None] + ((yb ** 2) @ w)[None, :] - 2.0 * (ya * w) @ yb.T
    if velocities_a is not None and velocity_weight > 0:
        va, vya = _ground(np.asarray(velocities_a, dtype=float), up)
        vb, vyb = _ground(np.asarray(velocities_b, dtype=float), up)
        lam = float(velocity_weight)
        S = S + lam * ((va * w) @ np.conj(vb).T)
        const = const + lam * (((np.abs(va) ** 2) @ w)[:, None] + ((np.abs(vb) ** 2) @ w)[None, :])
        vert = vert + lam * (((vya ** 2) @ w)[:, None] + ((vyb ** 2) @ w)[None, :] - 2.0 * (vya * w) @ vyb.T)
    theta = np.angle(S)
    rot = np.exp(1j * theta)
    shift = (sa[:, None] - rot * sb[None, :]) / W
    cost = np.maximum(const - 2.0 * np.abs(S) + vert, 0.0) / W
    return cost, theta, shift


def transform_from(theta, shift, up):
    """A GroundTransform from pairwise_alignment's ``theta`` and complex ``shift``:
    turning by ``theta`` radians about axis ``up`` (0-2) and moving by ``shift``
    ((real, imag) along the two ground axes after ``up`` in cyclic order, file units)."""
    offset = np.zeros(3)
    offset[(up + 1) % 3] = shift.real
    offset[(up + 2) % 3] = shift.imag
    return GroundTransform(float(theta), offset, int(up))
