"""The stitch's quality matrix: every pair it builds, stitched by every method, judged
from the output motion and the sources.

Run by hand:  python3 bench/stitch_matrix.py [--kinds pair,rate30,layout,identity,overlap]
                  [--layouts all|a,b] [--layout-pairs 5] [--max-pairs N]
                  [--methods warp,crossfade,...] [--markdown] [--json OUT]

Clips: the BVH files of ``../shared/corpus/bvh`` (else ``fixtures/``) that are
locomotion (a body whose pelvis travels at least one body height) and longer than 1 s;
the CMU jump clip (cmu_01_01) is one of them in the corpus. Pairs, by kind:

* ``pair``: every ordered pair on one joint tree (B given A's joint names where only
  names differ, as CMU exports name the fingers) whose body heights agree within 20 %
  (a clip and its copy in metres are not stitched together), at the clips' own
  rate (120 fps for CMU): A's last 4 s into B's first 4 s, B retargeted onto A's
  skeleton first where the bones differ (another subject; as the stitch itself would).
* ``rate30``: the same pairs resampled to 30 fps.
* ``layout``: the first ``--layout-pairs`` pairs re-laid as other libraries ship them (tests/relayout.py, applied
  to both clips): a static root bone with the body 20 m away, a root bone carrying the
  root motion, Z-up in metres, 6 channels, Blender Rigify names, a non-zero root offset,
  a T-pose first frame, children in reverse order.
* ``identity``: each clip joined to itself at its middle frame (``--at k:k``): the
  output should be the clip.
* ``overlap``: each clip longer than 3 s cut in two overlapping halves, A = clip[:k],
  B = clip[k - 0.5 s:], k the middle frame, the transition searched as usual.

Each pair is stitched with every method on the same cut (the transition search does
not depend on the method) and judged without the stitch's own metrics: the report
gives only the cut (segments, windows, alignments) and the plant targets. The sources
are the prepared clips (``stitch.prepare``: resampled, calibration frames dropped),
carried onto their bodies (``body.carriage``), retargeted as the stitch does when the
report says so, and moved by the result's alignments (``Transition.alignment``, exact: the
report's degrees would round the angle). Per output frame the source is
the segment's clip, and in a blend window A's and B's frames (the dominant one, B's
weight >= 1/2, for plants). Measures, all over the pelvis's subtree:

* changed frames: output frames farther than 1e-6 body heights from their source(s);
  the stretch judged is the union of every method's changed frames on that pair, so
  the methods are measured on the same frames;
* ``peak``: the largest joint acceleration at the judged frames and one frame either
  side, over the largest of the sources' own (a pop above 1.5);
* ``err``: the largest distance of a plant target (the report's constraints, position
  only) from its point in the output, mm (units guessed from body height as the CLI
  does; the warp holds them within 1 mm, the blends do not aim at them);
* ``drift``: for every foot point planted in the sources on both sides of a junction
  (one run of the dominant source's plant mask through the A -> B switch): its path
  length in the output over the plant minus its path length in the sources (the switch
  step, a jump between two captured spots, left out), % of body height; the row shows
  the largest (``-``: no such plant);
* ``slide``: mean speed of planted foot points (the sources' plants) over the judged
  frames, % of body height per second, and ``src`` the sources' own over the same
  frames (the summary's "slide added" is the median over pairs of slide minus src: what
  the method added to the captures' own creep);
* ``ident``: identity joins only, the largest distance of any output frame from the
  clip's, body heights;
* ``outside``: the largest distance from the sources outside the report's
  ``changed_frames`` (0 when the report tells the truth).

Checks: peak <= 1.5, drift <= 0.2 % of body height, identity joins within 1e-6 body
heights, nothing changed outside ``changed_frames``, and for the warp err <= 1 mm (its
own contract). The summary table has one line per method.
"""

