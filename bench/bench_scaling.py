"""Cost per frame and peak memory from a short clip to half a million frames.

Run by hand:  python3 bench/bench_scaling.py [--sizes 2752,10000,100000,500000] [--ops ...]
(default clip: the corpus' cmu_01_01, 2752 frames x 31 joints, else the walk fixture).

Each size is the clip looped (its MOTION lines repeated) to that many frames. Each
operation runs in a fresh subprocess, so its peak resident set (``ru_maxrss``) is its
own; the time is that of the operation alone (after imports and setup):

- ``read``       ``read_bvh`` of the looped file (peak vs the file and the result)
- ``fk``         ``Motion.world_positions()`` of a motion loaded from ``.npy`` files
                 (peak *above the RSS before FK* vs the result array's size)
- ``bvh_write``  ``write_bvh``
- ``usdc_write`` ``write_usd(..., .usdc)`` (lossless) and its file size (a long export
                 runs in a child process: its peak is noted beside; the looped
                 clip's repeated samples make the file smaller than a real one's)
- ``usdc_read``  ``read_usd`` of that file (refused beyond the reader's bounds,
                 ``usd.READ_MAX_FRAMES`` / ``READ_MAX_JOINT_FRAMES``)
- ``fit``        ``fitter.fit`` with a fixed set of constraints (a held left foot over
                 frames 20-60 and a right-hand offset at frame 40, as
                 fixtures/fit_walk_constraints.json), including ``constraints.from_spec``;
                 its result is a new motion, so this includes one copy of the clip
- ``fit_in_place`` the same with ``in_place=True`` (the result takes over the source's
                 arrays, as ``mocapfit fit`` does): the fit's own work

Prints microseconds per frame and peak RSS (MB) per size, then FK's peak over its
result's size and each fit's time at the largest size over its time at the smallest
(issue 16's targets: FK peak within 3x the result; fit at 500k within 3x of 2.75k).
Big sizes take minutes and gigabytes: run them on a quiet machine.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS_CLIP = ROOT.parent / "shared" / "corpus" / "bvh" / "cmu_01_01_jumps_mb_fairmotion.bvh"
FIXTURE_CLIP = ROOT / "fixtures" / "cmu_02_01_walk_mb_bartekk.bvh"
OPS = ("read", "fk", "bvh_write", "usdc_write", "usdc_read", "fit", "fit_in_place")
SPEC = {"constraints": [
    {"joint": "LeftFoot", "frames": [20, 60], "hold": True},
    {"joint": "LeftToeBase", "frames": [20, 60], "hold": True},
    {"joint": "RightHand", "frame": 40, "offset": [1.218, 0.914, 0.0]},
]}


def looped(src, frames, dst):
    """Write ``src`` with its MOTION lines repeated to ``frames`` frames at ``dst``."""
    data = src.read_bytes()
    head, _, rest = data.partition(b"Frame Time:")
    ft_line, _, body = rest.partition(b"\n")
    lines = body.splitlines()
    lines = [ln for ln in lines if ln.strip()]
    head = head[:head.lower().rindex(b"frames:")] + f"Frames: {frames}\n".encode()
    with open(dst, "wb") as fh:
        fh.write(head + b"Frame Time:" + ft_line + b"\n")
        block = b"\n".join(lines) + b"\n"
        full, part = divmod(frames, len(lines))
        for _ in range(full):
            fh.write(block)
        fh.write(b"".join(ln + b"\n" for ln in lines[:part]))


def _rss_mb():
    """Peak resident set of this process so far, MB (Linux: ru_maxrss is in kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _current_rss_mb():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _load_npy(work):
    import numpy as np

    from mocapfit.formats.bvh import read_bvh
    from mocapfit.motion import Motion

    # The skeleton and frame time come from the 1-frame header file (cheap); the arrays from .npy.
    head = read_bvh(work / "head.bvh")
    arrays = {k: np.load(work / f"{k}.npy") for k in ("translations", "rotations", "euler_hint")}
    return Motion(head.skeleton, arrays["translations"], arrays["rotations"], head.frame_time,
                  euler_hint=arrays["euler_hint"])


def child(op, bvh, work):
    """Run one operation; print a JSON line: seconds, peak RSS, sizes."""
    import numpy as np  # noqa: F401 (imports before the RSS baseline)

    out = {"op": op}
    if op == "read":
        from mocapfit.formats.bvh import read_bvh

        before = _rss_mb()
        t = time.perf_counter()
        m = read_bvh(bvh)
        out["seconds"] = time.perf_counter() - t
        out["result_mb"] = (m.translations.nbytes + m.rotations.nbytes + m.euler_hint.nbytes) / 2**20
        out["file_mb"] = bvh.stat().st_size / 2**20
        out["frames"] = m.num_frames
    elif op == "usdc_read":
        from mocapfit.errors import InputError
        from mocapfit.formats.usd import read_usd

        read_usd(ROOT / "fixtures" / "openusd_doxygen_skinnedArm.usda")  # pxr loaded and warm
        before = _rss_mb()
        t = time.perf_counter()
        try:
            m = read_usd(work / "out.usdc")
        except InputError as e:
            out["refused"] = e.message[:100]
            m = None
        out["seconds"] = time.perf_counter() - t
        if m is not None:
            out["frames"] = m.num_frames
    else:
        m = _load_npy(work)
        out["frames"] = m.num_frames
        if op == "fk":
            before = _current_rss_mb()
            t = time.perf_counter()
            p = m.world_positions()
            out["seconds"] = time.perf_counter() - t
            out["result_mb"] = p.nbytes / 2**20
        elif op == "bvh_write":
            from mocapfit.formats.bvh import write_bvh

            before = _current_rss_mb()
            t = time.perf_counter()
            write_bvh(m, work / "out.bvh")
            out["seconds"] = time.perf_counter() - t
        elif op == "usdc_write":
            import pxr.Usd  # noqa: F401

            from mocapfit.formats.usd import write_usd
            before = _current_rss_mb()
            t = time.perf_counter()
            write_usd(m.replace(meters_per_unit=0.0254 / 0.45), work / "out.usdc")
            out["seconds"] = time.perf_counter() - t
            out["file_mb"] = (work / "out.usdc").stat().st_size / 2**20
        elif op in ("fit", "fit_in_place"):
            from mocapfit.fitting import constraints, fitter

            before = _current_rss_mb()
            t = time.perf_counter()
            result = fitter.fit(m, constraints.from_spec(m, SPEC), in_place=op == "fit_in_place")
            out["seconds"] = time.perf_counter() - t
            out["max_error"] = float(result.levels[-1]["max_error"]) if result.levels else None
        else:
            raise SystemExit(f"unknown op {op}")
    out["peak_mb"] = _rss_mb()
    out["before_mb"] = before
    # (a long USD export runs in a child process: its own peak, reported beside)
    out["child_peak_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(json.dumps(out))


def prepare(src, frames, work):
    """The looped BVH, a 1-frame header copy and the motion's arrays as .npy in ``work``."""
    bvh = work / "clip.bvh"
    looped(src, frames, bvh)
    looped(src, 1, work / "head.bvh")
    code = ("import sys, numpy as np; from pathlib import Path; from mocapfit.formats.bvh import read_bvh\n"
            "m = read_bvh(sys.argv[1]); w = Path(sys.argv[2])\n"
            "[np.save(w / f'{k}.npy', getattr(m, k)) for k in ('translations', 'rotations', 'euler_hint')]\n")
    subprocess.run([sys.executable, "-c", code, str(bvh), str(work)], check=True)
    return bvh


def run(op, bvh, work):
    p = subprocess.run([sys.executable, __file__, "--child", op, str(bvh), str(work)],
                       capture_output=True, text=True)
    if p.returncode:
        return {"op": op, "error": (p.stderr.strip().splitlines() or ["?"])[-1][:120]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="2752,10000,100000,500000", help="frame counts, comma-separated")
    ap.add_argument("--ops", default=",".join(OPS), help=f"operations, comma-separated ({', '.join(OPS)})")
    ap.add_argument("--clip", type=Path, default=CORPUS_CLIP if CORPUS_CLIP.exists() else FIXTURE_CLIP)
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        op, bvh, work = args.child
        return child(op, Path(bvh), Path(work))
    sizes = [int(s) for s in args.sizes.split(",") if s]
    ops = [o for o in args.ops.split(",") if o]
    print(f"clip {args.clip.name}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'frames':>8} {'op':<11} {'us/frame':>9} {'seconds':>8} {'peak MB':>8} {'+MB':>8}  notes")
    results = {}
    for n in sizes:
        with tempfile.TemporaryDirectory(prefix="bench_scaling_") as d:
            work = Path(d)
            bvh = prepare(args.clip, n, work)
            for op in ops:
                if op == "usdc_read" and "usdc_write" not in ops:
                    run("usdc_write", bvh, work)
                r = run(op, bvh, work)
                results[(n, op)] = r
                if "error" in r:
                    print(f"{n:>8} {op:<11} {'-':>9} {'-':>8} {'-':>8} {'-':>8}  error: {r['error']}")
                    continue
                notes = []
                if "refused" in r:
                    notes.append(f"refused: {r['refused']}")
                if "result_mb" in r:
                    notes.append(f"result {r['result_mb']:.0f} MB")
                if "file_mb" in r:
                    notes.append(f"file {r['file_mb']:.1f} MB")
                if r.get("child_peak_mb", 0) > 1:
                    notes.append(f"child process peak {r['child_peak_mb']:.0f} MB")
                if r.get("max_error") is not None:
                    notes.append(f"max error {r['max_error']:.3g}")
                us = 1e6 * r["seconds"] / n
                print(f"{n:>8} {op:<11} {us:9.1f} {r['seconds']:8.2f} {r['peak_mb']:8.0f} "
                      f"{r['peak_mb'] - r['before_mb']:8.0f}  {'; '.join(notes)}", flush=True)
    for n in sizes:
        fk = results.get((n, "fk"))
        if fk and "result_mb" in fk:
            print(f"FK at {n} frames: peak {fk['peak_mb'] - fk['before_mb']:.0f} MB above the motion for a "
                  f"{fk['result_mb']:.0f} MB result: {(fk['peak_mb'] - fk['before_mb']) / fk['result_mb']:.2f}x "
                  "(target <= 3)")
    for op in ("fit", "fit_in_place"):
        fits = [(n, results[(n, op)]) for n in sizes if "seconds" in results.get((n, op), {})]
        if len(fits) > 1:
            (n0, a), (n1, b) = fits[0], fits[-1]
            print(f"{op} at {n1} frames / at {n0}: {b['seconds']:.2f} s / {a['seconds']:.2f} s = "
                  f"{b['seconds'] / a['seconds']:.2f}x (target <= 3)")


if __name__ == "__main__":
    main()
