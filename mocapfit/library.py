"""A motion library: a transition index over many clips, and sequences planned on it.

Motion graphs (Kovar, Gleicher & Pighin 2002) at library scale, with this project's warp
transitions. Three parts, all pure numpy/scipy and the standard library's ``sqlite3``
(a database, not a motion file format: the core still reads no mocap files itself):

1. Features (:func:`clip_features`): per clip, at ``FEATURE_RATE`` (10 Hz) from its
   first frame after any calibration pose, the body's joints (``body.body_points``) in
   a canonical frame (Y up, floor at 0, lengths in body heights) with their velocities,
   and a heading-invariant pose vector per window of ``WINDOW_SAMPLES`` samples: feet,
   hands and head relative to the pelvis (the travelling joint) in its heading frame,
   their velocities, and the pelvis's travel and turn over the window.
2. Candidates (:func:`find_transitions`): clips of one skeleton signature (the body
   model's roles, :func:`skeleton_signature`) are compatible. Per signature and per
   tag, a ``scipy.spatial.cKDTree`` over the entry windows of the clips with that tag
   finds, for every window of every clip, its nearest entries; each candidate is then
   scored with the stitch's own cost (``align.pairwise_alignment``: joint positions
   after the best ground alignment plus velocities weighted by 0.1 s squared, as
   ``stitch.find_transition``), as an rms in body heights, and the ``k`` best per
   (clip, ``window_seconds`` bin of exit times, target tag) are kept.
3. Sequences (:func:`plan_sequence`, :func:`stitch_plan`): "walk:3s, run:2s,
   turn-left, walk" -> a lowest-cost path through the index (cost = the junctions'
   mismatch, plus a small penalty per junction and for missing a duration) whose
   segments last as asked within one gait cycle; then one ``stitch.stitch`` call joins
   the chosen pieces, each junction re-searched by the stitch within
   ``refine_seconds`` of the planned frames.

The store (:class:`Library`) is one SQLite file; ``SCHEMA`` is its documentation and
``SCHEMA_VERSION`` its version (docs/library.md). Reading files is the caller's: the
index takes a ``read(path) -> Motion`` callable (the CLI passes
``mocapfit.formats.load_motion``) and a ``map`` (a process pool's) to run it.

Times are seconds; "file frames" are 0-based frames of a clip at its own rate.
"""

from dataclasses import dataclass, field
from fractions import Fraction
import hashlib
import heapq
import json
import os
import re
import sqlite3
import time

import numpy as np

from .errors import MocapfitError

