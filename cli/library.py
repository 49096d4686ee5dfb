"""``mocapfit library LIB.sqlite list|transitions CLIP|stats``: what an index holds
(docs/library.md); and the library side of ``mocapfit stitch --library --sequence``.

    mocapfit library LIB.sqlite list [--tag TAG] [--frames] [--json]
    mocapfit library LIB.sqlite transitions CLIP [--to TAG] [--limit N] [--json]
    mocapfit library LIB.sqlite stats [--json]

A tag no clip answers is one error line (exit 1) naming the closest known tag.
"""

import functools

import click

from mocapfit.errors import MocapfitError

from .common import Progress, emit_json, job_outputs, level_logger, log, parse_units, provenance, quiet_option
from .finish import finish_stitch, stitch_metres_per_unit


def _open(path):
    from mocapfit.library import Library

    return Library(path)


@click.group()
@click.argument("lib", type=click.Path(dir_okay=False))
@quiet_option
@click.pass_context
def library(ctx, lib):
    """Inspect the library LIB.sqlite made by mocapfit index."""
    ctx.obj = {"lib": lib}


def _motion_text(c):
    """A clip's motion tags as "walk 2.8s, turn-left 0.9s" (seconds of its frames)."""
    return ", ".join(f"{t} {sec:.1f}s" for t, sec in c["motion_tags"].items()) or "-"


@library.command("list")
@click.option("--tag", default=None, help="Only clips answering this tag (walk, run, turn-left, a path word).")
@click.option("--frames", is_flag=True, help="Also print each motion tag's frame ranges (file frames).")
@click.option("--json", "as_json", is_flag=True, help="Print the clips as JSON on stdout.")
@quiet_option
@click.pass_context
def list_clips(ctx, tag, frames, as_json):
    """Clips: id, duration, skeleton, path tags, motion tags (seconds of frames) and path."""
    with _open(ctx.obj["lib"]) as lib:
        clips = lib.check_tag(tag, "--tag") if tag is not None else lib.clips()
        runs = {c["id"]: lib.frame_tags(c["id"]) for c in clips} if frames or as_json else {}
    if as_json:
        for c in clips:
            c["motion_frames"] = runs[c["id"]]
        emit_json({"library": ctx.obj["lib"], "clips": clips})
        return
    for c in clips:
        note = f"  ({c['note']})" if c["note"] else ""
        click.echo(f"{c['id']:5d}  {c['duration']:7.2f} s  {c['fps']:6.4g} fps  {c['signature']}  "
                   f"{','.join(c['tags']) or '-':24s}  [{_motion_text(c)}]  {c['label']}{note}")
        for t, rr in runs.get(c["id"], {}).items():
            click.echo(f"         {t}: " + ", ".join(f"{a}..{b}" for a, b in rr))


@library.command("transitions")
@click.argument("clip")
@click.option("--to", "to_tag", default=None, help="Only transitions into clips answering this tag.")
@click.option("--limit", default=20, show_default=True, type=click.IntRange(min=1), help="At most this many.")
@click.option("--json", "as_json", is_flag=True, help="Print the transitions as JSON on stdout.")
@quiet_option
@click.pass_context
def transitions(ctx, clip, to_tag, limit, as_json):
    """The best exits from CLIP (id, path, file name or stem), cheapest first; cost is the
    junction's pose and velocity mismatch (rms, in body heights)."""
    with _open(ctx.obj["lib"]) as lib:
        c = lib.clip(clip)
        rows = lib.transitions(c["id"], to_tag=to_tag, limit=limit)
        if to_tag is not None and not rows:
            # A row says some clip answers the tag; the whole library is read only when
            # none came, to tell an unknown tag (one error line) from no exit into it.
            lib.check_tag(to_tag, "--to")
    if as_json:
        emit_json({"library": ctx.obj["lib"], "clip": c["label"], "transitions": rows})
        return
    for t in rows:
        click.echo(f"{t['cost']:.4f}  {t['from']} frame {t['from_frame']} ({t['from_time']:.2f} s) -> "
                   f"{t['to']} frame {t['to_frame']} ({t['to_time']:.2f} s)")


