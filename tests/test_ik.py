"""IK: closed-form two-bone limbs, the damped-least-squares torso, joint limits."""

from pathlib import Path

import numpy as np
import pytest

from mocapfit import quat
from mocapfit.body import limbs, topology
from mocapfit.body.analysis import body_height
from mocapfit.fitting import ik, limits
from mocapfit.fitting.constraints import Constraint
from mocapfit.fitting.fitter import _joint_weights
from mocapfit.formats import load_motion

FIX = Path(__file__).resolve().parents[1] / "fixtures"


@pytest.fixture(scope="module")
def walk():
    m = load_motion(FIX / "cmu_02_01_walk_mb_bartekk.bvh")
    return m[1:]  # frame 0 is CMU's T-pose calibration frame


def _settings(m, lim=None, tol=1e-10):
    h = body_height(m)
    return ik.Settings(tolerance=tol, length=h, joint_weights=_joint_weights(m.skeleton, None, h), limits=lim)


def _limb(m, name):
    return limbs.limb_of_point(m.skeleton, m.skeleton.index(name))


def test_limbs_are_found_from_the_hierarchy(walk):
    s = walk.skeleton
    names = sorted(tuple(s.names[i] for i in lb) for lb in limbs.find_limbs(s))
    assert names == [("LeftArm", "LeftForeArm", "LeftHand"), ("LeftUpLeg", "LeftLeg", "LeftFoot"),
                     ("RightArm", "RightForeArm", "RightHand"), ("RightUpLeg", "RightLeg", "RightFoot")]
    # Toe and End Sites below the ankle use the leg; the head has no limb.
    assert _limb(walk, "LeftToeBase") == _limb(walk, "LeftFoot")
    assert limbs.limb_of_point(s, topology.point_index(s, "LeftToeBase_End")) == _limb(walk, "LeftFoot")
    assert _limb(walk, "Head") is None
    # A classic Biovision skeleton: collar bones are not the shoulder.
    bio = load_motion(FIX / "bartekk_example_wisc_classic.bvh").skeleton
    arms = [tuple(bio.names[i] for i in lb) for lb in limbs.find_limbs(bio) if "Arm" in bio.names[lb[1]]]
    assert ("LeftUpArm", "LeftLowArm", "LeftHand") in arms


def test_two_bone_reaches_reachable_targets(walk):
    m = walk
    rng = np.random.default_rng(0)
    for name in ("LeftFoot", "RightHand", "LeftToeBase"):
        p = m.skeleton.index(name)
        lb = limbs.limb_of_point(m.skeleton, p)
        pts = m.world_positions(True)
        hip = pts[:, lb[0]]
        reach = np.linalg.norm(pts[:, lb[1]] - hip, axis=-1) + np.linalg.norm(pts[:, p] - pts[:, lb[1]], axis=-1)
        d = rng.normal(size=(m.num_frames, 3))
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        target = hip + d * (rng.uniform(0.35, 0.97, m.num_frames) * reach)[:, None]
        hinge = {(h.upper, h.mid, h.end): h for h in limits.find_hinges(m)}[lb]
        st = ik._State(m.skeleton, m.translations, m.rotations)
        ik.solve_limb(st, lb, p, target, hinge.axis)
        got = st.world()[0][:, p]
        assert np.isfinite(st.R).all()
        assert np.abs(got - target).max() < 1e-9
        # The hip does not move and the knee/elbow bends forwards in every frame.
        assert np.abs(st.world()[1][:, lb[0]] - hip).max() < 1e-12
        assert limits.bend_angle(m.skeleton, st.R, hinge).min() >= -1e-9


