"""Retargeting (mocapfit.retarget.retargeter, ``mocapfit retarget``): the CMU 02 walk onto (a) the
Eyes Japan skeleton, (b) the CMU 3ds Max naming skeleton, (c) its own skeleton with
legs 20 % shorter and arms 10 % longer; identity; rest poses; the CLI."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import FIXTURES
from test_mapping import remove_joint

from mocapfit import quat
from mocapfit.body.analysis import body_height
from mocapfit.cli.main import cli
from mocapfit.errors import MocapfitError
from mocapfit.formats import load_motion, save_motion
from mocapfit.motion import Motion
from mocapfit.retarget.report import bone_direction_errors, bone_table, floor_excess, plant_sliding, stride_lengths
from mocapfit.retarget.report import retarget_report as report
from mocapfit.retarget.retargeter import retarget
from mocapfit.retarget.transfer import point_map, rest_pose, transfer_rotations

SRC = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
EJ = FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh"
MAX = FIXTURES / "cmu_131_01_startwalkstop_max.bvh"
UPPER = ("Spine", "Chest", "Neck", "Head", "Collar", "Shoulder", "Arm", "Elbow", "Wrist", "Hand", "Finger",
         "Thumb", "lowerback", "lowerneck", "LowerBack", "Spine1")


def proportioned(skel, legs=0.8, arms=1.1):
    """The skeleton with thighs and shins scaled by ``legs`` and upper arms and
    forearms by ``arms`` (the offsets of the knee/ankle and elbow/wrist joints)."""
    off = skel.offsets.copy()
    for n in ("LeftLeg", "LeftFoot", "RightLeg", "RightFoot"):
        off[skel.index(n)] *= legs
    for n in ("LeftForeArm", "LeftHand", "RightForeArm", "RightHand"):
        off[skel.index(n)] *= arms
    return skel.replace(offsets=off)


@pytest.fixture(scope="module")
def source():
    return load_motion(SRC)


@pytest.fixture(scope="module")
def results(source):
    """(target Motion or Skeleton, RetargetResult, report) per case."""
    out = {}
    for key, target in (("eyesjapan", load_motion(EJ)), ("max", load_motion(MAX)),
                        ("proportions", proportioned(source.skeleton))):
        res = retarget(source, target)
        out[key] = (target, res, report(res, source))
    return out


CASES = ("eyesjapan", "max", "proportions")


@pytest.mark.parametrize("case", CASES)
def test_output_is_in_the_targets_own_layout(results, source, case):
    target, res, _ = results[case]
    tskel = target.skeleton if isinstance(target, Motion) else target
    m = res.motion
    assert m.skeleton is tskel  # names, channel orders, End Sites and offsets: the target's
    assert m.num_frames == source.num_frames and m.frame_time == source.frame_time
    assert m.euler_hint is None  # the source's BVH branch metadata does not belong here
    # Non-root translations are the target's OFFSETs, also where every joint has
    # position channels (Eyes Japan, whose own channels hold exactly the OFFSET).
    np.testing.assert_array_equal(m.translations[:, 1:], np.broadcast_to(tskel.offsets[1:], m.translations[:, 1:].shape))
    assert np.isfinite(m.rotations).all()
    np.testing.assert_allclose(np.linalg.norm(m.rotations, axis=-1), 1.0, atol=1e-12)


def test_eyesjapan_position_channels_hold_the_offsets():
    ej = load_motion(EJ)
    np.testing.assert_allclose(ej.translations[:, 1:], np.broadcast_to(ej.skeleton.offsets[1:], ej.translations[:, 1:].shape),
                               atol=1e-6)


@pytest.mark.parametrize("case", CASES)
def test_bone_directions(results, source, case):
    """Every mapped bone points as in the source: exactly after the rotation transfer,
    within 5 deg after the plants are fitted, away from the plants that require more
    (legs within 0.1 s of a plant of that leg may bend further to hold the foot)."""
    target, res, rep = results[case]
    bones0 = bone_table(source, res.initial, res.jmap)
    for b in bones0:
        if b["kind"] == "spans":  # explained by the source joint the target lacks
            assert b["max_deg"] <= b["through_max_deg"] + 0.5, b
        else:
            assert b["max_deg"] < 1e-4, b
    ang, pairs = bone_direction_errors(source, res.motion, res.jmap)
    table = bone_table(source, res.motion, res.jmap)
    tskel = res.motion.skeleton
    ess = res.jmap.essential()
    legs = {side: {ess[(side, r)][1] for r in ("hip", "knee")} for side in "LR"}
    F = res.motion.num_frames
    for k, ((t, te, s, se), row) in enumerate(zip(pairs, table)):
        if row["kind"] == "spans":
            assert row["max_deg"] <= row["through_max_deg"] + 0.5, row
            continue
        measure = np.abs(ang[:, k] - row["rest_deg"]) if row["kind"] == "built differently" else ang[:, k]
        side = next((sd for sd in "LR" if t in legs[sd]), None)
        if side is None:
            assert measure.max() <= 5.0, (tskel.names[t], measure.max())
            continue
        near = np.zeros(F, dtype=bool)
        foot = ess[(side, "ankle")][1]
        for c in res.constraints:
            if c.point == foot:
                near[max(0, c.frame - 12):c.frame + 13] = True
        assert (~near).sum() > 50
        assert measure[~near].max() <= 5.0, (tskel.names[t], measure[~near].max())
        assert measure.max() <= 6.0, (tskel.names[t], measure.max())
    upper = [b for b in table if b["kind"] == "aligned" and any(w in b["bone"].split("->")[0] for w in UPPER)]
    assert upper and max(b["max_deg"] for b in upper) <= 5.0


@pytest.mark.parametrize("case", CASES)
def test_feet_slide_no_more_than_the_source(results, source, case):
    """During each of the source's plants, the target's corresponding foot point moves
    no faster than the source's (in % of body height per second) + 0.5."""
    _, res, rep = results[case]
    up = res.up
    pmap = point_map(res.jmap)
    used = [c for c in res.contacts if int(c.point) in pmap]
    assert len(used) >= 5
    hs, ht = body_height(source), body_height(res.motion)
    s_slide = plant_sliding(source.world_positions(include_end_sites=True), used, source.frame_time, hs, up)
    t_slide = plant_sliding(res.motion.world_positions(include_end_sites=True), used, source.frame_time, ht, up, pmap)
    assert np.all(t_slide <= s_slide + 0.5), (t_slide - s_slide).max()
    # Without the fit, the retargeted feet slide visibly more (the constraints matter).
    i_slide = plant_sliding(res.initial.world_positions(include_end_sites=True), used, source.frame_time, ht, up, pmap)
    if case == "eyesjapan":  # other proportions: the copied angles alone slide
        assert (i_slide - s_slide).max() > 3.0
    assert rep["sliding_pct_height_per_s"]["worst_excess"] == pytest.approx((t_slide - s_slide).max())


