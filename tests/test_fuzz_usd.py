"""Fuzzing the USD reader (issue 12): every input gets a clear answer.

Seeded mutations of real stages (fixture BVHs written as UsdSkel with
``save_motion``, and the USD fixtures): wrong array lengths, non-finite and huge
values, broken joint lists and names, bad ``customData``, missing or odd
``skel:animationSource``, bad stage rates and units, time samples far apart, odd
transforms, and byte-level damage (truncation, flipped bytes, deleted or duplicated
lines, hostile number literals). Each case must either read and write back (BVH and
USD) to the motion read, within a tolerance, or raise ``InputError`` whose message is
one line starting with the file's path, with nothing printed by USD itself and no
file written. No case may run 30 s (``signal.alarm``). A few cases go through the real
CLI in a subprocess.

The plans (which base, which mutations, their seeds) are drawn at collection, so a
case id such as ``017-sine-joints+samples`` names one reproducible input.
"""

import os
import random
import re
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from conftest import FIXTURES, ROOT, time_limit  # noqa: E402
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt  # noqa: E402

from mocapfit import quat  # noqa: E402
from mocapfit.cli.common import ensure_units  # noqa: E402
from mocapfit.cli.info import describe  # noqa: E402
from mocapfit.errors import InputError  # noqa: E402
from mocapfit.formats import load_motion, save_motion  # noqa: E402
from mocapfit.formats import usd as U  # noqa: E402
from mocapfit.formats.bvh import read_bvh  # noqa: E402
from mocapfit.formats.usd.pxr import Diagnostics  # noqa: E402

SEED = 12_15
N_STAGE = 260  # cases mutating a stage through pxr
N_TEXT = 100  # cases damaging a file's bytes
TIME_LIMIT = 30  # seconds per case


