"""Forward kinematics, vectorised over frames (a short loop over joints).

Frames are processed in blocks of ``CHUNK_FRAMES`` written into a preallocated result:
the scratch (local and world rotation matrices, joint-major) is a few tens of MB
whatever the clip's length, so peak memory is the result plus a constant and the cost
per frame does not grow with the clip (no page faults on gigabytes of temporaries).
Each block runs the same numpy operations the whole clip would, so results do not
depend on the block size (bit for bit).
"""

import numpy as np


# Frames per block: 2048 frames x 31 joints of 3x3 doubles is 4.6 MB per scratch array
# (measured fastest of 1k-16k; a whole 100k-frame clip at once is 1.4x slower per frame).
CHUNK_FRAMES = 2048
# A shorter clip runs in about this many blocks (of at least MIN_CHUNK_FRAMES), so that
# the scratch (about 12x a block's share of the result) stays within twice the result:
# 2752 frames in blocks of 344 cost the same time as one of 2048 (16-17 ms).
BLOCKS_PER_CLIP = 8
MIN_CHUNK_FRAMES = 256


def _blocks(frames, chunk=None):
    """(start, stop) frame ranges of the blocks of a ``frames``-frame computation."""
    chunk = chunk or min(CHUNK_FRAMES, max(MIN_CHUNK_FRAMES, -(-frames // BLOCKS_PER_CLIP)))
    return [(f0, min(f0 + chunk, frames)) for f0 in range(0, frames, chunk)] or [(0, 0)]


def _local_matrices(rotations, m=None):
    """Rotation matrices ``(J, 3, 3, f)`` (joint, row, column, frame) of quaternions
    ``(f, J, 4)``: ``quat.to_matrix``'s formula, element for element, laid out so that
    each element of a joint is one contiguous run over frames (written into ``m`` when
    given)."""
    x, y, z, w = np.ascontiguousarray(np.transpose(rotations, (2, 1, 0)))
    m = np.empty(x.shape[:1] + (3, 3) + x.shape[1:]) if m is None else m
    m[:, 0, 0] = 1 - 2 * (y * y + z * z)
    m[:, 0, 1] = 2 * (x * y - z * w)
    m[:, 0, 2] = 2 * (x * z + y * w)
    m[:, 1, 0] = 2 * (x * y + z * w)
    m[:, 1, 1] = 1 - 2 * (x * x + z * z)
    m[:, 1, 2] = 2 * (y * z - x * w)
    m[:, 2, 0] = 2 * (x * z - y * w)
    m[:, 2, 1] = 2 * (y * z + x * w)
    m[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return m


# A block of at most this many frames composes a whole depth level of joints per numpy
# call (gathered, then scattered): on the IK's batches of a few tens of frames the cost
# is the calls, not the arithmetic; longer blocks compose joint by joint in place.
# (Measured on a 31-joint skeleton: 0.5x the joint loop's time at 40 frames, 0.65x at
# 128, slower from about 256.)
LEVEL_FRAMES = 128


def _levels(parents, joints):
    """((joints (n,), their parents (n,)) per depth below the root, top down) of the
    joints ``joints`` (a tuple, closed under parents; None: all) of ``parents`` (a tuple)."""
    depth = {}
    for j in range(len(parents)) if joints is None else joints:
        depth[j] = 0 if parents[j] < 0 else depth[parents[j]] + 1
    out = []
    for d in range(1, max(depth.values(), default=0) + 1):
        js = np.array([j for j in depth if depth[j] == d], dtype=np.intp)
        out.append((js, np.asarray(parents, dtype=np.intp)[js]))
    return tuple(out)


def _levels_of(parents, joints):
    """``_levels`` of arrays, kept by their bytes (the IK asks for the same few joint
    sets on every small batch it composes); the oldest forgotten beyond ``LEVELS_KEPT``."""
    key = (np.asarray(parents).tobytes(), None if joints is None else np.asarray(joints).tobytes())
    got = _LEVELS.get(key)
    if got is None:
        if len(_LEVELS) >= LEVELS_KEPT:
            _LEVELS.pop(next(iter(_LEVELS)))
        got = _LEVELS[key] = _levels(tuple(int(p) for p in parents),
                                     None if joints is None else tuple(int(j) for j in joints))
    return got


LEVELS_KEPT = 64
_LEVELS = {}


def _chain_block(parents, translations, rotations, joints=None):
    """World positions ``(J, 3, f)`` and rotation matrices ``(J, 3, 3, f)`` of one block
    of frames (``translations (f, J, 3)``, ``rotations (f, J, 4)``); joints: None (all),
    or the sorted joints wanted, closed under parents (the others are left NaN).

    Component-major: a joint's 3x3 product is nine multiply-adds over runs of frames
    (numpy's stacked matmul costs about 160 ns per 3x3 product, four times more). Each
    element is the plain left-to-right sum ``a0 b0 + a1 b1 + a2 b2``."""
    if rotations.shape[0] <= LEVEL_FRAMES:
        return _chain_levels(parents, translations, rotations, joints)
    local_m = _local_matrices(rotations)
    local_t = np.ascontiguousarray(np.transpose(translations, (1, 2, 0)))
    if joints is None:
        world_m, world_p = np.empty_like(local_m), np.empty_like(local_t)
    else:
        world_m, world_p = np.full_like(local_m, np.nan), np.full_like(local_t, np.nan)
    world_m[0] = local_m[0]
    world_p[0] = local_t[0]
    tmp_m = np.empty(local_m.shape[1:])
    tmp_p = np.empty(local_t.shape[1:])
    for j in (range(1, len(parents)) if joints is None else joints[joints > 0]):
        p = parents[j]
        P, L, W = world_m[p], local_m[j], world_m[j]
        np.multiply(P[:, 0:1], L[0:1], out=W)
        W += np.multiply(P[:, 1:2], L[1:2], out=tmp_m)
        W += np.multiply(P[:, 2:3], L[2:3], out=tmp_m)
        T, out = local_t[j], world_p[j]
        np.multiply(P[:, 0], T[0], out=out)
        out += np.multiply(P[:, 1], T[1], out=tmp_p)
        out += np.multiply(P[:, 2], T[2], out=tmp_p)
        out += world_p[p]
    return world_p, world_m


def _chain_levels(parents, translations, rotations, joints=None):
    """``_chain_block`` a depth level of joints per numpy call, on 3x4 affine blocks
    ``[rotation | position]`` (J, 3, 4, f): a joint's world block is its parent's
    rotation times its local block, the parent's position added to the last column. The
    same products and sums per element as the joint loop (same bits); returns views of
    the blocks."""
    f, J = rotations.shape[:2]
    local = np.empty((J, 3, 4, f))
    _local_matrices(rotations, local[:, :, :3])
    local[:, :, 3] = np.transpose(translations, (1, 2, 0))
    world = np.empty_like(local) if joints is None else np.full_like(local, np.nan)
    world[0] = local[0]
    for js, ps in _levels_of(parents, joints):
        P, L = world[ps], local[js]
        W = P[:, :, 0:1] * L[:, 0:1]
        W += P[:, :, 1:2] * L[:, 1:2]
        W += P[:, :, 2:3] * L[:, 2:3]
        W[:, :, 3] += P[:, :, 3]
        world[js] = W
    return world[:, :, 3], world[:, :, :3]


def _chain(parents, translations, rotations, joints=None):
    """World positions (F, J, 3) and world rotation matrices (F, J, 3, 3) (of ``joints``
    only, see ``_chain_block``)."""
    F, J = translations.shape[:2]
    world_p = np.empty((F, J, 3))
    world_m = np.empty((J, F, 3, 3))  # joint-major, returned as a frame-major view
    for f0, f1 in _blocks(F):
        wp, wm = _chain_block(parents, translations[f0:f1], rotations[f0:f1], joints)
        world_p[f0:f1] = np.transpose(wp, (2, 0, 1))
        world_m[:, f0:f1] = np.transpose(wm, (0, 3, 1, 2))
    return world_p, world_m.transpose(1, 0, 2, 3)  # np.moveaxis(world_m, 0, 1)


def world_transforms(skeleton, translations, rotations, joints=None):
    """World positions (F, J, 3) and world rotation matrices (F, J, 3, 3) (column
    vectors: ``p_world = R @ p_local + t``). joints: None, or the joints wanted (sorted,
    closed under parents, e.g. ``ancestors``): the others are NaN, and the cost is theirs
    alone (the IK reads only the chains of the points it places)."""
    return _chain(skeleton.parents, translations, rotations, None if joints is None else np.asarray(joints))


def ancestors(parents, joints):
    """(n,) sorted: ``joints`` and every joint above them (the root included)."""
    keep = np.zeros(len(parents), dtype=bool)
    for j in joints:
        j = int(j)
        while j >= 0 and not keep[j]:
            keep[j] = True
            j = int(parents[j])
    return np.flatnonzero(keep)


# quat.mul's terms per component of a * b (x, y, z, w = 0..3): the first product, then
# (add or subtract, a's component, b's component) in its order.
_ADD, _SUB = np.add, np.subtract
_HAMILTON = (((3, 0), (_ADD, 0, 3), (_ADD, 1, 2), (_SUB, 2, 1)),
             ((3, 1), (_SUB, 0, 2), (_ADD, 1, 3), (_ADD, 2, 0)),
             ((3, 2), (_ADD, 0, 1), (_SUB, 1, 0), (_ADD, 2, 3)),
             ((3, 3), (_SUB, 0, 0), (_SUB, 1, 1), (_SUB, 2, 2)))


# _HAMILTON's 16 products term-major (term r of component k at 4 r + k): a's and b's
# components and the signs (16, 1, 1) they are summed with.
_H_A = np.array([t[r][0] if r == 0 else t[r][1] for r in range(4) for t in _HAMILTON])
_H_B = np.array([t[r][1] if r == 0 else t[r][2] for r in range(4) for t in _HAMILTON])
_H_SIGN = np.array([1.0 if r == 0 or t[r][0] is _ADD else -1.0 for r in range(4) for t in _HAMILTON])[:, None, None]


def _world_rotations_into(parents, rotations, out, joints=None):
    """World rotations of one block ``rotations (f, J, 4)`` into ``out (f, J, 4)``.
    Component-major while composing: each joint's product is ``quat.mul``'s formula,
    term for term (the same bits), on contiguous runs of frames, with no per-joint
    reshaping (the IK composes small batches, where that overhead was the cost)."""
    q = np.ascontiguousarray(np.transpose(rotations, (2, 1, 0)))  # (4, J, f)
    world = (np.empty_like if joints is None else lambda a, dtype: np.full_like(a, np.nan, dtype=dtype))(
        q, dtype=np.result_type(q, 1.0))
    world[:, 0] = q[:, 0]
    if q.shape[2] <= LEVEL_FRAMES:  # a depth level per call, the same terms (see _chain_block)
        # All four components at once: a term subtracted is its negation added (the
        # same bits in IEEE arithmetic).
        for js, ps in _levels_of(parents, joints):
            t = world[:, ps][_H_A] * q[:, js][_H_B]  # (16, n, f): term-major, then component
            t *= _H_SIGN
            c = t[0:4] + t[4:8]
            c += t[8:12]
            c += t[12:16]
            world[:, js] = c
        out[...] = np.transpose(world, (2, 1, 0))
        return
    tmp = np.empty(q.shape[2:], dtype=world.dtype)
    for j in (range(1, q.shape[1]) if joints is None else joints[joints > 0]):
        a, b = tuple(world[:, parents[j]]), tuple(q[:, j])
        for c, (i0, j0), *rest in zip(world[:, j], *zip(*_HAMILTON)):
            np.multiply(a[i0], b[j0], out=c)
            for op, i, m in rest:  # left to right, as quat.mul sums
                op(c, np.multiply(a[i], b[m], out=tmp), out=c)
    out[...] = np.transpose(world, (2, 1, 0))


def world_rotations(parents, rotations, joints=None):
    """World rotations (F, J, 4): each joint's local rotation composed down its chain
    (joints: as for ``world_transforms``)."""
    rotations = np.asarray(rotations)
    out = np.empty(rotations.shape, dtype=np.result_type(rotations, float))
    joints = None if joints is None else np.asarray(joints)
    for f0, f1 in _blocks(len(rotations)):
        _world_rotations_into(parents, rotations[f0:f1], out[f0:f1], joints)
    return out


def forward_kinematics(skeleton, translations, rotations):
    """World transforms of every joint.

    translations: (F, J, 3) local translations; rotations: (F, J, 4) local unit
    quaternions (x, y, z, w). Returns world positions (F, J, 3) and world rotations
    (F, J, 4). Joint j's world rotation is R_parent · r_j and its position
    P_parent + R_parent · t_j.
    """
    F, J = translations.shape[:2]
    world_p = np.empty((F, J, 3))
    world_q = np.empty(rotations.shape, dtype=np.result_type(rotations, float))
    for f0, f1 in _blocks(F):
        wp, _ = _chain_block(skeleton.parents, translations[f0:f1], rotations[f0:f1])
        world_p[f0:f1] = np.transpose(wp, (2, 0, 1))
        _world_rotations_into(skeleton.parents, rotations[f0:f1], world_q[f0:f1])
    return world_p, world_q


def _points_block(skeleton, translations, rotations, include_end_sites, joints=None):
    """World positions ``(f, J, 3)``, or ``(f, J+E, 3)`` with the End Sites appended,
    of one block of frames (of ``joints`` only and the End Sites below them, NaN
    elsewhere: see ``_chain_block``)."""
    wp, wm = _chain_block(skeleton.parents, translations, rotations, joints)
    par = skeleton.end_site_parents if include_end_sites else np.zeros(0, dtype=int)
    J = wp.shape[0]
    out = np.empty((wp.shape[2], J + len(par), 3))
    out[:, :J] = np.transpose(wp, (2, 0, 1))
    if len(par):
        m, off = wm[par], skeleton.end_site_offsets[:, None, :, None]  # (E, 3, 3, f), (E, 1, 3, 1)
        ends = m[:, :, 0] * off[:, :, 0]
        ends += m[:, :, 1] * off[:, :, 1]
        ends += m[:, :, 2] * off[:, :, 2]
        ends += wp[par]
        out[:, J:] = np.transpose(ends, (2, 0, 1))
    return out


def world_positions(skeleton, translations, rotations, include_end_sites=False):
    """World positions (F, J, 3), or (F, J+E, 3) with the End Sites appended."""
    F, J = translations.shape[:2]
    out = np.empty((F, J + (len(skeleton.end_site_parents) if include_end_sites else 0), 3))
    for f0, f1 in _blocks(F):
        out[f0:f1] = _points_block(skeleton, translations[f0:f1], rotations[f0:f1], include_end_sites)
    return out


def world_points_and_rotations(skeleton, translations, rotations, joints=None, rotation_joints=None):
    """World positions with the End Sites ``(F, J+E, 3)`` and world rotations
    ``(F, J, 4)`` in one pass over the frames: ``world_positions(..., True)``'s and
    ``forward_kinematics``'s arrays, bit for bit. joints: None, or the joints wanted
    (sorted, closed under parents, e.g. ``ancestors``): the others, and the End Sites
    below them, are NaN, and the cost is theirs alone (a fit's levels read only the
    chains of the constrained points). rotation_joints: the joints whose rotations are
    wanted, if fewer (the same form; the stitch's clips: every position, the feet's
    rotations)."""
    F, J = translations.shape[:2]
    joints = None if joints is None else np.asarray(joints)
    rotation_joints = joints if rotation_joints is None else np.asarray(rotation_joints)
    points = np.empty((F, J + len(skeleton.end_site_parents), 3))
    world_q = np.empty(rotations.shape, dtype=np.result_type(rotations, float))
    for f0, f1 in _blocks(F):
        points[f0:f1] = _points_block(skeleton, translations[f0:f1], rotations[f0:f1], True, joints)
        _world_rotations_into(skeleton.parents, rotations[f0:f1], world_q[f0:f1], rotation_joints)
    return points, world_q


def same_poses(translations, rotations, ref_translations, ref_rotations):
    """(F,) bool: the frames whose local pose equals ``ref``'s bit for bit (their world
    transforms are then the same bits too: FK is per frame). Arrays ``(F, J, 3)`` and
    ``(F, J, 4)`` of the same shapes."""
    def same(a, b):
        a, b = np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float)
        return (a.view(np.int64) == b.view(np.int64)).reshape(len(a), a[0].size if len(a) else 0).all(axis=1)
    return same(translations, ref_translations) & same(rotations, ref_rotations)


def points_reusing(motion, *refs, frames=None):
    """``motion``'s world positions with End Sites ``(F, J+E, 3)``, forward kinematics
    only at the frames whose local pose differs from every reference's. Each of ``refs``
    is (a Motion of the same skeleton, its known positions ``(F', J+E, 3)``) or that and
    its rows' frames ``(F',)``; ``frames (F,)`` numbers ``motion``'s rows the same way
    (default 0..F-1 for both). A row takes the points of the first reference row of its
    frame whose pose is the same bits. The cost follows what changed; the result is the
    full computation's bit for bit. (Rows are gathered with ``np.take`` into the result
    or copied under a mask: a fancy-indexed copy of a long clip's points costs more than
    its forward kinematics.)"""
    F = len(motion.translations)
    out = np.empty((F, len(motion.skeleton.parents) + len(motion.skeleton.end_site_parents), 3))
    done = np.zeros(F, dtype=bool)
    for ref, ref_points, *ref_frames in refs:
        if frames is None and not ref_frames:  # row f is frame f in both
            # Only the span of rows no earlier reference gave (views, no gathered copies).
            left = np.flatnonzero(~done[:min(F, len(ref.translations))])
            if not len(left):
                continue
            a, b = int(left[0]), int(left[-1]) + 1
            same = same_poses(motion.translations[a:b], motion.rotations[a:b], ref.translations[a:b],
                              ref.rotations[a:b]) & ~done[a:b]
            np.copyto(out[a:b], ref_points[a:b], where=same[:, None, None])
            done[a:b] |= same
            continue
        rows, src = _matching_rows(np.arange(F) if frames is None else np.asarray(frames),
                                   ref_frames[0] if ref_frames else np.arange(len(ref.translations)), ~done)
        n = len(rows)
        if n and rows[-1] - rows[0] == n - 1 and (n == 1 or (np.diff(src) == 1).all()):
            # One run of rows matching one run of reference rows: views, not gathered copies.
            (r0, r1), (s0, s1) = (rows[0], rows[0] + n), (src[0], src[0] + n)
            same = same_poses(motion.translations[r0:r1], motion.rotations[r0:r1], ref.translations[s0:s1],
                              ref.rotations[s0:s1])
            np.copyto(out[r0:r1], ref_points[s0:s1], where=same[:, None, None])
            done[r0:r1] |= same
            continue
        same = same_poses(np.take(motion.translations, rows, axis=0), np.take(motion.rotations, rows, axis=0),
                          np.take(ref.translations, src, axis=0), np.take(ref.rotations, src, axis=0))
        out[rows[same]] = np.take(ref_points, src[same], axis=0)
        done[rows[same]] = True
    todo = np.flatnonzero(~done)
    if len(todo) == F:  # nothing reused: the fresh array, not a copy of it (out's pages untouched)
        return world_positions(motion.skeleton, motion.translations, motion.rotations, True)
    if len(todo):
        out[todo] = world_positions(motion.skeleton, np.take(motion.translations, todo, axis=0),
                                    np.take(motion.rotations, todo, axis=0), True)
    return out


def _matching_rows(frames, ref_frames, wanted):
    """(rows, src): the rows of ``frames`` (F,) among ``wanted (F,) bool`` whose frame is
    one of ``ref_frames`` (F',) and, for each, the reference row of that frame."""
    order = np.argsort(ref_frames, kind="stable")
    rows = np.flatnonzero(wanted)
    if not len(ref_frames):
        return rows[:0], rows[:0]
    at = np.clip(np.searchsorted(ref_frames, frames[rows], sorter=order), 0, len(ref_frames) - 1)
    src = order[at]
    found = ref_frames[src] == frames[rows]
    return rows[found], src[found]