SCHEMA_VERSION = 1
FEATURE_RATE = 10  # samples per second
WINDOW_SAMPLES = 3  # a matched window: 0.2 s at 10 Hz (the stitch's blend is 0.25 s)
VELOCITY_SECONDS = 0.1  # the stitch's velocity weight (stitch.find_transition)
PCA_DIMS = 8  # pose vectors are projected on this many principal axes for the tree
TREE_EPS = 0.5  # approximate neighbours (within 1.5x the nearest): they are re-scored exactly

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS skeletons (
    signature TEXT PRIMARY KEY,   -- sha1 of parents + body roles per joint
    joints INTEGER NOT NULL,
    names TEXT NOT NULL,          -- JSON: joint names of the first clip seen
    roles TEXT NOT NULL           -- JSON: per joint [side, role, index] or null
);
CREATE TABLE IF NOT EXISTS clips (
    id INTEGER PRIMARY KEY,
    path TEXT NOT NULL UNIQUE,    -- absolute path
    label TEXT NOT NULL,          -- the path the tags were read from (relative to its root)
    hash TEXT NOT NULL,           -- sha256 of the file's bytes
    size INTEGER NOT NULL,
    mtime_ns INTEGER NOT NULL,
    signature TEXT NOT NULL REFERENCES skeletons(signature),
    joints INTEGER NOT NULL,
    fps REAL NOT NULL,
    frame_time TEXT NOT NULL,     -- exact, as a fraction "83333/10000000"
    frames INTEGER NOT NULL,
    duration REAL NOT NULL,       -- seconds, first to last frame
    first_frame INTEGER NOT NULL, -- calibration frames skipped (feature sample 0's frame)
    body_height REAL,             -- file units (null: no body)
    up_axis TEXT,
    gait_cycle REAL,              -- seconds (median between left-foot plants; 1.0 if none)
    tags TEXT NOT NULL,           -- JSON list: walk, run, turn, turn-left, styles ...
    words TEXT NOT NULL,          -- JSON list: every word of the label
    note TEXT,                    -- why a clip has no features (no legs, too short)
    indexed_at REAL NOT NULL      -- unix time the file was read
);
CREATE TABLE IF NOT EXISTS features (
    clip_id INTEGER PRIMARY KEY REFERENCES clips(id) ON DELETE CASCADE,
    samples INTEGER NOT NULL,     -- S: samples at FEATURE_RATE from first_frame
    points INTEGER NOT NULL,      -- P: body joints
    dims INTEGER NOT NULL,        -- D: pose vector length
    positions BLOB NOT NULL,      -- float32 (S, P, 3), canonical (Y up, floor 0, body heights)
    velocities BLOB NOT NULL,     -- float32 (S, P, 3), body heights per second
    pose BLOB NOT NULL            -- float32 (S - WINDOW_SAMPLES + 1, D)
);
CREATE TABLE IF NOT EXISTS transitions (
    id INTEGER PRIMARY KEY,
    from_clip INTEGER NOT NULL REFERENCES clips(id) ON DELETE CASCADE,
    from_frame INTEGER NOT NULL,  -- file frame of A where the blend starts
    from_time REAL NOT NULL,
    to_clip INTEGER NOT NULL REFERENCES clips(id) ON DELETE CASCADE,
    to_frame INTEGER NOT NULL,    -- file frame of B blended first
    to_time REAL NOT NULL,
    to_tag TEXT NOT NULL,         -- the tag whose tree found it ("" untagged)
    cost REAL NOT NULL            -- rms mismatch in body heights (the stitch's cost)
);
CREATE INDEX IF NOT EXISTS transitions_from ON transitions(from_clip, cost);
CREATE INDEX IF NOT EXISTS transitions_to ON transitions(to_clip);
CREATE TABLE IF NOT EXISTS skipped (
    path TEXT PRIMARY KEY, hash TEXT NOT NULL, size INTEGER NOT NULL, mtime_ns INTEGER NOT NULL,
    error TEXT NOT NULL
);
"""

# -- tags from paths ---------------------------------------------------------------------
# canonical tag -> words that mean it.
ACTIONS = {
    "walk": ("walk", "walks", "walking", "stroll", "strolling", "march", "marching"),
    "run": ("run", "runs", "running", "jog", "jogs", "jogging", "sprint", "sprinting"),
    "turn": ("turn", "turns", "turning", "pivot"),
    "jump": ("jump", "jumps", "jumping", "leap", "leaping"),
    "hop": ("hop", "hops", "hopping"),
    "idle": ("idle", "stand", "standing", "still", "wait", "waiting"),
    "start": ("start", "starts", "starting"),
    "stop": ("stop", "stops", "stopping"),
    "kick": ("kick", "kicks", "kicking"), "punch": ("punch", "punches", "punching"),
    "dance": ("dance", "dances", "dancing"), "sit": ("sit", "sits", "sitting"),
    "crawl": ("crawl", "crawling"), "climb": ("climb", "climbing"), "fall": ("fall", "falls", "falling"),
    "strafe": ("strafe", "strafing", "sidestep"), "backward": ("backward", "backwards", "back"),
    "skip": ("skip", "skipping"), "sneak": ("sneak", "sneaking", "tiptoe"),
}
STYLES = ("happy", "sad", "angry", "proud", "sneaky", "drunk", "old", "zombie", "tired", "fast", "slow",
          "casual", "confident", "feminine", "masculine", "childlike", "injured", "limp", "heavy", "cool",
          "robot", "military", "relaxed", "excited", "scared", "elderly", "stiff", "bouncy", "exaggerated")
DIRECTIONS = {"left": ("left", "l"), "right": ("right", "r")}
_CANON = {w: tag for tag, ws in ACTIONS.items() for w in ws}
_CANON.update({s: s for s in STYLES})
_VOCAB = sorted(set(_CANON) | {"left", "right"}, key=len, reverse=True)
_CAMEL = re.compile(r"(?<=[a-z])(?=[A-Z])|(?<=[A-Za-z])(?=[0-9])|(?<=[0-9])(?=[A-Za-z])")


def _segment(token):
    """``token`` split into vocabulary words ("startwalkstop" -> start walk stop), or
    None when it is not made of them."""
    n = len(token)
    best = [None] * (n + 1)
    best[0] = []
    for i in range(n):
        if best[i] is None:
            continue
        for w in _VOCAB:
            if token.startswith(w, i) and best[i + len(w)] is None:
                best[i + len(w)] = best[i] + [w]
    return best[n]


def path_words(label):
    """The words of a path, lower case: split at separators, camelCase and digits, and
    run-together vocabulary words apart ("WalkTurnLeft_02", "startwalkstop")."""
    out = []
    for raw in re.split(r"[^A-Za-z0-9]+", re.sub(r"\.[A-Za-z0-9]+$", "", str(label))):
        for part in _CAMEL.sub(" ", raw).split():
            p = part.lower()
            if p.isdigit() or len(p) < 2 and p not in ("l", "r"):
                continue
            seg = _segment(p) if p not in _CANON else None
            out += seg if seg and len(seg) > 1 else [p]
    return out


def path_tags(label):
    """(tags, words) of a clip's path: tags are the canonical actions (walk, run, turn,
    jump, ...; jog -> run), ``turn-left``/``turn-right`` (a turn with a side word next
    to it) and style words; words are every word (for matching names the vocabulary
    does not know)."""
    words = path_words(label)
    tags = []
    for i, w in enumerate(words):
        t = _CANON.get(w)
        if t and t not in tags:
            tags.append(t)
        if t == "turn":
            near = words[max(0, i - 2):i] + words[i + 1:i + 3]
            for side, ws in DIRECTIONS.items():
                if any(x in ws for x in near) and f"turn-{side}" not in tags:
                    tags.append(f"turn-{side}")
    return tags, words


def canonical_tag(tag):
    """A requested tag in the index's vocabulary ("jogging" -> "run", "Turn_Left" ->
    "turn-left"); unknown words are kept (matched against path words)."""
    t = re.sub(r"[\s_]+", "-", str(tag).strip().lower())
    if t.startswith("turn-"):
        side = t[5:]
        for s, ws in DIRECTIONS.items():
            if side in ws:
                return f"turn-{s}"
    return _CANON.get(t, t)


def clip_matches(clip, tag):
    """True if ``clip`` (a row dict with "tags" and "words") answers ``tag``."""
    t = canonical_tag(tag)
    return t in clip["tags"] or t in clip["words"] or str(tag).lower() in clip["words"]


# -- skeletons and features -------------------------------------------------------------

SIGNATURE_ROLES = ("pelvis", "head")
SIGNATURE_SIDED = ("hip", "knee", "ankle", "toe", "shoulder", "elbow", "wrist")


def skeleton_signature(skeleton):
    """What makes clips joinable: the parent of every joint and which joints the body
    model (:mod:`mocapfit.body`) takes for the pelvis, head, legs and arms, and the rest
    pose's handedness (:func:`_handedness`), hashed (hex sha1, 16 characters). Names are not in it: a renamed copy of a rig, in any naming
    convention the body model reads, has the same signature (:func:`conform` renames);
    nor are bone lengths (the stitch carries another subject onto the first clip's
    bones)."""
    from .body import body_of

    b = body_of(skeleton)
    roles = {r: b.get(r) for r in SIGNATURE_ROLES}
    roles.update({f"{s}.{r}": b.get(r, s) for r in SIGNATURE_SIDED for s in ("L", "R")})
    text = json.dumps([skeleton.parents.tolist(), sorted(roles.items()), _handedness(skeleton, b)])
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _handedness(skeleton, body):
    """+1 or -1: which way round the rest pose is built (left hip, up the spine and
    forward along the feet, as a right- or left-handed triple); a mirrored copy whose
    names were not swapped has the other (its "left" leg on the right), and must not be
    joined to the original. 0 where the rest pose does not say."""
    from .motion import Motion

    hl, hr, a, t = body.get("hip", "L"), body.get("hip", "R"), body.get("ankle", "L"), body.get("toe", "L")
    if None in (hl, hr, a, t, body.pelvis, body.head):
        return 0
    pos = Motion.rest(skeleton).world_positions(include_end_sites=True)[0]
    d = float(np.dot(np.cross(pos[hl] - pos[hr], pos[body.head] - pos[body.pelvis]), pos[t] - pos[a]))
    scale = float(np.linalg.norm(pos[hl] - pos[hr]) * np.linalg.norm(pos[body.head] - pos[body.pelvis])
                  * np.linalg.norm(pos[t] - pos[a]))
    return 0 if abs(d) <= 1e-6 * scale else int(np.sign(d))


def conform(motion, skeleton):
    """``motion`` with the joint names of ``skeleton`` (same signature and parents: a
    renamed copy), so that ``stitch`` sees one hierarchy. Its own bones are kept."""
    skel = motion.skeleton
    if skel.names == skeleton.names:
        return motion
    if not np.array_equal(skel.parents, skeleton.parents) or skeleton_signature(skel) != skeleton_signature(skeleton):
        raise MocapfitError("clips of different skeletons cannot be joined")
    return motion.replace(skeleton=skel.replace(names=skeleton.names))


@dataclass
class ClipFeatures:
    """Per clip: see the module docstring. Arrays are float32.

    positions, velocities: (S, P, 3) canonical body joints at FEATURE_RATE from
    ``first`` (file frame); pose: (S - WINDOW_SAMPLES + 1, D); empty (S = 0) without a
    body or with fewer than WINDOW_SAMPLES samples (``note`` says why)."""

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

    @property
    def samples(self):
        return len(self.positions)

    @property
    def fps(self):
        """The nominal rate (120 for a frame time of .0083333 s), as ``Motion.nominal_fps``."""
        f = float(1 / self.frame_time)
        r = round(f)
        return float(r) if r and abs(f - r) <= 1e-4 * r else f

    @property
    def duration(self):
        return float(max(self.frames - 1, 0) * self.frame_time)

    def sample_time(self, s):
        """Seconds from the file's frame 0 of sample(s) ``s``."""
        return self.first * float(self.frame_time) + np.asarray(s) / FEATURE_RATE

    def sample_frame(self, s):
        """The file frame(s) nearest sample(s) ``s``."""
        f = np.rint(self.sample_time(s) / float(self.frame_time)).astype(int)
        return np.minimum(f, self.frames - 1)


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
    """Seconds between successive plants of the left foot (median), 1.0 if unknown."""
    from .contacts import contact_mask

    a = body.get("ankle", "L")
    if a is None:
        return 1.0
    mask, _, _ = contact_mask(motion, [a], up, height, positions=pos)
    m = np.concatenate([[False], mask[:, 0], [False]]).astype(np.int8)
    starts = np.flatnonzero(np.diff(m) == 1)
    if len(starts) < 2:
        return 1.0
    return float(np.median(np.diff(starts)) * float(motion.frame_time))


