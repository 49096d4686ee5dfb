"""What a transition must not depend on, and must not do (issue 21's "Must show").

- A clip joined to itself at the same frame is itself, on every frame (5 clips: 120 and
  30 fps, 6 channels on every joint, one whose feet creep).
- Plants do not depend on where a clip is cut: ``contacts.contact_mask`` of ``clip[a:b]``
  equals that of ``clip`` beyond 0.1 s of the cuts (20 seeded cuts each of 3 clips).
- A foot planted on both sides of a junction is one plant, never released in between,
  and moves at most 0.2 % of body height more than in its sources (the CMU walk joined
  to itself 4 frames later: the same steps, a small mismatch to take out).
- Local rotations re-parameterised with the same world pose (a 110° twist of a spine
  and two arm joints' frames) give the same world result.
- 120 fps with the default levels (down to one frame per knot): walk→jump of the CMU
  01_01 jumps clip meets the tolerance without a pop.
- Flight: a transition from one jump's flight into another's keeps the root on a
  parabola through the flight, with no constraint there.
"""

from fractions import Fraction

import numpy as np
import pytest
import relayout as R
from conftest import CORPUS, FIXTURES, need_corpus

from mocapfit.body import body_of
from mocapfit.formats import load_motion
from mocapfit.ground.contacts import contact_mask, runs
from mocapfit.resample import resample
from mocapfit.stitch.stitcher import stitch

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
START_WALK = FIXTURES / "cmu_131_01_startwalkstop_max.bvh"
EYES = FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh"
CMU_MPU = 0.0254 / 0.45

_clips = {}


def clip(path):
    if path not in _clips:
        _clips[path] = load_motion(path)[1:]  # CMU's T-pose frame 0 (and one Eyes Japan frame)
    return _clips[path]


def creeping(motion, speed=0.03):
    """The clip with its whole body, planted feet included, drifting along the floor at
    ``speed`` body heights per second (a capture whose stance feet creep)."""
    from mocapfit.body.analysis import body_height

    t = motion.translations.copy()
    seconds = np.arange(motion.num_frames) * float(motion.frame_time)
    t[:, 0, 0] += speed * body_height(motion) * seconds
    return motion.replace(translations=t)


IDENTITY = {
    "walk_120": lambda: clip(WALK),
    "run_120": lambda: clip(RUN),
    "walk_30": lambda: resample(clip(WALK), frame_time=Fraction(1, 30)),
    "eyes_japan_30_six_channels": lambda: clip(EYES),
    "start_walk_stop_creeping": lambda: creeping(clip(START_WALK)),
}


@pytest.mark.parametrize("name", list(IDENTITY))
def test_a_clip_joined_to_itself_at_the_same_frame_is_unchanged(name):
    m = IDENTITY[name]()
    k = m.num_frames // 2
    res = stitch([m, m], at=[(k, k)])
    assert res.motion.num_frames == m.num_frames
    dev = np.linalg.norm(res.motion.world_positions(True) - m.world_positions(True), axis=-1)
    assert dev.max() <= 1e-6 * res.body_height
    assert res.levels == [] and res.contacts  # plants were held, and needed no warp


