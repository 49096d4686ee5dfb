"""``mocapfit info`` time against hierarchy depth: linear up to validate.MAX_DEPTH.

Run by hand:  python3 bench/bench_depth.py [--rounds R]

A chain of N nested joints (2 frames), read and described as ``info`` does (parse, the
body model, FK, up axis and height), in process; best of R. Prints seconds and
microseconds per level: linear work keeps the last column flat (before the fix the body
model's topology pass was quadratic: 1 s at 500 levels, 30 s at 4000). Also the refusal
of a 5000-deep chain (one line, at the JOINT past the bound).
"""

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from mocapfit.cli.info import describe  # noqa: E402
from mocapfit.errors import InputError  # noqa: E402
from mocapfit.formats.bvh import parse_bvh  # noqa: E402
from mocapfit.validate import MAX_DEPTH  # noqa: E402
from test_fuzz_bvh import deep_chain  # noqa: E402


def best_of(fn, rounds):
    times = []
    for _ in range(rounds):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    print(f"{'levels':>7} {'seconds':>8} {'us/level':>9}")
    for levels in (MAX_DEPTH // 8, MAX_DEPTH // 4, MAX_DEPTH // 2, MAX_DEPTH):
        data = deep_chain(levels - 1)
        sec = best_of(lambda: describe(parse_bvh(data, "deep.bvh"), "deep.bvh"), args.rounds)
        print(f"{levels:>7} {sec:8.3f} {sec / levels * 1e6:9.1f}")
    data = deep_chain(4999)

    def refused():
        try:
            parse_bvh(data, "deep5000.bvh")
        except InputError:
            return
        raise AssertionError("a 5000-deep chain was read")

    print(f"5000-deep refused in {best_of(refused, args.rounds):.3f} s")


if __name__ == "__main__":
    main()