def test_two_bone_clamps_unreachable_targets_to_the_straight_limb(walk):
    m = walk[:50]
    p = m.skeleton.index("LeftFoot")
    lb = limbs.limb_of_point(m.skeleton, p)
    pts = m.world_positions(True)
    hip, knee, ankle = pts[:, lb[0]], pts[:, lb[1]], pts[:, p]
    L = np.linalg.norm(knee - hip, axis=-1) + np.linalg.norm(ankle - knee, axis=-1)
    direction = np.array([0.3, -1.0, 0.4]) / np.linalg.norm([0.3, -1.0, 0.4])
    target = hip + 2.0 * L[:, None] * direction
    target[0] = hip[0]  # degenerate: the target on the hip itself
    st = ik._State(m.skeleton, m.translations, m.rotations)
    ik.solve_limb(st, lb, p, target, limits.find_hinges(m)[0].axis)
    assert np.isfinite(st.R).all()
    out = st.world()[0]
    straight = np.linalg.norm(out[1:, p] - out[1:, lb[0]], axis=-1)
    assert np.abs(straight - L[1:]).max() < 1e-9  # fully extended
    along = (out[1:, p] - out[1:, lb[0]]) / straight[:, None]
    assert np.abs(along - direction).max() < 1e-9  # and pointing at the target
    # The nearest reachable point: the residual is the excess distance.
    assert np.allclose(np.linalg.norm(out[1:, p] - target[1:], axis=-1), L[1:], atol=1e-9)
    assert np.isfinite(out[0]).all()


def test_batch_solve_meets_all_constraints_of_a_frame_together(walk):
    m = walk[100:140]
    s = m.skeleton
    pts = m.world_positions(True)
    lf, rh, head, ltoe = (s.index(n) for n in ("LeftFoot", "RightHand", "Head", "LeftToeBase"))
    frame_cs = []
    for f in range(m.num_frames):
        frame_cs.append([
            Constraint(lf, f, pts[0, lf] + [0.0, 0.0, 0.3]),  # a strict plant, slightly moved
            Constraint(ltoe, f, pts[0, ltoe] + [0.0, 0.0, 0.3]),
            Constraint(rh, f, pts[f, rh] + [1.2, 0.9, 0.0]),
            Constraint(head, f, pts[f, head] + [0.0, -0.4, 0.2]),
        ])
    T, R, errs = ik.solve(m, frame_cs, _settings(m, limits.default_limits(m), tol=1e-6))
    assert np.isfinite(R).all() and np.isfinite(T).all()
    worst = max(max(e[0] for e in fe.values()) for fe in errs)
    assert worst < 1e-5
    out = m.replace(translations=T, rotations=R).world_positions(True)
    assert np.abs(out[:, lf] - (pts[0, lf] + [0, 0, 0.3])).max() < 1e-5
    # Nearest the current pose: joints no constraint involves are untouched.
    free = [s.index(n) for n in ("LeftArm", "LeftForeArm", "RightUpLeg", "RightLeg")]
    assert np.abs(R[:, free] - m.rotations[:, free]).max() < 1e-12


def test_root_moves_when_the_legs_cannot_reach(walk):
    m = walk[10:20]
    s = m.skeleton
    lf, rf = s.index("LeftFoot"), s.index("RightFoot")
    pts = m.world_positions(True)
    up = np.array([0.0, 1.0, 0.0])
    cs = [[Constraint(lf, f, pts[f, lf] - 2.5 * up), Constraint(rf, f, pts[f, rf] - 2.5 * up)]
          for f in range(m.num_frames)]
    T, R, errs = ik.solve(m, cs, _settings(m, limits.default_limits(m), tol=1e-6))
    assert max(max(e[0] for e in fe.values()) for fe in errs) < 1e-5
    assert np.all(T[:, 0, 1] < m.translations[:, 0, 1] - 0.5)  # the hips came down


