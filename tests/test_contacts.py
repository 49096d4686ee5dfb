"""Foot-plant detection: names, hysteresis, minimum duration, real CMU clips."""

from fractions import Fraction

import numpy as np
import pytest
from conftest import FIXTURES

from mocapfit import Motion, Skeleton, quat
from mocapfit.formats import load_motion
from mocapfit.ground.contacts import DEFAULTS, contact_mask, detect_contacts, foot_points
from mocapfit.resample import resample

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
MAX_WALK = FIXTURES / "cmu_131_01_startwalkstop_max.bvh"


def test_foot_points_cmu_and_3dsmax_names():
    walk = load_motion(WALK)
    names = walk.skeleton.names
    pts = foot_points(walk.skeleton)
    J = walk.num_joints
    assert pts == [names.index("LeftFoot"), names.index("LeftToeBase"), names.index("RightFoot"),
                   names.index("RightToeBase"), J + 0, J + 1]
    # End Sites J+0, J+1 hang from the toes.
    assert [walk.skeleton.end_site_parents[p - J] for p in pts[4:]] == [names.index("LeftToeBase"),
                                                                       names.index("RightToeBase")]
    mx = load_motion(MAX_WALK).skeleton
    pts = foot_points(mx)
    assert [mx.names[p] for p in pts[:4]] == ["LeftAnkle", "LeftToe", "RightAnkle", "RightToe"]
    assert [mx.names[mx.end_site_parents[p - J]] for p in pts[4:]] == ["LeftToe", "RightToe"]


def test_foot_points_by_hierarchy_without_names():
    sk = load_motion(WALK).skeleton
    anon = sk.replace(names=tuple(f"j{k}" for k in range(sk.num_joints)))
    pts = foot_points(anon)
    J = sk.num_joints
    # The root's two subtrees with one End Site each are the legs: toe tip, toe, ankle.
    assert pts == foot_points(sk)
    assert [sk.names[p] for p in pts[:4]] == ["LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase"]


def _point_motion(y, x, fps=30):
    """A two-joint figure: the root carries a 'LeftFoot' child at a fixed offset, and
    the root moves so that the foot is at height y (F,) and forward position x (F,)."""
    sk = Skeleton(("Hips", "LeftFoot"), [-1, 0], [[0, 0, 0], [0, -1.0, 0]],
                  end_site_parents=[1], end_site_offsets=[[0, 0, 0.1]])
    F = len(y)
    t = np.zeros((F, 2, 3))
    t[:, 0, 0] = x
    t[:, 0, 1] = np.asarray(y) + 1.0
    t[:, 1] = [0, -1.0, 0]
    return Motion(sk, t, quat.identity((F, 2)), Fraction(1, fps), up_axis="Y")


def test_hysteresis_and_minimum_duration_on_known_signal():
    H = 1.0  # body height given explicitly: thresholds are fractions of it
    fps = 30
    F = 90
    y = np.full(F, 0.5)
    x = np.zeros(F)
    # A plant from 10 to 40: on the floor, still.
    y[10:40] = 0.0
    # 40..50: the foot rises at 0.18 H/s (between the enter 0.15 and exit 0.3 H/s) to
    # 0.06 H (between enter 0.04 and exit 0.07 H): hysteresis keeps it in the plant; at
    # 50 it jumps away.
    y[40:50] = np.linspace(0.006, 0.06, 10)
    # A dip at 60..62 to 0.05 H (under exit, never under enter): no plant.
    y[60:63] = 0.05
    # A real but short touch 75..76 (2 frames = 0.067 s >= 0.05 s): kept; 80 (1 frame): dropped.
    y[75:77] = 0.0
    y[80] = 0.0
    m = _point_motion(y, x, fps)
    # Speeds: the jumps between 0.5 H and the floor are fast at the run edges; smoothing
    # over 1/30 s = 1 frame at 30 fps leaves them as they are.
    # One foot that also hangs still in the air (no other foot on the floor then): the
    # floor is given, not taken from the still frames.
    cs = detect_contacts(m, points=[1], height=H, hold_seconds=1.0, floor=0.0)
    spans = [(c.start, c.end) for c in cs]
    # Frames next to a jump have a central-difference speed of 0.25 H/frame = 7.5 H/s,
    # far above the exit threshold, so each run loses its edge frames.
    assert spans == [(11, 49)]
    # Hysteresis reaches hold_seconds (default 0.05 s: 2 frames at 30 fps) from the last
    # strict frame (39: on the floor, 0.09 H/s), so that a plant depends only on frames
    # near it, never on where the clip was cut.
    assert [(c.start, c.end) for c in detect_contacts(m, points=[1], height=H, floor=0.0)] == [(11, 42)]
    # The short touch is dropped because its edge frames are fast: only its frames
    # with zero speed count; with no speed limit it appears.
    # Without a speed limit every frame is a stance frame: the floor is given.
    cs2 = detect_contacts(m, points=[1], height=H, speed_enter=100.0, speed_exit=100.0, hold_seconds=1.0,
                          floor=0.0)
    spans2 = [(c.start, c.end) for c in cs2]
    assert (10, 50) in spans2 and (75, 77) in spans2
    assert not any(s <= 60 < e for s, e in spans2)  # the 0.05 H dip never met the enter height
    assert not any(s <= 80 < e for s, e in spans2)  # 1 frame < 0.05 s
    c = cs[0]
    assert c.point == 1 and np.allclose(c.position, [0.0, np.mean(y[11:49]), 0.0])
    with pytest.raises(TypeError):
        detect_contacts(m, points=[1], height=H, not_a_threshold=1.0)