import argparse
import json
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from mocapfit.body import body_of, calibration_frames, carriage  # noqa: E402
from mocapfit.body.analysis import body_height, guess_meters_per_unit, up_axis_index  # noqa: E402
from mocapfit.body.topology import point_names  # noqa: E402
from mocapfit.errors import MocapfitError  # noqa: E402
from mocapfit.fitting.blend import smootherstep  # noqa: E402
from mocapfit.fitting.metrics import joint_accelerations  # noqa: E402
from mocapfit.formats import load_motion  # noqa: E402
from mocapfit.ground.align import GroundTransform  # noqa: E402
from mocapfit.ground.contacts import contact_mask, foot_points, runs  # noqa: E402
from mocapfit.resample import source_frame_time  # noqa: E402
from mocapfit.retarget.retargeter import retarget  # noqa: E402
from mocapfit.stitch.stitcher import METHODS, prepare, stitch  # noqa: E402

CORPUS = ROOT.parent / "shared" / "corpus" / "bvh"
KINDS = ("pair", "rate30", "layout", "identity", "overlap")
# Checks (issue 21's limits).
POP = 1.5
DRIFT_PCT = 0.2
ERR_MM = 1.0
IDENTITY = 1e-6
# A frame farther than this (body heights) from its source changed.
CHANGED = 1e-6
OVERLAP_SECONDS = 0.5
# Pairs join A's last and B's first this many seconds.
PAIR_SECONDS = 4.0
LONG_SECONDS = 3.0


def layouts(mpu):
    """name -> (function(motion) -> motion, the units each layout's files are in)."""
    sys.path.insert(0, str(ROOT / "tests"))  # the re-layouts are the tests' (a clone has them)
    import relayout as R

    return {
        "static_root_20m": (lambda m: R.static_root(m, away=20.0 / mpu), mpu),
        "z_up_metres": (lambda m: R.z_up_metres(m, mpu), 1.0),
        "six_channels": (R.six_channels, mpu),
        "rigify_names": (lambda m: R.renamed(m, "blender_rigify") if m.num_joints == 31 else m, mpu),
        "root_motion_bone": (lambda m: R.root_motion_bone(m, up=up_axis_index(m)), mpu),
        "root_offset": (R.root_offset, mpu),
        "tpose_first": (R.tpose_first, mpu),
        "reordered": (R.reordered, mpu),
    }


def locomotion_clips(folder):
    """[(path, motion, body height)] of the clips in ``folder`` that travel."""
    out = []
    for path in sorted(folder.glob("*.bvh")):
        try:
            m = load_motion(path)
        except MocapfitError:
            continue
        b = body_of(m.skeleton)
        if b.pelvis is None or not b.foot_points() or m.duration < 1.0:
            continue
        pos = m.world_positions(include_end_sites=True)
        up = up_axis_index(m, pos)
        h = body_height(m, pos, up)
        p = pos[:, b.pelvis]
        travel = np.delete(p[-1] - p[calibration_frames(m, pos)], up)
        if np.linalg.norm(travel) < h:
            continue
        out.append((path, m, h))
    return out


# -- the cases --------------------------------------------------------------------------

def cases(clips, kinds, layout_names, max_pairs, layout_pairs):
    """Yield per case (kind, label, clips, stitch keyword arguments, units, same): same
    is None, or the clip frame of B's frame 0 when A and B are frames of one clip (a
    transition at A's frame a and B's frame b = a - same is then an identity join).
    max_pairs: only the first pairs (and clips); layout_pairs: re-lay only the first."""
    pairs = [(pa, ma, ha, pb, mb, hb) for pa, ma, ha in clips for pb, mb, hb in clips
             if pa != pb and named_as(mb, ma) is not None and abs(ha / hb - 1) <= 0.2]
    if max_pairs is not None:
        pairs = pairs[:max_pairs]
    for n, (pa, ma, ha, pb, mb, hb) in enumerate(pairs):
        mpu = guess_meters_per_unit(ha)[0]
        label = f"{pa.stem} -> {pb.stem}"
        ma, mb = pair_clips(ma, mb)
        if "pair" in kinds:
            yield "pair", label, [ma, mb], {}, mpu, None
        if "rate30" in kinds:
            yield "rate30", label, [ma, mb], {"fps": 30}, mpu, None
        if "layout" in kinds and n < layout_pairs:
            lays = layouts(mpu)
            for name in layout_names or lays:
                fn, units = lays[name]
                yield f"layout:{name}", label, [fn(ma), fn(mb)], {}, units, None
    for path, m, h in clips[:max_pairs]:
        mpu = guess_meters_per_unit(h)[0]
        k = m.num_frames // 2
        if "identity" in kinds:
            yield "identity", f"{path.stem} @ {k}:{k}", [m, m], {"at": [(k, k)]}, mpu, 0
        d = int(round(OVERLAP_SECONDS / float(m.frame_time)))
        if "overlap" in kinds and m.duration >= LONG_SECONDS:
            yield "overlap", f"{path.stem}[:{k}] -> [{k - d}:]", [m[:k], m[k - d:]], {}, mpu, k - d


