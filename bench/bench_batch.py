"""``mocapfit batch`` throughput and memory: the same plan at --jobs 1 and --jobs 2.

Run by hand, on a quiet machine:

    python3 bench/bench_batch.py                 # 200 jobs: 180 convert + 20 stitch
    python3 bench/bench_batch.py --n 400 --stitch-every 5 --jobs 1,2

The plan is made from the corpus clips (../shared/corpus/bvh, else fixtures/): convert
jobs cycle through every clip, alternately to .bvh and .usda (BVH only without usd-core);
every --stitch-every'th job is a stitch (warp) of two clips on one skeleton, with its JSON
report. Each --jobs run goes through ``run_batch`` (what ``mocapfit batch`` calls, pool
start-up included) into its own folder, after an untimed warm-up: the plan's first --warmup
jobs at the largest --jobs, which pays what only the first run of a process would (the
imports, the forkserver and its preloaded modules, the clips into the page cache), so the
baseline is not charged for it (unwarmed, --jobs 2 showed 3.6x over --jobs 1 on 2 cores). Prints, per run: seconds, jobs/s and the ratio to
the first run (the baseline, same process); the sum of the jobs' own seconds (the work, so
wall vs work shows the pool's overhead); whether every output is byte-identical to the
first run's; and for each worker, its peak RSS after the first half of its jobs and at its end, and the
most RSS a job left behind in each half (equal halves = a job's memory does not grow
with the batch; the kinds of job are interleaved so both halves see the same mix).
"""

import argparse
import hashlib
import importlib.util
import os
import resource
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("MOCAPFIT_CORPUS", ROOT.parent / "shared" / "corpus"))
# Same-skeleton pairs for stitch jobs (the corpus names; fixtures/ has the first two).
PAIRS = [("cmu_02_01_walk_mb_bartekk.bvh", "cmu_02_03_run_mb.bvh"),
         ("cmu_131_01_startwalkstop_max.bvh", "cmu_131_03_starthopstop_max.bvh"),
         ("cmu_02_01_walk_mb_bartekk.bvh", "cmu_walk_mb_dme_example.bvh")]


def clips():
    """Every BVH clip of the corpus and of fixtures/ (by name; the corpus copy first)."""
    found = {}
    for folder in (CORPUS / "bvh", ROOT / "fixtures"):
        for p in sorted(folder.glob("*.bvh")) if folder.is_dir() else []:
            found.setdefault(p.name, p)
    return found


