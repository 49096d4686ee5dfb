"""Metamorphic tests (issue 11): the CMU clips re-laid out the ways other libraries lay
theirs out (tests/relayout.py) give the same result from every command as the clips
themselves.

Re-layouts: (a) a static root bone at the origin above the hips with the body 20 m away
(and a root bone carrying root motion); (b) Z-up, in metres; (c) 6 channels on every
joint; (d) renamed into the naming conventions of relayout.NAMING; (e) a T-pose first
frame; (f) a non-zero root OFFSET; (g) children listed in another order.

Same result means: stitch -- the same transition frames (+-1, in each file's own frame
numbers), the same number of plant constraints (+-5 %), the peak acceleration ratio over
the changed frames within 0.05 and every constraint within the 1 mm tolerance; retarget
onto Eyes Japan -- every output bone's world direction within 1 degree of the original's;
info -- the same up axis and height within 2 %. Inputs are the fixtures at 30 fps (the
stitch of the original is computed once per module, each re-layout's once).
"""

import json

import numpy as np
import pytest
import relayout as R
from click.testing import CliRunner
from conftest import FIXTURES

from mocapfit import Motion, Skeleton, quat
from mocapfit.body import analysis, body_of
from mocapfit.body.topology import point_name
from mocapfit.formats import load_motion, save_motion
from mocapfit.retarget.retargeter import retarget
from mocapfit.stitch.stitcher import stitch
from test_stitch import transition_measures

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
EJ = FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh"
MPU = 0.0254 / 0.45  # CMU's unit (1/0.45 inch), as the CLI guesses it from the body height
AWAY = 20.0 / MPU  # 20 m in file units

# name: (re-layout of one clip, metres per unit of the result, stitch trim_start,
# (output up vector function or None)). (e) keeps CMU's T-pose frame out of the clip
# and puts a synthetic one in: with no trim, the stitch drops it as a calibration pose.
LAYOUTS = {
    "a_static_root_20m": (lambda m: R.static_root(m, "joint_Root", away=AWAY), MPU, 1),
    "a_root_motion_bone": (lambda m: R.root_motion_bone(m, "root"), MPU, 1),
    "b_z_up_metres": (lambda m: R.z_up_metres(m, MPU), 1.0, 1),
    "c_six_channels": (R.six_channels, MPU, 1),
    "d_rigify_names": (lambda m: R.renamed(m, "blender_rigify"), MPU, 1),
    "d_smpl_names": (lambda m: R.renamed(m, "smpl"), MPU, 1),
    "d_anonymous_names": (lambda m: R.renamed(m, "anonymous"), MPU, 1),
    "e_tpose_first": (lambda m: R.tpose_first(m[1:]), MPU, 0),
    "f_root_offset": (R.root_offset, MPU, 1),
    "g_reordered": (R.reordered, MPU, 1),
    # The first library all at once: UpperLeg_L names, 6 channels on every joint
    # and a static root bone at the origin, the body 20 m away.
    "all_of_a_c_d": (lambda m: R.static_root(R.six_channels(R.renamed(m, "upperleg_L")), "joint_Root", away=AWAY),
                     MPU, 1),
}

_clips, _stitches, _retargets = {}, {}, {}


def clips(layout=None):
    if layout not in _clips:
        if layout is None:
            _clips[None] = (R.at_30(load_motion(WALK)), R.at_30(load_motion(RUN)))
        else:
            fn = LAYOUTS[layout][0]
            _clips[layout] = tuple(fn(m) for m in clips())
    return _clips[layout]


def stitched(layout=None):
    if layout not in _stitches:
        mpu, trim = (MPU, 1) if layout is None else LAYOUTS[layout][1:]
        _stitches[layout] = stitch(list(clips(layout)), trim_start=trim, meters_per_unit=mpu)
    return _stitches[layout]