def clip_features(motion, rate=FEATURE_RATE):
    """The :class:`ClipFeatures` of a Motion (vectorised over frames)."""
    from .analysis import body_height, floor_level, up_axis_index
    from .body import body_of, calibration_frames

    skel = motion.skeleton
    sig = skeleton_signature(skel)
    F, J = motion.num_frames, skel.num_joints
    ft = motion.frame_time
    body = body_of(skel)
    empty = np.zeros((0, 0, 3), np.float32)

    def bare(note, height=None, up=1, first=0):
        return ClipFeatures(sig, F, ft, first, height, up, 1.0, empty, empty, np.zeros((0, 0), np.float32), note)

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
    S = int(np.floor(span / dt + 1e-9)) + 1 if F > first else 0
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
    return ClipFeatures(sig, F, ft, first, float(height), int(up), _gait_cycle(motion, pos, up, height, body),
                        pts.astype(np.float32), v.astype(np.float32), pose.astype(np.float32))


def _pose_vectors(pts, vel, body, joints):
    """(S - W + 1, D) heading-invariant pose vectors of windows starting at each sample."""
    col = {j: i for i, j in enumerate(joints)}
    keys = [col[j] for j in _key_joints(body)]
    pel = keys[0]
    g = pts[..., 0] + 1j * pts[..., 2]  # ground plane as complex numbers (S, P)
    vg = vel[..., 0] + 1j * vel[..., 2]
    across = g[:, col[body.get("hip", "L")]] - g[:, col[body.get("hip", "R")]]
    fwd = -1j * across  # up x (left - right): the way the pelvis faces
    hd = fwd / np.maximum(np.abs(fwd), 1e-12)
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


# -- candidate transitions ---------------------------------------------------------------

@dataclass
class Candidate:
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
    ``VELOCITY_SECONDS`` squared, as ``stitch.find_transition``) of A's windows
    starting at samples ``sa (Na,)`` against B's at ``sb (Nb,)``, as an rms in body
    heights: ``(Na, Nb)``."""
    return _costs(*_windows(feat_a.positions, feat_a.velocities, sa), *_windows(feat_b.positions, feat_b.velocities, sb))


def _costs(pa, va, pb, vb):
    from .align import pairwise_alignment

    cost, _, _ = pairwise_alignment(pa, pb, 1, velocities_a=va, velocities_b=vb,
                                    velocity_weight=VELOCITY_SECONDS ** 2)
    return np.sqrt(cost)


def find_transitions(features, tags, k=4, window_seconds=1.0, blend_seconds=0.25, min_piece_seconds=0.6,
                     self_gap_seconds=1.0, query_factor=3):
    """Candidate transitions among ``features`` ({clip id: ClipFeatures}) with
    ``tags`` ({clip id: [tag, ...]}): within each skeleton signature, per target tag
    (clips without tags form the tag ""), every window of every clip asks a cKDTree of
    that tag's entry windows for its ``query_factor * k`` nearest pose vectors (one per
    target clip, the nearest), the candidates are scored with :func:`window_costs` and
    the ``k`` best are kept per (clip, ``window_seconds`` bin of the exit time, tag).
    Entries leave ``min_piece_seconds`` of the target clip; exits leave room for the
    blend; a clip into itself jumps at least ``self_gap_seconds``.

    Returns a list of :class:`Candidate`. Cost: O(windows log windows) per signature
    and tag, linear in the number of clips for a bounded number of tags."""
    from scipy.spatial import cKDTree

    groups = {}
    for cid, f in features.items():
        if f.samples >= WINDOW_SAMPLES:
            groups.setdefault(f.signature, []).append(cid)
    out = []
    for sig, ids in groups.items():
        ids = sorted(ids)
        poses = [features[c].pose for c in ids]
        # Principal axes of the signature's pose vectors: a tree in a few dimensions.
        stack = np.concatenate(poses).astype(float)
        mean = stack.mean(axis=0)
        sub = stack[:: max(1, len(stack) // 20000)] - mean
        _, vecs = np.linalg.eigh(sub.T @ sub)
        axes = vecs[:, ::-1][:, :PCA_DIMS]
        # Every sample of the signature in one array: a window is rows offset[c] + s ...
        allpos = np.concatenate([features[c].positions for c in ids])
        allvel = np.concatenate([features[c].velocities for c in ids])
        offset = np.zeros(max(ids) + 1, dtype=int)
        offset[ids] = np.cumsum([0] + [features[c].samples for c in ids[:-1]])
        proj = [(p.astype(float) - mean) @ axes for p in poses]
        proj_of = dict(zip(ids, proj))
        q_clip = np.concatenate([np.full(len(p), c) for c, p in zip(ids, proj)])
        q_samp = np.concatenate([np.arange(len(p)) for p in proj])
        q_all = np.concatenate(proj)
        # Exits leave the blend's frames of A.
        q_ok = np.concatenate([np.arange(len(p)) * (1.0 / FEATURE_RATE) + blend_seconds
                               <= (features[c].samples - 1) / FEATURE_RATE for c, p in zip(ids, proj)])
        by_tag = {}
        for c in ids:
            for t in (tags.get(c) or [""]):
                by_tag.setdefault(t, []).append(c)
        for tag, members in sorted(by_tag.items()):
            ent_clip, ent_samp, ent_vec = [], [], []
            for c in members:
                f = features[c]
                n = len(f.pose)
                room = (f.samples - 1 - np.arange(n)) / FEATURE_RATE >= min_piece_seconds
                idx = np.flatnonzero(room)
                ent_clip.append(np.full(len(idx), c))
                ent_samp.append(idx)
                ent_vec.append(proj_of[c][idx])
            ent_clip = np.concatenate(ent_clip)
            if not len(ent_clip):
                continue
            ent_samp = np.concatenate(ent_samp)
            tree = cKDTree(np.concatenate(ent_vec))
            kq = int(min(len(ent_clip), query_factor * k + 4))
            dist, hit = tree.query(q_all, k=kq, eps=TREE_EPS)
            dist, hit = dist.reshape(len(q_all), kq), hit.reshape(len(q_all), kq)
            qa = np.repeat(np.arange(len(q_all)), kq)
            hb = hit.ravel()
            d = dist.ravel()
            a_clip, a_samp = q_clip[qa], q_samp[qa]
            b_clip, b_samp = ent_clip[hb], ent_samp[hb]
            keep = q_ok[qa] & ((a_clip != b_clip) | (np.abs(a_samp - b_samp) >= self_gap_seconds * FEATURE_RATE))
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
            rank = _rank_in_runs(a_clip, a_bin)
            sel = rank < query_factor * k
            a_clip, a_samp, a_bin, b_clip, b_samp = (x[sel] for x in (a_clip, a_samp, a_bin, b_clip, b_samp))
            cost = np.empty(len(a_clip))
            # Re-scored with the stitch's cost, one exit window of one A clip against all
            # its targets at a time (rows are sorted by A clip and bin).
            ga = offset[a_clip] + a_samp
            gb = offset[b_clip] + b_samp
            cuts = np.flatnonzero((np.diff(a_clip) != 0) | (np.diff(a_bin) != 0)) + 1
            for lo, hi in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(a_clip)]])):
                ua, ia = np.unique(ga[lo:hi], return_inverse=True)
                ub, ib = np.unique(gb[lo:hi], return_inverse=True)
                c = _costs(*_windows(allpos, allvel, ua), *_windows(allpos, allvel, ub))
                cost[lo:hi] = c[ia, ib]
            order = np.lexsort((cost, a_bin, a_clip))
            a_clip, a_samp, a_bin, b_clip, b_samp, cost = (x[order] for x in
                                                           (a_clip, a_samp, a_bin, b_clip, b_samp, cost))
            sel = _rank_in_runs(a_clip, a_bin) < k
            out += [Candidate(int(a), int(sa), int(b), int(sb), tag, float(c)) for a, sa, b, sb, c in
                    zip(a_clip[sel], a_samp[sel], b_clip[sel], b_samp[sel], cost[sel])]
    return out


def _rank_in_runs(*keys):
    """Position of each row within its run of equal ``keys`` (rows sorted by them)."""
    n = len(keys[0])
    if n == 0:
        return np.zeros(0, int)
    new = np.ones(n, bool)
    new[1:] = np.any([k[1:] != k[:-1] for k in keys], axis=0)
    start = np.maximum.accumulate(np.where(new, np.arange(n), 0))
    return np.arange(n) - start


# -- the store ---------------------------------------------------------------------------

def file_hash(path):
    """sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _blob(a):
    return np.ascontiguousarray(a, dtype=np.float32).tobytes()


