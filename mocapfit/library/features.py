"""Pose features of library clips (docs/library.md, "Features"), and the skeleton
signature that says which clips may be joined.

Per clip, at ``FEATURE_RATE`` (10 Hz) from its first frame after any calibration pose:
the body's joints (``body.body_points``) in a canonical frame (Y up, floor at 0, lengths
in body heights) with their velocities, and a heading-invariant pose vector per window
of ``WINDOW_SAMPLES`` samples: feet, hands and head relative to the pelvis (the
travelling joint) in its heading frame, their velocities (weighted by the stitch's
``MATCH_VELOCITY_SECONDS``), and the pelvis's travel and turn over the window.
"""

import hashlib
import json
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from mocapfit.body import body_height, body_of, calibration_frames, floor_level, guess_meters_per_unit, up_axis_index
from mocapfit.errors import MocapfitError
from mocapfit.ground import contact_mask, runs
from mocapfit.motion import Motion
from mocapfit.stitch import MATCH_VELOCITY_SECONDS
from mocapfit.units import unit_name

from .motion import motion_tracks

FEATURE_RATE = 10  # samples per second
WINDOW_SAMPLES = 3  # a matched window: 0.2 s at 10 Hz (the stitch's blend is 0.25 s)
# The stitch's velocity weight (seconds; transitions.find_transition): the pose vectors'
# velocities are scaled by it and the candidates' cost weights them by its square.
VELOCITY_SECONDS = MATCH_VELOCITY_SECONDS
DEFAULT_GAIT_CYCLE = 1.0  # seconds, for a clip whose left foot plants fewer than twice
NOMINAL_FPS_SLACK = 1e-4  # relative: a rate this close to a whole number is that number
HANDEDNESS_SLACK = 1e-6  # relative to the three lengths' product: below it, no handedness
WHOLE_SAMPLE_SLACK = 1e-9  # samples: a span this short of a whole sample count is it
HEADING_EPS = 1e-12  # body heights: a shorter hip-to-hip ground vector has no heading

SIGNATURE_ROLES = ("pelvis", "head")
SIGNATURE_SIDED = ("hip", "knee", "ankle", "toe", "shoulder", "elbow", "wrist")
# Body proportions: rest lengths of these (from, to) roles over the leg length.
PROPORTION_SPANS = (("hip", "knee"), ("knee", "ankle"), ("pelvis", "head"), ("shoulder", "elbow"),
                    ("elbow", "wrist"))
# Two clips of one signature whose proportions differ by more than this (relative, any
# span) are different skeletons: the stitch carries a performer of another size onto the
# first clip's bones (one scale), not a body of other proportions (a retarget's job).
PROPORTION_TOLERANCE = 0.15


def units_class(skeleton, meters_per_unit=None):
    """The length unit of a rig: the file's own (``meters_per_unit``, USD) by name, else
    the library's guess from the rest pose's body height (``analysis.guess_meters_per_unit``:
    cm, m, in, CMU's unit or mm); "?" for a rig without a body height."""
    if meters_per_unit:
        return unit_name(meters_per_unit)
    h = body_height(Motion.rest(skeleton))
    return guess_meters_per_unit(h)[1] if h > 0 else "?"


def skeleton_signature(skeleton, meters_per_unit=None):
    """What makes clips joinable: the parent of every joint and which joints the body
    model (:mod:`mocapfit.body`) takes for the pelvis, head, legs and arms, the rest
    pose's handedness (:func:`_handedness`) and the rig's units class
    (:func:`units_class`: a cm and a metres copy of one rig are two skeletons), hashed
    (hex sha1, 16 characters). Names are not in it: a renamed copy of a rig, in any
    naming convention the body model reads, has the same signature (:func:`conform`
    renames). Bone lengths are compared apart (:func:`proportions`,
    :func:`proportions_match`): the stitch carries another subject of the same
    proportions onto the first clip's bones."""
    b = body_of(skeleton)
    roles = {r: b.get(r) for r in SIGNATURE_ROLES}
    roles.update({f"{s}.{r}": b.get(r, s) for r in SIGNATURE_SIDED for s in ("L", "R")})
    text = json.dumps([skeleton.parents.tolist(), sorted(roles.items()), _handedness(skeleton, b),
                       units_class(skeleton, meters_per_unit)])
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def proportions(skeleton):
    """(len(PROPORTION_SPANS),) rest lengths of the body's spans (both sides averaged)
    over the leg length; NaN where a role is missing; empty without legs."""
    b = body_of(skeleton)
    legs = b.leg_length()
    if not legs:
        return np.zeros(0)
    pos = Motion.rest(skeleton).world_positions(include_end_sites=True)[0]
    out = []
    for a, c in PROPORTION_SPANS:
        pairs = ([(b.get(a), b.get(c))] if a in SIGNATURE_ROLES and c in SIGNATURE_ROLES else
                 [((b.get(a) if a in SIGNATURE_ROLES else b.get(a, s)), b.get(c, s)) for s in ("L", "R")])
        d = [np.linalg.norm(pos[i] - pos[j]) for i, j in pairs if i is not None and j is not None]
        out.append(float(np.mean(d)) / legs if d else float("nan"))
    return np.asarray(out)


