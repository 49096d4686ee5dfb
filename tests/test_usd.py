"""UsdSkel in and out (formats/usd/__init__.py), checked against UsdSkel's own computations.

Precisions measured on the corpus (and asserted below):
* BVH -> USD -> BVH (default, lossless): every channel value within 1e-6 (the BVH
  writer's 6 decimals; 0 where the source has <= 6 decimals), same channel layout,
  names, End Sites and exact frame time.
* USD data alone (``lossless=False``, float32 quatf/float3 by schema): rotations within
  1e-5 degrees (tested at 2e-5), translations within 6e-8 relative; Euler channels then agree only up to
  equivalent triples (the source's +-180 flips are not recoverable) and to ~1e-5 degrees.
* Our FK against UsdSkel.Cache world joint transforms of what we write: <= 1e-5 x body
  height (measured <= 1.3e-7).
* Corpus USD -> BVH: FK of the BVH against UsdSkel world joint positions <= 1e-4 x
  skeleton size (measured <= 2e-5, limited by the BVH's 6 decimals on a 0.11-unit rig).
"""

import re
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from conftest import FIXTURES, corpus_files, need_corpus  # noqa: E402
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402
from usdedit import edited_channels_usd  # noqa: E402

from mocapfit import quat
from mocapfit.body import analysis
from mocapfit.errors import InputError, MissingExtraError, MocapfitError  # noqa: E402
from mocapfit.formats import load_motion, save_motion  # noqa: E402
from mocapfit.formats import usd as U  # noqa: E402
from mocapfit.formats.bvh import read_bvh, write_bvh  # noqa: E402
from mocapfit.formats.channels import channel_values, from_euler  # noqa: E402
from mocapfit.formats.usd import build as usd_build
from mocapfit.formats.usd import checks as usd_checks
from mocapfit.formats.usd import export as usd_export
from mocapfit.motion import Motion  # noqa: E402
from mocapfit.skeleton import DEFAULT_ROOT_CHANNELS as DEFAULT_ROOT  # noqa: E402
from mocapfit.skeleton import Skeleton

FIXTURE_BVH = sorted(FIXTURES.glob("*.bvh"))
CORPUS_BVH = corpus_files("bvh", "*.bvh")
CORPUS_USD = corpus_files("usd", "*.usd*")


# ---------------------------------------------------------------------------- helpers
def motion_numbers(path):
    """Every number of a BVH file's MOTION block, straight from the text."""
    data = Path(path).read_bytes()
    m = re.search(rb"frame\s+time\s*:?\s*\S+", data, re.IGNORECASE)
    return np.array(data[m.end():].split(), dtype=float)


def skel_query(stage, skel_path):
    cache = UsdSkel.Cache()
    for p in stage.Traverse(Usd.TraverseInstanceProxies()):
        if p.IsA(UsdSkel.Root):
            cache.Populate(UsdSkel.Root(p), Usd.TraverseInstanceProxies())
    return cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(skel_path)))


def usd_world(path, skel_path, times):
    """UsdSkel.Cache's world joint positions (F, J, 3) at the given time codes."""
    stage = Usd.Stage.Open(str(path))
    q = skel_query(stage, skel_path)
    xf = UsdGeom.XformCache()
    out = []
    for t in times:
        xf.SetTime(Usd.TimeCode(t))
        out.append(np.array(q.ComputeJointWorldTransforms(xf))[:, 3, :3])
    return np.stack(out)


def rot_error_deg(a, b):
    """Largest rotation angle between quaternion arrays, robust for tiny angles."""
    return float(np.degrees(np.linalg.norm(quat.log(quat.mul(quat.conj(a), quat.align(b, a))), axis=-1).max()))


def validation_errors(path):
    return [e for e in U.validate_usd(path) if e["type"] == "Error"]


def assert_same_layout(a, b):
    sa, sb = a.skeleton, b.skeleton
    assert sb.names == sa.names
    assert np.array_equal(sb.parents, sa.parents)
    assert sb.channels == sa.channels
    assert np.array_equal(sb.end_site_parents, sa.end_site_parents)
    assert np.abs(sb.end_site_offsets - sa.end_site_offsets).max(initial=0) <= 1e-12
    assert np.abs(sb.offsets - sa.offsets).max() <= 1e-9


def new_stage(path, fps=24.0, up="Y"):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    return stage


def add_skeleton(stage, root_path, joints, rest, anim_joints=None):
    """A SkelRoot with a Skeleton (rest translations ``rest``) and a bound animation."""
    root = UsdSkel.Root.Define(stage, root_path)
    skel = UsdSkel.Skeleton.Define(stage, root_path + "/Skel")
    skel.CreateJointsAttr(Vt.TokenArray(joints))
    m = np.tile(np.eye(4), (len(joints), 1, 1))
    m[:, 3, :3] = rest
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(m))
    parents = [joints.index(j.rsplit("/", 1)[0]) if "/" in j else -1 for j in joints]
    bind = m.copy()
    for i, p in enumerate(parents):
        if p >= 0:
            bind[i, 3, :3] += bind[p, 3, :3]
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(bind))
    anim = UsdSkel.Animation.Define(stage, root_path + "/Skel/Anim")
    anim.CreateJointsAttr(Vt.TokenArray(anim_joints if anim_joints is not None else joints))
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    return root, skel, anim


def set_pose(anim, t, trans, rots_xyzw):
    anim.CreateTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(trans, np.float32)), t)
    anim.CreateRotationsAttr().Set(Vt.QuatfArray.FromNumpy(np.asarray(rots_xyzw, np.float32)), t)
    if not anim.GetScalesAttr().HasAuthoredValue():  # UsdSkel ignores an animation without scales
        anim.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.ones((len(trans), 3), np.float16)))


def rx(deg):
    return from_euler([deg, 0, 0], "XYZ")