def _array(b, shape):
    return np.frombuffer(b, dtype=np.float32).reshape(shape)


class Library:
    """An index file (SQLite). ``Library(path)`` opens one (``create=True`` makes it);
    a file of another schema version is refused in one line."""

    def __init__(self, path, create=False):
        self.path = str(path)
        if not create and not os.path.isfile(self.path):
            raise MocapfitError(f"{self.path}: no such library (make one with mocapfit index)")
        try:
            self.db = sqlite3.connect(self.path)
            self.db.execute("PRAGMA foreign_keys = ON")
            have = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as e:
            raise MocapfitError(f"{self.path}: not a mocapfit library ({e})") from None
        if "meta" in have:
            row = self.db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            version = int(row[0]) if row else None
            if version != SCHEMA_VERSION:
                self.db.close()
                raise MocapfitError(f"{self.path}: library schema version {version}, this mocapfit reads "
                                    f"version {SCHEMA_VERSION}: index again into a new file")
        elif have:
            self.db.close()
            raise MocapfitError(f"{self.path}: an SQLite file that is not a mocapfit library")
        elif not create:
            self.db.close()
            raise MocapfitError(f"{self.path}: an empty file, not a mocapfit library")
        else:
            self.db.executescript(SCHEMA)
            self._set_meta(schema_version=SCHEMA_VERSION, feature_rate=FEATURE_RATE, window_samples=WINDOW_SAMPLES,
                           created=time.time())
            self.db.commit()

    def close(self):
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _set_meta(self, **values):
        for k, v in values.items():
            self.db.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)",
                            (k, v if isinstance(v, str) else json.dumps(v)))

    def meta(self):
        out = {}
        for k, v in self.db.execute("SELECT key, value FROM meta"):
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out

    # -- reading ---------------------------------------------------------------------
    _CLIP_COLS = ("id", "path", "label", "hash", "signature", "joints", "fps", "frame_time", "frames", "duration",
                  "first_frame", "body_height", "up_axis", "gait_cycle", "tags", "words", "note")

    def _clip_row(self, row):
        d = dict(zip(self._CLIP_COLS, row))
        d["tags"], d["words"] = json.loads(d["tags"]), json.loads(d["words"])
        return d

    def clips(self, tag=None, signature=None):
        """Every clip as a dict (id, path, label, hash, signature, fps, frames, duration,
        tags, ...), by path; only those answering ``tag`` / of ``signature`` if given."""
        rows = [self._clip_row(r) for r in
                self.db.execute(f"SELECT {', '.join(self._CLIP_COLS)} FROM clips ORDER BY path")]
        if signature is not None:
            rows = [r for r in rows if r["signature"] == signature]
        if tag is not None:
            rows = [r for r in rows if clip_matches(r, tag)]
        return rows

    def clip(self, ref):
        """One clip by id, path, label, file name or stem (unique), else MocapfitError."""
        rows = self.clips()
        if isinstance(ref, int) or (isinstance(ref, str) and ref.isdigit()):
            hit = [r for r in rows if r["id"] == int(ref)]
        else:
            full = os.path.abspath(str(ref))
            hit = [r for r in rows if r["path"] == full or r["label"] == ref]
            if not hit:
                hit = [r for r in rows if os.path.basename(r["path"]) == ref]
            if not hit:
                hit = [r for r in rows if os.path.splitext(os.path.basename(r["path"]))[0] == ref]
        if len(hit) != 1:
            what = "no clip" if not hit else f"{len(hit)} clips ({', '.join(r['label'] for r in hit[:4])})"
            raise MocapfitError(f"{self.path}: {what} named '{ref}' (see mocapfit library LIB list)")
        return hit[0]

    def features(self, ids=None):
        """{clip id: ClipFeatures} of the clips ``ids`` (default all)."""
        sql = ("SELECT c.id, c.signature, c.frames, c.frame_time, c.first_frame, c.body_height, c.up_axis, "
               "c.gait_cycle, c.note, f.samples, f.points, f.dims, f.positions, f.velocities, f.pose "
               "FROM clips c LEFT JOIN features f ON f.clip_id = c.id")
        out = {}
        want = None if ids is None else set(int(i) for i in ids)
        for (cid, sig, frames, ft, first, h, up, gait, note, S, P, D, pb, vb, qb) in self.db.execute(sql):
            if want is not None and cid not in want:
                continue
            if S:
                pos, vel = _array(pb, (S, P, 3)), _array(vb, (S, P, 3))
                pose = _array(qb, (S - WINDOW_SAMPLES + 1, D))
            else:
                pos = vel = np.zeros((0, 0, 3), np.float32)
                pose = np.zeros((0, 0), np.float32)
            out[cid] = ClipFeatures(sig, frames, Fraction(ft), first, h, "XYZ".index(up) if up else 1, gait or 1.0,
                                    pos, vel, pose, note)
        return out

    def transitions(self, ref=None, to_tag=None, limit=None):
        """Transitions out of clip ``ref`` (all clips when None), cheapest first, as dicts
        (from/to clip id and label, frames, times, cost); only into clips answering
        ``to_tag`` if given."""
        sql = ("SELECT t.from_clip, a.label, t.from_frame, t.from_time, t.to_clip, b.label, b.tags, b.words, "
               "t.to_frame, t.to_time, t.to_tag, t.cost FROM transitions t JOIN clips a ON a.id = t.from_clip "
               "JOIN clips b ON b.id = t.to_clip")
        args = ()
        if ref is not None:
            cid = int(ref) if isinstance(ref, int) else self.clip(ref)["id"]
            sql += " WHERE t.from_clip = ?"
            args = (cid,)
        sql += " ORDER BY t.cost"
        out = []
        for a, al, af, at, b, bl, btags, bwords, bf, bt, tag, cost in self.db.execute(sql, args):
            if to_tag is not None and not clip_matches({"tags": json.loads(btags), "words": json.loads(bwords)},
                                                       to_tag):
                continue
            out.append({"from_clip": a, "from": al, "from_frame": af, "from_time": at,
                        "to_clip": b, "to": bl, "to_frame": bf, "to_time": bt, "to_tag": tag, "cost": cost})
            if limit is not None and len(out) >= limit:
                break
        return out

    def stats(self):
        """Counts: clips, frames, seconds, skeletons, tags, transitions, skipped files."""
        clips = self.clips()
        n_tr = self.db.execute("SELECT COUNT(*) FROM transitions").fetchone()[0]
        costs = [r[0] for r in self.db.execute("SELECT cost FROM transitions")]
        tags = {}
        for c in clips:
            for t in c["tags"]:
                tags[t] = tags.get(t, 0) + 1
        sk = {}
        for c in clips:
            sk[c["signature"]] = sk.get(c["signature"], 0) + 1
        names = {s: json.loads(n) for s, n in self.db.execute("SELECT signature, names FROM skeletons")}
        skipped = [{"path": p, "error": e} for p, e in self.db.execute("SELECT path, error FROM skipped ORDER BY path")]
        return {
            "library": self.path, "schema_version": SCHEMA_VERSION,
            "clips": len(clips), "frames": int(sum(c["frames"] for c in clips)),
            "seconds": float(sum(c["duration"] for c in clips)),
            "joinable_clips": sum(1 for c in clips if not c["note"]),
            "skeletons": [{"signature": s, "clips": n, "joints": len(names.get(s, [])),
                           "root": (names.get(s) or ["?"])[0]} for s, n in sorted(sk.items())],
            "tags": dict(sorted(tags.items())),
            "transitions": n_tr,
            "transition_cost": ({"min": float(np.min(costs)), "median": float(np.median(costs)),
                                 "max": float(np.max(costs))} if costs else None),
            "skipped": skipped, "meta": self.meta(),
        }


