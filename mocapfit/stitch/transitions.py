"""Transitions between two clips (stitch's steps 1 and 2, docs/algorithm.md §7): the best
transition frames by pose match (Kovar et al.'s motion graphs: joint positions over a
window, compared after the best ground-plane alignment, plus their velocities), and the
records a stitch keeps per clip (``ClipSegment``) and per junction (``Junction``): frames,
pose match, alignment (nudged so feet planted across the junction coincide) and window.

Positions are world positions ``(F, P, 3)`` in file units; frames are 0-based frames of
the prepared clips at the output rate, ends exclusive.
"""

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from mocapfit.errors import MocapfitError
from mocapfit.fitting import smootherstep
from mocapfit.ground import GroundTransform, nudge_for_plants, pairwise_alignment, transform_from

# A poor pose match blends longer: twice the blend at the poor-match threshold, more in
# proportion to the rms, up to MAX_BLEND_STRETCH times.
POOR_MATCH_STRETCH = 2.0
MAX_BLEND_STRETCH = 4.0
# Frames in the shortest matching window.
MIN_WINDOW_FRAMES = 2
# The transition search: frames sampled per window, and the velocity term's weight
# (seconds, squared in the cost).
MATCH_SAMPLES = 8
MATCH_VELOCITY_SECONDS = 0.1


@dataclass
class ClipSegment:
    """One clip as stitched.

    motion: the prepared clip (resampled, trimmed) at the output frame rate, F_k frames;
    first: its frame 0 in the file's frame numbering at the output rate; source_frame_time:
    the file's own (Fraction, seconds); positions (F_k, P, 3): its own world positions
    (file units); rotations (F_k, J, 4): its world rotations of the feet chains (NaN at
    the other joints), or None (a blend reads none); mask (F_k, K) bool: its plant mask
    of the foot points; transform: its ground alignment onto the output
    (GroundTransform); aligned, aligned_positions: the motion and its world positions
    moved by it; retargeted: its bone difference (fraction of leg length) when it was
    carried onto clip 0's skeleton, else None.
    """

    motion: object
    first: int
    source_frame_time: Fraction
    retargeted: float = None
    positions: np.ndarray = None
    mask: np.ndarray = None
    transform: GroundTransform = None
    rotations: np.ndarray = None
    aligned: object = None
    aligned_positions: np.ndarray = None
    reframed: bool = False  # re-expressed in clip 0's joint frames (same bones, other frames)


@dataclass
class Junction:
    """One junction, clip ``k`` (A) into clip ``k + 1`` (B).

    a, b: A's and B's first blend frames (frames of the prepared clips); frames: blend
    length n; rms: the pose match's root mean square distance (file units); note: why the
    blend is longer than asked, or None; alignment: B's ground transform onto the output
    (GroundTransform); window: (out_start, out_end) output frames of the blend, once
    assembled.
    """

    a: int
    b: int
    frames: int
    rms: float
    alignment: GroundTransform
    note: str = None
    window: tuple = None

    @property
    def beta(self):
        """(n,) B's blend weights, a C2 smootherstep strictly inside (0, 1)."""
        return smootherstep((np.arange(self.frames) + 1.0) / (self.frames + 1.0))


def _window_features(pos, starts, length, samples, frame_time):
    """Joint positions (Ns, N, 3) and velocities over windows ``pos[s : s+length]`` at
    ``samples`` evenly spaced frames of each window, flattened to N = samples·P points."""
    offs = np.unique(np.round(np.linspace(0, length - 1, samples)).astype(int))
    rows = np.asarray(starts)[:, None] + offs[None]  # (Ns, S)
    vel = np.gradient(pos, axis=0) / float(frame_time)
    P = pos.shape[1]
    return (pos[rows].reshape(len(starts), len(offs) * P, 3),
            vel[rows].reshape(len(starts), len(offs) * P, 3))


def find_transition(positions, up, frame_time, length, ranges, samples=MATCH_SAMPLES,
                    velocity_seconds=MATCH_VELOCITY_SECONDS):
    """Best transition pair: A frame ``i`` in ``a_range`` and B frame ``j`` in ``b_range``
    (``ranges``: the two inclusive (lo, hi) pairs) whose windows ``[i, i+length)`` and
    ``[j, j+length)`` of joint positions (``positions``: pos_a (Fa, P, 3), pos_b (Fb, P,
    3)) match best after ground alignment, with velocities weighted by
    ``velocity_seconds`` squared.

    Returns ``(i, j, rms, GroundTransform)``; rms is the matched window's root mean
    square point distance (file units, velocity term included).
    """
    (pos_a, pos_b), (a_range, b_range) = positions, ranges
    ia = np.arange(a_range[0], a_range[1] + 1)
    jb = np.arange(b_range[0], b_range[1] + 1)
    if len(ia) == 0 or len(jb) == 0:
        raise MocapfitError("no room to search for a transition: the clips are too short for the blend")
    fa, va = _window_features(pos_a, ia, length, samples, frame_time)
    fb, vb = _window_features(pos_b, jb, length, samples, frame_time)
    cost, theta, shift = pairwise_alignment(fa, fb, up, velocities_a=va, velocities_b=vb,
                                            velocity_weight=velocity_seconds ** 2)
    k = int(np.argmin(cost))
    a, b = np.unravel_index(k, cost.shape)
    return int(ia[a]), int(jb[b]), float(np.sqrt(cost[a, b])), transform_from(theta[a, b], shift[a, b], up)


