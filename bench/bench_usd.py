"""USD read and write speed against a bare pxr floor that moves the same arrays, in one run.

Run by hand:  python3 bench/bench_usd.py [FILE.bvh] [--rounds R]   (default: the longest
corpus clip, cmu_01_01, 2752 frames x 31 joints; else the walk fixture, 344 frames).

Contenders, for ``.usdc`` and ``.usda`` each:
- ``write_usd(motion, path)`` (in process) against the write floor: a stage with a
  SkelAnimation whose translations, rotations, scales, the channel values attribute and
  the two extents (one Vt array for both) get, per frame, one ``Sdf.Layer.SetTimeSample``
  of a ready numpy array (``Vt.*Array.FromNumpy``), then ``Export``: the same arrays
  written, no computation.
- ``write_usd`` against the write floor with one scales array for every frame (rows
  marked ``write*``), as the writer itself makes its unit scales: a fifth fewer
  ``FromNumpy`` calls.
- ``read_usd(path)`` against the read floor: ``Usd.Stage.Open`` of our file and, per
  attribute of the animation (translations, rotations, scales, channel values), one
  ``Sdf.Layer.QueryTimeSample`` of the root layer per time sample (pxr's fastest way to
  a stored sample, the one the reader takes too) into one numpy array (``np.array`` of
  the rows): the same arrays read, nothing checked or computed.
- ``read_usd(path)`` against the joined floor (rows marked ``read*``): the same, the rows'
  buffers joined as bytes into the array, as the reader itself does (a quarter of
  ``np.array``'s time).
The writer's scales and the reader's copy beat the first floors'; against the starred
ones the ratio is the reader's and the writer's own work alone.
CPU seconds (``time.process_time``), best of R interleaved rounds (a burst of load from
other processes hits contender and floor alike). Prints each best time, their ratio and
the median of the rounds' own ratios (each round times the two back to back: steadier
on a loaded machine); issue 25's target is <= 1.5.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CORPUS_CLIP = ROOT.parent / "shared" / "corpus" / "bvh" / "cmu_01_01_jumps_mb_fairmotion.bvh"
FIXTURE_CLIP = ROOT / "fixtures" / "cmu_02_01_walk_mb_bartekk.bvh"


def cpu(fn):
    t = time.process_time()
    fn()
    return time.process_time() - t


def floor_write(arrays, path, one_scales=False):
    """The same arrays into a UsdSkel layout, one ``SetTimeSample`` per attribute and frame.
    one_scales: the scales (every frame's the same) as one Vt array for every frame, as
    ``write_usd`` writes its unit scales, instead of one per frame."""
    from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.CreateInMemory()
    root = UsdSkel.Root.Define(stage, "/Character")
    skel = UsdSkel.Skeleton.Define(stage, "/Character/Skeleton")
    anim = UsdSkel.Animation.Define(stage, "/Character/Skeleton/Animation")
    scales = anim.CreateScalesAttr()
    attrs = [(anim.CreateTranslationsAttr(), Vt.Vec3fArray.FromNumpy, arrays["translations"]),
             (anim.CreateRotationsAttr(), Vt.QuatfArray.FromNumpy, arrays["rotations"]),
             (anim.GetPrim().CreateAttribute("values", Sdf.ValueTypeNames.DoubleArray, custom=True),
              Vt.DoubleArray.FromNumpy, arrays["values"])]
    if not one_scales:
        attrs.append((scales, Vt.Vec3hArray.FromNumpy, arrays["scales"]))
    extents = [UsdGeom.Boundable(p).CreateExtentAttr().GetPath() for p in (root, skel)]
    layer = stage.GetRootLayer()
    times = [float(f) for f in range(len(arrays["translations"]))]
    with Sdf.ChangeBlock():
        for attr, make, data in attrs:
            where = attr.GetPath()
            for t, row in zip(times, data):
                layer.SetTimeSample(where, t, make(row))
        for t, row in zip(times, arrays["extent"]):  # (one array for both prims' extents)
            box = Vt.Vec3fArray.FromNumpy(row)
            for where in extents:
                layer.SetTimeSample(where, t, box)
        if one_scales:
            one, where = Vt.Vec3hArray.FromNumpy(arrays["scales"][0]), scales.GetPath()
            for t in times:
                layer.SetTimeSample(where, t, one)
    layer.Export(str(path))


def joined(rows):
    """Vt arrays of one type and length as one numpy array ``(len(rows), ...)``: their
    buffers joined as bytes (``read_usd``'s copy, ``checks.stacked``, without its tests)."""
    row = memoryview(rows[0])
    return np.frombuffer(bytearray().join(rows), np.dtype(row.format)).reshape((len(rows),) + row.shape)


def floor_read(path, stack=np.array):
    """The animation's arrays of ``path``, one root-layer ``QueryTimeSample`` per
    attribute and time sample, each attribute's rows made one array by ``stack``."""
    from pxr import Usd, UsdSkel

    from mocapfit.formats.usd import ANIMATION_PATH, VALUES_ATTR
    from mocapfit.formats.usd.checks import ANIMATION_ATTRS

    stage = Usd.Stage.Open(str(path))
    layer = stage.GetRootLayer()
    anim = UsdSkel.Animation(stage.GetPrimAtPath(ANIMATION_PATH))
    out = {}
    for name in ANIMATION_ATTRS + (VALUES_ATTR,):
        where = anim.GetPrim().GetAttribute(name).GetPath()
        # (one copy from the Vt arrays)
        out[name] = stack([layer.QueryTimeSample(where, t) for t in layer.ListTimeSamplesForPath(where)])
    return out


def floor_arrays(path):
    """What our file holds, as the numpy arrays the write floor writes."""
    got = floor_read(path)
    from mocapfit.formats.usd import VALUES_ATTR

    F = len(got["translations"])
    return {"translations": got["translations"], "rotations": got["rotations"], "scales": got["scales"],
            "values": got[VALUES_ATTR], "extent": np.zeros((F, 2, 3), np.float32)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clip", nargs="?", type=Path, default=CORPUS_CLIP if CORPUS_CLIP.exists() else FIXTURE_CLIP)
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    import mocapfit.formats.usd.export as usd_export
    from mocapfit.formats.bvh import read_bvh
    from mocapfit.formats.usd import read_usd, write_usd

    from mocapfit.errors import MocapfitError

    usd_export.IN_PROCESS_EXPORT_SECONDS = float("inf")  # time the export itself, not a child's start-up
    try:
        motion = read_bvh(args.clip)
    except MocapfitError as e:
        sys.exit(f"bench_usd: {e}")
    print(f"clip: {args.clip.name} ({motion.num_frames} frames x {motion.num_joints} joints)")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        rows = []
        for ext in (".usdc", ".usda"):
            ours, floor = d / f"ours{ext}", d / f"floor{ext}"
            write_usd(motion, ours)
            arrays = floor_arrays(ours)
            assert (arrays["scales"] == arrays["scales"][0]).all()  # (what write* assumes)
            floor_write(arrays, floor)
            read_usd(ours)
            fns = {"write": (lambda: write_usd(motion, ours), lambda: floor_write(arrays, floor)),
                   "write*": (lambda: write_usd(motion, ours), lambda: floor_write(arrays, floor, one_scales=True)),
                   "read": (lambda: read_usd(ours), lambda: floor_read(ours)),
                   "read*": (lambda: read_usd(ours), lambda: floor_read(ours, joined))}
            for what, (mine, base) in fns.items():
                pairs = [(cpu(mine), cpu(base)) for _ in range(args.rounds)]
                rows.append((f"{what} {ext}", min(p[0] for p in pairs), min(p[1] for p in pairs),
                             float(np.median([a / b for a, b in pairs]))))
        print(f"{'':12s} {'mocapfit s':>11s} {'pxr floor s':>12s} {'ratio':>7s} {'median':>7s}"
              f"   (CPU, best of {args.rounds}; median of the rounds' ratios)")
        for name, mine, base, median in rows:
            print(f"{name:12s} {mine:11.4f} {base:12.4f} {mine / base:7.2f} {median:7.2f}")
        print(f"worst ratio {max(m / b for n, m, b, _ in rows if '*' not in n):.2f}, against the starred "
              f"floors {max(m / b for n, m, b, _ in rows if '*' in n):.2f}  (target <= 1.5)")


if __name__ == "__main__":
    sys.exit(main())