# -- indexing ----------------------------------------------------------------------------

def read_clip(item):
    """Worker: ``item = (path, read)`` -> ("ok", path, (ClipFeatures, skeleton names,
    roles)) or ("error", path, one-line message). Never raises for a bad file (even
    for a reader's internal error on it); KeyboardInterrupt and SystemExit pass."""
    path, read = item
    try:
        motion = read(path)
        feat = clip_features(motion)
        from .body import joint_roles

        roles = [None if r is None else list(r) for r in joint_roles(motion.skeleton)]
        return "ok", path, (feat, list(motion.skeleton.names), roles)
    except MocapfitError as e:
        return "error", path, " ".join(str(e).split())
    except OSError as e:
        return "error", path, f"{path}: {e.strerror or ' '.join(str(e).split())}"
    except Exception as e:  # noqa: BLE001 - a reader's bug on one file must not stop the index
        return "error", path, f"{path}: internal error: {type(e).__name__}: {' '.join(str(e).split())}"


@dataclass
class IndexReport:
    read: list = field(default_factory=list)  # paths (re)read
    unchanged: int = 0
    removed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)  # [{"path", "error", "unchanged"}]
    signatures_updated: list = field(default_factory=list)
    transitions: int = 0
    clips: int = 0
    frames_read: int = 0
    seconds: dict = field(default_factory=dict)

    def to_dict(self):
        return {k: getattr(self, k) for k in ("clips", "read", "unchanged", "removed", "skipped",
                                               "signatures_updated", "transitions", "frames_read", "seconds")}


