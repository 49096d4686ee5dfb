"""Every ordered pair of the corpus' locomotion clips, and their re-layouts, stitched.

Run by hand:  python3 bench/stitch_matrix.py [--fps 30] [--layouts all|none|a,b,...] [--json OUT]

Clips: the BVH files of ``../shared/corpus/bvh`` (else ``fixtures/``) that are
locomotion (a body whose pelvis travels at least one body height) and longer than 1 s.
Pairs: every ordered pair on one joint hierarchy whose body heights agree within 20 %
(a clip and its copy scaled to metres are not stitched together); a clip of another
subject (bones more than 2 % apart) is retargeted onto clip 0's skeleton by the stitch. Layouts (the
re-layouts of tests/relayout.py, applied to both clips): original, a static root bone
at the origin with the body 20 m away, Z-up in metres, 6 channels on every joint,
Blender Rigify names, a T-pose first frame, children listed in reverse order.

One row per (pair, layout): the transition frames, the peak joint acceleration over
every changed output frame relative to the sources' peak (``acceleration_ratio``; a
pop above 1.5), the max constraint error in mm (units guessed as the CLI does), the
foot sliding in the transition against a crossfade's on the same cut (% of body height
per second), and seconds. The last lines name the worst row by each measure.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import relayout as R  # noqa: E402
from mocapfit.analysis import body_height, guess_meters_per_unit, up_axis_index  # noqa: E402
from mocapfit.body import body_of, calibration_frames  # noqa: E402
from mocapfit.errors import MocapfitError  # noqa: E402
from mocapfit.formats import load_motion  # noqa: E402
from mocapfit.resample import resample  # noqa: E402
from mocapfit.stitch import stitch  # noqa: E402

CORPUS = ROOT.parent / "shared" / "corpus" / "bvh"


def layouts(mpu):
    """name -> function(motion) -> motion, and the units each layout's files are in."""
    return {
        "original": (lambda m: m, mpu),
        "static_root_20m": (lambda m: R.static_root(m, away=20.0 / mpu), mpu),
        "z_up_metres": (lambda m: R.z_up_metres(m, mpu), 1.0),
        "six_channels": (R.six_channels, mpu),
        "rigify_names": (lambda m: R.renamed(m, "blender_rigify") if m.num_joints == 31 else m, mpu),
        "tpose_first": (R.tpose_first, mpu),
        "reordered": (R.reordered, mpu),
    }


def locomotion_clips(folder):
    out = []
    for path in sorted(folder.glob("*.bvh")):
        try:
            m = load_motion(path)
        except MocapfitError:
            continue
        b = body_of(m.skeleton)
        if b.pelvis is None or not b.foot_points() or m.duration < 1.0:
            continue
        pos = m.world_positions(include_end_sites=True)
        up = up_axis_index(m, pos)
        h = body_height(m, pos, up)
        p = pos[:, b.pelvis]
        travel = np.delete(p[-1] - p[calibration_frames(m, pos)], up)
        if np.linalg.norm(travel) < h:
            continue
        out.append((path, m, h))
    return out


def row(name_a, name_b, layout, res, seconds, mpu):
    o = res.metrics["output"]
    c = res.metrics.get("crossfade", {})
    t = res.transitions[0]
    return {
        "pair": f"{name_a} -> {name_b}", "layout": layout, "a_frame": t["a_frame"], "b_frame": t["b_frame"],
        "match_rms_pct_height": t["match_rms_pct_height"], "constraints": len(res.constraints),
        "acceleration_ratio": o["acceleration_ratio"],
        "max_constraint_error_mm": 1000.0 * o.get("max_constraint_error", 0.0) * mpu,
        "sliding_transition": o["foot_sliding_transition_pct_height_per_s"],
        "sliding_transition_crossfade": c.get("foot_sliding_transition_pct_height_per_s", float("nan")),
        "changed_frames": list(res.changed_frames), "seconds": seconds,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fps", type=float, default=None, help="output frame rate (default: the first clip's)")
    ap.add_argument("--layouts", default="all", help="all, none (originals only), or names separated by commas")
    ap.add_argument("--json", default=None, help="also write the rows as JSON to this file")
    args = ap.parse_args(argv)
    folder = CORPUS if CORPUS.is_dir() else ROOT / "fixtures"
    clips = locomotion_clips(folder)
    print(f"{len(clips)} locomotion clips in {folder}: " + ", ".join(p.stem for p, _, _ in clips))
    rows = []
    header = (f"{'pair':<62} {'layout':<16} {'a:b':>9} {'cons':>5} {'acc':>6} {'err mm':>8} "
              f"{'slide':>6} {'xfade':>6} {'s':>5}")
    print(header)
    for pa, ma, ha in clips:
        for pb, mb, hb in clips:
            if pa == pb or not ma.skeleton.same_hierarchy(mb.skeleton) or abs(ha / hb - 1) > 0.2:
                continue
            mpu, _ = guess_meters_per_unit(ha)
            lays = layouts(mpu)
            names = (["original"] if args.layouts == "none" else list(lays) if args.layouts == "all"
                     else args.layouts.split(","))
            for name in names:
                fn, units = lays[name]
                a, b = fn(ma), fn(mb)
                t0 = time.perf_counter()
                try:
                    res = stitch([a, b], fps=args.fps, meters_per_unit=units, trim_start=0)
                except MocapfitError as e:
                    print(f"{pa.stem + ' -> ' + pb.stem:<62} {name:<16} failed: {e}")
                    continue
                r = row(pa.stem, pb.stem, name, res, time.perf_counter() - t0, units)
                rows.append(r)
                print(f"{r['pair']:<62} {name:<16} {r['a_frame']:>4}:{r['b_frame']:<4} {r['constraints']:>5} "
                      f"{r['acceleration_ratio']:>6.2f} {r['max_constraint_error_mm']:>8.3f} "
                      f"{r['sliding_transition']:>6.2f} {r['sliding_transition_crossfade']:>6.2f} "
                      f"{r['seconds']:>5.1f}", flush=True)
    if rows:
        for key, label in (("acceleration_ratio", "peak acceleration ratio"),
                           ("max_constraint_error_mm", "max constraint error (mm)"),
                           ("sliding_transition", "transition sliding (%h/s)")):
            w = max(rows, key=lambda r: r[key])
            print(f"worst {label}: {w[key]:.3g} -- {w['pair']} [{w['layout']}] (acc {w['acceleration_ratio']:.2f}, "
                  f"err {w['max_constraint_error_mm']:.3f} mm, sliding {w['sliding_transition']:.2f} vs "
                  f"crossfade {w['sliding_transition_crossfade']:.2f} %h/s)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
