"""Picture costs: CPU per GIF frame and seconds per filmstrip, in one run.

Run by hand:  python3 bench/bench_render.py [FILE] [--gif-frames N] [--rounds R] [--profile]
(default: the longest corpus clip, cmu_01_01, 2752 frames x 31 joints at 120 fps; else
the walk fixture).

- GIF: ``render.animation`` of the clip's first frames at 25 fps, 640x480 (the defaults of
  ``mocapfit render x.gif``), N output frames (default 100). Prints CPU ms per output
  frame (``time.process_time``: every thread of the process, Mesa's llvmpipe rasteriser
  included) and wall ms per frame, and the same for the floor measured in the same run:
  one ``Stage`` whose frames are only rendered (``show`` + ``snapshot``), no GIF encoding.
- Filmstrip: ``render.thumbnail`` of the whole clip, 8 panels, 1280x480 (``mocapfit render
  x.png``), CPU and wall seconds, the BVH already read.
Best of R rounds (default 3). ``--profile`` prints the top of a cProfile of one GIF.
docs/render.md's figures come from this script (with the machine's load stated).
"""

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS_CLIP = ROOT.parent / "shared" / "corpus" / "bvh" / "cmu_01_01_jumps_mb_fairmotion.bvh"
FIXTURE_CLIP = ROOT / "fixtures" / "cmu_02_01_walk_mb_bartekk.bvh"


def timed(fn):
    c, w = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c, time.perf_counter() - w


def best(fn, rounds):
    runs = [timed(fn) for _ in range(rounds)]
    return min(r[0] for r in runs), min(r[1] for r in runs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clip", nargs="?", type=Path, default=CORPUS_CLIP if CORPUS_CLIP.exists() else FIXTURE_CLIP)
    ap.add_argument("--gif-frames", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    from mocapfit.formats import load_motion
    from mocapfit.render import animation, thumbnail
    from mocapfit.render.scene import Stage

    from mocapfit.errors import MocapfitError

    try:
        motion = load_motion(args.clip)
    except MocapfitError as e:
        sys.exit(f"bench_render: {e}")
    fps = motion.fps or 30.0
    span = min(motion.num_frames, int(round(args.gif_frames * fps / 25.0)))
    clip = motion[:span]
    print(f"clip: {args.clip.name} ({motion.num_frames} frames x {motion.num_joints} joints, {fps:g} fps); "
          f"load {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory() as d:
        gif, png = Path(d) / "a.gif", Path(d) / "s.png"
        summary = animation(clip, gif, fps=25)  # (warm: the first OpenGL context costs more)
        n = summary["frames"]

        def renders_only():
            stage = Stage([clip], (640, 480), centre_on="root", future_trails=False, margin=1.2, multi_samples=1,
                          trail_frames=int(round(0.5 * fps)))
            try:
                for k in range(n):
                    stage.show(min(int(round(k * fps / 25.0)), span - 1))
                    stage.snapshot()
            finally:
                stage.close()

        g_cpu, g_wall = best(lambda: animation(clip, gif, fps=25), args.rounds)
        r_cpu, r_wall = best(renders_only, args.rounds)
        s_cpu, s_wall = best(lambda: thumbnail(motion, png), args.rounds)
        print(f"GIF 640x480, {n} frames:         {1000 * g_cpu / n:6.1f} ms CPU/frame  "
              f"{1000 * g_wall / n:6.1f} ms wall/frame  (target <= 30 ms CPU)")
        print(f"  floor, renders only (no GIF):  {1000 * r_cpu / n:6.1f} ms CPU/frame  "
              f"{1000 * r_wall / n:6.1f} ms wall/frame  ratio {g_cpu / r_cpu:.2f}")
        print(f"filmstrip 1280x480, 8 panels of all {motion.num_frames} frames: {s_cpu:.2f} s CPU  {s_wall:.2f} s wall")
        if args.profile:
            pr = cProfile.Profile()
            pr.enable()
            animation(clip, gif, fps=25)
            pr.disable()
            pstats.Stats(pr).sort_stats("cumtime").print_stats(25)


if __name__ == "__main__":
    sys.exit(main())