def build_index(db_path, files, read, *, map=map, on_file=None, k=4, window_seconds=1.0):
    """Index ``files`` (a list of ``(path, label)``: the tags come from the label) into
    the library ``db_path`` (made if absent). ``read(path) -> Motion`` reads one file
    (picklable when ``map`` runs in other processes); ``map(fn, items)`` yields
    ``fn(item)`` for each (any order; default the built-in). ``on_file(status, path,
    message)`` is called per file: "read", "unchanged", "skipped", "removed".

    Incremental: a file whose size and modification time (else content hash) are as
    indexed is not read again; clips no longer among ``files`` are removed; a file that
    fails to read is skipped (one message) and never stops the index. The candidate
    transitions of every skeleton signature that gained, changed or lost a clip are
    searched again from the stored features. One SQLite transaction: an interrupted run
    leaves the library as it was. Returns an :class:`IndexReport`."""
    t0 = time.perf_counter()
    rep = IndexReport()
    note = on_file or (lambda *a: None)
    lib = Library(db_path, create=True)
    db = lib.db
    try:
        known = {p: (cid, h, size, mt, sig) for cid, p, h, size, mt, sig in
                 db.execute("SELECT id, path, hash, size, mtime_ns, signature FROM clips")}
        bad = {p: (h, size, mt, err) for p, h, size, mt, err in
               db.execute("SELECT path, hash, size, mtime_ns, error FROM skipped")}
        wanted, labels, todo, stat_of = set(), {}, [], {}
        touched = set()
        for path, label in files:
            path = os.path.abspath(str(path))
            if path in wanted:
                continue
            wanted.add(path)
            labels[path] = str(label)
            try:
                st = os.stat(path)
            except OSError as e:
                rep.skipped.append({"path": path, "error": f"{path}: {e.strerror}", "unchanged": False})
                note("skipped", path, f"{path}: {e.strerror}")
                continue
            stat_of[path] = (st.st_size, st.st_mtime_ns)
            prev = known.get(path) or bad.get(path)
            if prev is not None:
                h_prev, size, mt = (prev[1], prev[2], prev[3]) if path in known else prev[:3]
                if (size, mt) == stat_of[path]:
                    todo.append((path, None, True))
                    continue
                h = file_hash(path)
                if h == h_prev:
                    table = "clips" if path in known else "skipped"
                    db.execute(f"UPDATE {table} SET size=?, mtime_ns=? WHERE path=?", (*stat_of[path], path))
                    todo.append((path, h, True))
                    continue
                todo.append((path, h, False))
            else:
                todo.append((path, None, False))
        for path in sorted(set(known) - wanted):
            cid, _, _, _, sig = known[path]
            db.execute("DELETE FROM clips WHERE id=?", (cid,))
            touched.add(sig)
            rep.removed.append(path)
            note("removed", path, "no longer among the inputs: removed")
        for path in sorted(set(bad) - wanted):
            db.execute("DELETE FROM skipped WHERE path=?", (path,))
        to_read = []
        for path, h, same in todo:
            if same and path in bad:
                err = bad[path][3]
                rep.skipped.append({"path": path, "error": err, "unchanged": True})
                note("skipped", path, err)
            elif same:
                rep.unchanged += 1
                note("unchanged", path, None)
                if labels[path] != db.execute("SELECT label FROM clips WHERE path=?", (path,)).fetchone()[0]:
                    tags, words = path_tags(labels[path])
                    db.execute("UPDATE clips SET label=?, tags=?, words=? WHERE path=?",
                               (labels[path], json.dumps(tags), json.dumps(words), path))
                    touched.add(known[path][4])
            else:
                to_read.append((path, h))
        t1 = time.perf_counter()
        hashes = {p: h for p, h in to_read}
        for status, path, payload in map(read_clip, [(p, read) for p, _ in to_read]):
            h = hashes[path] or file_hash(path)
            size, mt = stat_of[path]
            if status == "error":
                db.execute("DELETE FROM clips WHERE path=?", (path,))
                if path in known:
                    touched.add(known[path][4])
                db.execute("INSERT OR REPLACE INTO skipped(path, hash, size, mtime_ns, error) VALUES (?,?,?,?,?)",
                           (path, h, size, mt, payload))
                rep.skipped.append({"path": path, "error": payload, "unchanged": False})
                note("skipped", path, payload)
                continue
            feat, names, roles = payload
            db.execute("DELETE FROM skipped WHERE path=?", (path,))
            _store_clip(db, path, labels[path], h, size, mt, feat, names, roles, known.get(path))
            touched.add(feat.signature)
            if path in known:
                touched.add(known[path][4])
            rep.read.append(path)
            rep.frames_read += feat.frames
            note("read", path, None)
        t2 = time.perf_counter()
        for sig in sorted(touched):
            ids = [r[0] for r in db.execute("SELECT id FROM clips WHERE signature=?", (sig,))]
            db.execute("DELETE FROM transitions WHERE from_clip IN (SELECT id FROM clips WHERE signature=?)", (sig,))
            if ids:
                feats = lib.features(ids)
                tags = {cid: json.loads(t) for cid, t in db.execute(
                    "SELECT id, tags FROM clips WHERE signature=?", (sig,))}
                cands = find_transitions(feats, tags, k=k, window_seconds=window_seconds)
                db.executemany(
                    "INSERT INTO transitions(from_clip, from_frame, from_time, to_clip, to_frame, to_time, to_tag, "
                    "cost) VALUES (?,?,?,?,?,?,?,?)",
                    [(c.from_clip, int(feats[c.from_clip].sample_frame(c.from_sample)),
                      float(feats[c.from_clip].sample_time(c.from_sample)), c.to_clip,
                      int(feats[c.to_clip].sample_frame(c.to_sample)), float(feats[c.to_clip].sample_time(c.to_sample)),
                      c.to_tag, c.cost) for c in cands])
            else:
                db.execute("DELETE FROM skeletons WHERE signature=?", (sig,))
        rep.signatures_updated = sorted(touched)
        db.execute("DELETE FROM skeletons WHERE signature NOT IN (SELECT signature FROM clips)")
        lib._set_meta(updated=time.time(), k=k, window_seconds=window_seconds)
        db.commit()
        rep.clips = db.execute("SELECT COUNT(*) FROM clips").fetchone()[0]
        rep.transitions = db.execute("SELECT COUNT(*) FROM transitions").fetchone()[0]
        t3 = time.perf_counter()
        rep.seconds = {"scan": t1 - t0, "read": t2 - t1, "transitions": t3 - t2, "total": t3 - t0}
    except BaseException:
        db.rollback()
        raise
    finally:
        lib.close()
    return rep


def _store_clip(db, path, label, h, size, mt, feat, names, roles, prev):
    tags, words = path_tags(label)
    db.execute("INSERT OR IGNORE INTO skeletons(signature, joints, names, roles) VALUES (?,?,?,?)",
               (feat.signature, len(names), json.dumps(names), json.dumps(roles)))
    values = (path, label, h, size, mt, feat.signature, len(names), feat.fps, str(feat.frame_time), feat.frames,
              feat.duration, feat.first, feat.height, "XYZ"[feat.up] if feat.height else None, feat.gait_cycle,
              json.dumps(tags), json.dumps(words), feat.note, time.time())
    cols = ("path, label, hash, size, mtime_ns, signature, joints, fps, frame_time, frames, duration, first_frame, "
            "body_height, up_axis, gait_cycle, tags, words, note, indexed_at")
    if prev is not None:
        cid = prev[0]
        db.execute(f"UPDATE clips SET ({cols}) = ({', '.join('?' * len(values))}) WHERE id=?", (*values, cid))
        db.execute("DELETE FROM transitions WHERE from_clip=? OR to_clip=?", (cid, cid))
        db.execute("DELETE FROM features WHERE clip_id=?", (cid,))
    else:
        cid = db.execute(f"INSERT INTO clips({cols}) VALUES ({', '.join('?' * len(values))})", values).lastrowid
    if feat.samples:
        db.execute("INSERT INTO features(clip_id, samples, points, dims, positions, velocities, pose) "
                   "VALUES (?,?,?,?,?,?,?)",
                   (cid, feat.samples, feat.positions.shape[1], feat.pose.shape[1], _blob(feat.positions),
                    _blob(feat.velocities), _blob(feat.pose)))
    return cid


# -- sequences ---------------------------------------------------------------------------

@dataclass
class Segment:
    tag: str
    seconds: float = None  # None: at least ``min_seconds`` (the clip's natural length)


_DURATION = re.compile(r"^\s*(?P<v>\d+(?:\.\d*)?|\.\d+)\s*(?P<u>s|sec|secs|seconds?|ms)?\s*$", re.I)


def parse_sequence(text):
    """``"walk:3s, run:2s, turn-left, walk"`` -> [Segment]; a bad entry is one
    MocapfitError naming it."""
    out = []
    parts = [p.strip() for p in str(text).split(",")]
    if not any(parts):
        raise MocapfitError("--sequence: empty (give e.g. 'walk:3s, run:2s, turn-left')")
    for i, p in enumerate(parts):
        if not p:
            raise MocapfitError(f"--sequence: entry {i + 1} is empty")
        tag, _, dur = p.partition(":")
        tag = tag.strip()
        if not tag or not re.fullmatch(r"[\w][\w\- ]*", tag):
            raise MocapfitError(f"--sequence: entry {i + 1} '{p}': expected TAG or TAG:SECONDS (e.g. walk:3s)")
        seconds = None
        if dur.strip():
            m = _DURATION.match(dur)
            if not m:
                raise MocapfitError(f"--sequence: entry {i + 1} '{p}': '{dur.strip()}' is not a duration "
                                    "such as 3s, 2.5 or 500ms")
            seconds = float(m["v"]) / (1000.0 if (m["u"] or "").lower() == "ms" else 1.0)
            if not 0 < seconds <= 3600:
                raise MocapfitError(f"--sequence: entry {i + 1} '{p}': a duration from 0 to 3600 s")
        out.append(Segment(tag, seconds))
    if len(out) > 64:
        raise MocapfitError(f"--sequence: {len(out)} entries, at most 64")
    return out