def test_unreachable_target_gives_the_nearest_pose_and_a_residual(walk):
    m = walk[:5]
    s = m.skeleton
    rh = s.index("RightHand")
    pts = m.world_positions(True)
    lf, rf = s.index("LeftFoot"), s.index("RightFoot")
    # Both feet planted where they are: the body cannot walk to a hand target 100 away.
    cs = [[Constraint(rh, f, pts[f, rh] + [100.0, 0.0, 0.0]), Constraint(lf, f, pts[f, lf]),
           Constraint(rf, f, pts[f, rf])] for f in range(m.num_frames)]
    T, R, errs = ik.solve(m, cs, _settings(m, limits.default_limits(m), tol=1e-6))
    assert np.isfinite(T).all() and np.isfinite(R).all()
    res = np.array([fe[rh][0] for fe in errs])
    assert np.all(res > 30) and np.all(res < 100)  # closer than before, never diverging
    # The arm ends straight, pointing at the target.
    out = m.replace(translations=T, rotations=R).world_positions(True)
    a, e, w = s.index("RightArm"), s.index("RightForeArm"), rh
    u1 = out[:, e] - out[:, a]
    u2 = out[:, w] - out[:, e]
    cosang = np.sum(u1 * u2, -1) / np.linalg.norm(u1, axis=-1) / np.linalg.norm(u2, axis=-1)
    assert np.all(cosang > 1 - 1e-9)


def test_joint_limits_hold_after_ik(walk):
    m = walk[200:230]
    s = m.skeleton
    lim = limits.default_limits(m)
    la = s.index("LeftArm")
    lim.max_angle[la] = np.radians(10.0)
    lim.from_source[la] = True
    sp = s.index("Spine")
    lim.max_angle[sp] = np.radians(5.0)  # from the rest pose
    # The source's spine may already exceed the rest bound; start inside the limits.
    start = limits.enforce(s, m.rotations, lim, m.rotations)
    m2 = m.replace(rotations=start)
    lh, lf = s.index("LeftHand"), s.index("LeftFoot")
    pts = m2.world_positions(True)
    cs = [[Constraint(lh, f, pts[f, lh] + [0.0, 3.0, 2.0]), Constraint(lf, f, pts[f, lf] + [0.0, 2.0, 1.5])]
          for f in range(m.num_frames)]
    T, R, errs = ik.solve(m2, cs, _settings(m, lim, tol=1e-6), source_rotations=m.rotations)
    ex, back = limits.violations(s, R, lim, m.rotations)
    assert ex < 1e-9 and back < 1e-9
    assert np.isfinite(R).all()
    # The foot, free of limits, is still met exactly; the hand as well as the bound allows.
    assert max(fe[lf][0] for fe in errs) < 1e-5


def test_knees_never_bend_backwards_even_from_a_straight_start(walk):
    m = walk[:20]
    s = m.skeleton
    hinge = [h for h in limits.find_hinges(m) if s.names[h.mid] == "LeftLeg"][0]
    # Straighten the knee exactly, then ask for the foot closer to the hip.
    phi = limits.bend_angle(s, m.rotations, hinge)
    R0 = m.rotations.copy()
    R0[:, hinge.mid] = quat.mul(quat.exp(-phi[:, None] * hinge.axis), R0[:, hinge.mid])
    m0 = m.replace(rotations=R0)
    assert np.abs(limits.bend_angle(s, R0, hinge)).max() < 1e-6
    pts = m0.world_positions(True)
    lf = s.index("LeftFoot")
    target = pts[:, hinge.upper] + 0.8 * (pts[:, lf] - pts[:, hinge.upper])
    cs = [[Constraint(lf, f, target[f])] for f in range(m.num_frames)]
    T, R, errs = ik.solve(m0, cs, _settings(m, limits.default_limits(m), tol=1e-9))
    assert max(fe[lf][0] for fe in errs) < 1e-8
    assert limits.bend_angle(s, R, hinge).min() > np.radians(20)  # bent, and forwards


def test_orientation_constraints(walk):
    m = walk[50:60]
    s = m.skeleton
    lf, head = s.index("LeftFoot"), s.index("Head")
    _, wq = m.fk()
    pts = m.world_positions(True)
    turn = quat.exp(np.array([0.0, 0.4, 0.0]))
    cs = [[Constraint(lf, f, pts[f, lf] + [0.2, 0.0, 0.0], quat.mul(turn, wq[f, lf])),
           Constraint(head, f, None, quat.mul(quat.exp(np.array([0.2, 0.0, 0.0])), wq[f, head]))]
          for f in range(m.num_frames)]
    T, R, errs = ik.solve(m, cs, _settings(m, limits.default_limits(m), tol=1e-7))
    _, wq2 = m.replace(translations=T, rotations=R).fk()
    for f in range(m.num_frames):
        assert quat.angle_between(wq2[f, lf], cs[f][0].orientation) < 1e-6
        assert quat.angle_between(wq2[f, head], cs[f][1].orientation) < 1e-5
        assert errs[f][lf][0] < 1e-6