# ------------------------------------------------------------------ BVH -> USD -> BVH
@pytest.mark.parametrize("path", CORPUS_BVH or FIXTURE_BVH, ids=lambda p: p.name)
def test_bvh_usd_bvh_reproduces_channels(path, tmp_path):
    m = read_bvh(path)
    usd = tmp_path / "m.usdc"
    U.write_usd(m, usd)
    back = U.read_usd(usd)
    out = tmp_path / "back.bvh"
    write_bvh(back, out)
    src, got = motion_numbers(path), motion_numbers(out)
    assert got.shape == src.shape
    assert np.abs(got - src).max() <= 1e-6
    b = read_bvh(out)
    assert_same_layout(m, b)
    assert b.frame_time == m.frame_time
    # The motion read from USD is the one written, to double precision.
    assert rot_error_deg(back.rotations, m.rotations) <= 1e-9
    assert np.abs(back.translations - m.translations).max() <= 1e-12
    # The stage says Y-up and 0.01 m (USD's defaults), and remembers they were assumed.
    stage = Usd.Stage.Open(str(usd))
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert back.up_axis is None and back.meters_per_unit is None

    # UsdSkel's world joint transforms of our stage against our FK, every frame.
    ref = usd_world(usd, U.SKELETON_PATH, range(m.num_frames))
    h = analysis.body_height(m)
    assert np.abs(ref - m.world_positions()).max() <= 1e-5 * h
    assert validation_errors(usd) == []


@pytest.mark.parametrize("ext", [".usdc", ".usda"])
def test_lossless_values_stored_as_whole_number_differences(ext, tmp_path, monkeypatch):
    """A BVH source's channel values are decimals: the stage keeps them as whole-number
    frame-to-frame differences of value x 10^d (customData channelDecimals = d), which
    read back to the very same doubles, and BVH -> USD -> BVH is byte-identical. The
    .usdc is much smaller than with the doubles themselves (measured on cmu_01_01:
    4.81 -> 3.26 MB; this 344-frame walk: 0.61 -> 0.42 MB)."""
    src = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"  # four decimals
    m = read_bvh(src)
    usd = tmp_path / f"m{ext}"
    U.write_usd(m, usd)
    stage = Usd.Stage.Open(str(usd))
    custom = stage.GetPrimAtPath(U.SKELETON_PATH).GetCustomDataByKey(U.CUSTOM_KEY)
    assert custom["version"] == U.FORMAT_VERSION == 2 and custom["channelDecimals"] == 4
    attr = stage.GetPrimAtPath(U.ANIMATION_PATH).GetAttribute(U.VALUES_ATTR)
    stored = np.array([attr.Get(t) for t in range(m.num_frames)])
    values = usd_build._index_order_values(m)
    assert np.array_equal(stored, np.rint(stored)) and np.array_equal(stored[0], np.rint(values[0] * 1e4))
    assert np.array_equal(np.cumsum(stored, axis=0) / 1e4, values)
    back = U.read_usd(usd)
    assert np.array_equal(back.translations, m.translations) and np.array_equal(back.rotations, m.rotations)
    assert np.array_equal(back.euler_hint, m.euler_hint)
    out, direct = tmp_path / "back.bvh", tmp_path / "direct.bvh"
    write_bvh(back, out)
    write_bvh(m, direct)
    assert out.read_bytes() == direct.read_bytes()
    if ext == ".usdc":  # the same stage with the doubles themselves, for the size
        doubles = tmp_path / "doubles.usdc"
        monkeypatch.setattr(usd_build, "_decimal_integers", lambda values: (None, None))
        U.write_usd(m, doubles)
        assert usd.stat().st_size < 0.75 * doubles.stat().st_size
        assert "channelDecimals" not in Usd.Stage.Open(str(doubles)).GetPrimAtPath(
            U.SKELETON_PATH).GetCustomDataByKey(U.CUSTOM_KEY)
        back = U.read_usd(doubles)
        assert np.array_equal(back.rotations, m.rotations) and np.array_equal(back.euler_hint, m.euler_hint)


def test_decimal_integers_exact_or_none():
    v = np.array([[10.4194, -30.1003, 0.0], [-21.0, 1e-4, 123456.5]])
    d, k = usd_build._decimal_integers(v)
    assert d == 4 and np.array_equal(k / 1e4, v)
    assert usd_build._decimal_integers(np.array([[1.0, 2.0]]))[0] == 0
    assert usd_build._decimal_integers(np.array([[0.1 + 0.2]]))[0] is None  # 0.30000000000000004: a computed double
    assert usd_build._decimal_integers(np.array([[1e-10]]))[0] is None  # beyond MAX_DECIMALS
    assert usd_build._decimal_integers(np.zeros((3, 0)))[0] is None


def test_lossless_computed_values_and_version_1_files(tmp_path):
    """Values that are not short decimals (a computed motion) are stored as doubles,
    and read back exactly; a version-1 file (doubles, no channelDecimals) still reads."""
    m = read_bvh(FIXTURES / "fairmotion_sinusoidal.bvh")
    rng = np.random.default_rng(5)
    moved = m.oplus(rng.normal(scale=0.01, size=(m.num_frames, m.num_joints + 1, 3)))
    path = tmp_path / "moved.usda"
    U.write_usd(moved, path)
    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath(U.SKELETON_PATH)
    assert "channelDecimals" not in prim.GetCustomDataByKey(U.CUSTOM_KEY)
    back = U.read_usd(path)
    assert np.array_equal(back.translations, moved.translations)
    assert rot_error_deg(back.rotations, moved.rotations) <= 1e-9
    data = dict(prim.GetCustomDataByKey(U.CUSTOM_KEY))
    data["version"] = 1
    prim.SetCustomDataByKey(U.CUSTOM_KEY, data)
    stage.GetRootLayer().Save()
    again = U.read_usd(path)
    assert np.array_equal(again.translations, back.translations) and np.array_equal(again.rotations, back.rotations)