def proportions_match(a, b, tolerance=PROPORTION_TOLERANCE):
    """True if proportions ``a`` and ``b`` (:func:`proportions`, ``(..., n)``: rows
    broadcast) differ by at most ``tolerance`` (relative) in every span both have;
    ``(...)`` bool for rows. Proportions of other lengths (one rig without legs) never
    match."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape[-1] != b.shape[-1]:
        return False if a.ndim == b.ndim == 1 else np.zeros(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]), bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.abs(np.log(a / b))
    ok = ~(d > np.log1p(tolerance))  # NaN (a span one rig lacks) does not count
    out = np.all(ok, axis=-1)
    return bool(out) if np.ndim(out) == 0 else out


def _handedness(skeleton, body):
    """+1 or -1: which way round the rest pose is built (left hip, up the spine and
    forward along the feet, as a right- or left-handed triple); a mirrored copy whose
    names were not swapped has the other (its "left" leg on the right), and must not be
    joined to the original. 0 where the rest pose does not say."""
    hl, hr, a, t = body.get("hip", "L"), body.get("hip", "R"), body.get("ankle", "L"), body.get("toe", "L")
    if None in (hl, hr, a, t, body.pelvis, body.head):
        return 0
    pos = Motion.rest(skeleton).world_positions(include_end_sites=True)[0]
    d = float(np.dot(np.cross(pos[hl] - pos[hr], pos[body.head] - pos[body.pelvis]), pos[t] - pos[a]))
    scale = float(np.linalg.norm(pos[hl] - pos[hr]) * np.linalg.norm(pos[body.head] - pos[body.pelvis])
                  * np.linalg.norm(pos[t] - pos[a]))
    return 0 if abs(d) <= HANDEDNESS_SLACK * scale else int(np.sign(d))


def conform(motion, skeleton, meters_per_unit=None):
    """``motion`` with the joint names of ``skeleton`` (same signature and parents: a
    renamed copy; ``meters_per_unit``: the skeleton's file's, if it says), so that
    ``stitch`` sees one hierarchy. Its own bones are kept."""
    skel = motion.skeleton
    if skel is skeleton:
        return motion
    # Signatures compared even for equal names: a cm and a metres copy of one rig are
    # two skeletons (never blended raw).
    if not np.array_equal(skel.parents, skeleton.parents) or \
            skeleton_signature(skel, motion.meters_per_unit) != skeleton_signature(skeleton, meters_per_unit):
        raise MocapfitError("clips of different skeletons cannot be joined")
    return motion if skel.names == skeleton.names else motion.replace(skeleton=skel.replace(names=skeleton.names))


@dataclass
class ClipFeatures:
    """Per clip: see the module docstring. Arrays are float32.

    positions: (S, P, 3) canonical body joints (body heights, Y up, floor at 0) at
    FEATURE_RATE from ``first`` (file frame); velocities: (S, P, 3) body heights per
    second; pose: (S - WINDOW_SAMPLES + 1, D); empty (S = 0) without a body or with
    fewer than WINDOW_SAMPLES samples (``note`` says why). height: body height (file
    units); up: the file's up axis (0, 1, 2); gait_cycle: seconds."""

    signature: str
    frames: int
    frame_time: Fraction
    first: int
    height: float
    up: int
    gait_cycle: float
    positions: np.ndarray
    velocities: np.ndarray
    pose: np.ndarray
    note: str = None
    flags: np.ndarray = None  # (S,) int32 motion tag bit masks (library_motion)
    heading: np.ndarray = None  # (S,) radians, unwrapped, counter-clockwise seen from above
    travel: np.ndarray = None  # (S,) cumulative pelvis ground path, body heights
    units: str = "?"  # units class (units_class)
    proportions: np.ndarray = None  # (len(PROPORTION_SPANS),) over the leg length
    meters_per_unit: float = None  # the file's (None: unknown, see units)

    @property
    def samples(self):
        return len(self.positions)

    @property
    def fps(self):
        """The nominal rate (120 for a frame time of .0083333 s), as ``Motion.nominal_fps``."""
        f = float(1 / self.frame_time)
        r = round(f)
        return float(r) if r and abs(f - r) <= NOMINAL_FPS_SLACK * r else f

    @property
    def duration(self):
        """Seconds from the first to the last frame."""
        return float(max(self.frames - 1, 0) * self.frame_time)

    def sample_time(self, s):
        """Seconds from the file's frame 0 of sample(s) ``s`` (int or (n,) ints)."""
        return sample_time_of(self.first, self.frame_time, s)

    def sample_frame(self, s):
        """The file frame(s) nearest sample(s) ``s`` (int or (n,) ints)."""
        f = np.rint(self.sample_time(s) / float(self.frame_time)).astype(int)
        return np.minimum(f, self.frames - 1)


