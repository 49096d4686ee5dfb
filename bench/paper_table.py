"""The paper's Table 1 (docs/algorithm.md §7) on real CMU data, resampled to 30 fps like the paper.

Run by hand:  python3 bench/paper_table.py [--fps 30] [--levels 5]

Transitions, as close as the bundled fixtures allow (all files with their T-pose frame
dropped, units guessed as the CLI does: 'cmu', tolerance 1 mm):
- walk->run, run->walk: CMU subject 02 (02_01 walk, 02_03 run; one skeleton);
- walk->hop, hop->walk: subject 131's start-walk-stop and start-hop-stop clips whole;
- step->walk, walk->step, step->hop, hop->step: the paper's stepping has no CMU 02
  counterpart on the same skeleton, so its place is taken by subject 131's standing
  phase (the still stretch at the end of 131_01, after the walk stops), joined to the
  walking phase of 131_01 and the hopping phase of 131_03 (the phases are found by the
  largest joint speed, smoothed over 0.1 s: still below 0.5 body heights per second).

Per transition and level: output frames, constraints, frames per knot, seconds, max
constraint error (% of body height), beside the paper's numbers. Seconds are also given
as a ratio to the plain crossfade of the same stitch, run in the same process.
"""

import argparse
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIX = ROOT / "fixtures"

from mocapfit.body.analysis import body_height, guess_meters_per_unit, up_axis_index  # noqa: E402
from mocapfit.formats import load_motion  # noqa: E402
from mocapfit.resample import resample  # noqa: E402
from mocapfit.stitch.stitcher import stitch  # noqa: E402

# Table 1: frames, type-2 constraints, frames/knot per level, CPU s per level (R4400),
# max error % per level.
PAPER = {
    "step->walk": (82, 214, [16, 8, 4, 2], [0.16, 0.12, 0.12, 0.10], [4.39, 2.75, 1.43, 0.32]),
    "walk->step": (82, 214, [16, 8, 4, 2], [0.18, 0.14, 0.11, 0.08], [5.03, 3.72, 1.46, 0.37]),
    "walk->run": (132, 526, [16, 8, 4, 2], [0.53, 0.37, 0.22, 0.13], [6.23, 3.41, 1.78, 0.64]),
    "run->walk": (187, 764, [32, 16, 8, 4, 2], [2.13, 1.74, 1.04, 0.79, 0.23], [10.09, 8.17, 5.64, 2.27, 0.74]),
    "step->run": (112, 269, [16, 8, 4, 2], [0.33, 0.19, 0.12, 0.09], [4.56, 2.93, 1.34, 0.41]),
    "run->step": (195, 824, [32, 16, 8, 4, 2], [2.51, 1.96, 1.14, 0.91, 0.34], [10.81, 8.62, 5.67, 2.37, 0.68]),
}
# Our rows and the paper row each stands in for.
ROWS = [
    ("step->walk", "step->walk"),
    ("walk->step", "walk->step"),
    ("walk->run", "walk->run"),
    ("run->walk", "run->walk"),
    ("step->hop", "step->run"),
    ("hop->step", "run->step"),
    ("walk->hop", "walk->run"),
    ("hop->walk", "run->walk"),
]


def still_mask(motion, still=0.15, smooth=0.25):
    """(F,) True where the root's speed on the ground, averaged over ``smooth`` seconds,
    is below ``still`` body heights per second (arms may move; the body stays put)."""
    pos = motion.world_positions(include_end_sites=True)
    up = up_axis_index(motion, pos)
    h = body_height(motion, pos, up)
    root = pos[:, 0].copy()
    root[:, up] = 0.0
    speed = np.linalg.norm(np.gradient(root, axis=0), axis=-1) / float(motion.frame_time) / h
    k = max(1, int(round(smooth / float(motion.frame_time))))
    return np.convolve(speed, np.ones(k) / k, mode="same") < still


def runs(mask):
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def phases(motion, min_seconds=0.5):
    """(first still stretch, moving stretch, last still stretch) as (start, end) frames:
    still stretches of at least ``min_seconds``; the moving one lies between them."""
    n = int(round(min_seconds / float(motion.frame_time)))
    still = [r for r in runs(still_mask(motion)) if r[1] - r[0] >= n]
    first = still[0] if still and still[0][0] == 0 else (0, 0)
    last = still[-1] if still and still[-1][1] == motion.num_frames else (motion.num_frames,) * 2
    return first, (first[1], last[0]), last