@pytest.mark.parametrize("case", CASES)
def test_no_foot_below_the_floor(results, source, case):
    """No target foot point sinks below the (scaled) floor by more than the source's own
    lowest foot point does at that frame, beyond 0.1 % of body height (~2 mm)."""
    _, res, rep = results[case]
    ht = body_height(res.motion)
    excess = floor_excess(source, res.motion, res.floor_source, res.floor_target, res.scale, res.up, ht)
    # Frame 0 is CMU's T-pose calibration frame: straight legs at the walk's hip height,
    # the source's own feet 2.2 % of its height below the floor; it is not a stance.
    from mocapfit.ground.contacts import foot_points

    low = source.world_positions(include_end_sites=True)[:, foot_points(source.skeleton), res.up].min(axis=1)
    assert low[0] < res.floor_source - 0.02 * body_height(source)
    assert excess[1:].max() <= 1e-3 * ht, 100 * excess[1:].max() / ht
    assert rep["below_floor_pct_height"]["max_beyond_source"] == pytest.approx(100 * excess.max() / ht)


@pytest.mark.parametrize("case, scale", [("eyesjapan", 36.42 / 14.84), ("max", None), ("proportions", 0.8)])
def test_stride_scales_with_the_legs(results, source, case, scale):
    _, res, rep = results[case]
    if scale is not None:
        assert res.scale == pytest.approx(scale, rel=2e-3)
    up = res.up
    pmap = point_map(res.jmap)
    used = [c for c in res.contacts if int(c.point) in pmap]
    s_stride = stride_lengths(source.world_positions(include_end_sites=True), used, up)
    t_stride = stride_lengths(res.motion.world_positions(include_end_sites=True), used, up, pmap)
    assert len(s_stride) >= 3 and len(s_stride) == len(t_stride)
    np.testing.assert_allclose(t_stride / s_stride, res.scale, rtol=0.02)
    assert rep["stride"]["ratio"] == pytest.approx(res.scale, rel=0.01)