def retargeted(layout=None):
    if layout not in _retargets:
        _retargets[layout] = retarget(clips(layout)[0][1:], load_motion(EJ))
    return _retargets[layout]


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_stitch_same_as_the_original(layout):
    ref, res = stitched(), stitched(layout)
    t0, t1 = ref.transitions[0], res.transitions[0]
    assert abs(t1.a_frame - t0.a_frame) <= 1 and abs(t1.b_frame - t0.b_frame) <= 1
    n0, n1 = len(ref.constraints), len(res.constraints)
    assert abs(n1 - n0) <= 0.05 * n0
    r0, r1 = ref.metrics["output"]["acceleration_ratio"], res.metrics["output"]["acceleration_ratio"]
    assert abs(r1 - r0) <= 0.05
    assert r1 <= 1.5  # and no pop over any changed frame
    mpu = LAYOUTS[layout][1]
    assert res.metrics["output"]["max_constraint_error"] * mpu <= 1e-3  # the 1 mm tolerance
    # The motion itself: joint by joint (by name) the same world path, in the original's
    # frame, wherever the output has the same frame (e: one frame more in the file).
    names = R.point_names(ref.motion.skeleton)
    if layout.startswith("d_"):  # renamed: compare by index
        p0 = ref.motion.world_positions(include_end_sites=True)
        p1 = res.motion.world_positions(include_end_sites=True)
    elif layout.startswith("all_"):  # renamed, one joint more in front
        p0 = ref.motion.world_positions(include_end_sites=True)
        p1 = np.delete(res.motion.world_positions(include_end_sites=True), 0, axis=1) - np.array([AWAY, 0.0, 0.0])
    else:
        p0 = R.world_of(ref.motion, names)
        p1 = R.world_of(res.motion, names)
        if layout.startswith("b_"):  # the original's world turned Z-up, in metres
            p0 = R.world_turn_scale(p0, MPU)
        if layout.startswith("a_static"):
            p1 = p1 - np.array([AWAY, 0.0, 0.0])
    scale = MPU if layout.startswith("b_") else 1.0
    assert p0.shape == p1.shape
    assert np.abs(p1 - p0).max() <= 1e-6 * scale * ref.body_height


def test_helpers_are_carried_through_unchanged():
    """The static root bone stays at the origin, unrotated, in every output frame; the
    root-motion bone follows the stitched pelvis's ground path at floor height."""
    res = stitched("a_static_root_20m")
    m = res.motion
    assert m.skeleton.names[0] == "joint_Root"
    assert np.abs(m.translations[:, 0]).max() == 0.0
    assert np.abs(m.rotations[:, 0] - [0, 0, 0, 1]).max() == 0.0
    rm = stitched("a_root_motion_bone").motion
    pelvis = rm.world_positions()[:, 1]
    assert np.abs(rm.translations[:, 0, [0, 2]] - pelvis[:, [0, 2]]).max() < 1e-9
    assert np.abs(rm.translations[:, 0, 1]).max() < 1e-9


def test_carried_stitch_measures_its_transitions_on_the_output_returned():
    """A rig with helper roots is stitched on its bodies; its transitions' measures are
    still over the output as returned (helpers included), bit for bit."""
    res = stitched("a_root_motion_bone")
    (peak, n, err), = transition_measures(res)
    m = res.transitions[0].measures
    assert (m.peak_acceleration, m.constraints, m.max_constraint_error) == (peak, n, err)
    assert n == len(res.constraints) > 0 and m.plants_held


@pytest.mark.parametrize("layout", ["a_static_root_20m", "a_root_motion_bone", "b_z_up_metres",
                                    "c_six_channels", "d_rigify_names", "d_anonymous_names", "f_root_offset",
                                    "g_reordered"])
def test_retarget_onto_eyes_japan_same_bone_directions(layout):
    ref, res = retargeted(), retargeted(layout)
    skel = ref.motion.skeleton
    assert res.motion.skeleton.names == skel.names  # the target's own rig, untouched
    p0 = ref.motion.world_positions(include_end_sites=True)
    p1 = res.motion.world_positions(include_end_sites=True)
    bones = [(int(p), j) for j, p in enumerate(skel.parents) if p >= 0]
    bones += [(int(p), skel.num_joints + e) for e, p in enumerate(skel.end_site_parents)]
    a = p0[:, [c for _, c in bones]] - p0[:, [p for p, _ in bones]]
    b = p1[:, [c for _, c in bones]] - p1[:, [p for p, _ in bones]]
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() <= 1.0
    # Its feet stand where the original's do, relative to the pelvis path.
    assert np.abs((p1 - p1[:, :1]) - (p0 - p0[:, :1])).max() <= 0.01 * analysis.body_height(ref.motion)