def test_minimum_duration_in_seconds():
    y = np.full(60, 0.5)
    y[20:23] = 0.0  # 3 frames
    m = _point_motion(y, np.zeros(60), fps=30)
    fast = dict(speed_enter=100.0, speed_exit=100.0, floor=0.0)  # every frame slow: the floor given
    assert [(c.start, c.end) for c in detect_contacts(m, [1], height=1.0, min_duration=0.1, **fast)] == [(20, 23)]
    assert detect_contacts(m, [1], height=1.0, min_duration=0.11, **fast) == []


def test_cmu_walk_plants_alternate_and_agree_across_frame_rates():
    walk = load_motion(WALK)[1:]  # frame 0 is the T-pose
    J = walk.num_joints
    lf, rf = walk.skeleton.names.index("LeftFoot"), walk.skeleton.names.index("RightFoot")
    cs = detect_contacts(walk)
    ankles = [c for c in cs if c.point in (lf, rf)]
    # 343 frames at 120 fps = 2.86 s of walking: five ankle plants, alternating feet.
    assert [c.point for c in ankles] == [lf, rf, lf, rf, lf]
    # Stance lasts about half a second: between 0.4 s and 0.6 s at 120 fps.
    assert all(48 <= c.end - c.start <= 72 for c in ankles)
    # During every plant the point is slow and low (independent check of the mask).
    pos = walk.world_positions(include_end_sites=True)
    from mocapfit.body.analysis import body_height

    h = body_height(walk)
    for c in cs:
        seg = pos[c.start:c.end, c.point]
        floor = np.percentile(pos[:, c.point, 1], DEFAULTS["floor_percentile"])
        assert seg[:, 1].max() - floor <= DEFAULTS["height_exit"] * h + 1e-9
        assert np.linalg.norm(seg - c.position, axis=-1).max() < 0.03 * h
    # The same plants at 30 fps: starts and ends within 0.05 s.
    w30 = resample(walk, fps=30)
    c30 = [c for c in detect_contacts(w30) if c.point in (lf, rf)]
    assert [c.point for c in c30] == [c.point for c in ankles]
    for a, b in zip(ankles, c30):
        assert abs(a.start / 120 - b.start / 30) <= 0.05 + 1e-9
        assert abs(a.end / 120 - b.end / 30) <= 0.05 + 1e-9
    assert J + 0 in {c.point for c in cs}  # toe tips plant too


def test_cmu_run_has_flight_phases():
    run = load_motion(RUN)[1:]
    mask, pts, _ = contact_mask(run)
    lf = pts.index(run.skeleton.names.index("LeftFoot"))
    rf = pts.index(run.skeleton.names.index("RightFoot"))
    either = mask.any(axis=1)
    # Running has flight: frames with no foot point planted, and never both ankles at once.
    assert (~either).sum() > 0.3 * run.num_frames
    assert not (mask[:, lf] & mask[:, rf]).any()


def test_runs_of_true():
    """``runs``: starts and exclusive ends, at the edges too; ``column_runs`` per column."""
    from mocapfit.ground.contacts import column_runs, runs

    s, e = runs([True, True, False, True, False, False, True])
    assert s.tolist() == [0, 3, 6] and e.tolist() == [2, 4, 7]
    s, e = runs(np.zeros(5, bool))
    assert len(s) == len(e) == 0
    mask = np.array([[1, 0], [1, 1], [0, 1]], bool)
    assert [(a.tolist(), b.tolist()) for a, b in column_runs(mask)] == [([0], [2]), ([1], [3])]


def test_foot_groups_and_anchors_on_cmu():
    """Every CMU foot point (ankle, toe, toe-tip End Site) is grouped under its side's
    ankle and anchored to it (``plants``)."""
    from mocapfit.ground.plants import foot_anchors, foot_groups, joints_above

    skel = load_motion(WALK).skeleton
    feet = foot_points(skel)
    group = foot_groups(feet, skel)
    for side in ("Left", "Right"):
        ankle = skel.names.index(f"{side}Foot")
        ks = [k for k, p in enumerate(feet) if ankle in joints_above(skel, p)]
        assert len(ks) >= 3  # ankle, toe, toe tip
        assert {int(group[k]) for k in ks} == {feet.index(ankle)}
    lf, rf = skel.names.index("LeftFoot"), skel.names.index("RightFoot")
    anchors = foot_anchors(skel, feet, {("L", "ankle"): (None, lf), ("R", "ankle"): (None, rf)})
    assert set(anchors) == set(feet)
    assert {anchors[p] for p in feet if lf in joints_above(skel, p)} == {lf}
    assert {anchors[p] for p in feet if rf in joints_above(skel, p)} == {rf}
