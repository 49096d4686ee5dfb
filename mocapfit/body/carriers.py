"""What a motion has besides the body's performance: helper roots above the pelvis
(:func:`carriage`, :meth:`Carriage.restore`: commands work on the pelvis-rooted body and
put the helpers back) and leading calibration frames (:func:`calibration_frames`).

Arrays: translations ``(F, J, 3)`` (file units), rotations ``(F, J, 4)`` (x, y, z, w).
"""

from dataclasses import dataclass

import numpy as np

from mocapfit import quat
from mocapfit.errors import MocapfitError
from mocapfit.fk import forward_kinematics
from mocapfit.skeleton import DEFAULT_ROOT_CHANNELS

from .analysis import body_height, up_axis_index
from .anatomy import subtree_points
from .model import body_of


@dataclass(frozen=True, eq=False)
class Carriage:
    """How a motion carries the joints above its pelvis (and any joint outside the
    pelvis's subtree), so that commands can work on the body alone and put them back.

    skeleton: the full skeleton; body: the pelvis-rooted skeleton the commands see;
    keep: (Jb,) full joint index of each body joint (keep[0] is the pelvis); helpers:
    joints above the pelvis, root first; extras: other joints outside the body;
    translations/rotations: (F, J, 3)/(F, J, 4) the source's local values; mode:
    "none" (no helpers), "static" (helpers fixed in the world: carried as they are) or
    "follow" (the root bone carries root motion: on a new timeline its ground position
    follows the pelvis's, its height and rotation kept, as the source's root did);
    up: vertical axis index for "follow"."""

    skeleton: object
    body: object
    keep: np.ndarray
    helpers: tuple
    extras: tuple
    translations: np.ndarray
    rotations: np.ndarray
    mode: str
    up: int = 1
    follow_offset: np.ndarray = None  # (3,) root minus pelvis ground position (median)

    @property
    def identity(self):
        return self.mode == "none"

    def body_point(self, p):
        """The body skeleton's point column of the full skeleton's point ``p`` (None for a
        helper or extra joint and their End Sites)."""
        J, Jb = self.skeleton.num_joints, self.body.num_joints
        if self.identity:
            return int(p)
        if p < J:
            hit = np.flatnonzero(self.keep == p)
            return int(hit[0]) if len(hit) else None
        e = int(p) - J
        ends = self._body_ends()
        hit = np.flatnonzero(ends == e)
        return Jb + int(hit[0]) if len(hit) else None

    def full_point(self, q):
        """The full skeleton's point column of body point ``q``."""
        if self.identity:
            return int(q)
        Jb = self.body.num_joints
        return int(self.keep[q]) if q < Jb else self.skeleton.num_joints + int(self._body_ends()[q - Jb])

    def _body_ends(self):
        inside = np.zeros(self.skeleton.num_joints, dtype=bool)
        inside[self.keep] = True
        return np.flatnonzero(inside[self.skeleton.end_site_parents])

    def restore(self, body_motion, same_frames=False):
        """The full motion for a motion of the body skeleton: helpers as the source
        carried them, the pelvis local to its (helper) parent, body joints as given.

        same_frames: the body motion is on the source's timeline (fit): helpers and
        extras take the source's own values frame by frame; otherwise (stitch,
        retarget) static helpers their first frame's, a root-motion root the pelvis's
        ground path plus its offset, extras their first frame's."""
        if self.identity:
            return body_motion
        skel = self.skeleton
        F = body_motion.num_frames
        if same_frames and F != len(self.translations):
            raise MocapfitError("restore(same_frames=True) needs the source's frame count")
        if same_frames:
            t = self.translations.copy()
            r = self.rotations.copy()
        else:
            t = np.broadcast_to(self.translations[:1], (F,) + self.translations.shape[1:]).copy()
            r = np.broadcast_to(self.rotations[:1], (F,) + self.rotations.shape[1:]).copy()
        pel = int(self.keep[0])
        pw_t, pw_r = body_motion.translations[:, 0], body_motion.rotations[:, 0]
        if self.mode == "follow" and not same_frames:
            root = self.helpers[0]
            g = pw_t.copy()
            g[:, self.up] = 0.0
            t[:, root] = g + self.follow_offset
        t[:, self.keep[1:]] = body_motion.translations[:, 1:]
        r[:, self.keep[1:]] = body_motion.rotations[:, 1:]
        # The pelvis's parent frame from the helpers' (restored) values.
        par = int(skel.parents[pel])
        chain = skel.chain(par)
        sub = skel.replace(names=tuple(skel.names[j] for j in chain),
                           parents=np.arange(-1, len(chain) - 1), offsets=skel.offsets[chain],
                           end_site_parents=np.zeros(0, dtype=int), end_site_offsets=np.zeros((0, 3)),
                           channels=tuple(skel.channels[j] for j in chain))
        wp, wq = forward_kinematics(sub, t[:, chain], r[:, chain])
        hp, hq = wp[:, -1], wq[:, -1]
        t[:, pel] = quat.rotate(quat.conj(hq), pw_t - hp)
        r[:, pel] = quat.normalize(quat.mul(quat.conj(hq), pw_r))
        hint = None
        if body_motion.euler_hint is not None:
            hint = np.full((F, skel.num_joints, 3), np.nan)
            hint[:, self.keep] = body_motion.euler_hint
            static = np.allclose(hq, hq[:1]) and np.allclose(np.abs(hq[0, 3]), 1.0)
            if not static:
                hint[:, pel] = np.nan  # its local angles are not the body's world angles
        return body_motion.replace(skeleton=skel, translations=t, rotations=r, euler_hint=hint)