# ------------------------------------------------------------------------------ bases
def _bases(folder):
    """name -> path of the stages the mutations start from (built once per module)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    wisc = read_bvh(FIXTURES / "bartekk_example_wisc_classic.bvh")  # 2 frames, 19 joints, End Sites
    sine = read_bvh(FIXTURES / "fairmotion_sinusoidal.bvh")[:6]  # 4 joints, XYZ order
    for name, motion, ext, opts in (("wisc", wisc, ".usda", {}), ("sine", sine, ".usda", {}),
                                    ("schema", sine, ".usda", {"lossless": False}),
                                    ("binary", wisc, ".usdc", {}), ("package", sine, ".usdz", {})):
        out[name] = folder / f"{name}{ext}"
        save_motion(motion, out[name], **opts)
    for name, fixture in (("arm", "openusd_doxygen_skinnedArm.usda"), ("maya", "mayausd_framerate.usda")):
        out[name] = folder / fixture
        shutil.copy(FIXTURES / fixture, out[name])
    return out


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    return _bases(tmp_path_factory.mktemp("bases"))


# ------------------------------------------------------------------ stage mutations
HOSTILE = [float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e30, 1e12, 0.0]
ANIM_ATTRS = ("translations", "rotations", "scales")
VT_TYPES = {"translations": (Vt.Vec3fArray, np.float32), "rotations": (Vt.QuatfArray, np.float32),
            "scales": (Vt.Vec3hArray, np.float16), "restTransforms": (Vt.Matrix4dArray, np.float64),
            "bindTransforms": (Vt.Matrix4dArray, np.float64), U.VALUES_ATTR: (Vt.DoubleArray, np.float64)}


class Ctx:
    """The stage being mutated and the Skeleton/SkelAnimation a default read takes."""

    def __init__(self, stage):
        self.stage = stage
        prims = list(stage.Traverse())
        # (an earlier mutation may have left no Skeleton: then any prim stands in)
        self.skel = next((p for p in prims if p.IsA(UsdSkel.Skeleton)), prims[0] if prims else stage.GetPseudoRoot())
        targets = UsdSkel.BindingAPI(self.skel).GetAnimationSourceRel().GetTargets()
        anim = stage.GetPrimAtPath(targets[0]) if targets else None
        if not (anim and anim.IsA(UsdSkel.Animation)):
            # (an earlier mutation may have unbound or retyped it: then the skeleton
            # stands in, and attributes made on it are ignored by any reader)
            anim = next((p for p in prims if p.IsA(UsdSkel.Animation)), self.skel)
        self.anim = anim

    def attr(self, name):
        prim = self.anim if name in ANIM_ATTRS or name == U.VALUES_ATTR else self.skel
        return prim.GetAttribute(name)


def _times(attr):
    return [Usd.TimeCode(t) for t in attr.GetTimeSamples()] or [Usd.TimeCode.Default()]


def _set(attr, name, array, t):
    vt, dtype = VT_TYPES[name]
    with np.errstate(over="ignore", invalid="ignore"):
        attr.Set(vt.FromNumpy(np.ascontiguousarray(array, dtype=dtype)), t)


def m_length(c, rng):
    name = rng.choice(ANIM_ATTRS)
    attr = c.attr(name)
    if not attr.HasValue():
        return f"{name} absent"
    times = _times(attr)
    mode = rng.choice(["short", "long", "empty", "one"])
    every = rng.random() < 0.5
    for t in (times if every else [rng.choice(times)]):
        a = np.array(attr.Get(t))
        new = {"short": a[:-1], "long": np.concatenate([a, a[-1:]]) if len(a) else a[:0],
               "empty": a[:0], "one": a[:1]}[mode]
        _set(attr, name, new, t)
    return f"{name} {mode} {'every sample' if every else 'one sample'}"


def m_value(c, rng):
    name = rng.choice(ANIM_ATTRS + ("restTransforms", "bindTransforms", U.VALUES_ATTR))
    attr = c.attr(name)
    if not attr or not attr.HasValue():
        return f"{name} absent"
    value = rng.choice(HOSTILE)
    t = rng.choice(_times(attr))
    a = np.array(attr.Get(t), dtype=float)
    if a.size:
        a.reshape(-1)[rng.randrange(a.size)] = value
    _set(attr, name, a, t)
    return f"{name}={value} at {t}"


def m_joints(c, rng):
    op = rng.choice(["empty", "duplicate", "swap", "reverse", "empty_token", "bad_token", "drop", "append",
                     "absolute"])
    where = rng.choice(["skel", "anim", "both"])
    attrs = [p.GetAttribute("joints") for p in ((c.skel,) if where == "skel" else (c.anim,) if where == "anim"
                                                 else (c.skel, c.anim))]
    for a in attrs:
        j = [str(x) for x in (a.Get() or [])]
        if not j:
            continue
        i, k = rng.randrange(len(j)), rng.randrange(len(j))
        if op == "empty":
            j = []
        elif op == "duplicate":
            j[i] = j[k]
        elif op == "swap":
            j[i], j[k] = j[k], j[i]
        elif op == "reverse":
            j = j[::-1]
        elif op == "empty_token":
            j[i] = ""
        elif op == "bad_token":
            j[i] = rng.choice(["a//b", "../x", "1 2", "{x}", "x.y", j[i] + "/"])
        elif op == "drop":
            del j[i]
        elif op == "append":
            j.append(j[i] + "/extra")
        elif op == "absolute":
            j = ["/" + x for x in j]
        a.Set(Vt.TokenArray(j))
    return f"joints {op} on {where}"


def m_names(c, rng):
    a = c.skel.GetAttribute("jointNames")
    op = rng.choice(["empty_one", "duplicate", "short", "long", "newline", "spaces", "braces", "remove"])
    if op == "remove":
        c.skel.RemoveProperty("jointNames")
        return "jointNames removed"
    names = [str(n) for n in (a.Get() or [])] or [str(t).rsplit("/", 1)[-1]
                                                  for t in (c.skel.GetAttribute("joints").Get() or [])]
    if not names:
        return "jointNames: no joints"
    i = rng.randrange(len(names))
    if op == "empty_one":
        names[i] = ""
    elif op == "duplicate":
        names[i] = names[rng.randrange(len(names))]
    elif op == "short":
        names = names[:-1]
    elif op == "long":
        names.append("extra")
    elif op == "newline":
        names[i] = "a\nb"
    elif op == "spaces":
        names[i] = "  two  words "
    elif op == "braces":
        names[i] = "x{y}"
    c.skel.CreateAttribute("jointNames", Sdf.ValueTypeNames.TokenArray, variability=Sdf.VariabilityUniform
                           ).Set(Vt.TokenArray(names))
    return f"jointNames {op}"


def m_rest(c, rng):
    name = rng.choice(["restTransforms", "bindTransforms"])
    attr = c.attr(name)
    op = rng.choice(["short", "long", "empty", "remove", "singular", "scaled"])
    if op == "remove":
        c.skel.RemoveProperty(name)
        return f"{name} removed"
    a = np.array(attr.Get() or [], dtype=float).reshape(-1, 4, 4)
    if not len(a):
        return f"{name} absent"
    i = rng.randrange(len(a))
    if op == "short":
        a = a[:-1]
    elif op == "long":
        a = np.concatenate([a, a[-1:]])
    elif op == "empty":
        a = a[:0]
    elif op == "singular":
        a[i, :3, :3] = 0
    else:
        a[i, :3, :3] *= rng.choice([1e6, 1e-6, -1.0, 1e200])
    _set(attr, name, a, Usd.TimeCode.Default())
    return f"{name} {op}"


def m_custom(c, rng):
    data = c.skel.GetCustomDataByKey(U.CUSTOM_KEY)
    field = rng.choice(["bvhChannels", "endSiteParents", "endSiteOffsets", "frameTime", "joints", "version",
                        "metersPerUnitAssumed", "whole"])
    if not isinstance(data, dict):  # (absent, or an earlier mutation replaced it)
        data = {}
    if field == "whole":
        c.skel.SetCustomDataByKey(U.CUSTOM_KEY, rng.choice([5, "text", 1.5, Vt.IntArray([1, 2])]))
        return "customData replaced"
    J = len(c.skel.GetAttribute("joints").Get() or [])
    if field == "bvhChannels":
        chans = list(data.get("bvhChannels", [])) or ["Zrotation Yrotation Xrotation"] * J
        bad = rng.choice(["Wrotation Yrotation Xrotation", "", "Xposition Xposition Xposition",
                          "Xrotation Yrotation", "xrotation yrotation zrotation", "Zrotation", 7,
                          "Zrotation Yrotation Xrotation Xposition Yposition Zposition", None])
        if not chans:
            return "bvhChannels: no joints"
        if bad is None:
            chans = chans[:-1]
        elif bad == 7:
            data[field] = 7
            c.skel.SetCustomDataByKey(U.CUSTOM_KEY, data)
            return "bvhChannels=7"
        else:
            chans[rng.randrange(len(chans))] = bad
        data[field] = Vt.StringArray(chans)
    elif field == "endSiteParents":
        p = list(data.get("endSiteParents", []))
        bad = rng.choice([-5, -1, 99, J, 2**31 - 1])
        if p and rng.random() < 0.5:
            p[rng.randrange(len(p))] = bad
        else:
            p.append(bad)
        data[field] = Vt.IntArray(p)
    elif field == "endSiteOffsets":
        o = np.array(list(data.get("endSiteOffsets", [])), dtype=float).reshape(-1, 3)
        if len(o) and rng.random() < 0.6:
            o[rng.randrange(len(o)), rng.randrange(3)] = rng.choice(HOSTILE)
        else:
            o = np.concatenate([o, np.ones((1, 3))])
        data[field] = Vt.Vec3dArray.FromNumpy(o)
    elif field == "frameTime":
        data[field] = rng.choice(["1e400", "-1e400", "0", "-1", "abc", "1/0", "nan", "1e-400", "", 5, "1/3",
                                  "inf", "1/60"])
    elif field == "joints":
        data[field] = Vt.StringArray(list(data.get("joints", []))[:-1])
    elif field == "version":
        data[field] = rng.choice([99, "x", -1])
    else:
        data[field] = rng.choice(["yes", 3, Vt.IntArray([1])])
    c.skel.SetCustomDataByKey(U.CUSTOM_KEY, data)
    return f"customData {field}={data[field]!r}"[:120]


def m_source(c, rng):
    rel = UsdSkel.BindingAPI.Apply(c.skel).CreateAnimationSourceRel()
    op = rng.choice(["remove", "self", "missing", "root", "two", "deactivate", "retype", "other"])
    if op in ("deactivate", "retype") and not c.anim.IsA(UsdSkel.Animation):
        return f"animationSource {op}: no animation"
    if op == "remove":
        c.skel.RemoveProperty("skel:animationSource")
    elif op == "self":
        rel.SetTargets([c.skel.GetPath()])
    elif op == "missing":
        rel.SetTargets([Sdf.Path("/Nowhere/Anim")])
    elif op == "root":
        rel.SetTargets([c.stage.GetPseudoRoot().GetChildren()[0].GetPath()])
    elif op == "two":
        rel.SetTargets([c.anim.GetPath(), c.skel.GetPath()])
    elif op == "deactivate":
        c.anim.SetActive(False)
    elif op == "retype":
        c.anim.SetTypeName("Xform")
    else:
        others = [p for p in c.stage.Traverse() if p.IsA(UsdSkel.Animation) and p != c.anim]
        if others:
            rel.SetTargets([others[0].GetPath()])
        else:
            other = UsdSkel.Animation.Define(c.stage, c.anim.GetPath().GetParentPath().AppendChild("Other"))
            other.CreateJointsAttr(Vt.TokenArray(["nope"]))
            rel.SetTargets([other.GetPath()])
    return f"animationSource {op}"


def m_meta(c, rng):
    key = rng.choice(["metersPerUnit", "framesPerSecond", "timeCodesPerSecond", "upAxis", "startTimeCode",
                      "endTimeCode"])
    if key == "metersPerUnit":
        value = rng.choice([float("nan"), -1.0, 0.0, float("inf"), 1e300, 1e-12, 0.0254])
    elif key == "upAxis":
        value = rng.choice(["X", "Q", ""])
    elif key in ("startTimeCode", "endTimeCode"):
        value = rng.choice([float("nan"), 1e300, -5.0])
    else:
        value = rng.choice([0.0, -1.0, 1e6, 1e9, float("nan"), float("inf"), 1e-9, 0.5, 7.3, 1e4])
    c.stage.SetMetadata(key, value)
    return f"{key}={value}"


def m_samples(c, rng):
    op = rng.choice(["far", "scale", "single", "none", "shift"])
    attrs = [c.anim.GetAttribute(n) for n in ANIM_ATTRS + (U.VALUES_ATTR,)]
    attrs = [a for a in attrs if a and a.GetTimeSamples()]
    if not attrs:
        return "no samples"
    far = rng.choice([1e6, 1e9, 1e15, 1e300, -1e300, 50.0, 3.5])
    k = rng.choice([1e6, 1e-6, 0.37, 40.0])
    for a in attrs:
        ts = a.GetTimeSamples()
        vals = [a.Get(t) for t in ts]
        if op == "far":
            a.Set(vals[-1], far)
            continue
        a.Clear()
        if op == "scale":
            new = [t * k for t in ts]
        elif op == "shift":
            new = [t + 1e12 for t in ts]
        elif op == "single":
            new, vals = ts[:1], vals[:1]
        else:
            a.Set(vals[0])
            continue
        for t, v in zip(new, vals):
            a.Set(v, t)
    return f"samples {op} ({far if op == 'far' else k})"


def m_xform(c, rng):
    prim = rng.choice([c.skel, c.stage.GetPseudoRoot().GetChildren()[0]])
    x = UsdGeom.Xformable(prim)
    op = rng.choice(["translate", "scale", "rotate", "animated"])
    v = rng.choice([float("nan"), 1e300, 1e8, 0.0, -1.0, 1e30, 1e-30])
    if not x:
        return "not xformable"
    suffix = f"fz{rng.randrange(10**6)}"  # (a second xform mutation adds its own op)
    if op == "translate":
        x.AddTranslateOp(opSuffix=suffix).Set(Gf.Vec3d(v, 0, 0))
    elif op == "scale":
        x.AddScaleOp(opSuffix=suffix).Set(Gf.Vec3f(v, v, v))
    elif op == "rotate":
        x.AddRotateXOp(opSuffix=suffix).Set(v)
    else:
        t = x.AddTranslateOp(opSuffix=suffix)
        t.Set(Gf.Vec3d(0, 0, 0), 0.0)
        t.Set(Gf.Vec3d(1, 0, 0), rng.choice([1.0, 1e9, 1e300, 2.5]))
    return f"xform {op} {v} on {prim.GetName()}"


def m_scales(c, rng):
    attr = c.attr("scales")
    if not attr.HasValue():
        return "scales absent"
    v = rng.choice([60000.0, 0.0, -1.0, 1e-3, 2.0])
    for t in _times(attr):
        a = np.array(attr.Get(t), dtype=float)
        a[:] = v
        _set(attr, "scales", a, t)
    return f"scales all {v}"


def m_absent(c, rng):
    """One of the animation's three attributes gone: removed, blocked, or declared
    without a value (UsdSkel would take the rest pose for every joint at every frame)."""
    name = rng.choice(ANIM_ATTRS)
    op = rng.choice(["remove", "block", "declared"])
    _absent(c, name, op)
    return f"{name} {op}"


def _absent(c, name, op):
    attr = c.attr(name)
    if op == "block" and attr:
        attr.Block()
        return
    type_name = attr.GetTypeName() if attr else None
    c.anim.RemoveProperty(name)
    if op == "declared" and type_name:
        c.anim.CreateAttribute(name, type_name)


STAGE_MUTATIONS = {"length": m_length, "value": m_value, "joints": m_joints, "names": m_names, "rest": m_rest,
                   "custom": m_custom, "source": m_source, "meta": m_meta, "samples": m_samples,
                   "xform": m_xform, "scales": m_scales, "absent": m_absent}


# ------------------------------------------------------------------- byte mutations
NUMBER = re.compile(rb"(?<![\w.])-?\d+(?:\.\d+)?(?:e-?\d+)?(?![\w.])")


def t_truncate(data, rng):
    n = rng.randrange(len(data) + 1)
    return data[:n], f"truncated at {n}/{len(data)}"


def t_flip(data, rng):
    if not data:
        return data, "nothing to change"
    b = bytearray(data)
    k = rng.randint(1, 6)
    for _ in range(k):
        b[rng.randrange(len(b))] = rng.randrange(256)
    return bytes(b), f"{k} bytes changed"


def t_delete_lines(data, rng):
    lines = data.split(b"\n")
    k = rng.randint(1, 3)
    for _ in range(min(k, len(lines))):
        del lines[rng.randrange(len(lines))]
    return b"\n".join(lines), f"{k} lines deleted"


def t_duplicate_line(data, rng):
    lines = data.split(b"\n")
    i = rng.randrange(len(lines))
    lines.insert(i, lines[i])
    return b"\n".join(lines), f"line {i + 1} duplicated"


def t_swap_lines(data, rng):
    lines = data.split(b"\n")
    i, k = rng.randrange(len(lines)), rng.randrange(len(lines))
    lines[i], lines[k] = lines[k], lines[i]
    return b"\n".join(lines), f"lines {i + 1} and {k + 1} swapped"


def t_number(data, rng):
    hits = list(NUMBER.finditer(data))
    if not hits:
        return data, "no number"
    m = hits[rng.randrange(len(hits))]
    lit = rng.choice([b"nan", b"inf", b"-inf", b"1e400", b"1e308", b"-0", b"1e-400", b"99999999999999999999",
                      b"1e9", b"0"])
    return data[:m.start()] + lit + data[m.end():], f"number {m.group().decode()} -> {lit.decode()}"


def t_replace(data, rng):
    kind = rng.choice(["empty", "garbage", "header"])
    if kind == "empty":
        return b"", "empty file"
    if kind == "garbage":
        return bytes(rng.randrange(256) for _ in range(rng.randint(1, 400))), "garbage bytes"
    return data[:rng.randint(1, 16)] + b"\x00" * rng.randint(0, 64), "header then zeros"


TEXT_MUTATIONS = {"truncate": t_truncate, "flip": t_flip, "dellines": t_delete_lines, "dupline": t_duplicate_line,
                  "swaplines": t_swap_lines, "number": t_number, "replace": t_replace}
BINARY_MUTATIONS = ("truncate", "flip", "replace")


# ------------------------------------------------------------------------------ plans
def plans():
    """(id, base, kind, [(mutation, seed)]) for every case, from SEED alone."""
    rng = random.Random(SEED)
    out = []
    for i in range(N_STAGE):
        base = rng.choice(["wisc", "sine", "schema", "arm", "maya", "wisc", "sine"])
        muts = [(rng.choice(sorted(STAGE_MUTATIONS)), rng.randrange(2**32)) for _ in range(rng.choice([1, 1, 2, 3]))]
        out.append((f"{i:03d}-{base}-{'+'.join(m for m, _ in muts)}", base, "stage", muts))
    for i in range(N_STAGE, N_STAGE + N_TEXT):
        base = rng.choice(["wisc", "sine", "arm", "maya", "binary", "package"])
        names = BINARY_MUTATIONS if base in ("binary", "package") else sorted(TEXT_MUTATIONS)
        muts = [(rng.choice(names), rng.randrange(2**32)) for _ in range(rng.choice([1, 1, 2]))]
        out.append((f"{i:03d}-{base}-{'+'.join(m for m, _ in muts)}", base, "bytes", muts))
    return out


PLANS = plans()


def build_case(plan, base_path, folder):
    """Write the case's file into ``folder``; returns its path and what was done."""
    _, base, kind, muts = plan
    path = folder / f"case{base_path.suffix}"
    if kind == "bytes":
        data = base_path.read_bytes()
        done = []
        for name, seed in muts:
            data, what = TEXT_MUTATIONS[name](data, random.Random(seed))
            done.append(what)
        path.write_bytes(data)
        return path, done
    shutil.copy(base_path, path)
    stage = Usd.Stage.Open(str(path))
    done = []
    for name, seed in muts:
        done.append(STAGE_MUTATIONS[name](Ctx(stage), random.Random(seed)))
    stage.GetRootLayer().Save()
    return path, done