@pytest.mark.parametrize("path", [WALK, START_WALK, EYES])
def test_contacts_do_not_depend_on_where_a_clip_is_cut(path):
    m = clip(path)
    full, _, _ = contact_mask(m)
    assert full.any() and not full.all()
    F = m.num_frames
    margin = int(np.ceil(0.1 / float(m.frame_time)))
    rng = np.random.default_rng(21)
    for _ in range(20):
        a = int(rng.integers(0, F // 2))
        b = int(rng.integers(a + F // 3, F + 1))
        part, _, _ = contact_mask(m[a:b])
        lo, hi = a + margin, b - margin
        assert np.array_equal(part[lo - a:hi - a], full[lo:hi]), (a, b)


def _extent(p, up=1):
    """How far a point's path ``(T, 3)`` gets along the floor from where it started (a
    heel rising while the toe stays is a roll, not a slide; CMU files are Y-up)."""
    d = np.delete(p - p[:1], up, axis=-1)
    return float(np.linalg.norm(d, axis=-1).max())


def test_a_foot_planted_across_the_junction_is_one_still_plant():
    """The walk into itself 4 frames (33 ms) later: the same steps, off by a few frames
    of a rolling foot, so the warp has a mismatch to take out (it runs levels); it keeps
    one plant from A's frames into B's, moving along the floor no more than the sources'
    foot does over the same frames (+0.2 % of body height)."""
    m = clip(WALK)
    i = 150
    res = stitch([m, m], at=[(i, i + 4)], meters_per_unit=CMU_MPU)
    s, e = res.transitions[0].out_start, res.transitions[0].out_end
    pos = res.motion.world_positions(True)
    src = m.world_positions(True)
    spanning = [c for c in res.contacts if c.kind == "held" and c.start < s and c.end > e]
    assert spanning, "a foot planted in both clips must be held through the window"
    h = res.body_height
    switch = (s + e) // 2  # B's blend weight passes 1/2 mid-window
    assert res.levels
    for c in spanning:
        t = np.arange(c.start, c.end)
        # The sources' own movement of the point: A's over the plant's frames up to the
        # switch (A is the clip from frame 0, output frame t is A's t), plus B's over the
        # rest (B starts 4 frames later in the same clip: its frame t + 4).
        own = (_extent(src[t[t < switch], c.point])
               + _extent(src[np.clip(t[t >= switch] + 4, 0, len(src) - 1), c.point]))
        assert _extent(pos[t, c.point]) <= own + 0.002 * h, c.joint


def test_reparameterised_local_rotations_give_the_same_world_result():
    a, b = clip(WALK), clip(RUN)
    joints = ["Spine", "LeftArm", "RightShoulder"]
    ta, tb = R.twisted(a, joints), R.twisted(b, joints)
    assert np.abs(ta.world_positions(True) - a.world_positions(True)).max() < 1e-9
    assert np.abs(ta.rotations - a.rotations).max() > 0.5  # the local numbers do differ
    r0 = stitch([a, b], meters_per_unit=CMU_MPU)
    r1 = stitch([ta, tb], meters_per_unit=CMU_MPU)
    assert r1.transitions[0].a_frame == r0.transitions[0].a_frame
    dev = np.abs(r1.motion.world_positions(True) - r0.motion.world_positions(True)).max()
    assert dev <= 1e-6 * r0.body_height


@pytest.fixture(scope="module")
def jumps():
    need_corpus()
    return load_motion(CORPUS / "bvh" / "cmu_01_01_jumps_mb_fairmotion.bvh")


def test_walk_to_jump_at_120_fps_meets_the_tolerance_without_a_pop(jumps):
    res = stitch([load_motion(WALK), jumps], trim_start=1, meters_per_unit=CMU_MPU)
    assert len(res.levels) <= 7 and res.levels[0]["frames_per_knot"] == 64.0
    assert res.metrics["output"]["max_constraint_error_mm"] <= 1.0
    assert res.metrics["output"]["acceleration_ratio"] <= 1.5


def test_flight_across_a_junction_is_ballistic(jumps):
    """From the first jump's flight (frame 250 of 221..278) into the second's (610 of
    589..646): the output's flight follows one parabola (root height within 1 % of body
    height of the least-squares parabola over the flight; the sources' own flights are
    within 0.3 and 0.5 %), and nothing is constrained while no foot is down."""
    res = stitch([jumps, jumps], at=[(250, 610)], meters_per_unit=CMU_MPU)
    out = res.motion
    mask, _, pos = contact_mask(out)
    s, e = res.transitions[0].out_start, res.transitions[0].out_end
    flights = [(a, b) for a, b in zip(*runs(~mask.any(axis=1))) if b > s and a < e]
    assert len(flights) == 1
    a, b = flights[0]
    assert a < s and b > e  # the window lies inside the flight
    t = np.arange(a, b)
    y = pos[t, body_of(out.skeleton).pelvis, 1]  # CMU files are Y-up
    fit = np.polyval(np.polyfit(t, y, 2), t)
    assert np.abs(fit - y).max() <= 0.01 * res.body_height
    assert not [c for c in res.constraints if a <= c["frame"] < b]


def test_reframe_re_expresses_a_twisted_rig_in_the_other_rigs_frames():
    """The walk with three joints' frames twisted, re-expressed in the untwisted rig's
    frames: the same world positions, the untwisted offsets, and the original local
    rotations on every joint whose frame the offsets fix (two or more bones: the hips,
    the spine's, the shoulders'); single-bone joints may differ by a twist about it."""
    from mocapfit.stitch.reframe import reframe

    a = clip(WALK)
    t = R.twisted(a, ["Spine", "LeftArm", "Spine1"])
    back, residual = reframe(t, a.skeleton)
    assert residual < 1e-9
    assert np.abs(back.skeleton.offsets - a.skeleton.offsets).max() < 1e-9
    assert np.abs(back.world_positions(True) - a.world_positions(True)).max() < 1e-9
    from mocapfit import quat

    sk = a.skeleton
    twisted = {sk.index(n) for n in ("Spine", "LeftArm", "Spine1")}
    # Joints neither twisted nor below a twisted one keep their numbers exactly; the
    # hips and Spine1 (two or more bones: a frame the offsets fix) are back to the
    # original too.
    kept = [j for j in range(a.num_joints) if j not in twisted and sk.parents[j] not in twisted]
    assert quat.angle_between(back.rotations[:, kept], a.rotations[:, kept]).max() < 1e-6
    hips = sk.index("Hips")
    assert quat.angle_between(back.rotations[:, hips], a.rotations[:, hips]).max() < 1e-6


def test_one_clip_of_a_twisted_rig_is_reframed_not_retargeted():
    a, b = clip(WALK), clip(RUN)
    ta = R.twisted(a, ["Spine", "LeftArm", "RightShoulder"])
    r0 = stitch([a, b], meters_per_unit=CMU_MPU)
    r1 = stitch([ta, b], meters_per_unit=CMU_MPU)
    assert r1.clips[1].reframed and r1.clips[1].retargeted is None
    assert r1.metrics["output"]["acceleration_ratio"] <= 1.01 * r0.metrics["output"]["acceleration_ratio"]
    assert r1.metrics["output"]["max_constraint_error_mm"] <= 1.0
    dev = np.abs(r1.motion.world_positions(True) - r0.motion.world_positions(True)).max()
    assert dev <= 0.01 * r0.body_height  # the shortest twist of single-bone joints (the arm's)


@pytest.mark.parametrize("path", [START_WALK, FIXTURES / "cmu_131_03_starthopstop_max.bvh"])
def test_a_clip_cut_in_two_overlapping_halves_is_joined_back_unchanged(path):
    """A = clip[:k], B = clip[k - 0.5 s:], the junction searched as usual: the best match
    is the same frame of both halves (a pose match of 0), and the output is the clip. The
    halves plant the frames near their cuts differently (within 0.1 s of a cut), hop
    flights are cut short, and none of it may change a frame."""
    m = clip(path)
    k = m.num_frames // 2
    d = int(round(0.5 / float(m.frame_time)))
    res = stitch([m[:k], m[k - d:]])
    t = res.transitions[0]
    assert t.a_frame == t.b_frame + k - d  # the same frame of the clip
    first = res.segments[0].src_start
    out = res.motion.world_positions(True)
    dev = np.linalg.norm(out - m.world_positions(True)[first:first + len(out)], axis=-1)
    assert len(out) == m.num_frames - first and dev.max() <= 1e-6 * res.body_height


def test_a_foot_released_between_two_holds_steps_instead_of_sliding():
    # The CMU 131 hop-stop into the start-walk-stop at 30 fps: the right foot's A and B
    # spots differ by more than the merge distance (its toe tip turns 12 % of body height),
    # so the foot is released for three frames between two holds. The crossfade drags it
    # along the floor there; the warp lifts it and sets it down where B's hold begins.
    from mocapfit.body.analysis import body_height, up_axis_index
    from mocapfit.body.carriers import calibration_frames
    from mocapfit.stitch.steps import STEP_LIFT

    a = load_motion(FIXTURES / "cmu_131_03_starthopstop_max.bvh")
    b = load_motion(FIXTURES / "cmu_131_01_startwalkstop_max.bvh")
    n = int(round(4 / float(a.frame_time)))
    a, b = a[max(calibration_frames(a), a.num_frames - n):], b[calibration_frames(b):][:n + 1]
    res = stitch([a, b], fps=30, meters_per_unit=0.0564)
    blend = stitch([a, b], fps=30, meters_per_unit=0.0564, method="crossfade")
    steps = [c for c in res.contacts if c.kind == "step"]
    assert steps and res.metrics["output"]["acceleration_ratio"] <= 1.5
    h, up = body_height(res.motion), up_axis_index(res.motion)
    P, Pc = (r.motion.world_positions(include_end_sites=True) for r in (res, blend))
    ankle = min(steps, key=lambda c: c.point)
    s, e, p = ankle.start, ankle.end, ankle.point
    ends = max(P[s - 1, p, up], P[e, p, up])
    # it rises between the holds (the blend's foot does not) ...
    assert P[s:e, p, up].max() - ends > 0.5 * STEP_LIFT * 0.01 * h
    assert Pc[s:e, p, up].max() <= max(Pc[s - 1, p, up], Pc[e, p, up]) + 1e-9
    # ... and meets every target of the step, as of the holds on both sides
    rows = [c for c in res.constraints if s - 1 <= c["frame"] <= e and c["joint"] is not None]
    assert rows and max(c["error"] for c in rows) <= res.tolerance