@pytest.mark.parametrize("value", ["4", 12, -1, True, 2.5])
def test_bad_channel_decimals_is_one_line(value, tmp_path):
    path = tmp_path / "m.usda"
    U.write_usd(read_bvh(FIXTURES / "fairmotion_sinusoidal.bvh"), path)
    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath(U.SKELETON_PATH)
    data = dict(prim.GetCustomDataByKey(U.CUSTOM_KEY))
    data["channelDecimals"] = value
    prim.SetCustomDataByKey(U.CUSTOM_KEY, data)
    stage.GetRootLayer().Save()
    with pytest.raises(InputError) as e:
        U.read_usd(path)
    assert str(e.value).startswith(f"{path}: {U.SKELETON_PATH} customData mocapfit.channelDecimals: ")
    assert "is not a number of decimals (0..9)" in str(e.value) and "\n" not in str(e.value)


def test_edited_difference_falls_back_to_the_animation(tmp_path):
    """One frame's stored difference changed elsewhere shifts every later frame: the
    values then disagree with the animation, which is read instead."""
    path = tmp_path / "m.usda"
    m = edited_channels_usd(path)
    with pytest.warns(UserWarning, match="disagree"):
        back = U.read_usd(path)
    assert rot_error_deg(back.rotations, m.rotations) <= 1e-4


@pytest.mark.parametrize("path", [FIXTURES / "cmu_131_03_starthopstop_max.bvh",
                                  FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh"], ids=lambda p: p.name)
def test_float32_route_precision(path, tmp_path):
    """What the schema's float32 data alone carries (no mocapfit channel values)."""
    m = read_bvh(path)
    usd = tmp_path / "m.usda"
    U.write_usd(m, usd, lossless=False)
    back = U.read_usd(usd)
    assert_same_layout(m, back)
    assert rot_error_deg(back.rotations, m.rotations) <= 2e-5  # measured <= 1e-5 on the corpus
    scale = np.abs(m.translations).max()
    assert np.abs(back.translations - m.translations).max() <= 1e-7 * scale  # float32: 6e-8
    # Channels: ~1e-5 degrees off, and where the source flips by 180 or passes 180 the
    # continuous triple differs from the source's own by whole turns/branches.
    out = tmp_path / "back.bvh"
    write_bvh(back, out)
    diff = np.abs(motion_numbers(out) - motion_numbers(path))
    assert diff.max() > 90  # these two files do flip (why lossless is the default)
    assert np.median(diff) <= 1e-5


def test_stage_layout_and_metadata(tmp_path):
    m = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    m = m.replace(meters_per_unit=0.0254 / 0.45)
    path = tmp_path / "walk.usda"
    save_motion(m, path)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 120.0 and stage.GetFramesPerSecond() == 120.0
    assert stage.GetStartTimeCode() == 0.0 and stage.GetEndTimeCode() == m.num_frames - 1
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.0254 / 0.45, rel=1e-12)
    root = stage.GetDefaultPrim()
    assert root.GetPath() == Sdf.Path(U.ROOT_PATH) and root.IsA(UsdSkel.Root)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(U.SKELETON_PATH))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(U.ANIMATION_PATH))
    assert UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().GetTargets() == [anim.GetPath()]
    joints = list(skel.GetJointsAttr().Get())
    assert joints[0] == "Hips" and joints[2] == "Hips/LHipJoint/LeftUpLeg"
    assert list(skel.GetJointNamesAttr().Get()) == list(m.skeleton.names)
    assert list(anim.GetJointsAttr().Get()) == joints
    # restTransforms: the offsets; bindTransforms: the rest pose in skeleton space.
    rest = np.array(skel.GetRestTransformsAttr().Get())
    bind = np.array(skel.GetBindTransformsAttr().Get())
    assert np.array_equal(rest[:, 3, :3], m.skeleton.offsets)
    assert np.abs(bind[:, 3, :3] - Motion.rest(m.skeleton).world_positions()[0]).max() <= 1e-12
    assert np.array_equal(rest[:, :3, :3], np.tile(np.eye(3), (m.num_joints, 1, 1)))
    # All three components sampled at every frame.
    for attr in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()):
        assert attr.GetTimeSamples() == [float(f) for f in range(m.num_frames)]
    assert np.array_equal(np.array(anim.GetScalesAttr().Get(7)), np.ones((m.num_joints, 3)))
    # Extents: what UsdGeom's own extent computation gives, every 50th frame.
    for t in range(0, m.num_frames, 50):
        for p in (U.ROOT_PATH, U.SKELETON_PATH):
            b = UsdGeom.Boundable(stage.GetPrimAtPath(p))
            ours = np.array(b.GetExtentAttr().Get(t))
            theirs = np.array(UsdGeom.Boundable.ComputeExtentFromPlugins(b, Usd.TimeCode(t)))
            assert np.abs(ours - theirs).max() <= 1e-5
    data = skel.GetPrim().GetCustomDataByKey("mocapfit")
    assert data["frameTime"] == "83333/10000000"
    assert list(data["endSiteParents"]) == list(m.skeleton.end_site_parents)
    assert list(data["bvhChannels"])[0] == "Xposition Yposition Zposition Zrotation Yrotation Xrotation"
    back = U.read_usd(path)
    assert back.frame_time == Fraction(83333, 10000000)
    assert back.meters_per_unit == pytest.approx(0.0254 / 0.45, rel=1e-12)