def pair_clips(a, b):
    """A's last ``PAIR_SECONDS`` and B's first (after its calibration frames; the
    transition search looks 1.5 s from the ends), B on A's joint names and, where its
    bones differ from A's, retargeted onto A's skeleton (what the stitch does itself, done
    once here for every method and rate)."""
    b = named_as(b, a)
    a = a[max(calibration_frames(a), a.num_frames - int(round(PAIR_SECONDS / float(a.frame_time)))):]
    b = b[calibration_frames(b):]
    b = b[:int(round(PAIR_SECONDS / float(b.frame_time))) + 1]
    if not np.array_equal(a.skeleton.offsets, b.skeleton.offsets):
        b = retarget(b, a).motion.replace(frame_time=b.frame_time, meters_per_unit=b.meters_per_unit,
                                          up_axis=b.up_axis)
    return a, b


def named_as(m, ref):
    """``m`` on ``ref``'s joint names when the two trees are the same but for names (CMU
    exports name the finger joints differently), else None (another skeleton)."""
    a, b = m.skeleton, ref.skeleton
    if a.same_hierarchy(b):
        return m
    if a.num_joints != b.num_joints or not np.array_equal(a.parents, b.parents) or \
            not np.array_equal(a.end_site_parents, b.end_site_parents):
        return None
    return m.replace(skeleton=a.replace(names=b.names))


# -- the sources on the output timeline ------------------------------------------------

def prepared_bodies(clips, res, ft):
    """The sources as the stitch used them: bodies, prepared at ``ft`` (Fraction, s),
    retargeted onto clip 0's where the report says so. Returns [(motion, first)]."""
    out = []
    for k, c in enumerate(clips):
        m, first = prepare(carriage(c)[0], 0, ft)
        m = m.replace(frame_time=ft)
        if res.clips[k].retargeted:
            m = retarget(m, out[0][0]).motion.replace(frame_time=ft, meters_per_unit=c.meters_per_unit,
                                                      up_axis=c.up_axis)
        out.append((m, first))
    return out


def transforms(res, up):
    """Each clip's ground transform onto the output (the transitions' alignments)."""
    t = [GroundTransform(0.0, np.zeros(3), up)]
    t += [tr.alignment.transform() for tr in res.transitions]
    return t


class Timeline:
    """The sources on the output timeline of a stitch report ``res``: per output frame
    the aligned source points ``a``, ``b`` (F, P, 3) (the segment's clip in both, A's and
    B's frames in a window), the dominant source's points ``dom`` and plant mask
    ``mask`` (F, K) of the foot points ``feet``, each junction's switch frame (B's first
    dominant frame) and ``switch_steps`` (K,) per junction, the length of B's own step
    into that frame (the dominant source jumps from A's spot to B's there: its own motion
    over that step is B's). sources: ``prepared_bodies``; up: axis."""

    def __init__(self, res, sources, up):
        F = res.motion.num_frames
        self.feet = foot_points(sources[0][0].skeleton)
        pos = [T.apply_points(m.world_positions(include_end_sites=True))
               for T, (m, _) in zip(transforms(res, up), sources)]
        # The project's detector with its own defaults (its height, its floor), per source.
        masks = [contact_mask(m, self.feet, up)[0] for m, _ in sources]
        P = pos[0].shape[1]
        self.a, self.b, self.dom = (np.full((F, P, 3), np.nan) for _ in range(3))
        self.mask = np.zeros((F, len(self.feet)), bool)
        self.switch, self.switch_steps = [], []
        for s in res.segments:
            k = s.clip
            src = np.arange(s.src_start, s.src_end) - sources[k][1]
            o = slice(s.out_start, s.out_end)
            self.a[o] = self.b[o] = self.dom[o] = pos[k][src]
            self.mask[o] = masks[k][src]
        for t in res.transitions:
            ka, kb = t.from_clip, t.to_clip
            n = t.out_end - t.out_start
            o = slice(t.out_start, t.out_end)
            ia = np.arange(n) + t.a_frame - sources[ka][1]
            ib = np.arange(n) + t.b_frame - sources[kb][1]
            self.a[o], self.b[o] = pos[ka][ia], pos[kb][ib]
            bdom = smootherstep((np.arange(n) + 1.0) / (n + 1.0)) >= 0.5
            self.dom[o] = np.where(bdom[:, None, None], self.b[o], self.a[o])
            self.mask[o] = np.where(bdom[:, None], masks[kb][ib], masks[ka][ia])
            p = int(np.argmax(bdom)) if bdom.any() else n
            self.switch.append(t.out_start + p)
            jb = t.b_frame - sources[kb][1] + p
            step = pos[kb][jb, self.feet] - pos[kb][max(jb - 1, 0), self.feet]
            self.switch_steps.append(np.linalg.norm(step, axis=-1))

    def deviation(self, out):
        """(F,) per output frame the largest distance of a point of ``out (F, P, 3)`` from
        the nearer of its sources (file units)."""
        da = np.linalg.norm(out - self.a, axis=-1).max(axis=1)
        db = np.linalg.norm(out - self.b, axis=-1).max(axis=1)
        return np.minimum(da, db)


