"""Benchmark: the hierarchical fit against one global least-squares (spacetime-style) solve.

The paper's largest case (docs/algorithm.md §7, Table 1, run→walk): a 187-frame clip at
30 fps with 764 position constraints, fitted over 5 levels (32 16 8 4 2 frames per
knot). Here: the long CMU jumps clip resampled to 30 fps (every 4th frame), both feet's
ankles and toes constrained at every frame (planted strictly where the capture stands,
then everything from frame 60 on shifted smoothly by 2.2 units, as when a second clip
is aligned to a first) plus the right hand at 16 frames: 4 × 187 + 16 = 764.

Baseline, in the same run: ``scipy.optimize.least_squares`` over all control points of
the finest level's B-spline (2 frames per knot: 96 × 32 × 3 = 9216 unknowns for the
whole body), residuals = constraint errors plus a small regulariser keeping the
displacement near zero, with the exact Jacobian sparsity so that finite differences are
grouped (scipy's 'trf' + 'lsmr'). Prints per-level seconds, both totals, both max
errors and the speed ratio.

Run: ``python3 bench/bench_fit.py`` (about a minute on one core).
"""

import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from mocapfit.body import analysis, topology
from mocapfit.fitting import bspline
from mocapfit.fitting import constraints as C
from mocapfit.fitting.fitter import fit
from mocapfit.fitting.metrics import peak_acceleration
from mocapfit.formats import load_motion

ROOT = Path(__file__).resolve().parents[1]
JUMPS = ROOT.parent / "shared" / "corpus" / "bvh" / "cmu_01_01_jumps_mb_fairmotion.bvh"
WALK = ROOT / "fixtures" / "cmu_02_01_walk_mb_bartekk.bvh"
FRAMES = 187
FINEST = 2.0
COARSEST = 32.0


def make_clip():
    path = JUMPS if JUMPS.exists() else WALK
    m = load_motion(path)
    step = max(1, round(m.fps / 30.0))
    sub = m[4:4 + FRAMES * step:step] if m.num_frames >= 4 + FRAMES * step else m[1::1][:FRAMES]
    sub = sub.replace(frame_time=Fraction(m.frame_time) * step, euler_hint=None)
    return path, sub


def make_constraints(m):
    s = m.skeleton
    P = m.world_positions(True)
    F = m.num_frames
    t = np.arange(F)
    ramp = np.clip((t - 60) / 60.0, 0, 1)
    ramp = ramp * ramp * (3 - 2 * ramp)
    shift = ramp[:, None] * np.array([2.0, 0.0, 0.8])
    cons = []
    dt = float(m.frame_time)
    for ankle, toe in (("LeftFoot", "LeftToeBase"), ("RightFoot", "RightToeBase")):
        pa, pt = s.index(ankle), s.index(toe)
        speed = np.linalg.norm(np.diff(P[:, [pa, pt]], axis=0), axis=-1).max(axis=1) / dt
        planted = np.r_[speed < 8.0, False]
        # Each run of planted frames holds the whole foot (ankle and toe) where the
        # run starts, so the two targets stay a foot's length apart.
        for p in (pa, pt):
            target = P[:, p].copy()
            start = 0
            for f in range(F):
                if planted[f] and (f == 0 or not planted[f - 1]):
                    start = f
                if planted[f]:
                    target[f] = P[start, p]
            target += shift
            cons += [C.Constraint(p, f, target[f]) for f in range(F)]
    rh = s.index("RightHand")
    for f in range(100, 116):
        cons.append(C.Constraint(rh, f, P[f, rh] + shift[f] + [0.0, 1.0, 0.5]))
    return cons


def errors(motion, cons):
    P = motion.world_positions(True)
    return np.array([np.linalg.norm(P[c.frame, c.point] - c.position) for c in cons])