@pytest.mark.parametrize("ext", [".usda", ".usdc", ".usdz", ".usd"])
def test_formats_validate_and_are_deterministic(ext, tmp_path):
    m = read_bvh(FIXTURES / "bartekk_example_wisc_classic.bvh")
    a, b = tmp_path / f"a{ext}", tmp_path / f"sub/a{ext}"
    b.parent.mkdir()
    U.write_usd(m, a)
    U.write_usd(m, b)
    assert a.read_bytes() == b.read_bytes()
    assert U.validate_usd(a) == []  # not even warnings
    back = load_motion(a)
    assert np.abs(motion_numbers_from(back) - motion_numbers_from(m)).max() <= 1e-9
    head = a.read_bytes()[:8]
    assert head.startswith({".usda": b"#usda", ".usdc": b"PXR-USDC", ".usd": b"PXR-USDC", ".usdz": b"PK"}[ext])
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind
    if ext == ".usdz":  # the package entry carries a fixed date, not the time of writing
        import zipfile

        (entry,) = zipfile.ZipFile(a).infolist()
        assert (entry.filename, entry.date_time, entry.compress_type) == ("a.usdc", (2000, 1, 1, 0, 0, 0), 0)


def test_a_package_written_through_its_temporary_is_named_after_its_output(tmp_path):
    """The CLI writes every output to a temporary beside it; a .usdz package's layer is
    still named after the output, so two runs give the same bytes."""
    from click.testing import CliRunner

    from mocapfit.cli.main import cli

    a, b = tmp_path / "walk.usdz", tmp_path / "again" / "walk.usdz"
    b.parent.mkdir()
    for out in (a, b):
        res = CliRunner().invoke(cli, ["convert", str(FIXTURES / "bartekk_example_wisc_classic.bvh"), str(out), "-q"])
        assert res.exit_code == 0, res.output
    assert a.read_bytes() == b.read_bytes()
    import zipfile

    assert zipfile.ZipFile(a).namelist() == ["walk.usdc"]


def motion_numbers_from(motion):
    return channel_values(motion)[0]


def test_joint_names_made_valid_and_unique(tmp_path):
    names = ["mixamorig:Hips", "Left Hand", "Left_Hand", "3rd", "Left Hand.001"]
    skel = Skeleton(names, [-1, 0, 0, 1, 0], np.arange(15.0).reshape(5, 3))
    F = 4
    rots = from_euler(np.random.default_rng(1).uniform(-170, 170, (F, 5, 3)), "ZYX")
    m = Motion(skel, np.broadcast_to(skel.offsets, (F, 5, 3)).copy(), rots, Fraction(1, 30))
    path = tmp_path / "n.usda"
    U.write_usd(m, path)
    stage = Usd.Stage.Open(str(path))
    tokens = list(UsdSkel.Skeleton(stage.GetPrimAtPath(U.SKELETON_PATH)).GetJointsAttr().Get())
    assert tokens == ["mixamorig_Hips", "mixamorig_Hips/Left_Hand", "mixamorig_Hips/Left_Hand_2",
                      "mixamorig_Hips/Left_Hand/_rd", "mixamorig_Hips/Left_Hand_001"]
    assert UsdSkel.Topology(tokens).Validate()[0]
    back = U.read_usd(path)
    assert back.skeleton.names == tuple(names)
    assert rot_error_deg(back.rotations, rots) <= 1e-9
    assert validation_errors(path) == []


# ------------------------------------------------------------------------- reading
def test_subset_animation_in_another_order(tmp_path):
    path = tmp_path / "subset.usda"
    stage = new_stage(path)
    joints = ["A", "A/B", "A/B/C", "A/D"]
    rest = np.array([[0, 1, 0], [0, 2, 0], [0, 3, 0], [1, 0, 0]], float)
    _, skel, anim = add_skeleton(stage, "/R", joints, rest, anim_joints=["A/D", "A"])
    for t in range(3):
        set_pose(anim, t, [[2, 0, 0], [0, 5 + t, 0]], [rx(10 * t), rx(-20 * t)])
    stage.GetRootLayer().Save()
    m = U.read_usd(path)
    assert m.skeleton.names == ("A", "B", "C", "D") and m.num_frames == 3
    assert list(m.skeleton.parents) == [-1, 0, 1, 0]
    # Joints outside the animation keep restTransforms; D is translated to (2, 0, 0).
    assert np.abs(m.translations[:, 1] - [0, 2, 0]).max() <= 1e-12
    assert np.abs(m.translations[:, 3] - [2, 0, 0]).max() <= 1e-6
    assert np.abs(m.translations[:, 0] - np.array([[0, 5 + t, 0] for t in range(3)])).max() <= 1e-6
    assert rot_error_deg(m.rotations[:, 0], np.stack([rx(-20 * t) for t in range(3)])) <= 1e-4
    assert rot_error_deg(m.rotations[:, 3], np.stack([rx(10 * t) for t in range(3)])) <= 1e-4
    assert rot_error_deg(m.rotations[:, 1:3], quat.identity((3, 2))) <= 1e-9
    ref = usd_world(path, "/R/Skel", range(3))
    assert np.abs(m.world_positions() - ref).max() <= 1e-7 * 10  # float32 quatf, 10-unit rig
    # Only the root and the translated joint D need position channels.
    assert [any(c.endswith("position") for c in ch) for ch in m.skeleton.channels] == [True, False, False, False]


