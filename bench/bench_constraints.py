"""Fit cost with repeated (joint, frame) constraints against one per (joint, frame).

Run by hand:  python3 bench/bench_constraints.py [--random N] [--rounds R]

A 174-frame slice of the fixture walk, 10 joints. Baseline (measured in the same run):
one offset constraint per joint and frame (1740). Contender: N random (joint, frame)
draws with random offsets (default 2000: about 1180 distinct pairs, most drawn more than
once), which ``constraints.from_spec`` merges into one weighted-mean target per pair
before the IK. Before the merge the fitter's cost grew superlinearly with repeats (500
entries 81 s, 2000 entries 583 s on this machine); the target is within 2x the baseline.
Prints seconds (best of R, interleaved) and the ratio.
"""

import argparse
import time
from pathlib import Path

import numpy as np

from mocapfit.fitting import constraints as C
from mocapfit.fitting import fitter
from mocapfit.formats import load_motion

ROOT = Path(__file__).resolve().parents[1]
JOINTS = ["LeftHand", "RightHand", "LeftFoot", "RightFoot", "Head", "LeftToeBase", "RightToeBase",
          "LeftForeArm", "RightForeArm", "Spine1"]


def spec(pairs, rng):
    return {"constraints": [{"joint": j, "frame": int(f), "offset": [float(x) for x in rng.normal(0, 0.3, 3)]}
                            for j, f in pairs]}


def timed(motion, document):
    t = time.perf_counter()
    cons = C.from_spec(motion, document)
    res = fitter.fit(motion, cons)
    return time.perf_counter() - t, len(document["constraints"]), len(cons), res.levels[-1]["max_error"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    walk = load_motion(ROOT / "fixtures" / "cmu_02_01_walk_mb_bartekk.bvh")[:174]
    rng = np.random.default_rng(0)
    one = spec([(j, f) for j in JOINTS for f in range(walk.num_frames)], rng)
    rand = spec([(JOINTS[rng.integers(len(JOINTS))], int(rng.integers(walk.num_frames)))
                 for _ in range(args.random)], rng)
    best = {"one per (joint, frame)": None, f"{args.random} random": None}
    for _ in range(args.rounds):
        for name, doc in zip(best, (one, rand)):
            r = timed(walk, doc)
            if best[name] is None or r[0] < best[name][0]:
                best[name] = r
    base = best["one per (joint, frame)"][0]
    print(f"{'case':<24} {'entries':>7} {'targets':>7} {'seconds':>8} {'ratio':>6} {'max error':>10}")
    for name, (sec, entries, targets, err) in best.items():
        print(f"{name:<24} {entries:>7} {targets:>7} {sec:8.2f} {sec / base:6.2f} {err:10.4g}")


if __name__ == "__main__":
    main()
