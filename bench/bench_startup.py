"""Start-up cost as whole processes: what a user waits for on a short job.

Run by hand:  python3 bench/bench_startup.py [--rounds N] [FILE]
(default FILE: the corpus' cmu_01_01, 2752 frames x 31 joints, else a fixture).

Times, in interleaved rounds (each round runs every command once, in turn, so a burst
of load from other processes hits them alike), and prints the median and the spread
of each with its ratio to the baseline measured in the same run, ``python -c "import
numpy"`` (the floor of any numpy program):

- ``mocapfit --help`` (no numpy, no scipy: the CLI loads subcommands lazily)
- ``mocapfit info FILE`` (BVH parse, FK for the body height, print)
- a pybvh parse + FK process of FILE (pip install pybvh; skipped if absent), the peer
  ``info`` is measured against (issue target: info within 1.2x of it).

Also prints the machine's load average, since these are wall times.

Every command runs as a user's install does: with bytecode caching. A
``PYTHONDONTWRITEBYTECODE`` in the environment (some harnesses set it) is dropped and
``.pyc`` files go to a temporary ``PYTHONPYCACHEPREFIX``, written by the untimed
warm-up round: otherwise every start recompiles mocapfit's sources (about 0.1 s for
``info``) while numpy's and pybvh's come precompiled from pip. ``--no-bytecode`` keeps
the environment as it is.
"""

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS_CLIP = ROOT.parent / "shared" / "corpus" / "bvh" / "cmu_01_01_jumps_mb_fairmotion.bvh"
FIXTURE_CLIP = ROOT / "fixtures" / "cmu_02_01_walk_mb_bartekk.bvh"

PYBVH_FK = """
import sys, warnings
import pybvh
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    pybvh.frames_to_node_positions(pybvh.read_bvh_file(sys.argv[1]))
"""


def mocapfit_command():
    exe = shutil.which("mocapfit")
    return [exe] if exe else [sys.executable, "-m", "mocapfit"]


def wall(cmd, env=None):
    t = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, env=env)
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", type=Path, default=CORPUS_CLIP if CORPUS_CLIP.exists() else FIXTURE_CLIP)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--no-bytecode", action="store_true", help="keep PYTHONDONTWRITEBYTECODE if set")
    args = ap.parse_args()
    env = dict(os.environ)
    cache = tempfile.TemporaryDirectory(prefix="bench_startup_pyc_")
    if not args.no_bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = cache.name
    mf = mocapfit_command()
    contenders = {
        'python -c "import numpy"': [sys.executable, "-c", "import numpy"],
        "mocapfit --help": mf + ["--help"],
        f"mocapfit info {args.file.name}": mf + ["info", str(args.file)],
    }
    try:
        import pybvh  # noqa: F401

        contenders[f"pybvh parse+FK {args.file.name}"] = [sys.executable, "-c", PYBVH_FK, str(args.file)]
    except ImportError:
        print("pybvh not installed: its row is skipped (pip install pybvh)", file=sys.stderr)
    for cmd in contenders.values():  # warm the page cache and .pyc files; not timed
        wall(cmd, env)
    times = {name: [] for name in contenders}
    for _ in range(args.rounds):
        for name, cmd in contenders.items():
            times[name].append(wall(cmd, env))
    base = statistics.median(times['python -c "import numpy"'])
    print(f"{args.rounds} interleaved rounds; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
          + ("environment as given" if args.no_bytecode else "bytecode cached"))
    print(f"{'command':<40} {'median s':>9} {'min':>7} {'max':>7} {'x numpy':>8}")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:<40} {med:9.3f} {min(ts):7.3f} {max(ts):7.3f} {med / base:8.2f}")
    info = next(k for k in times if k.startswith("mocapfit info"))
    peer = next((k for k in times if k.startswith("pybvh")), None)
    if peer:
        print(f"info / pybvh parse+FK process: {statistics.median(times[info]) / statistics.median(times[peer]):.2f}x")


if __name__ == "__main__":
    main()