def test_several_skeletons_choose_and_list(tmp_path):
    path = tmp_path / "two.usda"
    stage = new_stage(path, up="Z")
    _, _, a1 = add_skeleton(stage, "/First", ["a", "a/b"], [[0, 0, 0], [0, 0, 1]])
    _, _, a2 = add_skeleton(stage, "/Second", ["x", "x/y", "x/y/z"], [[0, 0, 0], [0, 0, 2], [0, 0, 2]])
    set_pose(a1, 0, [[0, 0, 0], [0, 0, 1]], [rx(0), rx(30)])
    set_pose(a2, 0, [[1, 0, 0], [0, 0, 2], [0, 0, 2]], [rx(0), rx(45), rx(45)])
    UsdSkel.Skeleton.Define(stage, "/Unbound/Skel").CreateJointsAttr(Vt.TokenArray(["q"]))
    stage.GetRootLayer().Save()

    listed = U.list_skeletons(path)
    assert [(s["path"], s["joints"], s["animation"], s["readable"], s["selected"]) for s in listed] == [
        ("/First/Skel", 2, "/First/Skel/Anim", True, True),
        ("/Second/Skel", 3, "/Second/Skel/Anim", True, False),
        ("/Unbound/Skel", 1, None, False, False),
    ]
    assert [s["selected"] for s in U.list_skeletons(path, "/Second/Skel")] == [False, True, False]
    assert U.read_usd(path).num_joints == 2
    m = U.read_usd(path, skeleton="/Second/Skel")
    assert m.skeleton.names == ("x", "y", "z") and m.up_axis == "Z" and m.meters_per_unit == 1.0
    # z at x + (0,0,2) + R_x(45)(0,0,2): the root is not rotated, y is by 45 degrees.
    s = np.sqrt(0.5)
    expect = np.array([1, 0, 0]) + np.array([0, 0, 2]) + 2 * np.array([0, -s, s])
    assert np.abs(m.world_positions()[0, 2] - expect).max() <= 1e-6
    with pytest.raises(InputError, match="no animation bound"):
        U.read_usd(path, skeleton="/Unbound/Skel")
    with pytest.raises(InputError, match=r"no Skeleton prim at /Nope \(skeletons: /First/Skel, /Second/Skel"):
        U.read_usd(path, skeleton="/Nope")


def test_fixture_with_three_skeletons():
    """maya-usd's frame-rate test file: 3 Skeletons, each with its own animation."""
    path = FIXTURES / "mayausd_framerate.usda"
    listed = U.list_skeletons(path)
    assert [s["path"] for s in listed] == ["/Root/joint1", "/Root/joint4", "/Root/joint5"]
    assert all(s["readable"] for s in listed)
    for s in listed:
        m = U.read_usd(path, skeleton=s["path"])
        assert m.frame_time == Fraction(1, 60) and m.num_frames == 20
        ref = usd_world(path, s["path"], np.arange(1.0, 21.0))
        # (joints held at rest within 1e-6 x size take restTransforms' double values)
        assert np.abs(m.world_positions() - ref).max() <= 1e-6 * max(1.0, np.abs(ref).max())


def test_sparse_keys_resampled_with_usd_interpolation():
    """OpenUSD's skinnedArm: one joint of three animated, keys at time codes 1 and 10."""
    path = FIXTURES / "openusd_doxygen_skinnedArm.usda"
    m = U.read_usd(path)
    assert m.num_frames == 10 and m.frame_time == Fraction(1, 24)
    assert m.skeleton.names == ("Shoulder", "Elbow", "Hand")
    ref = usd_world(path, "/Model/Skel", np.arange(1.0, 11.0))
    assert np.abs(m.world_positions() - ref).max() <= 1e-9
    # Independently: USD slerps the elbow from 0 to 90 degrees about X over 9 frames.
    theta = np.radians(10.0 * np.arange(10))
    hand = np.stack([np.zeros(10), -2 * np.sin(theta), 2 + 2 * np.cos(theta)], axis=1)
    assert np.abs(m.world_positions()[:, 2] - hand).max() <= 1e-4


def test_uneven_and_dense_samples(tmp_path):
    path = tmp_path / "uneven.usda"
    stage = new_stage(path, fps=24.0)
    _, _, anim = add_skeleton(stage, "/R", ["a", "a/b"], [[0, 0, 0], [0, 1, 0]])
    for t, deg in ((0, 0), (1, 10), (4, 40), (10, 100)):
        set_pose(anim, t, [[0, 0, 0], [0, 1, 0]], [rx(0), rx(deg)])
    dense = tmp_path / "dense.usda"
    st2 = new_stage(dense, fps=24.0)
    _, _, anim2 = add_skeleton(st2, "/R", ["a", "a/b"], [[0, 0, 0], [0, 1, 0]])
    for k in range(5):
        set_pose(anim2, 0.5 * k, [[0, 0, 0], [0, 1, 0]], [rx(0), rx(7 * k)])
    stage.GetRootLayer().Save()
    st2.GetRootLayer().Save()

    m = U.read_usd(path)  # uneven keys -> frames at every time code 0..10
    assert m.num_frames == 11 and m.frame_time == Fraction(1, 24)
    ang = np.degrees(np.linalg.norm(quat.log(m.rotations[:, 1]), axis=-1))
    assert np.abs(ang - 10.0 * np.arange(11)).max() <= 1e-3  # linear in angle: slerp
    assert np.abs(m.world_positions() - usd_world(path, "/R/Skel", range(11))).max() <= 1e-9

    d = U.read_usd(dense)  # uniform keys denser than the frame rate are kept as they are
    assert d.num_frames == 5 and d.frame_time == Fraction(1, 48)
    ang = np.degrees(np.linalg.norm(quat.log(d.rotations[:, 1]), axis=-1))
    assert np.abs(ang - 7.0 * np.arange(5)).max() <= 1e-4


def test_transformed_skeleton_several_roots_and_scales(tmp_path):
    """A rotated SkelRoot is baked into the root; two root joints get a common root;
    joint scales keep joint positions (with a warning)."""
    path = tmp_path / "odd.usda"
    stage = new_stage(path, up="Z")
    root, skel, anim = add_skeleton(stage, "/R", ["a", "a/b", "c"], [[0, 0, 0], [0, 1, 0], [3, 0, 0]])
    UsdGeom.Xformable(root).AddRotateXOp().Set(90.0)
    UsdGeom.Xformable(root).AddTranslateOp().Set(Gf.Vec3d(0, 0, 5))
    for t in range(2):
        set_pose(anim, t, [[0, 0, t], [0, 1, 0], [3, 0, 0]], [rx(0), rx(20 * t), rx(0)])
        anim.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.array([[2, 2, 2], [1, 1, 1], [1, 1, 1]], np.float16)), t)
    stage.GetRootLayer().Save()
    with pytest.warns(UserWarning, match="scales joints"):
        m = U.read_usd(path)
    assert m.skeleton.names == ("Skel", "a", "b", "c")
    assert list(m.skeleton.parents) == [-1, 0, 1, 0]
    ref = usd_world(path, "/R/Skel", range(2))
    assert np.abs(m.world_positions()[:, 1:] - ref).max() <= 1e-6
    out = tmp_path / "odd.bvh"
    write_bvh(m, out)
    assert np.abs(read_bvh(out).world_positions()[:, 1:] - ref).max() <= 1e-5


