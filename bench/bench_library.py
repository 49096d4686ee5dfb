"""Library index and queries at scale (run by hand; not part of the tests).

    python bench/bench_library.py [--clips 3000] [--jobs 2] [--workdir DIR] [--scaling]
        [--no-dask] [--stitch]

Makes ``--clips`` BVH files of about 5 s at 30 fps, variations of the corpus clips of
../shared/corpus/bvh (:func:`variation`: re-timed 0.85x to 1.3x, a 5 s piece cut at a
seeded offset, rotations noised, mirrored without swapping names (another skeleton), one
in three renamed), then measures, each index in a fresh process: wall and CPU seconds
(this process, its pool workers), clips per second and per CPU second, peak RSS (this
process and the largest worker, VmHWM), the library file's size, for one worker,
``--jobs`` workers (the ratio) and a Dask LocalCluster of ``--jobs`` worker processes
(each library's digest against one worker's: the same library); a re-index of the
unchanged files; ``Library.transitions`` latency (median over 50 clips), the whole
``mocapfit library LIB transitions CLIP`` command and ``plan_sequence`` of a 5-segment
sequence (wall and CPU, median of 5 after a warm-up). The machine's load average is
printed between runs.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("MOCAPFIT_CORPUS", ROOT.parent / "shared" / "corpus")) / "bvh"
FPS = 30  # the generated clips' rate
CLIP_SECONDS = 5.0  # and length (a shorter source gives its whole re-timed self)
MIN_SOURCE_SECONDS = 1.0  # corpus clips shorter than this (rest poses, 2-frame tests) are not used
SPEEDS = (1.0, 0.85, 1.15, 1.3)
NOISE_RADIANS = 0.01  # per joint and frame, rotation noise (about 0.6 degrees)
SEQUENCE = "walk:3s, run:1s, walk:2s, jump, walk"  # a jump: a motion tag of frames


def mirrored(motion):
    """The motion reflected through the plane x = 0 (lengths and rotations; names kept)."""
    skel = motion.skeleton
    flip = np.array([-1.0, 1.0, 1.0])
    qflip = np.array([1.0, -1.0, -1.0, 1.0])
    new = skel.replace(offsets=skel.offsets * flip, end_site_offsets=skel.end_site_offsets * flip)
    return motion.replace(skeleton=new, translations=motion.translations * flip, rotations=motion.rotations * qflip,
                          euler_hint=None)


def _sources():
    """[(stem, Motion)] of the corpus clips with at least MIN_SOURCE_SECONDS of motion."""
    from mocapfit.errors import MocapfitError
    from mocapfit.formats import load_motion

    out = []
    for p in sorted(CORPUS.glob("*.bvh")):
        try:
            m = load_motion(p)
        except MocapfitError:
            continue
        if m.duration >= MIN_SOURCE_SECONDS:
            out.append((Path(p).stem, m))
    return out


def variation(m, i, cache):
    """Variation ``i`` of corpus motion ``m``: re-timed (SPEEDS), resampled to FPS, a
    CLIP_SECONDS piece cut at a seeded offset, mirrored (one in two of each source's
    rounds: another handedness, so another skeleton), rotations noised (NOISE_RADIANS,
    seeded by ``i``) and, one in three, joints renamed with a prefix the body model reads
    (the same signature)."""
    from mocapfit import quat
    from mocapfit.errors import MocapfitError
    from mocapfit.resample import resample

    rnd = i // len(cache["sources"])
    speed = SPEEDS[rnd % len(SPEEDS)]
    key = (id(m), speed)
    if key not in cache:
        src = m.replace(frame_time=m.frame_time / Fraction(speed).limit_denominator(100), euler_hint=None)
        try:
            src = resample(src, frame_time=Fraction(1, FPS))
        except MocapfitError:
            pass
        cache[key] = src
    src = cache[key]
    rng = np.random.default_rng(i)
    n = int(round(CLIP_SECONDS * FPS)) + 1
    start = int(rng.integers(0, max(1, src.num_frames - n + 1)))
    src = src[start:start + n]
    noise = quat.exp(rng.normal(0.0, NOISE_RADIANS, src.rotations.shape[:-1] + (3,)))
    src = src.replace(rotations=quat.normalize(quat.mul(src.rotations, noise)), euler_hint=None)
    if (rnd // len(SPEEDS)) % 2:
        src = mirrored(src)
    if i % 3 == 2:
        skel = src.skeleton
        src = src.replace(skeleton=skel.replace(names=[f"Character{rnd}_{nm}" for nm in skel.names]))
    return src


def make_library_files(out, count):
    """``count`` BVH files under ``out`` (one folder per corpus source), variations of the
    corpus (:func:`variation`); files already there are kept."""
    from mocapfit.formats import save_motion

    sources = _sources()
    cache = {"sources": sources}
    made = []
    for i in range(count):
        stem, m = sources[i % len(sources)]
        d = out / stem
        d.mkdir(parents=True, exist_ok=True)
        path = d / f"{stem}_v{i:05d}.bvh"
        made.append(path)
        if not path.exists():
            save_motion(variation(m, i, cache), path)
    return made


def _descendants_usage():
    """(CPU seconds, largest peak RSS MB) of this process's live descendants (pool
    workers: children of the forkserver, not waited for by us), from /proc."""
    import psutil

    cpu, peak = 0.0, 0.0
    for child in psutil.Process().children(recursive=True):
        try:
            t = child.cpu_times()
            cpu += t.user + t.system
            with open(f"/proc/{child.pid}/status") as f:
                hwm = [line for line in f if line.startswith("VmHWM:")]
            peak = max(peak, int(hwm[0].split()[1]) / 1024 if hwm else 0.0)
        except (psutil.Error, OSError):
            pass
    return cpu, peak


def one_index(files, db, jobs, scheduler=None):
    """In this (fresh) process: index ``files`` into ``db`` with ``jobs`` workers (or on a
    Dask LocalCluster of ``jobs`` worker processes when ``scheduler`` is "local"); print a
    JSON line: seconds, CPU seconds (this process, its children and the pool's workers),
    peak RSS of this process and of the largest worker, the library's digest and size."""
    import scipy.spatial  # noqa: F401 - imported before the clock starts (a constant 0.5-1.5 s)

    from mocapfit import library
    from mocapfit.cli.index import _dask_map, _pool_map, read_motion_bytes
    from mocapfit.ground import align

    items = [(str(p), os.path.relpath(p, os.path.dirname(os.path.dirname(p)))) for p in files]
    cluster = None
    if scheduler == "local":
        from distributed import LocalCluster

        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=":0")
        run_map, close = _dask_map(cluster.scheduler_address)
    else:
        run_map, close = _pool_map(jobs) if jobs > 1 else (map, lambda: None)
    opts = library.IndexOptions(jobs=jobs)
    t, c = time.perf_counter(), time.process_time()
    try:
        rep = library.build_index(db, items, read_motion_bytes, map=run_map, options=opts)
        total, cpu = time.perf_counter() - t, time.process_time() - c
        worker_cpu, worker_peak = _descendants_usage() if cluster is None else (float("nan"), float("nan"))
    finally:
        close()
        if cluster is not None:
            cluster.close()
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    with library.Library(db) as lib:
        digest = lib.digest()
    print(json.dumps({"clips": len(files), "read": len(rep.read), "frames": rep.frames_read, "seconds": total,
                      "cpu": cpu + worker_cpu, "phases": rep.seconds, "transitions": rep.transitions,
                      "peak_rss_mb": own, "worker_peak_rss_mb": worker_peak, "digest": digest,
                      "size_mb": os.path.getsize(db) / 1e6}))


