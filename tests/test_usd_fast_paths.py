"""The shortcuts that make USD reading and writing cost what pxr itself costs decide as
the long ways do: the lossless read's agreement check on the animation's own samples
(against UsdSkel's world transforms), and the writer's channel values taken from the
hints that give the rotations (against ``to_euler`` and then the hints where within 1e-9)."""

import warnings

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402

from mocapfit import quat  # noqa: E402
from mocapfit.formats import channels  # noqa: E402
from mocapfit.formats import usd as U  # noqa: E402
from mocapfit.formats.bvh import read_bvh  # noqa: E402

from conftest import FIXTURES  # noqa: E402

SINE = FIXTURES / "fairmotion_sinusoidal.bvh"


@pytest.fixture(scope="module")
def sine():
    return read_bvh(SINE)


def _read(path):
    """(motion, whether the stored values were said to disagree)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = U.read_usd(path)
    return m, any("disagree" in str(w.message) for w in caught)


def _stage(sine, folder, name, edit=None, xform=False):
    """Our file of ``sine``; ``edit(translations, rotations)`` changes frame 3's samples;
    ``xform``: a zero translation op on the Skeleton prim, which takes the read to
    UsdSkel's world transforms (the same joints, another route)."""
    path = folder / f"{name}.usda"
    U.write_usd(sine, path)
    stage = Usd.Stage.Open(str(path))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(U.ANIMATION_PATH))
    if edit is not None:
        t, r = np.array(anim.GetTranslationsAttr().Get(3)), np.array(anim.GetRotationsAttr().Get(3))
        t, r = edit(t, r)
        anim.GetTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(t.astype(np.float32)), 3)
        anim.GetRotationsAttr().Set(Vt.QuatfArray.FromNumpy(r.astype(np.float32)), 3)
    if xform:
        UsdGeom.Xformable(stage.GetPrimAtPath(U.SKELETON_PATH)).AddTranslateOp().Set(Gf.Vec3d(0, 0, 0))
    stage.GetRootLayer().Save()
    return path


def _turn_rotvec(r, deg):
    """Frame 3's rotations with joint 1 turned ``deg`` degrees more about x."""
    out = r.copy()
    out[1] = quat.mul(r[1], quat.exp(np.array([np.radians(deg), 0.0, 0.0])))
    return out


EDITS = {
    "none": None,
    "a float32 step": lambda t, r: (np.nextafter(t, np.float32(np.inf)), r),  # within round-off: agrees
    "translation +1e-3 of the root": lambda t, r: (t + np.array([1e-3 * np.abs(t).max(), 0, 0]), r),
    "rotation 0.1 degree": lambda t, r: (t, _turn_rotvec(r.astype(float), 0.1)),
    "rotation 30 degrees": lambda t, r: (t, _turn_rotvec(r.astype(float), 30.0)),
    "rotation sign flipped": lambda t, r: (t, -r),  # the same rotations: agrees
}


@pytest.mark.parametrize("edit", list(EDITS), ids=list(EDITS))
def test_agreement_on_own_samples_decides_as_on_usdskel_world_transforms(sine, tmp_path, edit):
    fast, said_fast = _read(_stage(sine, tmp_path, "fast", EDITS[edit]))
    slow, said_slow = _read(_stage(sine, tmp_path, "slow", EDITS[edit], xform=True))
    assert said_fast == said_slow == (edit not in ("none", "a float32 step", "rotation sign flipped"))
    if not said_fast:  # the stored values: exactly the motion written, either way
        for m in (fast, slow):
            assert np.array_equal(m.translations, sine.translations)
            assert np.array_equal(m.euler_hint, sine.euler_hint, equal_nan=True)


def _reference(motion):
    """Channel values as the USD writer made them before the shortcut: ``to_euler``'s
    triples, then the hint wherever it lies within 1e-9 (relative) of them."""
    values, order = channels.channel_values(motion)
    hint_cols = []
    for j in order:
        k = 0
        for c in motion.skeleton.channels[j]:
            if c.endswith("rotation"):
                hint_cols.append(motion.euler_hint[:, j, k])
                k += 1
            else:
                hint_cols.append(np.full(motion.num_frames, np.nan))
    hint = np.stack(hint_cols, axis=1)
    same = np.abs(values - hint) <= 1e-9 * np.maximum(1.0, np.abs(hint))
    return np.where(same, hint, values)


def _perturbed(m):
    """Some rotations moved by 1e-12 rad (the hint then no longer gives them exactly,
    yet lies within 1e-9 degrees), some by a degree (far from the hint)."""
    r = m.rotations.copy()
    r[::3, 1] = quat.mul(r[::3, 1], quat.exp(np.array([1e-12, 0.0, 0.0])))
    r[1::7, 2] = quat.mul(r[1::7, 2], quat.exp(np.array([0.0, np.radians(1.0), 0.0])))
    return m.replace(rotations=r)


def _half_hinted(m):
    h = m.euler_hint.copy()
    h[5:9, 1] = np.nan
    return m.replace(euler_hint=h)


@pytest.mark.parametrize("case", ["as read", "perturbed", "half hinted", "gimbal lock"])
def test_exact_hints_give_the_values_to_euler_and_the_hints_gave(case):
    m = read_bvh(FIXTURES / "cmu_02_03_run_mb.bvh")[:40]
    if case == "perturbed":
        m = _perturbed(m)
    elif case == "half hinted":
        m = _half_hinted(m)
    elif case == "gimbal lock":  # a middle angle of exactly 90 degrees: to_euler splits the others its way
        h = m.euler_hint.copy()
        h[:, 3, 1] = 90.0
        m = m.replace(euler_hint=h, rotations=np.concatenate(
            [m.rotations[:, :3], channels.from_euler(h[:, 3:4], "ZYX"), m.rotations[:, 4:]], axis=1))
    got, _ = channels.channel_values(m, exact_hints=True)
    assert np.array_equal(got, _reference(m), equal_nan=True)