def test_edited_stage_falls_back_to_the_animation(tmp_path):
    """If the animation no longer matches our stored channel values, the animation wins."""
    m = read_bvh(FIXTURES / "fairmotion_sinusoidal.bvh")
    path = tmp_path / "m.usda"
    U.write_usd(m, path)
    stage = Usd.Stage.Open(str(path))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(U.ANIMATION_PATH))
    r = np.array(anim.GetRotationsAttr().Get(3))
    r[1] = quat.mul(r[1], rx(30)).astype(np.float32)
    anim.GetRotationsAttr().Set(Vt.QuatfArray.FromNumpy(r), 3)
    stage.GetRootLayer().Save()
    with pytest.warns(UserWarning, match="disagree"):
        back = U.read_usd(path)
    assert back.skeleton.channels == m.skeleton.channels  # layout still from customData
    assert rot_error_deg(back.rotations[3, 1], quat.mul(m.rotations[3, 1], rx(30))) <= 1e-4
    assert rot_error_deg(back.rotations[4], m.rotations[4]) <= 1e-4


@pytest.mark.parametrize("path", CORPUS_USD, ids=lambda p: p.name)
def test_corpus_usd_reads_and_converts(path, tmp_path):
    need_corpus()
    listed = U.list_skeletons(path)
    readable = [s for s in listed if s["readable"]]
    if not readable:
        with pytest.raises(MocapfitError, match="no animated skeleton|no UsdSkel Skeleton"):
            U.read_usd(path)
        return
    for s in readable:
        with pytest.warns() if "imagingGL_skeleton" in path.name else _no_warning():
            m = U.read_usd(path, skeleton=s["path"])
        out = tmp_path / "out.bvh"
        write_bvh(m, out)
        b = read_bvh(out)
        stage = Usd.Stage.Open(str(path))
        q = skel_query(stage, s["path"])
        times, ft = usd_checks.frame_times(stage, stage.GetPrimAtPath(s["path"]), q.GetAnimQuery(), pxr)
        times = [t.GetValue() if isinstance(t, Usd.TimeCode) else t for t in times]
        ref = usd_world(path, s["path"], [0.0 if np.isnan(t) else t for t in times])
        extra = b.num_joints - s["joints"]  # a common root added above several roots
        size = max(float((ref.max(axis=1) - ref.min(axis=1)).max()), 1e-12)
        err = np.abs(b.world_positions()[:, extra:] - ref).max()
        assert err <= 1e-4 * size or err <= 1e-6, (s["path"], err / size)
        assert m.up_axis == UsdGeom.GetStageUpAxis(stage)
        assert m.meters_per_unit == UsdGeom.GetStageMetersPerUnit(stage)


class _no_warning:
    def __enter__(self):
        import warnings

        self.cm = warnings.catch_warnings()
        self.cm.__enter__()
        warnings.simplefilter("error")

    def __exit__(self, *exc):
        return self.cm.__exit__(*exc)


def test_hik_export_humanoid():
    need_corpus()
    from conftest import CORPUS

    m = U.read_usd(CORPUS / "usd" / "mayausd_HIK_Export.usda")
    got = (m.num_joints, m.num_frames, m.frame_time, m.up_axis, m.meters_per_unit)
    assert got == (70, 101, Fraction(1, 24), "Z", 0.01)
    assert m.skeleton.names[0] == "Fight_Hips"
    assert analysis.up_axis_index(m.replace(up_axis=None)) == 2  # the data is Z-up, as the stage says


# --------------------------------------------------------------------------- errors
def test_clear_errors(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        U.read_usd(tmp_path / "missing.usda")
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\ndef Xform \"A\" {\n  float x = \n")
    with pytest.raises(InputError, match=r"bad\.usda: USD cannot open the stage"):
        U.read_usd(bad)
    empty = tmp_path / "empty.usda"
    stage = Usd.Stage.CreateNew(str(empty))
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="no UsdSkel Skeleton in the stage"):
        load_motion(empty)
    with pytest.raises(InputError, match="output folder does not exist"):
        U.write_usd(read_bvh(FIXTURE_BVH[0]), tmp_path / "nope" / "x.usda")


def test_missing_pxr_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "pxr", None)  # import pxr now raises ImportError
    with pytest.raises(MissingExtraError, match=r"pip install -e '\.\[usd\]'"):
        U.read_usd(tmp_path / "x.usda")
    with pytest.raises(MissingExtraError, match="usd-core"):
        U.write_usd(read_bvh(FIXTURE_BVH[0]), tmp_path / "x.usda")


# ------------------------------------------------------------------------------ CLI
def test_cli_convert_and_info(tmp_path):
    from click.testing import CliRunner

    from mocapfit.cli.main import cli

    src = FIXTURES / "cmu_131_03_starthopstop_max.bvh"
    usd, back = tmp_path / "hop.usdz", tmp_path / "hop.bvh"
    run = CliRunner().invoke
    r = run(cli, ["convert", str(src), str(usd), "--units", "cmu"])
    assert r.exit_code == 0, r.output
    r = run(cli, ["convert", str(usd), str(back)])
    assert r.exit_code == 0, r.output
    assert np.abs(motion_numbers(back) - motion_numbers(src)).max() <= 1e-6
    r = run(cli, ["info", str(usd), "--json"])
    assert r.exit_code == 0, r.output
    import json

    d = json.loads(r.stdout)
    assert d["skeletons"][0]["path"] == U.SKELETON_PATH and d["skeletons"][0]["selected"]
    assert d["meters_per_unit"] == pytest.approx(0.0254 / 0.45) and d["fps"] == 120.0
    r = run(cli, ["info", str(FIXTURES / "mayausd_framerate.usda"), "--skeleton", "/Root/joint4"])
    assert r.exit_code == 0 and "* /Root/joint4" in r.stdout
    r = run(cli, ["info", str(FIXTURES / "mayausd_framerate.usda"), "--skeleton", "/Root/x"])
    assert r.exit_code == 1 and "no Skeleton prim at /Root/x" in r.output