def sample_time_of(first, frame_time, s):
    """Seconds from a clip's frame 0 of its feature sample(s) ``s`` (int or (n,) ints):
    samples at FEATURE_RATE from file frame ``first``, frames ``frame_time`` (Fraction,
    seconds) apart (``ClipFeatures.sample_time``, for a reader without the features)."""
    return first * float(frame_time) + np.asarray(s) / FEATURE_RATE


def _key_joints(body):
    """Pelvis, ankles, wrists and head (the pelvis stands in for a missing role)."""
    p = body.pelvis
    keys = [p]
    for role in ("ankle", "wrist"):
        for s in ("L", "R"):
            j = body.get(role, s)
            keys.append(p if j is None else j)
    keys.append(p if body.head is None else body.head)
    return keys


def _gait_cycle(motion, pos, up, height, body):
    """Seconds between successive plants of the left foot (median), DEFAULT_GAIT_CYCLE
    if unknown; ``pos (F, P, 3)``: the motion's points (file units)."""
    a = body.get("ankle", "L")
    if a is None:
        return DEFAULT_GAIT_CYCLE
    mask, _, _ = contact_mask(motion, [a], up, height, positions=pos)
    starts, _ = runs(mask[:, 0])
    if len(starts) < 2:
        return DEFAULT_GAIT_CYCLE
    return float(np.median(np.diff(starts)) * float(motion.frame_time))


SKELETON_MEMO = 64  # rigs remembered per process (a library holds a few rigs, many takes each)
_SKELETONS = {}  # content key -> (Skeleton, {meters_per_unit: (signature, units class, proportions)})


def _content_key(skel):
    return (tuple(skel.names), skel.parents.tobytes(), np.asarray(skel.offsets, float).tobytes(),
            np.asarray(skel.end_site_parents).tobytes(), np.asarray(skel.end_site_offsets, float).tobytes(),
            tuple(map(tuple, skel.channels)))


def canonical_skeleton(skeleton):
    """The first Skeleton seen in this process with the same contents as ``skeleton``
    (names, parents, offsets, End Sites, channels), else ``skeleton`` itself: each take of
    a rig read again is one object, so the body model's per-object cache
    (``bodymodel.body_of``) and :func:`_skeleton_facts` answer at once."""
    key = _content_key(skeleton)
    hit = _SKELETONS.get(key)
    if hit is None:
        if len(_SKELETONS) >= SKELETON_MEMO:
            _SKELETONS.pop(next(iter(_SKELETONS)))
        hit = _SKELETONS[key] = (skeleton, {})
    return hit[0]


def _skeleton_facts(skeleton, meters_per_unit):
    """(signature, units class, proportions) of a rig, computed once per rig and unit."""
    facts = _SKELETONS.get(_content_key(skeleton), (None, {}))[1]
    if meters_per_unit not in facts:
        facts[meters_per_unit] = (skeleton_signature(skeleton, meters_per_unit),
                                  units_class(skeleton, meters_per_unit), proportions(skeleton))
    return facts[meters_per_unit]