@dataclass
class Plan:
    """A planned sequence: ``pieces`` [{"segment", "tag", "clip", "path", "label",
    "start_frame", "end_frame", "start_time", "end_time", "seconds"}] (file frames of
    each clip; the piece plays from start to end, the next junction's blend starts at
    end), ``junctions`` [{"from_piece", "to_piece", "from_frame", "to_frame", "cost"}],
    ``segments`` [{"tag", "requested", "planned", "tolerance", "pieces"}], ``cost``."""

    pieces: list
    junctions: list
    segments: list
    cost: float
    searched_states: int = 0
    seconds: float = 0.0

    def to_dict(self):
        return {"pieces": self.pieces, "junctions": self.junctions, "segments": self.segments,
                "cost": self.cost, "searched_states": self.searched_states, "seconds": self.seconds}


def plan_sequence(library, sequence, *, tolerance=None, min_piece_seconds=0.6, min_seconds=1.0,
                  junction_penalty=0.02, duration_penalty=0.05, max_states=2_000_000):
    """The cheapest way through ``library`` (a :class:`Library` or path) that plays
    ``sequence`` (text or [Segment]): each segment by pieces of clips answering its tag
    (one clip, or several joined by the index's transitions when the clip is too short
    for the asked duration), consecutive segments joined by a transition into a clip of the next
    tag. Durations: a segment lasts its ``seconds`` within ``tolerance`` (default one
    gait cycle of the clip it ends in); the first segment's start and the last's end are
    free, so they are met exactly where the clips are long enough; a segment without
    a duration lasts at least ``min_seconds`` (or its clip's rest). Every piece lasts
    at least ``min_piece_seconds`` (room for the blend and the stitch's kept frames).

    Cost = sum of the junctions' costs (rms body heights) + ``junction_penalty`` per
    junction + ``duration_penalty`` x (miss / tolerance) per segment: a Dijkstra
    search over (segment, clip, entry sample, seconds already in the segment).
    Returns a :class:`Plan`; MocapfitError when no path exists (naming the segment)."""
    t0 = time.perf_counter()
    own = not isinstance(library, Library)
    lib = Library(library) if own else library
    try:
        segs = parse_sequence(sequence) if isinstance(sequence, str) else list(sequence)
        clips = {c["id"]: c for c in lib.clips() if not c["note"]}
        match = [{cid for cid, c in clips.items() if clip_matches(c, s.tag)} for s in segs]
        for i, (s, m) in enumerate(zip(segs, match)):
            if not m:
                raise MocapfitError(f"sequence: no joinable clip in {lib.path} is tagged '{s.tag}' "
                                    f"(segment {i + 1}; see mocapfit library LIB stats for the tags)")
        relevant = set().union(*match)
        feats = lib.features(relevant)
        exits = {}  # clip -> (sa sorted (n,), rows [(sa, to_clip, sb, cost)])
        for a, af, at, b, bf, bt, cost in lib.db.execute(
                "SELECT from_clip, from_frame, from_time, to_clip, to_frame, to_time, cost FROM transitions"):
            if a in relevant and b in relevant:
                fa, fb = feats[a], feats[b]
                sa = int(round((at - fa.sample_time(0)) * FEATURE_RATE))
                sb = int(round((bt - fb.sample_time(0)) * FEATURE_RATE))
                exits.setdefault(a, []).append((sa, b, sb, float(cost)))
        for a in exits:
            exits[a].sort()
        plan = _search(segs, match, feats, exits, tolerance, min_piece_seconds, min_seconds, junction_penalty,
                       duration_penalty, max_states)
        if plan is None:
            raise MocapfitError(f"sequence: no path through {lib.path} plays "
                                f"'{', '.join(s.tag + (f':{s.seconds:g}s' if s.seconds else '') for s in segs)}' "
                                "(no transitions between clips of those tags, or clips too short for the "
                                "durations)")
        out = _plan_of(plan, segs, clips, feats, tolerance)
        out.seconds = time.perf_counter() - t0
        return out
    finally:
        if own:
            lib.close()


def _search(segs, match, feats, exits, tolerance, min_piece, min_seconds, jpen, dpen, max_states):
    R = FEATURE_RATE
    mp = int(np.ceil(min_piece * R - 1e-9))
    K = len(segs)

    def tol_of(c):
        return float(tolerance) if tolerance is not None else max(feats[c].gait_cycle, 0.2)

    def target(k):
        return None if segs[k].seconds is None else segs[k].seconds * R

    # State: (k, clip, entry sample, samples already in segment k, flexible start).
    heap = []
    counter = 0
    for c in sorted(match[0]):
        heap.append((0.0, counter, (0, c, 0, 0, True), None))
        counter += 1
    heapq.heapify(heap)
    seen = set()
    states = 0
    while heap:
        cost, _, state, back = heapq.heappop(heap)
        if state in seen:
            continue
        if state[0] == K:  # the goal
            return cost, state, back, states
        seen.add(state)
        states += 1
        if states > max_states:
            return None
        k, c, s_in, el, flex = state
        S = feats[c].samples
        T = target(k)
        tol = tol_of(c) * R
        last = S - 1
        if k == K - 1:
            # Finish: play on to the clip's end, or until the duration is met.
            avail = last - s_in
            length = avail if T is None else min(avail, int(round(T - el)))
            miss = 0.0 if T is None else abs(el + length - T)
            if length >= mp and miss <= tol:
                heapq.heappush(heap, (cost + dpen * miss / max(tol, 1e-9), counter, (K, c, s_in, length, False),
                                      (state, ("end", s_in, s_in + length), back)))
                counter += 1
        rows = exits.get(c, ())
        if not rows:
            continue
        sas = [r[0] for r in rows]
        lo = _bisect_left(sas, s_in + mp)
        for sa, b, sb, tc in rows[lo:]:
            length = sa - s_in
            start = s_in
            if flex and T is not None and length > T - el:
                start = sa - int(round(T - el))  # a free start: begin where the duration is met
                length = sa - start
            if length < mp:
                continue
            el2 = el + length
            step = cost + tc + jpen
            piece = ("piece", start, sa, b, sb, tc)
            # Stay in this segment: only where this clip cannot give the duration itself
            # (else a library of near copies offers endless cheap detours).
            if T is not None and el2 < T - tol and el + (last - s_in) < T - tol and b in match[k]:
                heapq.heappush(heap, (step, counter, (k, b, sb, el2, False), (state, piece, back)))
                counter += 1
            # Or on to the next segment.
            if k + 1 < K and b in match[k + 1]:
                if T is None:
                    ok, miss = el2 >= min(min_seconds * R, 0.5 * S), 0.0
                else:
                    miss = abs(el2 - T)
                    ok = miss <= tol
                if ok:
                    heapq.heappush(heap, (step + dpen * miss / max(tol, 1e-9), counter, (k + 1, b, sb, 0, False),
                                          (state, piece, back)))
                    counter += 1
    return None


def _bisect_left(a, x):
    import bisect

    return bisect.bisect_left(a, x)