def _steps(x, switch=(), lengths=()):
    """(F-1, K) step lengths of ``x (F, K, 3)`` (file units); the steps ``t -> t+1`` for
    t+1 in ``switch`` are replaced by ``lengths`` (K,) each."""
    s = np.linalg.norm(np.diff(x, axis=0), axis=-1)
    for f, length in zip(switch, lengths):
        if 0 < f < len(x):
            s[f - 1] = length
    return s


def judge(tl, out, frames, joints, source_peak, height, ft):
    """(peak, slide, source slide, drift or None, junction plants) of one output's body
    points ``out (F, P, 3)`` over the judged ``frames`` (ints); joints: the body's
    joint count (points before the End Sites); source_peak: file units/s²; height: file
    units; ft: seconds per frame. See the module text."""
    F = len(out)
    dt = float(ft)
    sel = np.zeros(F, bool)
    sel[frames] = True
    near = sel.copy()
    near[1:] |= sel[:-1]
    near[:-1] |= sel[1:]
    acc = joint_accelerations(out[:, :joints], ft)  # row r is frame r + 1
    rows = np.flatnonzero(near[1:-1])
    peak = float(acc[rows].max()) / source_peak if len(rows) else 0.0
    o_steps = _steps(out[:, tl.feet])
    s_steps = _steps(tl.dom[:, tl.feet], tl.switch, tl.switch_steps)
    both = tl.mask[1:] & tl.mask[:-1] & (sel[1:] | sel[:-1])[:, None]
    slide = 100.0 * float(o_steps[both].mean()) / dt / height if both.any() else 0.0
    src_slide = 100.0 * float(s_steps[both].mean()) / dt / height if both.any() else 0.0
    drifts = []
    for k in range(len(tl.feet)):
        for s, e in zip(*runs(tl.mask[:, k])):
            if any(s < sw < e for sw in tl.switch):
                moved = o_steps[s:e - 1, k].sum() - s_steps[s:e - 1, k].sum()
                drifts.append(100.0 * float(moved) / height)
    return peak, slide, src_slide, (max(drifts) if drifts else None), len(drifts)


def constraint_error_mm(res, mpu):
    """The largest distance (mm) of the report's plant targets from their points in the
    output (positions only)."""
    if not res.constraints:
        return 0.0
    pos = res.motion.world_positions(include_end_sites=True)
    col = {n: p for p, n in enumerate(point_names(res.motion.skeleton))}
    f = np.array([c["frame"] for c in res.constraints])
    p = np.array([col[c["joint"]] for c in res.constraints])
    tgt = np.array([c["target"] for c in res.constraints], dtype=float)
    return 1000.0 * mpu * float(np.linalg.norm(pos[f, p] - tgt, axis=-1).max())