# ----------------------------------------------------------------------- the contract
# Round-trip tolerances (world points relative to 1 + the skeleton's reach, rotations
# in degrees), about ten times the largest measured over the accepted cases: BVH's six
# decimals gave 1.3e-7 and 1.0e-6 deg; USD (lossless, our own writer) 4e-16 and 1e-13 deg.
TOLERANCES = {".bvh": (1e-6, 1e-5), ".usda": (1e-9, 1e-9)}


def _degrees_between(a, b):
    """Largest angle between quaternion arrays, in degrees (log-based: acos loses
    everything below ~1e-6 degrees)."""
    return float(np.degrees(np.linalg.norm(quat.log(quat.mul(quat.conj(a), quat.align(b, a))), axis=-1)).max())


def assert_same_motion(a, b, ext):
    """``b`` (read back from a written ``ext`` file) is ``a``: same frames, hierarchy,
    End Sites and frame time; world points (joints and End Sites) and rotations within
    TOLERANCES[ext]."""
    pos_tol, deg_tol = TOLERANCES[ext]
    sa, sb = a.skeleton, b.skeleton
    assert (b.num_frames, sb.names) == (a.num_frames, sa.names), ext
    assert np.array_equal(sb.parents, sa.parents), ext
    assert np.array_equal(sb.end_site_parents, sa.end_site_parents), ext
    assert abs(float(b.frame_time) / float(a.frame_time) - 1) <= 1e-12, ext
    pa, pb = a.world_positions(include_end_sites=True), b.world_positions(include_end_sites=True)
    reach = np.abs(sa.offsets).sum() + np.abs(sa.end_site_offsets).sum() + np.abs(pa).max()
    err = np.abs(pa - pb).max()
    assert err <= pos_tol * (1 + reach), (ext, err, reach)
    deg = _degrees_between(a.rotations, b.rotations)
    assert deg <= deg_tol, (ext, deg)