# --------------------------------------------------------------------------- stitch
def _stitch(**kw):
    stitch = pytest.importorskip("mocapfit.cli.stitch")
    return stitch.run_stitch(**kw)


def test_stitch_bvh_inputs_usd_output(tmp_path):
    walk, run_ = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh", FIXTURES / "cmu_02_03_run_mb.bvh"
    usd, bvh = tmp_path / "walk_run.usda", tmp_path / "walk_run.bvh"
    rep = _stitch(inputs=[walk, run_], outputs=[usd, bvh], trim_start=1, units="cmu")
    assert rep["outputs"] == [str(usd), str(bvh)]
    assert validation_errors(usd) == []
    from_usd = U.read_usd(usd)
    from_bvh = read_bvh(bvh)
    assert from_usd.num_frames == from_bvh.num_frames > 300
    assert from_usd.meters_per_unit == pytest.approx(0.0254 / 0.45)
    out = tmp_path / "via_usd.bvh"
    write_bvh(from_usd, out)
    assert np.abs(motion_numbers(out) - motion_numbers(bvh)).max() <= 1e-6
    ref = usd_world(usd, U.SKELETON_PATH, range(from_usd.num_frames))
    assert np.abs(ref - from_bvh.world_positions()).max() <= 1e-5 * analysis.body_height(from_bvh)


def test_stitch_usd_inputs(tmp_path):
    walk, run_ = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh", FIXTURES / "cmu_02_03_run_mb.bvh"
    uw, ur = tmp_path / "walk.usdc", tmp_path / "run.usdz"
    U.write_usd(read_bvh(walk), uw)
    U.write_usd(read_bvh(run_), ur)
    kw = dict(trim_start=1, units="cmu", method="crossfade")
    a = tmp_path / "from_usd.bvh"
    b = tmp_path / "from_bvh.bvh"
    rep_usd = _stitch(inputs=[uw, ur], outputs=[a], **kw)
    rep_bvh = _stitch(inputs=[walk, run_], outputs=[b], **kw)
    assert rep_usd["transitions"][0]["a_frame"] == rep_bvh["transitions"][0]["a_frame"]
    assert rep_usd["transitions"][0]["b_frame"] == rep_bvh["transitions"][0]["b_frame"]
    assert np.abs(motion_numbers(a) - motion_numbers(b)).max() <= 1e-6


def test_custom_data_ignored_when_joints_were_changed(tmp_path):
    """Another tool renaming or reordering joints leaves our customData stale: it is
    not applied, and the skeleton is read as any UsdSkel skeleton."""
    m = read_bvh(FIXTURES / "fairmotion_sinusoidal.bvh")
    path = tmp_path / "m.usda"
    U.write_usd(m, path)
    stage = Usd.Stage.Open(str(path))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(U.SKELETON_PATH))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(U.ANIMATION_PATH))
    tokens = [t.replace("child", "kid") for t in skel.GetJointsAttr().Get()]
    for a in (skel.GetJointsAttr(), anim.GetJointsAttr()):
        a.Set(Vt.TokenArray(tokens))
    stage.GetRootLayer().Save()
    back = U.read_usd(path)
    assert back.skeleton.names == m.skeleton.names  # jointNames still hold the names
    assert back.skeleton.channels[1] == ("Zrotation", "Yrotation", "Xrotation")  # not the file's XYZ
    assert m.skeleton.channels[1] == ("Xrotation", "Yrotation", "Zrotation")
    assert back.frame_time == Fraction(1, 60)  # nominal rate from the stage, not the exact customData
    assert rot_error_deg(back.rotations, m.rotations) <= 2e-5
    h = analysis.body_height(m)
    assert np.abs(back.world_positions() - m.world_positions()).max() <= 1e-6 * h