def carriage(motion, up=None):
    """``(body motion, Carriage)``: the motion on the pelvis-rooted body skeleton (the
    pelvis's world transform as its root; helper and extra joints dropped) and how to
    put them back. A motion whose root is the pelvis comes back as itself. up: the
    vertical axis index (0, 1 or 2) for a root-motion root, None to estimate it."""
    skel = motion.skeleton
    b = body_of(skel)
    pel = b.pelvis
    if pel is None or pel == 0:
        return motion, Carriage(skel, skel, np.arange(skel.num_joints), (), (), motion.translations,
                                motion.rotations, "none")
    keep = np.array([j for j in subtree_points(skel, pel) if j < skel.num_joints])
    new_of = np.full(skel.num_joints, -1)
    new_of[keep] = np.arange(len(keep))
    inside = new_of >= 0
    ends = np.flatnonzero(inside[skel.end_site_parents])
    chans = [skel.channels[j] for j in keep]
    if not any(c.endswith("position") for c in chans[0]):
        chans[0] = DEFAULT_ROOT_CHANNELS
    off = skel.offsets[keep].copy()
    body_skel = skel.replace(names=tuple(skel.names[j] for j in keep),
                             parents=np.array([-1] + [int(new_of[skel.parents[j]]) for j in keep[1:]]),
                             offsets=off, end_site_parents=new_of[skel.end_site_parents[ends]],
                             end_site_offsets=skel.end_site_offsets[ends], channels=tuple(chans))
    wp, wq = forward_kinematics(skel, motion.translations, motion.rotations)
    t = motion.translations[:, keep].copy()
    r = motion.rotations[:, keep].copy()
    t[:, 0], r[:, 0] = wp[:, pel], wq[:, pel]
    helpers = tuple(skel.chain(pel)[:-1])
    extras = tuple(j for j in range(skel.num_joints) if not inside[j] and j not in helpers)
    par = helpers[-1]
    moving = not (np.allclose(wp[:, par], wp[:1, par], atol=1e-9 * (1 + np.abs(wp[:, par]).max()))
                  and np.allclose(np.abs(np.sum(wq[:, par] * wq[:1, par], axis=-1)), 1.0, atol=1e-12))
    mode = "follow" if moving else "static"
    hint = None
    if motion.euler_hint is not None:
        hint = motion.euler_hint[:, keep].copy()
        if not (not moving and np.allclose(np.abs(wq[0, par, 3]), 1.0)):
            hint[:, 0] = np.nan  # world angles differ from the file's local ones
    body_motion = motion.replace(skeleton=body_skel, translations=t, rotations=r, euler_hint=hint)
    follow = None
    if mode == "follow":
        up = up_axis_index(motion) if up is None else up
        root = helpers[0]
        g = wp[:, pel].copy()
        g[:, up] = 0.0
        follow = np.median(motion.translations[:, root] - g, axis=0)
    return body_motion, Carriage(skel, body_skel, keep, helpers, extras, motion.translations, motion.rotations,
                                 mode, 1 if up is None else int(up), follow)


def calibration_frames(motion, positions=None, jump_ratio=2.5, min_jump=0.1, search=0.25):
    """How many leading frames of ``motion`` are a calibration pose (CMU's and many
    studios' T-pose frame 0): frames up to the largest jump of the body's pose (joint
    positions relative to the pelvis) within the first ``search`` of the clip, when that
    jump is at least ``min_jump`` body heights and ``jump_ratio`` times every later
    frame-to-frame change. 0 when there is none (or no body). positions: the motion's
    ``(F, J+E, 3)`` world positions with End Sites (file units), computed if None."""
    b = body_of(motion.skeleton)
    F = motion.num_frames
    if b.pelvis is None or F < 8:
        return 0
    pos = motion.world_positions(include_end_sites=True) if positions is None else positions
    rel = np.take(pos, b.body_points(), axis=1) - pos[:, b.pelvis:b.pelvis + 1]
    # The largest step per frame, (F-1,): np.linalg.norm's sums (x² + y²) + z², in its
    # order, and the square root of their maximum (the root is monotone: the same bits).
    step = np.diff(rel, axis=0)
    sq = step[..., 0] * step[..., 0] + step[..., 1] * step[..., 1] + step[..., 2] * step[..., 2]
    d = np.sqrt(sq.max(axis=1))
    n = max(1, int(search * F))
    k = int(np.argmax(d[:n]))
    rest = d[k + 1:]
    if not len(rest):
        return 0
    # The body height (a clip-wide measure) only for a jump that stands out.
    if d[k] >= jump_ratio * rest.max() and d[k] >= min_jump * body_height(motion, pos):
        return k + 1
    return 0