def clip_features(motion, rate=FEATURE_RATE):
    """The :class:`ClipFeatures` of a Motion (vectorised over frames)."""
    motion = motion.replace(skeleton=canonical_skeleton(motion.skeleton))
    skel = motion.skeleton
    sig, units, props = _skeleton_facts(skel, motion.meters_per_unit)
    F, J = motion.num_frames, skel.num_joints
    ft = motion.frame_time
    body = body_of(skel)
    empty = np.zeros((0, 0, 3), np.float32)

    def bare(note, height=None, up=1, first=0):
        return ClipFeatures(sig, F, ft, first, height, up, DEFAULT_GAIT_CYCLE, empty, empty,
                            np.zeros((0, 0), np.float32), note, np.zeros(0, np.int32), np.zeros(0), np.zeros(0),
                            units, props, motion.meters_per_unit)

    if body.pelvis is None or not body.has("hip", "ankle"):
        return bare("no recognisable pelvis, hips and ankles: listed, never joined")
    pos = motion.world_positions(include_end_sites=True)
    up = up_axis_index(motion, pos)
    height = body_height(motion, pos, up)
    if not height > 0:
        return bare("no body height", up=up)
    floor = floor_level(motion, pos, up)
    first = calibration_frames(motion, pos)
    dt = 1.0 / rate
    span = (F - 1 - first) * float(ft)
    S = int(np.floor(span / dt + WHOLE_SAMPLE_SLACK)) + 1 if F > first else 0
    if S < WINDOW_SAMPLES:
        return bare(f"shorter than {WINDOW_SAMPLES / rate:g} s", height, up, first)
    times = first * float(ft) + np.arange(S) * dt
    fr = np.minimum(np.rint(times / float(ft)).astype(int), F - 1)
    joints = [j for j in body.body_points() if j < J]
    P = pos[:, joints]
    # Velocities from the frames after the calibration pose only (its jump is no motion).
    vel = np.gradient(P[first:], axis=0) / float(ft) if F - first > 1 else np.zeros_like(P[first:])
    shift = 1 - up  # cyclic axes: up becomes Y, handedness kept
    pts = np.roll(P[fr], shift, axis=-1)
    pts[..., 1] -= floor
    pts /= height
    v = np.roll(vel[fr - first], shift, axis=-1) / height
    pose = _pose_vectors(pts, v, body, joints)
    flags, heading, travel = motion_tracks((motion, pos), up, height, body, (first, fr, pts, joints, rate))
    return ClipFeatures(sig, F, ft, first, float(height), int(up), _gait_cycle(motion, pos, up, height, body),
                        pts.astype(np.float32), v.astype(np.float32), pose.astype(np.float32), None, flags,
                        heading, travel, units, props, motion.meters_per_unit)


def _pose_vectors(pts, vel, body, joints):
    """(S - W + 1, D) heading-invariant pose vectors of windows starting at each sample,
    from canonical positions ``pts (S, P, 3)`` (body heights) and velocities ``vel (S,
    P, 3)`` (body heights per second) of the body points ``joints (P,)``."""
    col = {j: i for i, j in enumerate(joints)}
    keys = [col[j] for j in _key_joints(body)]
    pel = keys[0]
    g = pts[..., 0] + 1j * pts[..., 2]  # ground plane as complex numbers (S, P)
    vg = vel[..., 0] + 1j * vel[..., 2]
    across = g[:, col[body.get("hip", "L")]] - g[:, col[body.get("hip", "R")]]
    fwd = -1j * across  # up x (left - right): the way the pelvis faces
    hd = fwd / np.maximum(np.abs(fwd), HEADING_EPS)
    W = WINDOW_SAMPLES
    n = len(pts) - W + 1
    s = np.arange(n)
    e = s + W - 1
    rot = np.conj(hd[s])[:, None]
    rel = (g[s][:, keys[1:]] - g[s, pel][:, None]) * rot
    vk = vg[s][:, keys] * rot
    travel = (g[e, pel] - g[s, pel]) * rot[:, 0]
    turn = hd[e] * np.conj(hd[s]) - 1.0
    w = VELOCITY_SECONDS
    return np.concatenate([rel.real, rel.imag, pts[s][:, keys, 1],
                           w * vk.real, w * vk.imag, w * vel[s][:, keys, 1],
                           np.stack([travel.real, travel.imag, turn.real, turn.imag], axis=1)], axis=1)
