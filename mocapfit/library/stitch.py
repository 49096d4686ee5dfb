"""Stitching a planned sequence (docs/library.md, ``stitch --library --sequence``): the
pieces of a :class:`~mocapfit.library.plan.Plan` cut from their files with room around
each planned junction (pieces one plays on into the next, one stretch), renamed onto one hierarchy, joined by one ``stitch.stitch`` call
(which re-finds each junction near the planned one with its own search), and each
junction's own measures read from the stitch's transitions.

Frames are 0-based; "file frames" are a clip's own, "output frames" the stitched
motion's; times are seconds.
"""

import numpy as np

from mocapfit.errors import MocapfitError
from mocapfit.ground import WHOLE_FRAME_SLACK
from mocapfit.stitch import match_window_frames, stitch

from .features import conform


def stitch_plan(plan, read, *, blend_seconds=0.25, refine_seconds=0.1, method="warp", fps=None,
                meters_per_unit=None, **options):
    """Stitch a :class:`Plan`: each piece is read (``read(path) -> Motion``, once per
    file), cut to its frames with ``refine_seconds`` of room around each planned
    junction, renamed onto the first piece's joint names (:func:`conform`), and all are
    joined by one ``stitch.stitch`` call whose search (``search_seconds = 2 x
    refine_seconds``) re-finds each junction near the planned one with the stitch's own
    cost. ``options`` go to ``stitch.stitch``.

    Returns (StitchResult, report): the report has the plan, the pieces as stitched
    ("src_start"/"src_end" in file frames), per junction the stitch's transition (file
    frames of both clips) and its measures over its part of the output (the stitch's
    ``Transition.measures``, split at the midpoints between junctions: peak
    acceleration over the frames the warp changed near it relative to the sources'
    peak, the largest plant constraint error), and each segment's duration in the
    output."""
    groups = _groups(plan)
    if len(groups) < 2:
        raise MocapfitError("a sequence played by one clip needs no stitch: ask for two segments or a longer one")
    motions, cuts = _cut_pieces(plan, groups, read, blend_seconds, refine_seconds)
    base = motions[0].skeleton
    motions = [conform(m, base, motions[0].meters_per_unit) for m in motions]
    res = stitch(motions, blend_seconds=blend_seconds, search_seconds=2 * refine_seconds, method=method, fps=fps,
                 meters_per_unit=meters_per_unit, **options)
    out_ft = float(res.motion.frame_time)
    src_ft = [float(m.frame_time) for m in motions]

    def file_frame(n, out_frame):
        return int(round(out_frame * out_ft / src_ft[n])) + cuts[n][0]

    F = res.motion.num_frames
    group_of = {n: gi for gi, g in enumerate(groups) for n in g}
    junctions = _junction_rows(plan, res, file_frame, group_of)
    # Output frames of each piece: a group's from the blend into it (frame 0 for the
    # first) to the start of the blend out of it, split inside at the frames where one
    # piece plays on into the next.
    bounds = [0] + [t.out_start for t in res.transitions] + [F]
    begin, finish, pieces = {}, {}, []
    for gi, (g, s) in enumerate(zip(groups, res.segments)):
        src0 = file_frame(gi, s.src_start)
        ratio = src_ft[gi] / out_ft
        splits = [int(round(s.out_start + (plan.pieces[n]["start_frame"] - src0) * ratio)) for n in g[1:]]
        for i, n in enumerate(g):
            begin[n] = bounds[gi] if i == 0 else splits[i - 1]
            finish[n] = bounds[gi + 1] if i == len(g) - 1 else splits[i]
            p = plan.pieces[n]
            pieces.append({**p, "src_start": file_frame(gi, s.src_start) if i == 0 else p["start_frame"],
                           "src_end": file_frame(gi, s.src_end) if i == len(g) - 1 else p["end_frame"],
                           "out_start": s.out_start if i == 0 else splits[i - 1],
                           "out_end": s.out_end if i == len(g) - 1 else splits[i]})
    # A segment's output time: from its first piece's start (the blend into it
    # included) to the start of the blend out of its last piece.
    segments = []
    for sg in plan.segments:
        a, b = sg["pieces"][0], sg["pieces"][-1]
        segments.append({**sg, "out_start": int(begin[a]), "out_end": int(finish[b]),
                         "output_seconds": (finish[b] - begin[a]) * out_ft})
    report = {"plan": plan.to_dict(), "pieces": pieces, "junctions": junctions, "segments": segments,
              "frames": int(F), "seconds": F * out_ft}
    return res, report


def _groups(plan):
    """[[piece, ...]]: runs of pieces the plan plays on one into the next (same clip, no
    junction: ``continues``), each one stretch of a clip for the stitch."""
    groups = []
    for n, p in enumerate(plan.pieces):
        if n and plan.pieces[n - 1].get("continues"):
            groups[-1].append(n)
        else:
            groups.append([n])
    return groups


def _cut_pieces(plan, groups, read, blend_seconds, refine_seconds):
    """([Motion], [(lo, hi)]): per group of pieces (:func:`_groups`) its clip read (once
    per file) and cut to file frames ``lo..hi`` (inclusive), from its first piece's start
    to its last's end: ``refine_seconds`` of room before it (but the first) and the
    stitch's window and that room after it (but the last)."""
    cache = {}
    motions, cuts = [], []
    for gi, g in enumerate(groups):
        first, last = plan.pieces[g[0]], plan.pieces[g[-1]]
        if first["path"] not in cache:
            cache[first["path"]] = read(first["path"])
        m = cache[first["path"]]
        ft = float(m.frame_time)
        r = int(np.ceil(refine_seconds / ft - WHOLE_FRAME_SLACK))
        L = match_window_frames(blend_seconds, ft)
        lo = first["start_frame"] - (r if gi > 0 else 0)
        hi = last["end_frame"] + (L + r if gi < len(groups) - 1 else 0)
        lo, hi = max(lo, 0), min(hi, m.num_frames - 1)
        cuts.append((lo, hi))
        motions.append(m[lo:hi + 1])
    return motions, cuts


def _junction_rows(plan, res, file_frame, group_of):
    """Per junction of the StitchResult ``res``: its planned and stitched file frames
    (``file_frame(group, output frame)``; ``group_of``: piece -> its group), pose match
    and the transition's own measures over its part of the output (``Transition.measures``)."""
    junctions = []
    for t, pj in zip(res.transitions, plan.junctions):
        a_n, b_n = pj["from_piece"], pj["to_piece"]
        junctions.append({
            "from": plan.pieces[a_n]["label"], "to": plan.pieces[b_n]["label"],
            "planned_from_frame": pj["from_frame"], "planned_to_frame": pj["to_frame"], "planned_cost": pj["cost"],
            "from_frame": file_frame(group_of[a_n], t.a_frame),
            "to_frame": file_frame(group_of[b_n], t.b_frame),
            "out_start": t.out_start, "out_end": t.out_end,
            "match_rms_pct_height": t.match_rms_pct_height,
            **t.measures.to_dict(),
            "style_change": pj.get("style_change"), "performer_change": pj.get("performer_change", False),
        })
        if t.note:
            junctions[-1]["note"] = t.note
    return junctions