def failures(row):
    """The checks a row fails: a list of names. The plant targets are the warp's own
    contract (the blends do not aim at them: their error is shown, not judged);
    ``report``: the output differs from the sources outside the report's changed_frames."""
    out = []
    if row["peak"] > POP:
        out.append("pop")
    if row["drift_pct"] is not None and row["drift_pct"] > DRIFT_PCT:
        out.append("drift")
    if row["method"] == "warp" and row["err_mm"] > ERR_MM:
        out.append("err")
    if row["ident"] is not None and row["ident"] > IDENTITY:
        out.append("identity")
    if row["outside"] > CHANGED:
        out.append("report")
    return out


def run_case(kind, label, clips, kw, units, same, methods):
    """Stitch ``clips`` by every method of ``methods`` on one cut and judge each output
    from the sources; returns one row per method."""
    results, seconds = {}, {}
    for method in methods:
        t0 = time.perf_counter()
        results[method] = stitch(clips, method=method, meters_per_unit=units, trim_start=0, compare=False, **kw)
        seconds[method] = time.perf_counter() - t0
    ref = results[methods[0]]
    ft = source_frame_time(ref.motion) if kw.get("fps") is None else 1 / Fraction(kw["fps"])
    sources = prepared_bodies(clips, ref, ft)
    body = sources[0][0]
    up = up_axis_index(body)
    height = body_height(body, None, up)
    tl = Timeline(ref, sources, up)
    source_peak = max(float(joint_accelerations(m.world_positions(), ft).max()) for m, _ in sources)
    outs = {m: carriage(r.motion, up)[0].world_positions(include_end_sites=True) for m, r in results.items()}
    devs = {m: tl.deviation(o) for m, o in outs.items()}
    union = np.flatnonzero(np.any([d > CHANGED * height for d in devs.values()], axis=0))
    t = ref.transitions[0]
    identity = same is not None and t.a_frame == t.b_frame + same
    rows = []
    for method, res in results.items():
        peak, slide, src_slide, drift, plants = judge(tl, outs[method], union, body.num_joints, source_peak,
                                                      height, ft)
        dev = devs[method]
        lo, hi = res.changed_frames
        outside = np.ones(len(dev), bool)
        outside[lo:hi] = False
        row = {
            "kind": kind, "pair": label, "method": method, "fps": res.motion.nominal_fps,
            "a_frame": t.a_frame, "b_frame": t.b_frame, "changed": int(np.count_nonzero(dev > CHANGED * height)),
            "judged": int(len(union)), "peak": peak, "err_mm": constraint_error_mm(res, units),
            "drift_pct": drift, "plants": plants, "slide": slide, "src_slide": src_slide,
            "ident": float(dev.max() / height) if identity else None,
            "outside": float(dev[outside].max() / height) if outside.any() else 0.0,
            "seconds": seconds[method],
        }
        row["fails"] = failures(row)
        rows.append(row)
    return rows


# -- printing ----------------------------------------------------------------------------

def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


HEADER = (f"{'kind':<22} {'pair':<58} {'method':<11} {'a:b':>9} {'chg':>4} {'peak':>6} {'err mm':>8} "
          f"{'drift%':>7} {'slide':>6} {'src':>6} {'ident':>8} {'fails':<14} {'s':>5}")


def print_row(r):
    print(f"{r['kind']:<22} {r['pair']:<58} {r['method']:<11} {r['a_frame']:>4}:{r['b_frame']:<4} "
          f"{r['changed']:>4} {r['peak']:>6.2f} {r['err_mm']:>8.2f} {_f(r['drift_pct'], '7.2f'):>7} "
          f"{r['slide']:>6.2f} {r['src_slide']:>6.2f} {_f(r['ident'], '8.1e'):>8} "
          f"{','.join(r['fails']) or 'ok':<14} {r['seconds']:>5.2f}", flush=True)