def test_animation_source_inherited_from_the_skel_root(tmp_path):
    path = tmp_path / "inherit.usda"
    stage = new_stage(path)
    root, skel, anim = add_skeleton(stage, "/R", ["a", "a/b"], [[0, 0, 0], [0, 1, 0]])
    skel.GetPrim().RemoveProperty("skel:animationSource")
    UsdSkel.BindingAPI.Apply(root.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    for t, deg in ((0, 30), (1, 60)):
        set_pose(anim, t, [[0, 0, 0], [0, 1, 0]], [rx(0), rx(deg)])
    stage.GetRootLayer().Save()
    assert U.list_skeletons(path)[0]["animation"] == "/R/Skel/Anim"
    m = U.read_usd(path)
    ang = np.degrees(np.linalg.norm(quat.log(m.rotations[:, 1]), axis=-1))
    assert np.abs(ang - [30, 60]).max() <= 1e-5


def test_joint_order_other_than_depth_first(tmp_path):
    """Joints in breadth-first order (as a USD file may list them): the stored channel
    values follow the skeleton's order, the BVH writer's depth-first one is rebuilt."""
    skel = Skeleton(["r", "a", "b", "a1", "b1"], [-1, 0, 0, 1, 2],
                    [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 2, 0]],
                    channels=[DEFAULT_ROOT,
                              ("Xrotation", "Yrotation", "Zrotation"),
                              ("Zrotation", "Xrotation", "Yrotation"),
                              ("Yrotation", "Xrotation", "Zrotation"),
                              ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")])
    F = 6
    rng = np.random.default_rng(5)
    t = np.broadcast_to(skel.offsets, (F, 5, 3)).copy()
    t[:, 0] = rng.normal(size=(F, 3))
    t[:, 4] = rng.normal(size=(F, 3))
    m = Motion(skel, t, from_euler(rng.uniform(-179, 179, (F, 5, 3)), "XYZ"), Fraction(1, 50))
    direct, via = tmp_path / "direct.bvh", tmp_path / "via.bvh"
    write_bvh(m, direct)
    U.write_usd(m, tmp_path / "m.usda")
    back = U.read_usd(tmp_path / "m.usda")
    assert back.skeleton.channels == skel.channels
    write_bvh(back, via)
    assert via.read_text() == direct.read_text()


# ------------------------------------------------------------------------------ fit
def test_fit_usd_input_and_output(tmp_path):
    fitcli = pytest.importorskip("mocapfit.cli.fit")
    walk = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
    cons = FIXTURES / "fit_walk_constraints.json"
    if not cons.exists():
        pytest.skip("fit constraint fixture absent")
    src = tmp_path / "walk.usdc"
    U.write_usd(read_bvh(walk), src)
    out_usd, out_bvh = tmp_path / "fit.usda", tmp_path / "fit_from_bvh.bvh"
    a = fitcli.run_fit(src, cons, outputs=[out_usd], skeleton=U.SKELETON_PATH, quiet=True)
    b = fitcli.run_fit(walk, cons, outputs=[out_bvh], quiet=True)
    assert [c["satisfied"] for c in a["constraints"]] == [c["satisfied"] for c in b["constraints"]]
    assert validation_errors(out_usd) == []
    via = tmp_path / "fit_via_usd.bvh"
    write_bvh(U.read_usd(out_usd), via)
    assert np.abs(motion_numbers(via) - motion_numbers(out_bvh)).max() <= 1e-6


# ------------------------------------------------------------ long exports, signals
def _looped(src, frames):
    m = read_bvh(src)
    return m[np.arange(frames) % m.num_frames]


@pytest.mark.parametrize("ext", [".usda", ".usdc", ".usdz"])
def test_export_by_a_child_process_gives_the_same_bytes(ext, tmp_path, monkeypatch):
    """Long exports are built and written by a child process: the same bytes as in
    process, errors still one InputError, nothing left beside the output."""
    m = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    here, child = tmp_path / "a" / f"m{ext}", tmp_path / "b" / f"m{ext}"
    monkeypatch.setattr(usd_export, "IN_PROCESS_EXPORT_SECONDS", float("inf"))
    U.write_usd(m, here)
    monkeypatch.setattr(usd_export, "IN_PROCESS_EXPORT_SECONDS", 0.0)
    calls = []
    real = usd_export._export_in_child
    monkeypatch.setattr(usd_export, "_export_in_child", lambda *a: calls.append(a) or real(*a))
    U.write_usd(m, child)
    assert len(calls) == 1
    assert here.read_bytes() == child.read_bytes()
    if ext != ".usdz":  # the child read the file back: the transaction's check does not open it again
        monkeypatch.setattr(usd_export, "list_skeletons", lambda *a: pytest.fail("opened again"))
        U.check_written(child)
        monkeypatch.undo()
        monkeypatch.setattr(usd_export, "IN_PROCESS_EXPORT_SECONDS", 0.0)
    U.check_written(child)  # .usda: in a child process (a big text), else in process
    assert sorted(p.name for p in child.parent.iterdir()) == [child.name]
    back = U.read_usd(child)
    assert np.array_equal(back.rotations, m.rotations) and np.array_equal(back.translations, m.translations)


def test_export_child_error_is_one_input_error(tmp_path, monkeypatch):
    """An error in the child (here Sdf cannot write its file: a file stands where its
    folder should be) comes back as one InputError naming the output."""
    m = read_bvh(FIXTURES / "fairmotion_sinusoidal.bvh")
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError) as e:
        usd_export._export_in_child(m, True, tmp_path / "file" / "x.usda", tmp_path / "x.usda")
    assert str(e.value).startswith(f"{tmp_path / 'x.usda'}: USD could not write the file")
    assert "\n" not in str(e.value)


def test_written_check_of_a_big_text_stage_in_a_child(tmp_path, monkeypatch):
    """The read-back check of a big .usda runs in a child; a damaged file is one
    InputError naming it."""
    monkeypatch.setattr(usd_export, "IN_PROCESS_EXPORT_SECONDS", 0.0)
    good, bad = tmp_path / "good.usda", tmp_path / "bad.usda"
    U.write_usd(read_bvh(FIXTURES / "fairmotion_sinusoidal.bvh"), good)
    usd_export._checked.clear()
    U.check_written(good)
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(InputError) as e:
        U.check_written(bad)
    assert str(e.value).startswith(f"{bad}: USD cannot open the stage") and "\n" not in str(e.value)


def test_sigterm_during_a_long_usda_export_exits_130_and_leaves_nothing(tmp_path):
    """SIGTERM while Sdf writes a big .usda (an export that holds the interpreter for
    seconds, so in process no handler could run): the export child is stopped, exit
    130 with one line, no output and no temporary (ours or Sdf's). The event: the child
    opens a FIFO just before Sdf starts writing (a test hook), no sleep."""
    import os
    import signal
    import subprocess

    from conftest import time_limit

    src = tmp_path / "long.bvh"
    write_bvh(_looped(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh", 6000), src)  # ~1.5 s of .usda export
    fifo = tmp_path / "export-started"
    os.mkfifo(fifo)
    env = {**os.environ, U.EXPORT_STARTED_FIFO_ENV: str(fifo)}
    p = subprocess.Popen([sys.executable, "-m", "mocapfit", "convert", src, tmp_path / "out.usda", "--units", "cm"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    with time_limit(120), open(fifo, "rb"):  # returns once the child has opened it
        p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)  # (a hang guard, not a speed assertion)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "mocapfit: interrupted" and "Traceback" not in err
    assert sorted(f.name for f in tmp_path.iterdir()) == ["export-started", "long.bvh"]