def make_plan(n, stitch_every, formats):
    """A plan of n one-job entries, kinds interleaved (so any stretch of the batch has
    the same mix): converts cycle through the clips and the formats, and every
    stitch_every'th job is a stitch of a same-skeleton pair, with its report."""
    found = clips()
    names = sorted(found)
    pairs = [(found[a], found[b]) for a, b in PAIRS if a in found and b in found]
    jobs, n_convert, n_stitch = [], 0, 0
    for k in range(n):
        if stitch_every and pairs and k % stitch_every == stitch_every - 1:
            a, b = pairs[n_stitch % len(pairs)]
            jobs.append({"type": "stitch", "clips": [str(a), str(b)], "output": f"out/{k:04d}_{{stems}}.bvh",
                         "report": f"out/{k:04d}_{{stems}}.json"})
            n_stitch += 1
        else:
            clip = found[names[n_convert % len(names)]]
            # Formats alternate job by job, shifted each cycle so that every clip gets each.
            ext = formats[(n_convert + n_convert // len(names)) % len(formats)]
            jobs.append({"type": "convert", "input": str(clip), "output": f"out/{k:04d}_{{stem}}.{ext}"})
            n_convert += 1
    return {"jobs": jobs}, n_convert, n_stitch


def digests(folder):
    """sha256 of every motion file (reports carry timings: not compared)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).glob("out/*")) if p.suffix != ".json"}


def per_worker_memory(results):
    """pid -> (jobs, peak RSS after its first half of jobs, peak at its end, largest RSS
    left after a job in its first half, in its second half), MB, in the order it ran them."""
    by_pid = defaultdict(list)
    for r in results:
        if "pid" in r:
            by_pid[r["pid"]].append((r["worker_job"], r["worker_peak_rss_mb"], r.get("worker_rss_mb") or 0.0))
    out = {}
    for pid, rows in sorted(by_pid.items()):
        rows.sort()
        h = max(1, len(rows) // 2)
        first, second = rows[:h], rows[h:] or rows[-1:]
        out[pid] = (len(rows), first[-1][1], rows[-1][1], max(x[2] for x in first), max(x[2] for x in second))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=200, help="jobs in the plan (default 200)")
    ap.add_argument("--stitch-every", type=int, default=10, help="every Kth job is a stitch (0: none)")
    ap.add_argument("--jobs", default="1,2", help="worker counts to run, the first is the baseline")
    ap.add_argument("--formats", default=None, help="convert outputs, e.g. bvh,usda (default: both if usd-core)")
    ap.add_argument("--keep", default=None, help="run in this folder and keep the outputs")
    ap.add_argument("--warmup", type=int, default=10, help="untimed jobs run first (default 10; 0: none)")
    args = ap.parse_args(argv)

    from mocapfit import __version__
    from mocapfit.cli.batch.jobs import run_batch

    have_usd = importlib.util.find_spec("pxr") is not None
    formats = args.formats.split(",") if args.formats else (["bvh", "usda"] if have_usd else ["bvh"])
    plan, n_convert, n_stitch = make_plan(args.n, args.stitch_every, formats)
    counts = [int(x) for x in args.jobs.split(",")]
    where = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_batch_"))
    src = "corpus" if (CORPUS / "bvh").is_dir() else "fixtures"
    print(f"mocapfit {__version__}: {args.n} jobs ({n_convert} convert to {'/'.join(formats)}, {n_stitch} stitch) "
          f"from {len(clips())} {src} clips; CPUs here: {len(os.sched_getaffinity(0))}; load average "
          f"{os.getloadavg()[0]:.2f} (other work distorts the ratios)")
    if args.warmup > 0:
        folder = where / "warmup"
        folder.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        run_batch({"jobs": plan["jobs"][:args.warmup], "_path": str(folder / "plan.json")}, jobs=max(counts))
        print(f"warm-up: {min(args.warmup, len(plan['jobs']))} jobs at --jobs {max(counts)} in "
              f"{time.perf_counter() - t:.2f} s (not counted)")
    baseline, first = None, None
    for j in counts:
        folder = where / f"jobs{j}"
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        t = time.perf_counter()
        report = run_batch({**plan, "_path": str(folder / "plan.json")}, jobs=j)
        wall = time.perf_counter() - t
        s = report["summary"]
        work = sum(r["seconds"] for r in report["jobs"])
        rate = s["total"] / wall
        baseline = baseline or rate
        same = digests(folder)
        first = first or same
        print(f"--jobs {j}: {wall:.2f} s, {rate:.2f} jobs/s, ratio {rate / baseline:.2f}x vs --jobs {counts[0]}; "
              f"jobs' own time {work:.2f} s ({s['ok']} ok, {s['failed']} failed); outputs "
              f"{'byte-identical to' if same == first else 'DIFFER from'} the --jobs {counts[0]} run ({len(same)} files)")
        for pid, (k, p1, p2, r1, r2) in per_worker_memory(report["jobs"]).items():
            print(f"    worker {pid}: {k} jobs; peak RSS {p1:.1f} MB after its first half, {p2:.1f} MB at its end; "
                  f"RSS left after a job at most {r1:.1f} MB (first half) / {r2:.1f} MB (second half)")
        if same != first:
            bad = sorted(k for k in set(same) | set(first) if same.get(k) != first.get(k))
            print(f"    differing: {', '.join(bad[:6])}{' ...' if len(bad) > 6 else ''} ({len(bad)} files; "
                  f"was the code edited between the runs?)")
        for r in report["jobs"]:
            if r["status"] == "failed":
                print(f"    failed {r['id']}: {r['error']}")
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"this (parent) process: peak RSS {own:.1f} MB")
    if not args.keep:
        shutil.rmtree(where, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
