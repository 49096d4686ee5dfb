"""Stitch of two 10 s, 120 fps clips in process, against the same clips' crossfade.

Run by hand:  python3 bench/bench_stitch.py [--rounds R] [--profile]

The walk and the run fixtures (CMU subject 02) looped to 1200 frames each (10 s at
120 fps). Contender: ``stitch([walk, run])`` (the warp: transition search, plants, the
fitter's levels and exact pass, metrics). Baseline, measured in the same run in
interleaved rounds: ``stitch(..., method="crossfade")`` of the same clips (the same
transition search and report, no fitting). Prints the best of R rounds of each, their
ratio, wall clock and CPU time (``time.process_time``: the machine's other load counts
less), and the stitch's max constraint error; ``--profile`` prints the top of a
cProfile of one stitch. Targets (issue 25): the stitch under 1 s and within 1.5x the
crossfade's CPU on this 2-core machine.

CPU time counts OpenBLAS's worker threads too (runs here have shown the warp's CPU at
1.6x its wall clock); ``OPENBLAS_NUM_THREADS=1 python3 bench/bench_stitch.py`` measures
the single-threaded cost (CPU = wall), which varies less with the machine's load.
"""

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import relayout  # noqa: E402  (the tests' re-layout helpers: looping a clip)

from mocapfit.formats import load_motion  # noqa: E402
from mocapfit.stitch.stitcher import stitch  # noqa: E402


def clips():
    walk = load_motion(ROOT / "fixtures" / "cmu_02_01_walk_mb_bartekk.bvh")
    run = load_motion(ROOT / "fixtures" / "cmu_02_03_run_mb.bvh")
    return walk, run, relayout.looped(walk, 4)[:1200], relayout.looped(run, 8)[:1200]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    walk, run, a, b = clips()
    stitch([walk[:200], run[:100]])  # first-call imports and caches out of the timing
    best = {"warp": None, "crossfade": None}
    cpu = {"warp": None, "crossfade": None}
    result = None
    pairs = []  # per round (warp CPU, crossfade CPU): adjacent runs share the machine's load
    for _ in range(args.rounds):
        for method in best:
            t, c = time.perf_counter(), time.process_time()
            res = stitch([a, b]) if method == "warp" else stitch([a, b], method="crossfade")
            dt, dc = time.perf_counter() - t, time.process_time() - c
            best[method] = dt if best[method] is None else min(best[method], dt)
            cpu[method] = dc if cpu[method] is None else min(cpu[method], dc)
            if method == "warp":
                result = res
            pairs.append(dc)
    errors = [c["error"] for c in result.constraints]
    print(f"clips: {a.num_frames} + {b.num_frames} frames at {a.fps:.0f} fps; load {os.getloadavg()[0]:.1f}")
    print(f"stitch (warp)  {best['warp']:.3f} s   crossfade {best['crossfade']:.3f} s   "
          f"ratio {best['warp'] / best['crossfade']:.2f}   (wall, best of {args.rounds})")
    print(f"stitch (warp)  {cpu['warp']:.3f} s   crossfade {cpu['crossfade']:.3f} s   "
          f"ratio {cpu['warp'] / cpu['crossfade']:.2f}   (CPU, best of {args.rounds})   max constraint error "
          f"{max(errors, default=float('nan')):.3g} units")
    ratios = sorted(w / c for w, c in zip(pairs[0::2], pairs[1::2]))
    print(f"median of the rounds' CPU ratios {ratios[len(ratios) // 2]:.2f} "
          f"(range {ratios[0]:.2f}-{ratios[-1]:.2f})")
    if args.profile:
        pr = cProfile.Profile()
        pr.enable()
        stitch([a, b])
        pr.disable()
        pstats.Stats(pr).sort_stats("cumulative").print_stats(25)


if __name__ == "__main__":
    main()