def run_index(files, db, jobs, scheduler=None):
    if Path(db).exists():
        Path(db).unlink()
    listing = Path(db).with_suffix(".files")
    listing.write_text("\n".join(map(str, files)))
    cmd = [sys.executable, __file__, "--one", str(listing), "--db", str(db), "--jobs", str(jobs)]
    r = subprocess.run(cmd + (["--scheduler", scheduler] if scheduler else []), capture_output=True, text=True)
    if r.returncode:
        sys.exit(r.stderr)
    return json.loads(r.stdout.splitlines()[-1])


def load():
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg()) + f" on {os.cpu_count()} cores"


def _row(what, r, base=None):
    rate = r["clips"] / r["seconds"]
    per_core = r["clips"] / r["cpu"] if r["cpu"] == r["cpu"] else float("nan")
    ratio = f", {base['seconds'] / r['seconds']:.2f}x one worker" if base else ""
    print(f"index {r['clips']} clips, {what}: {r['seconds']:.1f} s ({r['phases']['read']:.1f} read, "
          f"{r['phases']['transitions']:.1f} transitions), {rate:.1f} clips/s{ratio}; {per_core:.1f} clips per "
          f"CPU second; peak RSS {r['peak_rss_mb']:.0f} MB (largest worker {r['worker_peak_rss_mb']:.0f} MB); "
          f"{r['transitions']} transitions; {r['size_mb']:.1f} MB file", flush=True)