@pytest.mark.parametrize("case", CASES)
def test_plants_are_fitted(results, case):
    _, res, rep = results[case]
    assert res.fit is not None and rep["levels"]
    errors = [c["error"] for c in res.fit.constraints]
    assert max(errors) <= 3 * res.fit.tolerance  # the fitter's default: 0.05 % of body height
    assert rep["max_constraint_error"] == pytest.approx(max(errors))


def test_identity_reproduces_the_clip(source):
    res = retarget(source, source)
    m = res.motion
    assert res.scale == 1.0 and abs(res.root_shift).max() < 1e-9
    np.testing.assert_allclose(m.translations, source.translations, atol=1e-6)
    d = np.abs(np.abs(np.sum(m.rotations * source.rotations, axis=-1)) - 1.0)
    assert np.degrees(2 * np.sqrt(2 * d.max())) < 1e-6 or d.max() < 1e-15
    np.testing.assert_allclose(m.world_positions(True), source.world_positions(True), atol=1e-6)
    # The same with both rest poses taken from the T-pose frame.
    rest = rest_pose(source.skeleton, source, 0)
    m2 = retarget(source, source, source_rest=rest, target_rest=rest).motion
    np.testing.assert_allclose(m2.world_positions(True), source.world_positions(True), atol=1e-6)


def _a_pose(skel, degrees=45.0):
    """The skeleton with both arms lowered by ``degrees`` in its rest offsets (A-pose)."""
    off = skel.offsets.copy()
    ends = skel.end_site_offsets.copy()
    for side, sign in (("Left", -1.0), ("Right", 1.0)):
        arm = skel.index(f"{side}Arm")
        r = quat.exp(np.array([0.0, 0.0, sign * np.radians(degrees)]))
        below = [j for j in range(skel.num_joints) if arm in skel.chain(j) and j != arm]
        off[below] = quat.rotate(r, off[below])
        e = [k for k, p in enumerate(skel.end_site_parents) if p in below]
        ends[e] = quat.rotate(r, ends[e])
    return skel.replace(offsets=off, end_site_offsets=ends)


def test_t_pose_source_onto_a_pose_target(source):
    """With rest alignment the A-pose character's arms point exactly like the source's;
    copying rotation changes alone (align_bones=False) leaves them 45 deg lower."""
    target = _a_pose(source.skeleton)
    res = retarget(source, target, fit_plants=False)
    table = {b["bone"]: b for b in bone_table(source, res.motion, res.jmap)}
    assert table["LeftArm->LeftForeArm"]["max_deg"] < 1e-4
    assert table["RightForeArm->RightHand"]["max_deg"] < 1e-4
    plain = retarget(source, target, fit_plants=False, align_bones=False).motion
    ang, pairs = bone_direction_errors(source, plain, res.jmap)
    k = [i for i, p in enumerate(pairs) if target.names[p[0]] == "LeftArm"][0]
    np.testing.assert_allclose(ang[:, k], 45.0, atol=1e-4)