def clips(fps):
    """name -> Motion at ``fps`` (T-pose frame dropped), plus (units, how) per subject."""
    ft = Fraction(1, fps)
    raw = {k: load_motion(FIX / f) for k, f in [
        ("walk02", "cmu_02_01_walk_mb_bartekk.bvh"), ("run02", "cmu_02_03_run_mb.bvh"),
        ("walk131", "cmu_131_01_startwalkstop_max.bvh"), ("hop131", "cmu_131_03_starthopstop_max.bvh")]}
    # As `mocapfit stitch --fps F --trim-start 1` does: resample the file, then drop the
    # frames that fall on its T-pose frame (ceil(1 * src / dst) = 1 at 120 -> 30 fps).
    m = {k: resample(v, frame_time=ft)[1:] for k, v in raw.items()}
    _, walk, stand = phases(m["walk131"])
    _, hop, _ = phases(m["hop131"])
    for name, (a, b) in (("131_01 walk", walk), ("131_01 stand", stand), ("131_03 hop", hop)):
        if b - a < fps:
            raise SystemExit(f"phase {name} not found (frames {a}..{b})")
    out = {
        "walk->run": (m["walk02"], m["run02"]), "run->walk": (m["run02"], m["walk02"]),
        "walk->hop": (m["walk131"], m["hop131"]), "hop->walk": (m["hop131"], m["walk131"]),
    }
    S = m["walk131"][stand[0]:stand[1]]
    W = m["walk131"][walk[0]:walk[1]]
    H = m["hop131"][hop[0]:hop[1]]
    out.update({"step->walk": (S, W), "walk->step": (W, S), "step->hop": (S, H), "hop->step": (H, S)})
    info = {k: (int(a), int(b)) for k, (a, b) in (("stand", stand), ("walk", walk), ("hop", hop))}
    return out, info


def fmt(xs, f="{:.2f}"):
    return " ".join(f.format(x) for x in xs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--levels", type=int, default=5)
    args = ap.parse_args(argv)
    pairs, info = clips(args.fps)
    print(f"# {args.fps} fps; 131 phases (frames at {args.fps} fps): 131_01 walk {info['walk']}, "
          f"stand {info['stand']}; 131_03 hop {info['hop']}")
    hdr = (f"{'transition':<11} {'lvl':>3} {'frames':>6} {'cons':>5} {'f/knot':>6} {'sec':>6} {'err%':>6}"
           f" | paper: {'frames':>6} {'cons':>5} {'f/knot':>6} {'sec':>5} {'err%':>6}")
    print(hdr)
    print("-" * len(hdr))
    summary = []
    for ours, paper in ROWS:
        A, B = pairs[ours]
        mpu, _ = guess_meters_per_unit(body_height(A))
        t0 = time.perf_counter()
        cf = stitch([A, B], method="crossfade", meters_per_unit=mpu, compare=False)
        t_cf = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = stitch([A, B], meters_per_unit=mpu, max_levels=args.levels)
        t_w = time.perf_counter() - t0
        pf, pc, pk, ps, pe = PAPER[paper]
        lo, hi = res.changed_frames
        n = max(len(res.levels), len(pk))
        for k in range(n):
            lv = res.levels[k] if k < len(res.levels) else None
            left = (f"{ours if k == 0 else '':<11} {k + 1:>3} "
                    + (f"{res.motion.num_frames:>6} {len(res.constraints):>5} " if k == 0 else f"{'':>6} {'':>5} ")
                    + (f"{lv['frames_per_knot']:>6g} {lv['seconds']:>6.3f} {lv['max_error_pct_height']:>6.2f}"
                       if lv else f"{'-':>6} {'-':>6} {'-':>6}"))
            right = (f" | {paper if k == 0 else '':<7}"
                     + (f"{pf:>6} {pc:>5} " if k == 0 else f"{'':>6} {'':>5} ")
                     + (f"{pk[k]:>6} {ps[k]:>5.2f} {pe[k]:>6.2f}" if k < len(pk) else f"{'-':>6} {'-':>5} {'-':>6}"))
            print(left + right)
        mo = res.metrics["output"]
        mc = res.metrics["crossfade"]
        t = res.transitions[0]
        summary.append(
            f"{ours:<11} cut {t.a_frame}:{t.b_frame} warp frames {lo}..{hi - 1} ({hi - lo}), "
            f"max err {mo.get('max_constraint_error_mm', float('nan')):.2f} mm, "
            f"accel {mo['acceleration_ratio']:.2f}x (crossfade {mc['acceleration_ratio']:.2f}x, "
            f"cut {res.metrics['cut']['acceleration_ratio']:.2f}x), transition sliding "
            f"{mo['foot_sliding_transition_pct_height_per_s']:.2f} vs crossfade "
            f"{mc['foot_sliding_transition_pct_height_per_s']:.2f} %h/s; "
            f"{t_w:.2f} s = {t_w / t_cf:.1f}x the crossfade's {t_cf:.2f} s")
    print()
    for s in summary:
        print(s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