def _plan_of(found, segs, clips, feats, tolerance):
    cost, goal, back, states = found
    steps = []  # (state, action) from first to last
    node = back
    while node is not None:
        state, action, node = node
        steps.append((state, action))
    steps.reverse()
    pieces, junctions = [], []
    R = FEATURE_RATE
    for state, action in steps:
        k, c, s_in, el, flex = state
        f = feats[c]
        if action[0] == "piece":
            _, start, sa, b, sb, tc = action
            end = sa
        else:
            _, start, end = action
        pieces.append({"segment": k, "tag": segs[k].tag, "clip": c, "path": clips[c]["path"],
                       "label": clips[c]["label"], "start_frame": int(f.sample_frame(start)),
                       "end_frame": int(f.sample_frame(end)) if action[0] == "piece" else
                       int(min(f.sample_frame(end), f.frames - 1)),
                       "start_time": float(f.sample_time(start)), "end_time": float(f.sample_time(end)),
                       "seconds": (end - start) / R})
        if action[0] == "end":
            pieces[-1]["end_frame"] = int(f.frames - 1) if end >= f.samples - 1 else pieces[-1]["end_frame"]
        if action[0] == "piece":
            junctions.append({"from_piece": len(pieces) - 1, "to_piece": len(pieces),
                              "from_clip": c, "from_frame": int(f.sample_frame(sa)),
                              "to_clip": b, "to_frame": int(feats[b].sample_frame(sb)), "cost": float(tc)})
    segments = []
    for k, s in enumerate(segs):
        ps = [p for p in pieces if p["segment"] == k]
        c_last = ps[-1]["clip"]
        tol = float(tolerance) if tolerance is not None else max(feats[c_last].gait_cycle, 0.2)
        segments.append({"tag": s.tag, "requested": s.seconds, "planned": float(sum(p["seconds"] for p in ps)),
                         "tolerance": tol, "pieces": [pieces.index(p) for p in ps]})
    return Plan(pieces, junctions, segments, float(cost), states)


# -- stitching a plan --------------------------------------------------------------------

def stitch_plan(plan, read, *, blend_seconds=0.25, refine_seconds=0.1, method="warp", fps=None,
                meters_per_unit=None, **options):
    """Stitch a :class:`Plan`: each piece is read (``read(path) -> Motion``, once per
    file), cut to its frames with ``refine_seconds`` of room around each planned
    junction, renamed onto the first piece's joint names (:func:`conform`), and all are
    joined by one ``stitch.stitch`` call whose search (``search_seconds = 2 x
    refine_seconds``) re-finds each junction near the planned one with the stitch's own
    cost. ``options`` go to ``stitch.stitch``.

    Returns (StitchResult, report): the report has the plan, the pieces as stitched
    ("src_start"/"src_end" in file frames), per junction the stitch's transition (file
    frames of both clips) and its metrics over its part of the output (the stitch's
    measures split at the midpoints between junctions: peak acceleration over the
    frames the warp changed near it relative to the sources' peak, the largest plant
    constraint error), and each segment's duration in the output."""
    from .fitter import default_tolerance
    from .metrics import joint_accelerations
    from .stitch import stitch

    if len(plan.pieces) < 2:
        raise MocapfitError("a sequence of one piece needs no stitch: ask for two segments or a longer one")
    cache = {}
    motions, cuts = [], []
    for n, p in enumerate(plan.pieces):
        if p["path"] not in cache:
            cache[p["path"]] = read(p["path"])
        m = cache[p["path"]]
        ft = float(m.frame_time)
        r = int(np.ceil(refine_seconds / ft - 1e-9))
        L = max(int(round(blend_seconds / ft)), int(round(0.1 / ft)), 2)
        lo = p["start_frame"] - (r if n > 0 else 0)
        hi = p["end_frame"] + (L + r if n < len(plan.pieces) - 1 else 0)
        lo, hi = max(lo, 0), min(hi, m.num_frames - 1)
        cuts.append((lo, hi))
        motions.append(m[lo:hi + 1])
    base = motions[0].skeleton
    motions = [conform(m, base) for m in motions]
    res = stitch(motions, blend_seconds=blend_seconds, search_seconds=2 * refine_seconds, method=method, fps=fps,
                 meters_per_unit=meters_per_unit, **options)
    out_ft = float(res.motion.frame_time)
    src_ft = [float(m.frame_time) for m in motions]

    def file_frame(n, out_frame):
        return int(round(out_frame * out_ft / src_ft[n])) + cuts[n][0]

    F = res.motion.num_frames
    J = res.motion.num_joints
    acc = joint_accelerations(res.motion.world_positions()[:, :J], res.motion.frame_time)
    src_peak = res.metrics["output"]["peak_acceleration_sources"]
    mpu = meters_per_unit or res.units.get("meters_per_unit")
    tol = default_tolerance(res.motion, res.body_height, mpu)
    margin = max(2, int(round(0.1 / out_ft)))
    mids = [0] + [(a["out_end"] + b["out_start"]) // 2 for a, b in zip(res.transitions, res.transitions[1:])] + [F]
    lo_c, hi_c = res.changed_frames
    junctions = []
    for k, t in enumerate(res.transitions):
        part = np.zeros(F, bool)
        part[mids[k]:mids[k + 1]] = True
        win = np.zeros(F, bool)
        win[max(0, t["out_start"] - margin):min(F, t["out_end"] + margin)] = True
        if hi_c > lo_c:
            win[max(0, lo_c - 1):min(F, hi_c + 1)] |= part[max(0, lo_c - 1):min(F, hi_c + 1)]
        rows = np.flatnonzero(win) - 1
        rows = rows[(rows >= 0) & (rows < len(acc))]
        peak = float(acc[rows].max()) if len(rows) else 0.0
        errs = [c["error"] for c in res.constraints if part[c["frame"]]]
        err = float(max(errs)) if errs else 0.0
        pj = plan.junctions[k]
        a_n, b_n = pj["from_piece"], pj["to_piece"]
        junctions.append({
            "from": plan.pieces[a_n]["label"], "to": plan.pieces[b_n]["label"],
            "planned_from_frame": pj["from_frame"], "planned_to_frame": pj["to_frame"], "planned_cost": pj["cost"],
            "from_frame": file_frame(a_n, t["a_frame"]), "to_frame": file_frame(b_n, t["b_frame"]),
            "out_start": t["out_start"], "out_end": t["out_end"],
            "match_rms_pct_height": t["match_rms_pct_height"],
            "peak_acceleration": peak, "peak_acceleration_sources": src_peak,
            "acceleration_ratio": peak / src_peak if src_peak > 0 else float("inf"),
            "constraints": len(errs), "max_constraint_error": err,
            "max_constraint_error_pct_height": 100.0 * err / res.body_height,
            "plants_held": bool(err <= tol), "tolerance": tol,
        })
        if t.get("note"):
            junctions[-1]["note"] = t["note"]
    pieces = []
    for n, (p, s) in enumerate(zip(plan.pieces, res.segments)):
        pieces.append({**p, "src_start": file_frame(n, s["src_start"]), "src_end": file_frame(n, s["src_end"]),
                       "out_start": s["out_start"], "out_end": s["out_end"]})
    # A segment's output time: from its first piece's start (the blend into it
    # included) to the start of the blend out of its last piece.
    bounds = [0] + [t["out_start"] for t in res.transitions] + [F]
    segments = []
    for sg in plan.segments:
        a, b = sg["pieces"][0], sg["pieces"][-1]
        segments.append({**sg, "output_seconds": (bounds[b + 1] - bounds[a]) * out_ft})
    report = {"plan": plan.to_dict(), "pieces": pieces, "junctions": junctions, "segments": segments,
              "frames": int(F), "seconds": F * out_ft}
    return res, report