def test_rest_from_frame_and_from_file(tmp_path, source):
    """Both rest poses from T-pose frames (CMU frame 0, Eyes Japan frame 0); the same
    rest read from a separate 1-frame file gives the same result."""
    ej = load_motion(EJ)
    srest = rest_pose(source.skeleton, source, 0)
    trest = rest_pose(ej.skeleton, ej, 0)
    res = retarget(source, ej, source_rest=srest, target_rest=trest, fit_plants=False)
    aligned = [b for b in bone_table(source, res.motion, res.jmap, srest, trest) if b["kind"] == "aligned"]
    assert len(aligned) >= 12 and max(b["max_deg"] for b in aligned) < 1e-4
    path = tmp_path / "ej_rest.bvh"
    save_motion(ej[0], path)
    trest_file = rest_pose(ej.skeleton, load_motion(path), 0)
    from mocapfit.body.mapping import build_map

    jm = build_map(source.skeleton, ej.skeleton)
    a = transfer_rotations(source, jm, srest, trest)
    b = transfer_rotations(source, jm, srest, trest_file)
    assert np.degrees(quat.angle_between(a, b)).max() < 1e-4
    with pytest.raises(MocapfitError, match=r"rest frame 999 is out of range 0\.\.742"):
        rest_pose(ej.skeleton, ej, 999)


def test_missing_leg_joint_is_a_clear_error(source):
    broken = remove_joint(load_motion(MAX).skeleton, "RightKnee")
    with pytest.raises(MocapfitError, match=r"no right knee \(lower leg\) joint for source joint 'RightLeg'"):
        retarget(source, broken)


# ------------------------------------------------------------------------ the CLI
def test_cli_show_map():
    r = CliRunner().invoke(cli, ["retarget", str(SRC), "--to", str(EJ), "--show-map"])
    assert r.exit_code == 0, r.output
    assert "LeftUpLeg     -> LeftHip" in r.stdout and "unmapped source joints (12)" in r.stdout
    r = CliRunner().invoke(cli, ["retarget", str(SRC), "--to", str(MAX), "--show-map", "--json"])
    d = json.loads(r.stdout)
    assert d["map"]["LeftArm"] == "LeftShoulder" and d["unmapped_target"] == ["lhand", "rhand"]


def test_cli_writes_target_layout_and_report(tmp_path):
    out, rep_path = tmp_path / "walk_ej.bvh", tmp_path / "r.json"
    map_path = tmp_path / "map.json"
    map_path.write_text(json.dumps({"map": {"Neck": "Neck"}}))  # Neck instead of Neck1 drives it
    r = CliRunner().invoke(cli, ["retarget", str(SRC), "--to", str(EJ), "-o", str(out), "--report", str(rep_path),
                                 "--map", str(map_path), "--source-rest-frame", "0", "--target-rest-frame", "0"])
    assert r.exit_code == 0, r.output
    back = load_motion(out)
    ej = load_motion(EJ)
    assert back.skeleton.names == ej.skeleton.names and back.skeleton.channels == ej.skeleton.channels
    np.testing.assert_allclose(back.skeleton.offsets, ej.skeleton.offsets, atol=1e-6)
    np.testing.assert_allclose(back.skeleton.end_site_offsets, ej.skeleton.end_site_offsets, atol=1e-6)
    np.testing.assert_allclose(back.translations[:, 1:], np.broadcast_to(ej.skeleton.offsets[1:], back.translations[:, 1:].shape),
                               atol=1e-6)
    rep = json.loads(rep_path.read_text())
    assert rep["map"]["map"]["Neck"] == "Neck" and "Neck1" in rep["map"]["unmapped_source"]
    assert rep["source_rest"] == "frame 0" and rep["target_rest"] == "frame 0"
    assert rep["levels"] and rep["scale"] == pytest.approx(2.4539, rel=1e-3)
    assert rep["sliding_pct_height_per_s"]["worst_excess"] <= 0.5
    assert "level 1:" in r.stderr and "wrote" in r.stderr