def test_samples_read_from_the_root_layer_only_where_it_is_the_one_opinion(sine, tmp_path):
    # The file's own samples come from its layer (the fast way); the same animation
    # under a sublayer with a time offset, or with a stronger opinion on top, is resolved
    # by USD's query: both give what Usd.AttributeQuery gives, a blocked sample as None.
    from pxr import Sdf

    from mocapfit.formats.usd.pxr import sample_rows

    own = tmp_path / "own.usda"
    U.write_usd(sine, own)
    stage = Usd.Stage.Open(str(own))
    anim = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    attr = UsdSkel.Animation(anim).GetRotationsAttr()
    times = list(attr.GetTimeSamples())
    stage.GetRootLayer().SetTimeSample(attr.GetPath(), times[3], Sdf.ValueBlock())

    def expected(a):
        q = Usd.AttributeQuery(a)
        return [q.Get(t) for t in a.GetTimeSamples()]

    got = sample_rows(attr, pxr)(times)
    assert got[3] is None and got == expected(attr)
    top = tmp_path / "top.usda"
    root = Sdf.Layer.CreateNew(str(top))
    root.subLayerPaths.append(str(own))
    root.subLayerOffsets[0] = Sdf.LayerOffset(10.0, 1.0)
    root.Save()
    stage.GetRootLayer().Save()
    shifted = Usd.Stage.Open(str(top))
    attr2 = UsdSkel.Animation(shifted.GetPrimAtPath(anim.GetPath())).GetRotationsAttr()
    times2 = list(attr2.GetTimeSamples())
    assert times2[0] == times[0] + 10.0
    assert sample_rows(attr2, pxr)(times2) == expected(attr2)


def test_times_between_the_samples_are_interpolated_as_the_query_does(sine, tmp_path, monkeypatch):
    # A stage of ours whose framesPerSecond was doubled by hand asks for the samples at
    # half time codes, where the layer holds none: the fast way gives USD's interpolated
    # values there, and the whole read is the one the query alone gives.
    from mocapfit.formats.usd import checks
    from mocapfit.formats.usd import pxr as P
    from mocapfit.formats.usd import read as R

    own = tmp_path / "own.usda"
    U.write_usd(sine, own)
    stage = Usd.Stage.Open(str(own))
    anim = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    attr = UsdSkel.Animation(anim).GetRotationsAttr()
    half = [t + 0.5 for t in list(attr.GetTimeSamples())[:-1]]
    q = Usd.AttributeQuery(attr)
    got = P.sample_rows(attr, pxr)(half)
    assert all(g is not None for g in got) and got == [q.Get(t) for t in half]
    stage.SetFramesPerSecond(2 * stage.GetFramesPerSecond())
    stage.GetRootLayer().Save()
    fast, _ = _read(own)

    def query_only(a, pxr_):
        query = pxr_.Usd.AttributeQuery(a)
        return lambda times: [query.Get()] if times == [None] else [query.Get(t) for t in times]

    for module in (P, R, checks):
        monkeypatch.setattr(module, "sample_rows", query_only)
    slow, _ = _read(own)
    assert fast.num_frames == slow.num_frames == 2 * sine.num_frames - 1
    np.testing.assert_array_equal(fast.rotations, slow.rotations)
    np.testing.assert_array_equal(fast.translations, slow.translations)


def test_time_samples_listed_by_the_layer_are_usds_own(sine, tmp_path):
    # Each attribute's samples and their union as USD gives them (GetTimeSamples,
    # UsdSkel's GetJointTransformTimeSamples): on our own file (listed by the layer),
    # with the three attributes sampled at different times, and under a sublayer with a
    # time offset (listed by USD).
    from pxr import Sdf

    from mocapfit.formats.usd.pxr import joint_time_samples

    own = tmp_path / "own.usda"
    U.write_usd(sine, own)
    stage = Usd.Stage.Open(str(own))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(U.ANIMATION_PATH))
    attrs = [anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()]

    def usd_says(st):
        a = UsdSkel.Animation(st.GetPrimAtPath(U.ANIMATION_PATH))
        query = UsdSkel.Cache().GetAnimQuery(a)
        return ([list(x.GetTimeSamples()) for x in (a.GetTranslationsAttr(), a.GetRotationsAttr(),
                                                     a.GetScalesAttr())],
                list(query.GetJointTransformTimeSamples()))

    def ours(st):
        own_times, union = joint_time_samples(st.GetPrimAtPath(U.ANIMATION_PATH), pxr)
        return [list(t) for t in own_times], list(union)

    assert ours(stage) == usd_says(stage)
    layer = stage.GetRootLayer()
    layer.SetTimeSample(attrs[1].GetPath(), 2.5, attrs[1].Get(2))
    layer.EraseTimeSample(attrs[2].GetPath(), 4.0)
    got = ours(stage)
    assert got == usd_says(stage) and 2.5 in got[1] and 4.0 not in got[0][2] and 4.0 in got[1]
    layer.Save()
    top = tmp_path / "top.usda"
    root = Sdf.Layer.CreateNew(str(top))
    root.subLayerPaths.append(str(own))
    root.subLayerOffsets[0] = Sdf.LayerOffset(10.0, 1.0)
    root.Save()
    shifted = Usd.Stage.Open(str(top))
    got = ours(shifted)
    assert got == usd_says(shifted) and got[1][0] == 10.0