def run_case(path, folder):
    """Read ``path`` and hold the reader to its contract; returns "accepted" or
    "refused" (AssertionError on a breach, any other exception passes through)."""
    before = sorted(os.listdir(folder))
    try:
        with time_limit(TIME_LIMIT):
            motion = U.read_usd(path)
    except InputError as e:
        msg = str(e)
        assert "\n" not in msg and "\r" not in msg, msg
        assert msg.startswith(f"{path}: "), msg
        assert sorted(os.listdir(folder)) == before  # nothing written
        return "refused"
    with time_limit(TIME_LIMIT):
        describe(motion, path)  # what `mocapfit info` computes
        for ext in (".bvh", ".usda"):
            out = folder / f"back{ext}"
            save_motion(ensure_units(motion, [out], quiet=True), out)  # as `mocapfit convert` does
            assert_same_motion(motion, load_motion(out), ext)
    return "accepted"


@pytest.mark.filterwarnings("ignore::UserWarning")  # (accepted cases may warn: edited values, joint scales)
@pytest.mark.parametrize("plan", PLANS, ids=[p[0] for p in PLANS])
def test_fuzz_usd_reader(plan, bases, tmp_path, capfd):
    folder = tmp_path / "case"
    folder.mkdir()
    path, done = build_case(plan, bases[plan[1]], folder)
    capfd.readouterr()
    try:
        outcome = run_case(path, folder)
    except AssertionError as e:
        raise AssertionError(f"{done}: {e}") from None
    # USD's own diagnostics (C++ warnings on stderr) are the reader's to report
    assert capfd.readouterr().err == "", (done, outcome)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_plans_cover_both_answers(bases, tmp_path):
    """The seeded mix reaches both sides of the contract (else it tests little)."""
    counts = {"accepted": 0, "refused": 0}
    for plan in PLANS[::10]:
        folder = tmp_path / plan[0]
        folder.mkdir()
        path, _ = build_case(plan, bases[plan[1]], folder)
        counts[run_case(path, folder)] += 1
    assert counts["accepted"] >= 5 and counts["refused"] >= 5, counts


