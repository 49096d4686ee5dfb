"""The transitions a game or animation developer would use instead of the warp, on the
stitch's own cut and alignment: the aligned crossfade (``blend.crossfade``),
inertialization (Bollo 2016, "Inertialization: High-Performance Animation Transitions in
Gears of War", GDC) and dead blending (Holden 2023, "Dead Blending").

Every method fills the same blend window as the crossfade: output frames ``p = 0 .. n-1``
of a junction show A's frame ``i + p`` and the aligned B's frame ``j + p``; the frame
before the window is A's ``i - 1`` and the frame after it B's ``j + n``. On that timeline
the window's frame ``p`` is at time ``t = (p + 1) dt`` after A's last shown frame, and the
window ends at ``T = (n + 1) dt``, where every method is B exactly.

Poses are differenced in the project's displacement convention (``Motion.ominus``):
slot 0 the root translation (file units), slot ``1 + j`` joint j's local rotation as a
full-angle rotation vector applied on the right, ``q_j · exp(v_j)``.
"""

import numpy as np

from mocapfit.fitting import crossfade

from .options import BLEND_METHODS

# The blend methods besides the warp, as ``stitch(method=)`` names them.
METHODS = BLEND_METHODS
# Dead blending's default extrapolation half-life, as a fraction of the blend time T:
# A's velocities halve by mid-window and are down to a quarter at its end, so by then A's
# extrapolated pose has moved 0.54 T · v (undamped: T · v, overshooting a swinging
# limb; a short half-life freezes A, and the blend drags it).
DEAD_BLEND_HALF_LIFE_FRACTION = 0.5
# Dead blending's cap on the extrapolated joint rotation speed (radians per second):
# Unreal's dead blending node's default (360 degrees/s). A joint that flips in the last
# source frames (a toe's 20 degrees in one frame at 120 fps) would spin around otherwise.
DEAD_BLEND_MAX_ANGULAR_SPEED = 2.0 * np.pi
# An offset (file units or radians) below this is no offset: its direction is noise.
ZERO_OFFSET = 1e-12


def frames_at(motion, frames):
    """(translations (n, J, 3), rotations (n, J, 4)) of ``motion`` at the integer
    ``frames (n,)``; frames before the first or after the last are extrapolated at the
    clip's end velocity (root translation linearly, each local rotation at constant
    angular velocity in the displacement convention), so a blend may look two frames
    back from a clip's first frame."""
    frames = np.asarray(frames, dtype=int)
    F = motion.num_frames
    edge = np.clip(frames, 0, F - 1)
    t, r = motion.translations[edge].copy(), motion.rotations[edge].copy()
    for out, base, nxt in ((frames < 0, 0, 1), (frames > F - 1, F - 1, F - 2)):
        if out.any():
            step = motion[nxt].ominus(motion[base])[0]  # (J+1, 3) per frame away from base
            k = np.abs(frames[out] - base).astype(float)
            ext = motion[[base] * len(k)].oplus(-k[:, None, None] * step[None])
            t[out], r[out] = ext.translations, ext.rotations
    return t, r


def _pose(motion, t, r):
    return motion.replace(translations=t, rotations=r, euler_hint=None)