def test_retarget_writes_the_target_root_as_the_target_carries_it():
    """A target with a static root bone at the origin keeps it there; the body travels
    on the pelvis exactly as onto the bare target."""
    src = clips()[0][1:]
    ref = retargeted()
    tgt = R.static_root(load_motion(EJ), "Armature")
    res = retarget(src, tgt)
    assert res.motion.skeleton.names[0] == "Armature"
    assert np.abs(res.motion.translations[:, 0]).max() == 0.0
    assert np.abs(res.motion.world_positions()[:, 1:] - ref.motion.world_positions()).max() < 1e-6


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_info_up_axis_and_height(layout):
    ref = clips()[0]
    m = clips(layout)[0]
    up = analysis.up_axis_index(m)
    assert up == (2 if layout.startswith("b_") else 1)
    h0 = analysis.body_height(ref) * (MPU if layout.startswith("b_") else 1.0)
    assert analysis.body_height(m) == pytest.approx(h0, rel=0.02)


def test_info_on_a_looped_walk_20m_from_a_static_root(tmp_path):
    """The issue's first case as a file: a static root at the origin, the walk looped so
    the body ends >= 20 m away, 6 channels on every joint, Y-up in centimetres' place.
    ``mocapfit info`` says up Y and the walk's height."""
    from mocapfit.cli.main import cli

    walk = clips()[0]
    loop = R.six_channels(R.static_root(R.looped(walk, 8), "joint_Root"))
    end = loop.world_positions()[-1, 1]
    assert np.hypot(end[0], end[2]) * MPU >= 20.0
    path = tmp_path / "looped.bvh"
    save_motion(loop, path)
    r = CliRunner().invoke(cli, ["info", str(path), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["up_axis"] == "Y"
    assert d["body_height"] == pytest.approx(analysis.body_height(walk), rel=0.02)


def test_one_frame_tpose_file_reports_up_y(tmp_path):
    from mocapfit.cli.main import cli

    path = tmp_path / "tpose.bvh"
    save_motion(Motion.rest(load_motion(WALK).skeleton), path)
    r = CliRunner().invoke(cli, ["info", str(path), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["up_axis"] == "Y"


def test_fit_keeps_helpers_and_meets_the_same_constraints():
    """The fit golden's constraints on the walk with a static root bone 20 m off: the
    same errors level by level, the bone untouched."""
    from mocapfit.fitting import constraints as C
    from mocapfit.fitting.fitter import fit

    walk = load_motion(WALK)[:120]
    spec = {"constraints": [{"joint": "LeftFoot", "frames": [20, 40], "hold": True},
                            {"joint": "RightHand", "frame": 60, "offset": [1.0, 0.5, 0.0]}]}
    ref = fit(walk, C.from_spec(walk, spec))
    far = R.static_root(walk, "Reference", away=AWAY)
    res = fit(far, C.from_spec(far, spec))
    assert [lv["max_error"] for lv in res.levels] == pytest.approx([lv["max_error"] for lv in ref.levels],
                                                                   rel=1e-6, abs=1e-9)
    assert np.abs(res.motion.translations[:, 0]).max() == 0.0
    names = R.point_names(walk.skeleton)
    assert np.abs(R.world_of(res.motion, names) - np.array([AWAY, 0, 0]) - R.world_of(ref.motion, names)).max() < 1e-6


def test_framing_follows_the_body_not_the_helper():
    """The render's framing on the walk with a static root 20 m off: the same height,
    ground and travel direction as on the walk itself (the origin bone used to stretch
    the height to metres and drag the camera back to the origin)."""
    from mocapfit.render.scene import Clip, Framing

    walk = clips()[0]
    far = R.static_root(walk, away=AWAY)
    f0 = Framing([Clip(walk, 0, 1)], 1)
    f1 = Framing([Clip(far, 0, 1)], 1)
    assert f1.height == pytest.approx(f0.height, rel=1e-9)
    assert f1.ground == pytest.approx(f0.ground, abs=1e-9)
    assert np.allclose(f1.right, f0.right) and np.allclose(f1.forward, f0.forward)


def test_stitch_on_a_skeleton_without_legs_is_one_line_naming_the_missing_roles(tmp_path):
    from mocapfit.cli.main import cli

    sk = Skeleton(("base", "a", "b", "c"), [-1, 0, 1, 2], [[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0]],
                  end_site_parents=[3], end_site_offsets=[[0, 1, 0]])
    F = 40
    t = np.broadcast_to(sk.offsets, (F, 4, 3)).copy()
    t[:, 0, 0] = np.linspace(0, 3, F)
    m = Motion(sk, t, quat.identity((F, 4)), 1 / 30)
    a, b = tmp_path / "a.bvh", tmp_path / "b.bvh"
    save_motion(m, a)
    save_motion(m, b)
    out = tmp_path / "out.bvh"
    r = CliRunner().invoke(cli, ["stitch", str(a), str(b), "-o", str(out)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("mocapfit: error:")]
    assert len(errors) == 1, r.stderr  # one line (the log's units line aside)
    assert "stitch: the skeleton has no recognisable pelvis (hips)" in errors[0]
    for role in ("left upper leg", "right knee", "right foot (ankle)"):
        assert role in errors[0]
    assert not out.exists()


def test_every_naming_convention_is_one_body():
    """Cheap check of (d) for every convention of the table (the stitch above runs three
    of them): each gives the original's roles, so every command sees the same body."""
    walk = clips()[0]
    ref = body_of(walk.skeleton).roles
    for conv in R.NAMING:
        b = body_of(R.renamed(walk, conv).skeleton)
        assert b.roles == ref, conv
        names = R.NAMING[conv]
        assert point_name(R.renamed(walk, conv).skeleton, b.get("toe_tip", "L")) == names[5] + "_End"


@pytest.mark.parametrize("ext", ["bvh", "usda"])
def test_convert_carries_a_static_root_through(tmp_path, ext):
    """BVH -> BVH/USD and back: the root bone stays at the origin, the body 20 m away."""
    if ext == "usda":
        pytest.importorskip("pxr")
    m = R.static_root(clips()[0], "joint_Root", away=AWAY)
    path = tmp_path / f"far.{ext}"
    save_motion(m, path)
    back = load_motion(path)
    assert back.skeleton.names == m.skeleton.names
    assert np.abs(back.translations[:, 0]).max() == 0.0
    assert np.abs(back.world_positions(True) - m.world_positions(True)).max() < 1e-6 * AWAY
    assert analysis.up_axis_index(back) == 1


@pytest.mark.parametrize("layout", ["a_static_root_20m", "b_z_up_metres", "c_six_channels", "d_smpl_names"])
def test_fit_in_place_on_re_laid_clips_is_the_same_fit(layout):
    """``fit(..., in_place=True)`` (what ``mocapfit fit`` runs) on the walk as other
    studios ship it: bit for bit the fit that copies, and level by level the errors of
    the original's fit (in metres for the Z-up re-layout)."""
    from mocapfit.fitting import constraints as C
    from mocapfit.fitting.fitter import fit

    walk = load_motion(WALK)[:150]
    fn, mpu, _ = LAYOUTS[layout]
    names = dict(zip(R.CMU, R.NAMING["smpl"])) if layout == "d_smpl_names" else {}

    def spec(name=lambda j: j):  # a strict plant of the left foot (the capture slides)
        return {"constraints": [{"joint": name(j), "frames": [20, 60], "hold": True}
                                for j in ("LeftFoot", "LeftToeBase")]}

    ref = fit(walk, C.from_spec(walk, spec()), meters_per_unit=MPU)
    m = fn(walk)
    cons = C.from_spec(m, spec(lambda j: names.get(j, j)))
    copied = fit(m, cons, meters_per_unit=mpu)
    own = m.replace(translations=m.translations.copy(), rotations=m.rotations.copy())
    inplace = fit(own, cons, meters_per_unit=mpu, in_place=True)
    assert np.array_equal(inplace.motion.rotations, copied.motion.rotations)
    assert np.array_equal(inplace.motion.translations, copied.motion.translations)
    assert inplace.satisfied and len(inplace.levels) == len(ref.levels)
    assert [lv["max_error"] * mpu for lv in inplace.levels] == pytest.approx(
        [lv["max_error"] * MPU for lv in ref.levels], rel=1e-6, abs=1e-9)