# ------------------------------------------------------- the cases, pinned
def _set_array(name, index, value, t=1.0):
    def mutate(c):
        a = c.attr(name)
        t_ = Usd.TimeCode(t) if a.GetTimeSamples() else Usd.TimeCode.Default()
        v = np.array(a.Get(t_), dtype=float)
        v.reshape(-1)[index] = value
        _set(a, name, v, t_)
    return mutate


def _custom_key(key, value):
    def mutate(c):
        data = dict(c.skel.GetCustomDataByKey(U.CUSTOM_KEY))
        data[key] = value(data) if callable(value) else value
        c.skel.SetCustomDataByKey(U.CUSTOM_KEY, data)
    return mutate


def _joints(edit, anim=True):
    def mutate(c):
        for p in (c.skel, c.anim) if anim else (c.skel,):
            j = [str(t) for t in p.GetAttribute("joints").Get()]
            p.GetAttribute("joints").Set(Vt.TokenArray(edit(j)))
    return mutate


def _swap12(j):
    j[1], j[2] = j[2], j[1]
    return j


def _meta(key, value):
    return lambda c: c.stage.SetMetadata(key, value)


def _keys_far_apart(c):
    # keys at time codes 0, 1 and 1e6 (at 60 fps: a million frames to resample)
    for name in ANIM_ATTRS + (U.VALUES_ATTR,):
        a = c.attr(name)
        ts = a.GetTimeSamples()
        keep = [a.Get(t) for t in ts[:2]]
        a.Clear()
        for t, v in zip((0.0, 1.0, 1e6), keep + keep[-1:]):
            a.Set(v, t)


