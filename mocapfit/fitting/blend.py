"""Blending: the C² weight shared by the stitch (its crossfade and the warp's fade-out)
and the fitter (locality windows, the exact pass's fade), the crossfade of two stretches
of frames, and a fitted motion confined to the frames it must change."""

import numpy as np

from mocapfit import quat


def smootherstep(x):
    """6x⁵ − 15x⁴ + 10x³ of ``x`` (any shape, dimensionless) clipped to [0, 1]: 0 at 0, 1
    at 1, with zero first and second derivatives at both ends (a C² ramp). Returns an
    array of ``x``'s shape."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def crossfade(a_t, a_r, b_t, b_r, beta):
    """A's and B's frames blended: translations ``(n, J, 3)`` (file units) linearly and
    rotations ``(n, J, 4)`` by slerp, with B's weights ``beta (n,)`` in [0, 1]. Returns
    (translations, rotations)."""
    t = a_t * (1.0 - beta)[:, None, None] + b_t * beta[:, None, None]
    r = quat.slerp(a_r, b_r, np.broadcast_to(beta[:, None], a_r.shape[:2]))
    return t, r


def confine(initial, fitted, frames, ramp):
    """The fitted motion kept to the stretch the constraints need: frames from the first
    to the last constrained frame are ``fitted``'s, frames farther than ``ramp`` from
    them are ``initial``'s exactly, and in between the displacement ``fitted ⊖ initial``
    fades out with a C2 smootherstep weight (so the joins stay smooth in pose, velocity
    and acceleration). The fitter's own locality reaches three coarsest knot spans past
    the last constraint; this bounds the change by ``ramp`` frames, so that the output
    away from a transition is its source clips' frames unchanged.

    initial, fitted: Motions of the same frames; frames: the constrained frames (ints);
    ramp: frames. Returns (motion, (lo, hi)): the changed frames are ``[lo, hi)`` at most."""
    F = initial.num_frames
    if len(frames) == 0:
        return initial, (0, 0)
    c_lo, c_hi = int(np.min(frames)), int(np.max(frames))
    t = np.arange(F)
    dist = np.maximum(c_lo - t, t - c_hi).clip(min=0)
    w = smootherstep(1.0 - dist / max(ramp, 1)) if ramp > 0 else (dist == 0).astype(float)
    # The displacement is faded only on the ramps' frames (it is per frame): the others
    # are copies of one motion or the other.
    tr = initial.translations.copy()
    rot = np.array(initial.rotations, dtype=np.result_type(initial.rotations, 1.0))
    full = w >= 1.0
    tr[full], rot[full] = fitted.translations[full], fitted.rotations[full]
    fade = np.flatnonzero((w > 0.0) & ~full)
    if len(fade):
        part = initial[fade]
        out = part.oplus(fitted[fade].ominus(part) * w[fade, None, None])
        tr[fade], rot[fade] = out.translations, out.rotations
    lo, hi = max(0, c_lo - ramp), min(F, c_hi + ramp + 1)
    return initial.replace(translations=tr, rotations=rot), (lo, hi)
