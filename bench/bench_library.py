"""Library index and queries at scale (run by hand; not part of the tests).

    python bench/bench_library.py [--clips 1000] [--jobs 2] [--workdir DIR]

Makes a library of ``--clips`` BVH files from ../shared/corpus/bvh by resampling (24 to
120 fps), changing speed (0.9x to 1.2x) and mirroring (a reflection through the
sagittal plane), then measures, each index in a fresh process (peak RSS from
getrusage):

* index throughput: frames/s read (parse + features) and clips/s overall, at 1/8, 1/4,
  1/2 and all of the clips, one worker; the exponent of index time against the number
  of clips (a least-squares line through log-log points: 1 is linear); and the full
  library with ``--jobs`` workers;
* a re-index of the unchanged library (nothing read);
* query latency: ``Library.transitions(clip)`` (median over 50 clips, in process) and
  a whole ``mocapfit library LIB transitions CLIP`` process; ``plan_sequence`` of a
  5-segment sequence (median of 5), and the stitch of that plan once.
"""

import argparse
import glob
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
    return src, speed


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
            motion, _ = variation(m, i, cache)
            save_motion(motion, path)
    return made


def one_index(files, db, jobs):
    """In this (fresh) process: index ``files`` into ``db``; print a JSON line."""
    import scipy.spatial  # noqa: F401 - imported before the clock starts (a constant 0.5-1.5 s)

    from mocapfit import align, library  # noqa: F401
    from mocapfit.cli.index import _pool_map
    from mocapfit.formats import load_motion

    items = [(str(p), os.path.relpath(p, os.path.dirname(os.path.dirname(p)))) for p in files]
    run_map, close = _pool_map(jobs) if jobs > 1 else (map, lambda: None)
    t = time.perf_counter()
    try:
        rep = library.build_index(db, items, load_motion, map=run_map)
    finally:
        close()
    total = time.perf_counter() - t
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(json.dumps({"clips": len(files), "read": len(rep.read), "frames": rep.frames_read, "seconds": total,
                      "phases": rep.seconds, "transitions": rep.transitions, "peak_rss_mb": own,
                      "worker_peak_rss_mb": kids}))


def run_index(files, db, jobs):
    listing = Path(db).with_suffix(".files")
    listing.write_text("\n".join(map(str, files)))
    r = subprocess.run([sys.executable, __file__, "--one", str(listing), "--db", str(db), "--jobs", str(jobs)],
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout.splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", type=int, default=1000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--db", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        one_index(Path(a.one).read_text().splitlines(), a.db, a.jobs)
        return
    if not CORPUS.is_dir():
        sys.exit(f"needs the corpus at {CORPUS}")
    work = Path(a.workdir or tempfile.mkdtemp(prefix="mocapfit_bench_library_"))
    t = time.perf_counter()
    files = make_library_files(work / "clips", a.clips)
    print(f"library files: {len(files)} in {work / 'clips'} ({time.perf_counter() - t:.1f} s to make or find)")
    rows = []
    for frac in (8, 4, 2, 1):
        n = len(files) // frac
        db = work / f"lib_{n}.sqlite"
        if db.exists():
            db.unlink()
        step = max(1, len(files) // n)
        r = run_index(files[::step][:n], db, 1)
        rows.append(r)
        print(f"index {n:5d} clips, 1 worker: {r['seconds']:.2f} s ({r['phases']['read']:.2f} read, "
              f"{r['phases']['transitions']:.2f} transitions): {r['frames'] / r['phases']['read']:.0f} frames/s read, "
              f"{r['clips'] / r['seconds']:.1f} clips/s, {r['transitions']} transitions, peak RSS "
              f"{r['peak_rss_mb']:.0f} MB")
    ns = np.log([r["clips"] for r in rows])
    exponent = np.polyfit(ns, np.log([r["seconds"] for r in rows]), 1)[0]
    exp_tr = np.polyfit(ns, np.log([r["phases"]["transitions"] for r in rows]), 1)[0]
    print(f"index time ~ clips^{exponent:.2f} (transition search alone ~ clips^{exp_tr:.2f})")
    full = work / f"lib_{len(files)}.sqlite"
    par = work / "lib_parallel.sqlite"
    if par.exists():
        par.unlink()
    r = run_index(files, par, a.jobs)
    print(f"index {len(files)} clips, {a.jobs} workers: {r['seconds']:.2f} s, {r['clips'] / r['seconds']:.1f} clips/s, "
          f"peak RSS of the main process {r['peak_rss_mb']:.0f} MB (the forkserver's workers are not measured)")
    r = run_index(files, full, 1)
    print(f"re-index unchanged: {r['seconds']:.2f} s ({r['read']} read)")

    from mocapfit import library
    from mocapfit.formats import load_motion

    with library.Library(full) as lib:
        ids = [c["id"] for c in lib.clips() if not c["note"]]
        lat = []
        for cid in ids[:: max(1, len(ids) // 50)][:50]:
            t = time.perf_counter()
            lib.transitions(cid, limit=20)
            lat.append(time.perf_counter() - t)
        print(f"Library.transitions(clip): median {1000 * np.median(lat):.1f} ms over {len(lat)} clips")
        name = os.path.basename(lib.clip(ids[0])["path"])
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mocapfit", "library", str(full), "transitions", name],
                   capture_output=True, check=True)
    print(f"mocapfit library LIB transitions CLIP (whole process): {time.perf_counter() - t:.2f} s")
    plans = []
    for _ in range(5):
        t = time.perf_counter()
        plan = library.plan_sequence(full, SEQUENCE)
        plans.append(time.perf_counter() - t)
    print(f"plan_sequence('{SEQUENCE}'): median {1000 * np.median(plans):.0f} ms, {plan.searched_states} states, "
          f"{len(plan.pieces)} pieces, cost {plan.cost:.3f}")
    t = time.perf_counter()
    res, rep = library.stitch_plan(plan, load_motion)
    worst = max(j["acceleration_ratio"] for j in rep["junctions"])
    print(f"stitch_plan: {time.perf_counter() - t:.2f} s, {res.motion.num_frames} frames, worst junction "
          f"acceleration {worst:.2f}x the sources', plants held: {all(j['plants_held'] for j in rep['junctions'])}")
    for p in plan.pieces:
        print(f"  piece {p['label']} {p['start_frame']}..{p['end_frame']}")
    for j in rep["junctions"]:
        print(f"  junction {j['from']} -> {j['to']}: acceleration {j['acceleration_ratio']:.2f}x, max plant error "
              f"{j['max_constraint_error_pct_height']:.4f} % of body height, held {j['plants_held']}")


if __name__ == "__main__":
    main()