@library.command("stats")
@click.option("--json", "as_json", is_flag=True, help="Print the statistics as JSON on stdout.")
@quiet_option
@click.pass_context
def stats(ctx, as_json):
    """Clips, frames, skeletons, tags, transitions and skipped files."""
    with _open(ctx.obj["lib"]) as lib:
        s = lib.stats()
    if as_json:
        emit_json(s)
        return
    click.echo(f"{s['library']}: schema {s['schema_version']}, {s['clips']} clips ({s['joinable_clips']} joinable), "
               f"{s['frames']} frames, {s['seconds']:.1f} s, {s['transitions']} transitions")
    for k in s["skeletons"]:
        click.echo(f"  skeleton {k['signature']}: {k['clips']} clips, {k['joints']} joints (root {k['root']})")
    click.echo("  tags (of paths, clips): " + (", ".join(f"{t} {n}" for t, n in s["tags"].items()) or "-"))
    click.echo("  motion tags (of frames, clips and seconds): "
               + (", ".join(f"{t} {v['clips']} ({v['seconds']:.1f} s)" for t, v in s["motion_tags"].items()) or "-"))
    for x in s["skipped"]:
        click.echo(f"  skipped: {x['error']}")


# -- stitch --library --sequence ----------------------------------------------------------

UNIT_TEXT = {"s": " s", "deg": "°", "m": " m"}


def _plan_lines(plan):
    for n, p in enumerate(plan.pieces):
        yield (f"piece {n} [{p['tag']}]: {p['label']} frames {p['start_frame']}..{p['end_frame']} "
               f"({p['start_time']:.2f}-{p['end_time']:.2f} s, {p['seconds']:.2f} s, turns {p['turn_deg']:.0f}°)"
               + (", plays on into the next piece" if p.get("continues") else ""))
    for j in plan.junctions:
        notes = ([f"style {j['style_change']}"] if j["style_change"] else []) + \
            (["another performer"] if j["performer_change"] else [])
        yield (f"junction {j['from_piece']}->{j['to_piece']}: frame {j['from_frame']} -> frame {j['to_frame']}, "
               f"cost {j['cost']:.4f}" + (f" ({'; '.join(notes)})" if notes else ""))
    for s in plan.segments:
        name = s["tag"] + (f"/{s['style']}" if s["style"] else "")
        if s["unit"]:
            u = UNIT_TEXT[s["unit"]]
            asked = (f"{s['planned_amount']:.2f}{u} planned (asked {s['amount']:g}{u}, tolerance "
                     f"{s['tolerance']:.2f}{u})" + (f", units {s['units']}" if s["units"] else ""))
        else:
            asked = "asked any length"
        yield f"segment '{name}': {s['planned']:.2f} s, turns {s['turn_deg']:.0f}°; {asked}"
    t = plan.terms or {}
    yield ("plan cost {:.4f} = junctions {:.4f} + per junction {:.4f} + style {:.4f} + performer {:.4f} + "
           "duration {:.4f} + turn {:.4f}".format(plan.cost, *(t.get(k, 0.0) for k in
                                                              ("junctions", "junction", "style", "performer",
                                                               "duration", "turn"))))


def parse_weights(text):
    """``--weights "style=2,turn=0.1"`` -> {name: value}; a bad item is one MocapfitError."""
    out = {}
    for item in [x.strip() for x in str(text or "").split(",") if x.strip()]:
        name, eq, value = item.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise MocapfitError(f"--weights: '{item}' is not NAME=NUMBER (e.g. style=2,turn=0.5)") from None
        if not eq:
            raise MocapfitError(f"--weights: '{item}' is not NAME=NUMBER (e.g. style=2,turn=0.5)")
    from mocapfit.library import Weights

    Weights.of(out)  # unknown names and bad numbers: one line here, before any work
    return out