def summary(rows, methods):
    """Per method: {pairs, pop, median/max slide, the sources' median slide, the median
    of each pair's slide minus its sources' (what the method added), median drift, drift fails, err fails,
    identity fails, any fail, median seconds}."""
    out = []
    for m in methods:
        rs = [r for r in rows if r["method"] == m]
        if not rs:
            continue
        drifts = [r["drift_pct"] for r in rs if r["drift_pct"] is not None]
        slides = [r["slide"] for r in rs]
        out.append({
            "method": m, "pairs": len(rs),
            "pop": sum("pop" in r["fails"] for r in rs),
            "median_slide": float(np.median(slides)), "max_slide": float(np.max(slides)),
            "median_src_slide": float(np.median([r["src_slide"] for r in rs])),
            "median_added_slide": float(np.median([r["slide"] - r["src_slide"] for r in rs])),
            "median_drift": float(np.median(drifts)) if drifts else None, "drift_pairs": len(drifts),
            "drift": sum("drift" in r["fails"] for r in rs),
            "err": sum("err" in r["fails"] for r in rs) if m == "warp" else None,
            "identity": sum("identity" in r["fails"] for r in rs),
            "identity_pairs": sum(r["ident"] is not None for r in rs),
            "report": sum("report" in r["fails"] for r in rs),
            "any": sum(bool(r["fails"]) for r in rs),
            "median_seconds": float(np.median([r["seconds"] for r in rs])),
        })
    return out


def print_summary(table, markdown):
    cols = [("method", "method", "{}"), ("pairs", "pairs", "{}"), ("pop", "peak > 1.5x", "{}"),
            ("median_slide", "median slide %h/s", "{:.2f}"), ("max_slide", "max slide %h/s", "{:.2f}"),
            ("median_src_slide", "sources' median slide %h/s", "{:.2f}"),
            ("median_added_slide", "median slide added %h/s", "{:.2f}"),
            ("median_drift", "median plant drift %h", "{:.3f}"), ("drift", "drift > 0.2 %h", "{}"),
            ("err", "warp's targets > 1 mm", "{}"), ("identity", "identity > 1e-6 h", "{}"),
            ("report", "changed outside changed_frames", "{}"), ("any", "failing any check", "{}"), ("median_seconds", "median s", "{:.2f}")]
    cells = [[("-" if s[k] is None else f.format(s[k])) for k, _, f in cols] for s in table]
    if markdown:
        print("| " + " | ".join(h for _, h, _ in cols) + " |")
        print("|" + "---|" * len(cols))
        for c in cells:
            print("| " + " | ".join(c) + " |")
        return
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, (_, h, _) in enumerate(cols)]
    print("  ".join(h.rjust(w) for (_, h, _), w in zip(cols, widths)))
    for c in cells:
        print("  ".join(x.rjust(w) for x, w in zip(c, widths)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default=",".join(KINDS), help=f"cases to build, among {', '.join(KINDS)}")
    ap.add_argument("--layouts", default="all", help="with the layout kind: all, or names separated by commas")
    ap.add_argument("--max-pairs", type=int, default=None, help="only the first N pairs (and N clips)")
    ap.add_argument("--layout-pairs", type=int, default=3, help="re-lay only the first N pairs (default 3)")
    ap.add_argument("--methods", default=",".join(METHODS), help="stitch methods, separated by commas")
    ap.add_argument("--markdown", action="store_true", help="print only the summary, as a Markdown table")
    ap.add_argument("--json", default=None, help="also write the rows and the summary as JSON to this file")
    args = ap.parse_args(argv)
    kinds = args.kinds.split(",")
    methods = args.methods.split(",")
    bad = [k for k in kinds if k not in KINDS] + [m for m in methods if m not in METHODS]
    if bad:
        ap.error(f"unknown kind or method: {', '.join(bad)}")
    folder = CORPUS if CORPUS.is_dir() else ROOT / "fixtures"
    clips = locomotion_clips(folder)
    lay = None if args.layouts == "all" else args.layouts.split(",")
    say = (lambda *a, **k: None) if args.markdown else print
    say(f"{len(clips)} locomotion clips in {folder}: " + ", ".join(p.stem for p, _, _ in clips))
    say(HEADER)
    rows = []
    t0 = time.perf_counter()
    for kind, label, cl, kw, units, same in cases(clips, kinds, lay, args.max_pairs, args.layout_pairs):
        try:
            new = run_case(kind, label, cl, kw, units, same, methods)
        except MocapfitError as e:
            say(f"{kind:<22} {label:<58} failed: {e}")
            continue
        rows.extend(new)
        if not args.markdown:
            for r in new:
                print_row(r)
    table = summary(rows, methods)
    say(f"\n{len(rows) // max(len(methods), 1)} pairs, {time.perf_counter() - t0:.0f} s")
    print_summary(table, args.markdown)
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "summary": table}, indent=1))


if __name__ == "__main__":
    main()
