import numpy as np

from mocapfit import quat
from mocapfit.formats.bvh import read_bvh

from conftest import FIXTURES


def test_oplus_ominus_round_trip_on_real_clip():
    m = read_bvh(FIXTURES / "cmu_02_03_run_mb.bvh")
    rng = np.random.default_rng(1)
    d = rng.normal(scale=0.3, size=(m.num_frames, m.num_joints + 1, 3))
    moved = m.oplus(d)
    assert np.abs(moved.ominus(m) - d).max() < 1e-12
    back = m.oplus(moved.ominus(m))
    assert np.abs(quat.align(back.rotations, moved.rotations) - moved.rotations).max() < 1e-12
    assert np.abs(back.translations - moved.translations).max() < 1e-12
    # ⊕ moves the root translation by slot 0 and nothing else's translation.
    assert np.allclose(moved.root_positions - m.root_positions, d[:, 0])
    assert np.array_equal(moved.translations[:, 1:], m.translations[:, 1:])


def test_slicing_keeps_arrays_in_step():
    m = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    s = m[10:20]
    assert s.num_frames == 10
    assert np.array_equal(s.rotations, m.rotations[10:20])
    assert np.array_equal(s.euler_hint, m.euler_hint[10:20])
    assert s.frame_time == m.frame_time
    assert m[5].num_frames == 1 and np.array_equal(m[5].translations[0], m.translations[5])


def test_repr_is_a_summary_not_the_arrays():
    m = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    assert repr(m) == "<Motion 344 frames x 31 joints at 120 fps (2.858 s), units unknown, up unknown>"
    assert repr(m.skeleton) == "<Skeleton 31 joints (root 'Hips'), 7 End Sites>"
    assert repr(m.replace(meters_per_unit=0.01, up_axis="Y")).endswith("0.01 m/unit, up Y>")


def test_fk_in_blocks_equals_one_block_and_independent_matrices(monkeypatch):
    """FK runs over blocks of frames into one result: the block size changes no bit, and
    the result is each joint's chain of 4x4 matrices multiplied out frame by frame."""
    from mocapfit import fk

    m = read_bvh(FIXTURES / "cmu_131_01_startwalkstop_max.bvh")  # mixed ZYX/ZXY orders
    s, t, r = m.skeleton, m.translations, m.rotations
    whole = (fk.world_positions(s, t, r, True), *fk.forward_kinematics(s, t, r), *fk._chain(s.parents, t, r))
    monkeypatch.setattr(fk, "CHUNK_FRAMES", 37)  # uneven last block
    blocks = (fk.world_positions(s, t, r, True), *fk.forward_kinematics(s, t, r), *fk._chain(s.parents, t, r))
    for a, b in zip(whole, blocks):
        assert a.shape == b.shape and np.array_equal(a, b)
    pos, wq, wm = whole[0], whole[2], whole[4]
    assert np.array_equal(pos[:, : s.num_joints], whole[1]) and np.array_equal(whole[1], whole[3])
    for f in (0, 100, m.num_frames - 1):
        world = []
        for j, p in enumerate(s.parents):
            local = np.eye(4)
            local[:3, :3] = quat.to_matrix(r[f, j])
            local[:3, 3] = t[f, j]
            world.append(local if p < 0 else world[p] @ local)
        world = np.array(world)
        assert np.abs(world[:, :3, 3] - pos[f, : s.num_joints]).max() < 1e-12
        assert np.abs(world[:, :3, :3] - wm[f]).max() < 1e-14
        assert np.abs(world[:, :3, :3] - quat.to_matrix(wq[f])).max() < 1e-14
        ends = np.einsum("eab,eb->ea", world[s.end_site_parents, :3, :3], s.end_site_offsets)
        assert np.abs(ends + world[s.end_site_parents, :3, 3] - pos[f, s.num_joints:]).max() < 1e-12


def test_fk_local_matrices_are_quat_to_matrix():
    from mocapfit import fk

    r = quat.normalize(np.random.default_rng(3).normal(size=(50, 7, 4)))
    assert np.array_equal(fk._local_matrices(r), np.transpose(quat.to_matrix(r), (1, 2, 3, 0)))


def test_fk_of_some_joints_is_the_whole_computation_at_them():
    """``world_points_and_rotations(joints=)`` (a fit's levels, the stitch's foot poses):
    at the chains asked for, and the End Sites below them, the whole computation's bits;
    NaN at every other joint. Both block paths (short batches compose a depth level per
    call, long ones joint by joint)."""
    from mocapfit import fk
    from mocapfit.body import point_index

    walk = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    skel = walk.skeleton
    feet = [point_index(skel, n) for n in ("LeftToeBase", "RightFoot")]
    chains = fk.ancestors(skel.parents, feet)
    assert 0 < len(chains) < skel.num_joints
    ends = [skel.num_joints + e for e, p in enumerate(skel.end_site_parents) if p in set(chains.tolist())]
    for frames in (slice(0, 40), slice(0, 300)):
        T, R = walk.translations[frames], walk.rotations[frames]
        whole_p, whole_q = fk.world_points_and_rotations(skel, T, R)
        part_p, part_q = fk.world_points_and_rotations(skel, T, R, chains)
        keep = np.concatenate([chains, ends]).astype(int)
        assert np.array_equal(part_p[:, keep], whole_p[:, keep]) and np.array_equal(part_q[:, chains], whole_q[:, chains])
        others = np.setdiff1d(np.arange(skel.num_joints), chains)
        assert np.isnan(part_p[:, others]).all() and np.isnan(part_q[:, others]).all()


def test_points_reusing_a_reference_of_other_frames_computes_them():
    """A reference whose frames match none of the motion's rows (the fit's kept rows
    outside the exact pass's region) gives nothing; the rows are computed."""
    from mocapfit.fk import points_reusing

    walk = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    sub = walk[10:20]
    ref = walk[100:110]
    got = points_reusing(sub, (ref, ref.world_positions(include_end_sites=True), np.arange(100, 110)),
                         frames=np.arange(10, 20))
    assert np.array_equal(got, sub.world_positions(include_end_sites=True))