def _one_translation(c):
    a = c.attr("translations")
    for t in a.GetTimeSamples():
        _set(a, "translations", np.array(a.Get(t))[:1], Usd.TimeCode(t))


def _translations_as_double3(data):
    # (a damaged .usdc once held a TokenListOp here; a double3[] is the readable kind)
    return data.replace(b"float3[] translations", b"double3[] translations")


SKEL, ANIM = "/Character/Skeleton", "/Character/Skeleton/Animation"
CUSTOM = f"{SKEL} customData mocapfit"
KNOWN = [
    ("nan translation", "sine", _set_array("translations", 4, np.nan),
     f"{ANIM}.translations: nan for joint 'base/child1' at time code 1 is not finite"),
    ("inf rotation", "sine", _set_array("rotations", 0, np.inf, 2.0),
     f"{ANIM}.rotations: inf for joint 'base' at time code 2 is not finite"),
    ("restTransforms count", "wisc", lambda c: _set(c.attr("restTransforms"), "restTransforms",
                                                    np.array(c.attr("restTransforms").Get())[:-2],
                                                    Usd.TimeCode.Default()),
     f"{SKEL}.restTransforms: 16 matrices for 18 joints"),
    ("nan restTransforms", "sine", _set_array("restTransforms", 16 + 13, np.nan),
     f"{SKEL}.restTransforms: joint 'base/child1': not finite"),
    ("End Site parent", "wisc", _custom_key("endSiteParents", lambda d: Vt.IntArray(list(d["endSiteParents"])[:-1] + [18])),
     f"{CUSTOM}.endSiteParents: End Site parent 18 is not a joint index (0..17)"),
    ("channel name", "sine", _custom_key("bvhChannels", lambda d: Vt.StringArray(
        [d["bvhChannels"][0], "Wrotation Yrotation Zrotation"] + list(d["bvhChannels"][2:]))),
     f"{CUSTOM}.bvhChannels: joint 1: 'Wrotation' is not a channel name (Xposition ... Zrotation)"),
    ("frameTime 1e400", "sine", _custom_key("frameTime", "1e400"),
     f"{CUSTOM}.frameTime: '1e400' is not a frame time of 0.0001..10 s"),
    ("empty joint path", "sine", _joints(lambda j: j[:2] + [""] + j[3:]), f"{SKEL}.joints: joint 2 has an empty path"),
    ("animationSource missing", "sine", lambda c: c.skel.RemoveProperty("skel:animationSource"),
     f"no animated skeleton in the stage ({SKEL}: no animation bound (skel:animationSource))"),
    ("animationSource self", "sine",
     lambda c: UsdSkel.BindingAPI(c.skel).GetAnimationSourceRel().SetTargets([c.skel.GetPath()]),
     f"no animated skeleton in the stage ({SKEL}: no animation bound (skel:animationSource))"),
    ("joints emptied", "sine", _joints(lambda j: [], anim=False),
     f"no animated skeleton in the stage ({SKEL}: no joints)"),
    ("child before parent", "sine", _joints(_swap12),
     f"no animated skeleton in the stage ({SKEL}: invalid joint hierarchy: Joint 1 has mis-ordered parent 2. "
     "Joints are expected to be ordered with parent joints always coming before children.)"),
    ("1 translation for 4 joints", "sine", _one_translation,
     f"{ANIM}.translations: 1 entries at time code 0 for the animation's 4 joints"),
    ("translations of another type", "sine text", _translations_as_double3,
     f"{ANIM}.translations: holds a Vec3dArray at time code 0, not a Vec3fArray"),
    ("nan channel value", "sine", _set_array(U.VALUES_ATTR, 2, np.nan),
     f"{ANIM}.{U.VALUES_ATTR}: nan in channel 3 at time code 1 is not finite"),
    ("metersPerUnit nan", "sine", _meta("metersPerUnit", float("nan")),
     "metersPerUnit: metres per unit nan "),  # (the rest is validate's wording)
    ("metersPerUnit -1", "sine", _meta("metersPerUnit", -1.0),
     "metersPerUnit: metres per unit -1.0 "),
    ("framesPerSecond 1e6", "sine", _meta("framesPerSecond", 1e6),
     "framesPerSecond: frames 6e-05 time codes apart at 60 time codes per second: 1e-06 s "),
    ("framesPerSecond 1e9", "sine", _meta("framesPerSecond", 1e9),
     "framesPerSecond: frames 6e-08 time codes apart at 60 time codes per second: 1e-09 s "),
    ("keys 0, 1, 1e6", "sine", _keys_far_apart,
     f"{ANIM} time samples: resampling the keys from time code 0 to 1e+06 at 60 fps makes 1e+06 frames of "
     "4 joints, more than a read makes (1e+06 frames, 2e+07 joint-frames)"),
    *[(f"{name} {op}", base, lambda c, name=name, op=op: _absent(c, name, op),
       f"{ANIM if base != 'arm' else '/Model/Skel/Anim'}.{name}: no value (no time samples, no default): "
       "UsdSkel would hold every joint at its rest pose")
      for name, op, base in (("translations", "remove", "sine"), ("rotations", "block", "sine"),
                             ("scales", "declared", "sine"), ("rotations", "remove", "arm"),
                             ("translations", "block", "schema"))],
    ("empty file", None, b"", "the file is empty, not a USD stage"),
    ("garbage", None, bytes(range(256)) * 2, "USD cannot open the stage: "),
    ("truncated usdc", "binary", lambda data: data[: len(data) // 2], "USD cannot open the stage: Sdf crate file corrupt"),
]


@pytest.mark.parametrize("name,base,mutate,expected", KNOWN, ids=[k[0] for k in KNOWN])
def test_known_failures_answer_in_one_line(name, base, mutate, expected, bases, tmp_path, capfd):
    folder = tmp_path / "case"
    folder.mkdir()
    if base is None or base == "binary":
        path = folder / "in.usdc"
        path.write_bytes(mutate if base is None else mutate(bases[base].read_bytes()))
    elif base.endswith(" text"):
        path = folder / "in.usda"
        path.write_bytes(mutate(bases[base.split()[0]].read_bytes()))
    else:
        path = _stage_case(bases, folder, base, mutate)
    capfd.readouterr()
    with pytest.raises(InputError) as e:
        U.read_usd(path)
    assert str(e.value).startswith(f"{path}: {expected}"), str(e.value)
    assert "\n" not in str(e.value)
    assert capfd.readouterr().err == ""


def _scaled_joints(c):
    a = c.attr("scales")
    for t in a.GetTimeSamples():
        _set(a, "scales", np.full((len(a.Get(t)), 3), 2.0), Usd.TimeCode(t))


def test_warnings_only_with_a_motion(bases, tmp_path):
    """The reader's warnings (here: joint scales) come with the motion, never before a
    refusal, which then stays one line on stderr."""
    folder = tmp_path / "case"
    folder.mkdir()
    path = _stage_case(bases, folder, "schema", _scaled_joints)
    with pytest.warns(UserWarning, match=r"scales joints \(up to 15 from 1\)"):  # 2^4 at the fourth joint
        U.read_usd(path)
    path = _stage_case(bases, folder, "schema", lambda c: (_scaled_joints(c), _meta("metersPerUnit", -1.0)(c)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(InputError, match="metersPerUnit"):
            U.read_usd(path)
    assert caught == []


@pytest.mark.parametrize("trap", [True, False], ids=["DiagnosticTrap", "CoalescingDiagnosticDelegate"])
def test_usd_diagnostics_kept_off_stderr(trap, monkeypatch, capfd):
    """USD's warnings are collected while a stage is read, by Tf.DiagnosticTrap or, on
    usd-core without it, UsdUtils' delegate; outside the block USD prints again."""
    if not trap:
        monkeypatch.delattr(pxr.Tf, "DiagnosticTrap", raising=False)
    elif not hasattr(pxr.Tf, "DiagnosticTrap"):
        pytest.skip("this usd-core has no Tf.DiagnosticTrap")
    capfd.readouterr()
    with Diagnostics(pxr) as diagnostics:
        pxr.Tf.Warn("first")
        assert diagnostics.take() == ["first"]
        pxr.Tf.Warn("second")
    assert capfd.readouterr().err == ""
    pxr.Tf.Warn("after")
    assert "after" in capfd.readouterr().err


# ------------------------------------------------------------------------------- CLI
def _cli(*args):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "tests"))
    with time_limit(2 * TIME_LIMIT):
        return subprocess.run([sys.executable, "-m", "mocapfit", *map(str, args)], capture_output=True,
                              text=True, timeout=2 * TIME_LIMIT, env=env, cwd=ROOT)


def _stage_case(bases, folder, name, mutate):
    path = folder / "in.usda"
    shutil.copy(bases[name], path)
    stage = Usd.Stage.Open(str(path))
    mutate(Ctx(stage))
    stage.GetRootLayer().Save()
    return path


def _nan_translation(c):
    a = c.attr("translations")
    v = np.array(a.Get(1.0))
    v[0, 1] = np.nan
    _set(a, "translations", v, Usd.TimeCode(1.0))


def _short_rest(c):
    a = np.array(c.attr("restTransforms").Get())
    _set(c.attr("restTransforms"), "restTransforms", a[:-2], Usd.TimeCode.Default())


def _huge_frame_time(c):
    data = dict(c.skel.GetCustomDataByKey(U.CUSTOM_KEY))
    data["frameTime"] = "1e400"
    c.skel.SetCustomDataByKey(U.CUSTOM_KEY, data)


def _empty_joint(c):
    for p in (c.skel, c.anim):
        j = list(p.GetAttribute("joints").Get())
        j[2] = ""
        p.GetAttribute("joints").Set(Vt.TokenArray(j))


def _far_samples(c):
    a = c.attr("rotations")
    a.Set(a.Get(0.0), 1e9)


CLI_CASES = [("info", None, "garbage"), ("convert", ".bvh", _nan_translation), ("convert", ".usda", _short_rest),
             ("convert", ".bvh", _huge_frame_time), ("convert", ".bvh", _empty_joint), ("info", None, _far_samples)]


@pytest.mark.parametrize("command,ext,mutate", CLI_CASES, ids=[f"{c}-{getattr(m, '__name__', m)}" for c, _, m in CLI_CASES])
def test_cli_refuses_in_one_line(command, ext, mutate, bases, tmp_path):
    folder = tmp_path / "job"
    folder.mkdir()
    if mutate == "garbage":
        path = folder / "in.usdc"
        path.write_bytes(b"PXR-USDC" + bytes(range(256)) * 3)
    else:
        path = _stage_case(bases, folder, "wisc", mutate)
    before = sorted(os.listdir(folder))
    out = folder / f"out{ext}" if ext else None
    r = _cli(command, path, *([out] if out else []))
    lines = r.stderr.splitlines()
    assert r.returncode == 1, r.stderr
    assert len(lines) == 1 and lines[0].startswith(f"mocapfit: error: {path}: "), r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert sorted(os.listdir(folder)) == before  # no output, no temporary left