def window_alignment(positions, up, frame_time, frames, length, samples=MATCH_SAMPLES,
                     velocity_seconds=MATCH_VELOCITY_SECONDS):
    """The rms (file units) and the ground transform of B's window at ``j`` onto A's at
    ``i`` (``frames``: (i, j); ``positions`` as for ``find_transition``)."""
    i, j = frames
    i2, j2, rms, T = find_transition(positions, up, frame_time, length, ((i, i), (j, j)), samples, velocity_seconds)
    return rms, T


# -- the junctions of a stitch ---------------------------------------------------

def choose_junctions(segs, at, feet, lengths, poor_match):
    """A Junction per pair of consecutive segments, in order, each aligned onto the
    output (``at``: per junction None, to search, or (a_frame, b_frame) file frames);
    sets each segment's ``transform``, ``aligned`` and ``aligned_positions``."""
    up, J = lengths.up, segs[0].motion.num_joints
    segs[0].transform = GroundTransform(0.0, np.zeros(3), up)
    junctions = []
    cur_start = 0
    for k in range(len(segs) - 1):
        A, B = segs[k], segs[k + 1]
        posA = A.transform.apply_points(A.positions[:, :J])
        posB = B.positions[:, :J]
        later = k + 1 < len(segs) - 1  # B must leave room for the next junction
        if at[k] is not None:
            jn = _given_junction(k, (A, B), (posA, posB), at[k], cur_start, lengths)
        else:
            jn = _searched_junction(k, (A, B), (posA, posB), (cur_start, later), lengths, poor_match)
        # The match maps B's frame onto A's aligned world: A's transform is composed in.
        jn.alignment = nudge_for_plants((jn.alignment, A.transform), (jn.a, jn.b, jn.frames), (A.mask, B.mask),
                                        (A.positions, B.positions), feet, up, gap=lengths.gap)
        B.transform = jn.alignment
        junctions.append(jn)
        cur_start = jn.b + jn.frames
    for s in segs:
        s.aligned = s.transform.apply(s.motion)
        s.aligned_positions = s.transform.apply_points(s.positions)
    return junctions


def _given_junction(k, sides, positions, at, cur_start, lengths):
    """Junction ``k`` between the segments ``sides`` (A, B) at the file frames ``at =
    (a_frame, b_frame)``; positions: (posA (Fa, J, 3), posB (Fb, J, 3)), the clips' joint
    positions (A's aligned, file units); cur_start: A's first frame still free."""
    A, B = sides
    n, L, ft = lengths.n, lengths.window, lengths.ft
    Fa, Fb = A.motion.num_frames, B.motion.num_frames
    a_file, b_file = at
    i = int(round(Fraction(a_file) * A.source_frame_time / ft)) - A.first
    j = int(round(Fraction(b_file) * B.source_frame_time / ft)) - B.first
    if not (cur_start < i <= Fa - max(n, 1)) or not (0 <= j <= Fb - max(n, 1) - 1):
        raise MocapfitError(
            f"--at {a_file}:{b_file} for junction {k}: frames out of range for a blend of {n} frames "
            f"(clip {k} has frames {A.first + cur_start + 1}..{A.first + Fa - max(n, 1)} usable at the "
            f"output rate, clip {k + 1} {B.first}..{B.first + Fb - max(n, 1) - 1})")
    ii, jj = min(i, Fa - L), min(j, Fb - L)
    rms, T = window_alignment(positions, lengths.up, ft, (ii, jj), L)
    return Junction(i, j, n, rms, T)


def _searched_junction(k, sides, positions, room, lengths, poor_match):
    """Junction ``k`` at the best pose match near A's end and B's start (room: (cur_start,
    later): A's first frame still free, and whether B must leave room for the next
    junction); a poor match (rms above ``poor_match`` of the body height) blends longer.
    sides, positions as for ``_given_junction``."""
    (A, B), (cur_start, later) = sides, room
    n, ft, height = lengths.n, lengths.ft, lengths.height
    Fa, Fb = A.motion.num_frames, B.motion.num_frames
    room_b = lengths.keep * (2 if later else 1)
    # The matching window (stitcher._window_frames: the longest of the blend, the plants'
    # slack and MIN_WINDOW_FRAMES), so the blend fits in it too.
    Lk = lengths.window
    hi_a = Fa - Lk
    lo_a = max(cur_start + lengths.keep, hi_a - lengths.search)
    hi_b = min(lengths.search, Fb - Lk - room_b)
    if hi_a < lo_a or hi_b < 0:
        raise MocapfitError(f"clips {k} and {k + 1} are too short for a {n}-frame blend and the search")
    i, j, rms, T = find_transition(positions, lengths.up, ft, Lk, ((lo_a, hi_a), (0, hi_b)))
    nk, note = n, None
    if n > 0 and rms > poor_match * height:
        # No pose of B is near A's: a short blend would be a visible jump. Blend the same
        # pair longer (up to MAX_BLEND_STRETCH times, as far as both clips allow).
        want = int(round(n * min(MAX_BLEND_STRETCH, POOR_MATCH_STRETCH * rms / (poor_match * height))))
        room = min(Fa - i, Fb - j - room_b)
        nk = max(n, min(want, room))
        note = (f"poor pose match ({100.0 * rms / height:.1f} % of body height rms, above "
                f"{100.0 * poor_match:.0f} %): blended over {nk} frames instead of {n}")
    return Junction(i, j, nk, rms, T, note)