def bench_queries(db):
    """Query latencies on the library ``db``: Library.transitions, the whole command, a plan."""
    from mocapfit import library

    with library.Library(db) as lib:
        ids = [c["id"] for c in lib.clips() if not c["note"]]
        lat, lat_tag = [], []
        for cid in ids[:: max(1, len(ids) // 50)][:50]:
            t = time.perf_counter()
            lib.transitions(cid, limit=20)
            lat.append(time.perf_counter() - t)
            t = time.perf_counter()
            lib.transitions(cid, to_tag="run", limit=20)
            lat_tag.append(time.perf_counter() - t)
        name = os.path.basename(lib.clip(ids[0])["path"])
    print(f"Library.transitions(clip, limit=20): median {1000 * np.median(lat):.1f} ms, with to_tag='run' "
          f"{1000 * np.median(lat_tag):.1f} ms (over {len(lat)} clips, in process)")
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mocapfit", "library", str(db), "transitions", name, "--limit", "20"],
                   capture_output=True, check=True)
    print(f"mocapfit library LIB transitions CLIP (whole process): {time.perf_counter() - t:.2f} s")
    library.plan_sequence(db, SEQUENCE)  # warm-up: imports, the file in the page cache
    walls, cpus = [], []
    for _ in range(5):
        t, c = time.perf_counter(), time.process_time()
        plan = library.plan_sequence(db, SEQUENCE)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    print(f"plan_sequence('{SEQUENCE}'): median of 5 after a warm-up {1000 * np.median(walls):.0f} ms wall, "
          f"{1000 * np.median(cpus):.0f} ms CPU, {plan.searched_states} states, {len(plan.pieces)} pieces, "
          f"cost {plan.cost:.3f}; {load()}")
    return plan


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", type=int, default=3000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--scaling", action="store_true", help="also index 1/8, 1/4 and 1/2 of the clips")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster run")
    ap.add_argument("--stitch", action="store_true", help="also stitch the planned sequence once")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--db", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--scheduler", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        one_index(Path(a.one).read_text().splitlines(), a.db, a.jobs, a.scheduler)
        return
    if not CORPUS.is_dir():
        sys.exit(f"needs the corpus at {CORPUS}")
    print(load())
    work = Path(a.workdir or tempfile.mkdtemp(prefix="mocapfit_bench_library_"))
    t = time.perf_counter()
    files = make_library_files(work / "clips", a.clips)
    print(f"library files: {len(files)} in {work / 'clips'} ({time.perf_counter() - t:.1f} s to make or find)")
    if a.scaling:
        rows = []
        for frac in (8, 4, 2):
            n = len(files) // frac
            rows.append(run_index(files[:: frac][:n], work / f"lib_{n}.sqlite", 1))
            _row("1 worker", rows[-1])
    full = work / "lib.sqlite"
    one = run_index(files, full, 1)
    _row("1 worker", one)
    print(load())
    if a.scaling:
        rows.append(one)
        ns = np.log([r["clips"] for r in rows])
        print(f"index time ~ clips^{np.polyfit(ns, np.log([r['seconds'] for r in rows]), 1)[0]:.2f}")
    par = run_index(files, work / "lib_jobs.sqlite", a.jobs)
    _row(f"--jobs {a.jobs}", par, one)
    print(f"same library as one worker: {par['digest'] == one['digest']}; {load()}")
    if not a.no_dask:
        try:
            import distributed  # noqa: F401
        except ImportError:
            print("Dask LocalCluster: skipped (no dask.distributed)")
        else:
            r = run_index(files, work / "lib_dask.sqlite", a.jobs, scheduler="local")
            _row(f"Dask LocalCluster of {a.jobs} worker processes", r, one)
            print(f"same library as one worker: {r['digest'] == one['digest']}; {load()}")
    again = subprocess.run([sys.executable, "-m", "mocapfit", "index", str(work / "clips"), "-o", str(full),
                            "--json", "-q"], capture_output=True, text=True, check=True)
    rep = json.loads(again.stdout)
    print(f"re-index unchanged (whole command): {rep['seconds']['total']:.2f} s, {len(rep['read'])} read")
    plan = bench_queries(full)
    if a.stitch:
        from mocapfit import library
        from mocapfit.formats import load_motion

        t = time.perf_counter()
        res, srep = library.stitch_plan(plan, load_motion)
        print(f"stitch_plan: {time.perf_counter() - t:.2f} s, {res.motion.num_frames} frames, junctions held: "
              f"{all(j['plants_held'] for j in srep['junctions'])}")
    print(load())


if __name__ == "__main__":
    main()