def test_a_batch_of_frames_with_different_constraint_sets_gives_each_frame_its_pose_alone(walk):
    # Frames constraining different points (and orientations, and a repeated point) are
    # solved in one batch over the union of their points; each frame must come out as it
    # does solved alone, where the solve is well posed (reachable targets).
    m = walk[30:40]
    s = m.skeleton
    pts = m.world_positions(True)
    _, wq = m.fk()
    names = ["LeftHand", "RightHand", "LeftFoot", "RightFoot", "Head", "LeftToeBase", "RightForeArm", "Spine1"]
    rng = np.random.default_rng(7)
    frame_cs = []
    for f in range(m.num_frames):
        chosen = [n for n in names if rng.random() < 0.5] or ["Head"]
        cs = [Constraint(s.index(n), f, pts[f, s.index(n)] + rng.normal(0, 0.15, 3)) for n in chosen]
        if rng.random() < 0.3:
            j = s.index(chosen[0])
            cs.append(Constraint(j, f, None, quat.mul(quat.exp(np.array([0.0, 0.2, 0.0])), wq[f, j])))
        frame_cs.append(cs)
    settings = _settings(m, limits.default_limits(m), tol=1e-7)
    T, R, errs = ik.solve(m, frame_cs, settings)
    assert len({tuple(sorted(c.point for c in cs)) for cs in frame_cs}) > 5  # many different sets
    compared = 0
    for f in range(m.num_frames):
        Ta, Ra, ea = ik.solve(m[f:f + 1], [frame_cs[f]], settings)
        if max(e[0] for e in ea[0].values()) > 1e-6:
            continue  # an unmet frame's pose is sensitive to rounding (1e-13 in gives O(1) out)
        compared += 1
        assert np.abs(T[f] - Ta[0]).max() < 1e-8 and np.abs(R[f] - Ra[0]).max() < 1e-8
        assert set(errs[f]) == set(ea[0])
    assert compared >= m.num_frames // 2


def test_per_frame_joint_weights_solve_each_frame_as_its_own_weights_would(walk):
    # The exact pass holds, per frame, the joints outside that frame's constrained limbs:
    # one batch with a row of weights per frame must give each frame the pose its own
    # weights give it solved alone (and a held joint must not move).
    from dataclasses import replace

    m = walk[50:56]
    s = m.skeleton
    pts = m.world_positions(True)
    lf, rh, spine = s.index("LeftFoot"), s.index("RightHand"), s.index("Spine")
    frame_cs = [[Constraint(lf if f % 2 else rh, f, pts[f, lf if f % 2 else rh] + [0.4, -0.3, 0.2])]
                for f in range(m.num_frames)]
    base = _settings(m, limits.default_limits(m), tol=1e-7)
    W = np.tile(base.joint_weights, (m.num_frames, 1))
    W[::2, 1 + spine] = np.inf  # even frames hold the spine
    W[1::2, 0] = np.inf  # odd frames hold the root translation
    T, R, _ = ik.solve(m, frame_cs, replace(base, joint_weights=W))
    for f in range(m.num_frames):
        Ta, Ra, _ = ik.solve(m[f:f + 1], [frame_cs[f]], replace(base, joint_weights=W[f]))
        assert np.abs(T[f] - Ta[0]).max() < 1e-8 and np.abs(R[f] - Ra[0]).max() < 1e-8
    assert np.abs(R[::2, spine] - m.rotations[::2, spine]).max() < 1e-12
    assert np.abs(T[1::2, 0] - m.translations[1::2, 0]).max() < 1e-12