def run_sequence(library, sequence, outputs=(), report=None, blend=0.25, method="warp", fps=None, units=None,
                 levels=None, tolerance=None, thumbnail=None, dry_run=False, refine=0.1, strict=False,
                 allow_repeat=False, weights=None):
    """``stitch --library LIB --sequence TEXT``: plan the sequence on the library, then
    (unless ``dry_run``) stitch it and write the outputs as ``run_stitch`` does. Returns
    the report: the stitch's, with "sequence" (plan, pieces, junctions and their
    metrics, segments) and "library"."""
    options = dict(locals())
    from mocapfit.fitting import default_levels
    from mocapfit.library import plan_sequence, stitch_plan  # numpy: not for --help

    if not sequence:
        raise MocapfitError("--library needs --sequence (e.g. 'walk:3s, run:2s, turn-left, walk')")
    if not library:
        raise MocapfitError("--sequence needs --library LIB.sqlite (made by mocapfit index)")
    plan = plan_sequence(library, sequence, weights=parse_weights(weights) if isinstance(weights, str) else weights,
                         allow_repeat=allow_repeat,
                         meters_per_unit=parse_units(units) if isinstance(units, str) else units)
    for line in _plan_lines(plan):
        log(line)
    if dry_run:
        rep = {"dry_run": True, "library": str(library), "sequence": {"plan": plan.to_dict()}}
        rep.update(provenance(options))
        if report:
            emit_json(rep, report if report != "-" else None, inputs=[library])
        return rep
    if not outputs:
        raise MocapfitError("give -o OUT for the stitched motion (or --dry-run to print the plan)")
    inputs = sorted({p["path"] for p in plan.pieces}) + [str(library)]
    with job_outputs(outputs, report, thumbnail, inputs=inputs) as out:
        from mocapfit.library import indexed_reader

        from .index import read_motion_bytes

        # Each clip checked against the library (size, time, hash) and parsed from the bytes hashed.
        read = functools.lru_cache(maxsize=None)(indexed_reader(library, read_motion_bytes))
        for path in inputs[:-1]:  # every clip checked before any work
            read(path)
        first = read(plan.pieces[0]["path"])
        from mocapfit.body import body_height

        mpu, how = stitch_metres_per_unit(first, units, body_height(first))
        log(f"units: 1 file unit = {mpu:.6g} m ({how})")
        total = levels or default_levels(first.num_frames, fps or first.fps)
        with Progress(total if method == "warp" else 1, "stitch: fitting") as bar:
            res, seq = stitch_plan(plan, read, blend_seconds=blend, refine_seconds=refine, method=method, fps=fps,
                                   meters_per_unit=mpu, max_levels=levels, tolerance=tolerance,
                                   fit_options={"on_level": level_logger(bar=bar)})
        rep = res.to_dict()
        rep["units"]["assumed"] = how
        rep["library"] = str(library)
        rep["sequence"] = seq
        rep["inputs"] = sorted({p["path"] for p in plan.pieces})
        for j in seq["junctions"]:
            log(f"junction {j['from']} frame {j['from_frame']} -> {j['to']} frame {j['to_frame']}: "
                f"peak acceleration {j['acceleration_ratio']:.2f}x the sources', max plant error "
                f"{j['max_constraint_error_pct_height']:.4f}% of body height"
                + ("" if j["plants_held"] else " (plants NOT held)")
                + (f"; style {j['style_change']}" if j["style_change"] else "")
                + ("; another performer" if j["performer_change"] else ""))
        for s in seq["segments"]:
            log(f"segment '{s['tag']}': {s['output_seconds']:.2f} s in the output")
        finish_stitch(res, rep, out, outputs, mpu, thumbnail, report, options, tolerance=tolerance, strict=strict)
    return rep