def quintic_decay(x0, v0, T, t):
    """Bollo's inertialization curve of one offset per slot.

    x0, v0 (..., 3): the offset (a translation, file units, or a rotation vector,
    radians) and its velocity (per second) at t = 0; T: blend time (s); t (n,): times (s).
    Per slot, as Bollo does, the offset is a magnitude x0 = |x0| along its direction:
    v0 is the velocity's component along that direction (the perpendicular part is
    dropped), clamped to <= 0 (a velocity moving away from zero is dropped), and the time
    is shortened to t1 = min(T, -5 x0 / v0) so that the curve never overshoots zero. The
    quintic with x(0) = x0, x'(0) = v0, x''(0) = a0 = (-8 v0 t1 - 20 x0) / t1² and zero
    value, velocity and acceleration (and jerk) at t1 is
    x(u) = (1 - u)⁴ (x0 + (4 x0 + v0 t1) u), u = t / t1, and 0 after t1.
    Returns (n, ..., 3): the offsets at ``t``."""
    x0 = np.asarray(x0, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    mag = np.linalg.norm(x0, axis=-1)  # (...)
    live = mag > ZERO_OFFSET
    direction = np.where(live[..., None], x0 / np.where(live, mag, 1.0)[..., None], 0.0)
    speed = np.minimum(np.sum(v0 * direction, axis=-1), 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = np.where(speed < 0.0, np.minimum(T, -5.0 * mag / speed), T)
    t1 = np.where(live & (t1 > 0.0), t1, T)
    u = np.clip(np.asarray(t, dtype=float).reshape((-1,) + (1,) * mag.ndim) / t1, 0.0, 1.0)
    scalar = (1.0 - u) ** 4 * (mag + (4.0 * mag + speed * t1) * u)
    return np.where(live[..., None], scalar[..., None] * direction, 0.0)


def inertialize(a, i, b, j, beta, frame_time):
    """The window's frames by inertialization: B's frames ``j .. j+n-1`` displaced by
    A's offset from B, decaying to zero over T = (n + 1) dt (``quintic_decay``).

    a, b: the aligned clips (Motions); i, j: their first window frames; beta (n,): the
    window's crossfade weights (only their count is used: inertialization has no
    weights); frame_time: seconds. The offset at t = 0 is A[i-1] ⊖ B[j-1] and its
    velocity the backward difference of A[i-k] ⊖ B[j-k] over k = 2, 1 (A's velocity
    minus B's, per slot). Returns (translations (n, J, 3), rotations (n, J, 4))."""
    n = len(beta)
    dt = float(frame_time)
    at, ar = frames_at(a, [i - 2, i - 1])
    bt, br = frames_at(b, [j - 2, j - 1])
    d = _pose(a, at, ar).ominus(_pose(b, bt, br))  # (2, J+1, 3)
    x = quintic_decay(d[1], (d[1] - d[0]) / dt, (n + 1) * dt, (np.arange(n) + 1.0) * dt)
    out = b[j:j + n].oplus(x)
    return out.translations, out.rotations


def dead_blend(a, i, b, j, beta, frame_time, half_life=None, max_angular_speed=DEAD_BLEND_MAX_ANGULAR_SPEED):
    """The window's frames by dead blending: A extrapolated past its last shown frame
    with its last velocity decaying exponentially, crossfaded into B with the window's
    C² smootherstep weights ``beta (n,)`` (``blend.crossfade``).

    a, b, i, j, frame_time: as for ``inertialize``; half_life: seconds in which A's
    velocity halves (default ``DEAD_BLEND_HALF_LIFE_FRACTION`` of the blend time
    T = (n + 1) dt; ``inf``: no decay); max_angular_speed: radians per second, each
    joint's extrapolated rotation speed is scaled down to it (``inf``: no cap). A's pose
    at time t is A[i-1] ⊕ v · h/ln2 · (1 − 2^(−t/h)), v = (A[i-1] ⊖ A[i-2]) / dt per slot
    (the root's translation and each joint's local rotation). Returns (translations
    (n, J, 3), rotations (n, J, 4))."""
    n = len(beta)
    dt = float(frame_time)
    h = DEAD_BLEND_HALF_LIFE_FRACTION * (n + 1) * dt if half_life is None else float(half_life)
    at, ar = frames_at(a, [i - 2, i - 1])
    last = _pose(a, at, ar)
    v = last[1].ominus(last[0])[0] / dt  # (J+1, 3) per second
    speed = np.linalg.norm(v[1:], axis=-1)
    v[1:] *= (max_angular_speed / np.maximum(speed, max_angular_speed))[:, None]
    t = (np.arange(n) + 1.0) * dt
    reach = t if np.isinf(h) else h / np.log(2.0) * (1.0 - np.exp2(-t / h))
    ext = last[[1] * n].oplus(reach[:, None, None] * v[None])
    return crossfade(ext.translations, ext.rotations, b.translations[j:j + n], b.rotations[j:j + n],
                     np.asarray(beta, dtype=float))


def crossfade_window(a, i, b, j, beta, frame_time):
    """The window's frames by the aligned crossfade (``blend.crossfade`` of A's frames
    ``i ..`` and B's ``j ..`` with B's weights ``beta (n,)``), in the signature the other
    methods share; frame_time is unused."""
    n = len(beta)
    return crossfade(a.translations[i:i + n], a.rotations[i:i + n], b.translations[j:j + n],
                     b.rotations[j:j + n], np.asarray(beta, dtype=float))


WINDOW_BLENDS = {"crossfade": crossfade_window, "inertialize": inertialize, "dead-blend": dead_blend}


def blended(m0, aligned, junctions, method, frame_time):
    """``m0`` (the stitch's crossfade, a Motion) with every junction's window refilled by
    ``method`` (one of ``METHODS``); the frames outside the windows are m0's.

    aligned: the aligned clips (Motions) in order; junctions: their ``Junction``s, each
    with its ``a``, ``b``, ``beta`` and assembled ``window`` (out_start, out_end);
    frame_time: seconds. Returns a Motion."""
    if method == "crossfade":
        return m0
    fill = WINDOW_BLENDS[method]
    t, r = m0.translations.copy(), m0.rotations.copy()
    for k, jn in enumerate(junctions):
        s, e = jn.window
        if e > s:
            t[s:e], r[s:e] = fill(aligned[k], jn.a, aligned[k + 1], jn.b, jn.beta, frame_time)
    return m0.replace(translations=t, rotations=r)