def baseline(m, cons, reg=1e-3, max_nfev=60):
    """One global least squares over the finest level's control points."""
    F, J = m.num_frames, m.num_joints
    n = bspline.num_control(FINEST, F)
    frames = np.array([c.frame for c in cons])
    points = np.array([c.point for c in cons])
    targets = np.array([c.position for c in cons])
    A = bspline.basis_matrix(np.arange(F), FINEST, F)  # (F, n)

    def motion_of(x):
        d = (A @ x.reshape(n, -1)).reshape(F, J + 1, 3)
        return m.oplus(d)

    def resid(x):
        P = motion_of(x).world_positions(True)
        r = (P[frames, points] - targets).reshape(-1)
        return np.concatenate([r, np.sqrt(reg) * x])

    # Sparsity: constraint k depends on control rows cell(t)..cell(t)+3 of the root
    # translation and the rotations of its chain; the regulariser is diagonal.
    first, _ = bspline.locate(frames, FINEST, F)
    rows, cols = [], []
    nchan = (J + 1) * 3
    for k, (f0, p) in enumerate(zip(first, points)):
        slots = [0] + [1 + j for j in topology.rotation_chain(m.skeleton, int(p))]
        ch = np.array([3 * s_ + a for s_ in slots for a in range(3)])
        for r in range(f0, f0 + 4):
            for axis in range(3):
                rows.extend([3 * k + axis] * len(ch))
                cols.extend(r * nchan + ch)
    nres = 3 * len(cons)
    npar = n * nchan
    S = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(nres, npar)).tocsr()
    S = sp.vstack([S, sp.identity(npar, format="csr")]).tocsr()
    S.data[:] = 1.0
    t0 = time.perf_counter()
    sol = least_squares(resid, np.zeros(npar), jac_sparsity=S, method="trf", tr_solver="lsmr",
                        max_nfev=max_nfev, x_scale=1.0)
    secs = time.perf_counter() - t0
    return motion_of(sol.x), secs, sol, npar


def main():
    path, m = make_clip()
    cons = make_constraints(m)
    H = analysis.body_height(m)
    print(f"clip: {path.name} resampled to {m.nominal_fps:g} fps, {m.num_frames} frames, "
          f"{m.num_joints} joints, body height {H:.3f}; {len(cons)} position constraints")
    e0 = errors(m, cons)
    print(f"initial max error {e0.max():.4f} ({100 * e0.max() / H:.2f} % of height)")
    fit(m, cons[:10], max_levels=1)  # warm-up (imports, caches)
    t0 = time.perf_counter()
    r = fit(m, cons, max_levels=5, coarsest_frames_per_knot=COARSEST)
    ours = time.perf_counter() - t0
    print("hierarchical fit (BA levels + per-frame IK):")
    for lv in r.levels:
        extra = f", exact pass on {lv['exact_pass_frames']} frames (spline alone {lv['spline_max_error']:.4f})" \
            if "exact_pass_frames" in lv else ""
        print(f"  level {lv['level']}: {lv['frames_per_knot']:4g} frames/knot {lv['samples']:4d} samples "
              f"{lv['seconds']:.3f} s  max error {lv['max_error']:.5f} ({lv['max_error_pct_height']:.3f} %)"
              f"  mean {lv['mean_error']:.5f}{extra}")
    e_ours = errors(r.motion, cons)
    print(f"  total {ours:.3f} s, max error {e_ours.max():.5f}, tolerance {r.tolerance:.5f}")
    # The last per-frame pass refuses frames that would raise the joint accelerations
    # above 1.2x the clip's largest (default). Judged within 0.1 s of each frame instead
    # (stricter: no motion sharper than nearby), it keeps fewer.
    t0 = time.perf_counter()
    r_clip = fit(m, cons, max_levels=5, coarsest_frames_per_knot=COARSEST, pop_window_seconds=0.1)
    ours_clip = time.perf_counter() - t0
    e_clip = errors(r_clip.motion, cons)
    print(f"  same, pops judged within 0.1 s of each frame: {ours_clip:.3f} s, max error {e_clip.max():.5f}, "
          f"exact pass on {r_clip.levels[-1].get('exact_pass_frames', 0)} frames")
    print("baseline: one global scipy least_squares over the finest level's control points ...", flush=True)
    mb, secs, sol, npar = baseline(m, cons)
    e_base = errors(mb, cons)
    print(f"  {npar} unknowns, {sol.nfev} evaluations, status {sol.status}: {secs:.3f} s, "
          f"max error {e_base.max():.5f}, mean {e_base.mean():.5f}")
    src_peak = peak_acceleration(m.world_positions(), m.frame_time)
    def peak(mo):
        return peak_acceleration(mo.world_positions(), m.frame_time) / src_peak

    print(f"  peak joint acceleration / source's: ours {peak(r.motion):.3f}, ours (0.1 s pop criterion) "
          f"{peak(r_clip.motion):.3f}, baseline {peak(mb):.3f}")
    print(f"RESULT ours {ours:.3f} s max error {e_ours.max():.5f} | baseline {secs:.3f} s max error "
          f"{e_base.max():.5f} | speed ratio {secs / ours:.1f}x | error ratio (ours/baseline) "
          f"{e_ours.max() / max(e_base.max(), 1e-300):.3g}")
    print(f"RESULT 0.1 s pop criterion: ours {ours_clip:.3f} s max error {e_clip.max():.5f} | speed ratio "
          f"{secs / ours_clip:.1f}x | error ratio {e_clip.max() / max(e_base.max(), 1e-300):.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
