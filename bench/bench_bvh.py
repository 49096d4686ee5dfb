"""BVH parse and parse+FK speed against the Python peers from PyPI, in one run.

Run by hand:  python3 bench/bench_bvh.py [FILE]   (default: the longest corpus clip,
cmu_01_01, 2752 frames x 31 joints). Prints best-of-N CPU seconds (``time.process_time``:
every contender is single-threaded, so on an idle machine this is the wall time, and on
a loaded one it leaves out the time spent waiting for a core) and ratios to mocapfit.
The fast contenders (floors, mocapfit, pybvh) are timed in interleaved rounds, so a
burst of load from other processes hits them alike; slow peers get fewer repeats.

Floors: text-to-float conversion of the MOTION block alone (no header, no checks of
line structure, no rotations): numpy's loadtxt and fromstring, and mocapfit's own
route, ``formats.bvh.decimal_tokens`` (vectorised numpy over the block's bytes, bit
for bit what float() gives), which is faster than both; the ratio target is against
the fastest floor, i.e. that route's raw conversion.
Peers missing from the environment are skipped: pip install bvhio upc-pymotion pybvh.
"""

import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT.parent / "shared" / "corpus" / "bvh" / "cmu_01_01_jumps_mb_fairmotion.bvh"


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        times.append(time.process_time() - t)
    return min(times)


def motion_block(path):
    data = Path(path).read_bytes()
    i = data.find(b"Frame Time")
    return data[data.find(b"\n", i) + 1:]


def floor_fromstring(path):
    block = motion_block(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return np.fromstring(block, dtype=np.float64, sep=" ")


def floor_loadtxt(path):
    return np.loadtxt(motion_block(path).decode("ascii").splitlines(), ndmin=2)


def floor_decimal_tokens(path):
    from mocapfit.formats.bvh import decimal_tokens

    data = Path(path).read_bytes()
    values = decimal_tokens(data, data.find(b"\n", data.find(b"Frame Time")))
    if values is None:
        raise ValueError("decimal_tokens declines this file (e.g. exponents); mocapfit reads it by loadtxt")
    return values


def ours(path, with_fk):
    from mocapfit.formats.bvh import read_bvh

    m = read_bvh(path)
    return m.world_positions() if with_fk else m


def pymotion(path, with_fk):
    from pymotion.io.bvh import BVH
    from pymotion.ops.skeleton_np import fk

    bvh = BVH()
    bvh.load(str(path))
    if not with_fk:
        return bvh
    rots, pos, parents, offsets, _, _ = bvh.get_data()
    return fk(rots, pos[:, 0], offsets, parents)[0]


def pybvh(path, with_fk):
    import pybvh as pb

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        b = pb.read_bvh_file(path)
        return pb.frames_to_node_positions(b) if with_fk else b


def bvhio(path, with_fk):
    import bvhio as bi

    if not with_fk:
        return bi.readAsBvh(str(path))
    root = bi.readAsHierarchy(str(path))
    joints = root.layout()
    frames = len(root.Keyframes) if hasattr(root, "Keyframes") else None
    out = []
    for f in range(frames or 0):
        root.loadPose(f)
        out.append([j.PositionWorld for j, _, _ in joints])
    return out


def interleaved(fns, rounds):
    """Best time of each function over ``rounds`` rounds, one call of each per round."""
    best = [float("inf")] * len(fns)
    for _ in range(rounds):
        for i, fn in enumerate(fns):
            best[i] = min(best[i], best_of(fn, 1))
    return best


def main():
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT
    if not path.exists():
        sys.exit(f"bench_bvh: {path} not found (needs ../shared/corpus or a path argument)")
    print(f"file: {path.name} ({path.stat().st_size / 1e6:.2f} MB)")
    floors = [("floor: np.loadtxt of MOTION block", floor_loadtxt),
              ("floor: np.fromstring of MOTION block", floor_fromstring),
              ("floor: mocapfit decimal_tokens of block", floor_decimal_tokens)]
    fast = [("mocapfit", ours), ("pybvh", pybvh)]
    slow = [("pymotion (upc-pymotion)", pymotion, 3), ("bvhio", bvhio, 1)]
    results, fns, names = {}, [], []
    for name, fn in floors:
        try:
            fn(path)
        except ValueError as e:
            print(f"  skip {name}: {e}")
            continue
        fns.append(lambda fn=fn: fn(path))
        names.append(name)
    for name, fn in fast:
        try:
            fn(path, False)  # warm imports
        except Exception as e:  # not installed, or cannot read this file
            print(f"  skip {name}: {type(e).__name__}: {str(e)[:120]}")
            continue
        fns += [lambda fn=fn: fn(path, False), lambda fn=fn: fn(path, True)]
        names += [(name, 0), (name, 1)]
    times = dict(zip(names, interleaved(fns, 9)))
    floor_times = [(n, times[n]) for n, _ in floors if n in times]
    for name, _ in fast:
        if (name, 0) in times:
            results[name] = (times[(name, 0)], times[(name, 1)])
    for name, fn, reps in slow:
        try:
            fn(path, False)
            results[name] = (best_of(lambda: fn(path, False), reps), best_of(lambda: fn(path, True), reps))
        except Exception as e:  # not installed, or cannot read this file
            print(f"  skip {name}: {type(e).__name__}: {str(e)[:120]}")
    base_parse, base_fk = results["mocapfit"]
    print(f"{'':42s} {'parse s':>9s} {'x ours':>8s} {'parse+FK s':>11s} {'x ours':>8s}")
    for name, fl in floor_times:
        print(f"{name:42s} {fl:9.4f} {fl / base_parse:8.2f}")
    for name, (p, pf) in results.items():
        print(f"{name:42s} {p:9.4f} {p / base_parse:8.2f} {pf:11.4f} {pf / base_fk:8.2f}")
    for name, fl in floor_times:
        print(f"mocapfit parse / {name[7:]} = {base_parse / fl:.2f}")
    fl_name, fl = min(floor_times, key=lambda t: t[1])
    print(f"mocapfit parse / fastest floor ({fl_name[7:]}) = {base_parse / fl:.2f}  (target <= 2)")
    for name, (p, pf) in results.items():
        if name != "mocapfit":
            print(f"mocapfit vs {name}: parse {p / base_parse:.2f}x faster, parse+FK {pf / base_fk:.2f}x faster")


if __name__ == "__main__":
    main()