def test_cli_usd_target(tmp_path):
    usd = tmp_path / "ej.usda"
    save_motion(load_motion(EJ)[:2], usd)
    out = tmp_path / "walk.bvh"
    r = CliRunner().invoke(cli, ["retarget", str(SRC), "--to", str(usd), "-o", str(out), "--no-plants"])
    assert r.exit_code == 0, r.output
    assert load_motion(out).skeleton.names == load_motion(EJ).skeleton.names


def test_cli_missing_leg_joint_exits_1(tmp_path):
    broken = remove_joint(load_motion(MAX).skeleton, "LeftKnee")
    path = tmp_path / "broken.bvh"
    save_motion(Motion.rest(broken, frames=2), path)
    r = CliRunner().invoke(cli, ["retarget", str(SRC), "--to", str(path), "-o", str(tmp_path / "o.bvh")])
    assert r.exit_code == 1
    assert f"target '{path}' skeleton has no left knee (lower leg) joint for source joint 'LeftLeg'" in r.stderr
    assert not (tmp_path / "o.bvh").exists()


def test_optional_hand_constraints(source):
    """--hands: the longer-armed character's hands are pulled toward the source's hand
    positions relative to the hips, scaled (a demanding reach: the fitter's residual is
    reported, and it falls well below the unfitted distance)."""
    target = proportioned(source.skeleton)
    res = retarget(source, target, fit_plants=False, hands=True)
    hands = [target.index("LeftHand"), target.index("RightHand")]
    assert len(res.constraints) == 2 * source.num_frames
    assert {c.point for c in res.constraints} == set(hands)
    goal = np.array([c.position for c in res.constraints])
    pts = np.array([c.point for c in res.constraints])
    frames = np.array([c.frame for c in res.constraints])
    before = np.linalg.norm(res.initial.world_positions()[frames, pts] - goal, axis=1)
    after = np.linalg.norm(res.motion.world_positions()[frames, pts] - goal, axis=1)
    assert after.max() < 0.5 * before.max() and after.mean() < 0.1 * before.mean()


def test_cli_rest_errors_name_the_file(tmp_path):
    r = CliRunner().invoke(cli, ["retarget", str(SRC), "--to", str(EJ), "-o", str(tmp_path / "o.bvh"),
                                 "--source-rest-frame", "400"])
    assert r.exit_code == 1
    assert f"{SRC}: --source-rest-frame: rest frame 400 is out of range 0..343" in r.stderr
    other = tmp_path / "other.bvh"
    save_motion(load_motion(SRC)[:1], other)
    r = CliRunner().invoke(cli, ["retarget", str(SRC), "--to", str(EJ), "-o", str(tmp_path / "o.bvh"),
                                 "--target-rest", str(other)])
    assert r.exit_code == 1
    assert f"{other}: --target-rest: the rest pose has no joint 'LeftHip'" in r.stderr


def test_retarget_options_record_gives_the_keyword_retarget_and_refuses_bad_options():
    from mocapfit.errors import MocapfitError
    from mocapfit.formats import load_motion
    from mocapfit.retarget.options import RetargetOptions
    from mocapfit.retarget.retargeter import retarget

    src = load_motion(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")[1:60]
    tgt = load_motion(FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh")
    a = retarget(src, tgt, None, RetargetOptions(max_levels=3, floor_pass=False))
    b = retarget(src, tgt, max_levels=3, floor_pass=False)
    assert np.array_equal(a.motion.rotations, b.motion.rotations) and a.scale == b.scale
    for bad, message in (({"max_levels": 0}, "max_levels must be a whole number >= 1"),
                         ({"tolerance": -1.0}, "tolerance must be a number > 0"),
                         ({"levels": 3}, "unknown retarget option: levels")):
        with pytest.raises(MocapfitError, match=message):
            RetargetOptions.of(**bad)
