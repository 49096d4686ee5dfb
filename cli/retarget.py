"""``mocapfit retarget``: carry a motion onto a differently built and named skeleton.

    mocapfit retarget SRC --to TARGET -o OUT.bvh [-o OUT.usda] [--map MAP.json]
        [--report R.json] [--thumbnail T.png] [--show-map]
        [--source-rest-frame N | --source-rest FILE] [--target-rest-frame N | --target-rest FILE]
        [--levels N] [--tolerance T] [--no-plants] [--no-align] [--hands] [--units U] [--strict] [--json]
"""

from collections import namedtuple
from pathlib import Path

import click

from mocapfit.errors import InputError, MocapfitError

from .common import (
    FiniteFloat, Progress, emit_json, job_outputs, level_logger, load, log, parse_units, provenance, quiet_option,
    save_outputs, units_option
)
from .finish import check_limits, strict_option
from .render import thumbnail_option

_Plant = namedtuple("_Plant", "point start end position")


def _rest(skeleton, label, frame, path, own_motion, own_path):
    """The RestPose for one side: offsets, a frame of the file itself, or a frame
    (default 0) of another file with the same joint names."""
    from mocapfit.retarget import rest_pose

    if path is not None:
        other = load(path)
        try:
            return rest_pose(skeleton, other, frame or 0, label=f"{path} frame {frame or 0}")
        except MocapfitError as e:
            raise InputError(str(e), path, field=f"--{label}-rest") from None
    if frame is not None:
        try:
            return rest_pose(skeleton, own_motion, frame, label=f"frame {frame}")
        except MocapfitError as e:
            raise InputError(str(e), own_path, field=f"--{label}-rest-frame") from None
    return rest_pose(skeleton)


def run_retarget(src, to, outputs=(), *, map_path=None, report=None, thumbnail=None, show_map=False,
                 source_rest_frame=None, target_rest_frame=None, source_rest=None, target_rest=None,
                 levels=7, tolerance=None, plants=True, align=True, units=None, hands=False, strict=False):
    """The whole job: load SRC and the target character TO (BVH or USD), build the
    joint map (automatic, or ``map_path`` over it), retarget, write every output (by
    extension), the JSON report and an optional thumbnail. With ``show_map`` only the
    map is computed and returned. Returns the report dict. The retarget's limits
    (``violations``) are warnings and the report's ``ok``/``violations``; ``strict``
    fails the job instead."""
    options = dict(locals())
    from mocapfit.body import build_map
    from mocapfit.fitting import retarget_violations
    from mocapfit.retarget import RetargetOptions, retarget
    from mocapfit.retarget import retarget_report as make_report

    if not show_map and not outputs:
        raise MocapfitError("give -o/--output (or --show-map to see the joint map only)")
    reads = [src, to, map_path, source_rest, target_rest]
    with job_outputs(() if show_map else outputs, None if show_map else report,
                     None if show_map else thumbnail, inputs=reads) as out:
        source = load(src)
        target = load(to)
        jmap = build_map(source.skeleton, target.skeleton, map_path,
                         target_label=f"target '{to}'", source_label=f"source '{src}'")
        if show_map:
            return {"source": str(src), "target": str(to), **jmap.to_dict(), "text": jmap.format()}
        srest = _rest(source.skeleton, "source", source_rest_frame, source_rest, source, src)
        trest = _rest(target.skeleton, "target", target_rest_frame, target_rest, target, to)
        with Progress(levels, "retarget: fitting plants") as bar:
            opts = RetargetOptions(source_rest=srest, target_rest=trest, align_bones=align, fit_plants=plants,
                                   max_levels=levels, tolerance=tolerance, hands=hands, on_level=level_logger(bar=bar))
            res = retarget(source, target, jmap, opts)
        for note in res.notes:
            log(f"note: {note}")
        mpu = parse_units(units) if isinstance(units, str) else units
        rep = {"source": str(src), "target": str(to), "outputs": [str(o) for o in outputs],
               **make_report(res, source)}
        log(f"scale {res.scale:.4g} (leg length ratio); {rep['plants_used']} source plants -> "
            f"{rep['constraints']} constraints; aligned bones within "
            f"{rep['bone_direction_deg']['max_aligned']:.2f} deg; plant sliding "
            f"{rep['sliding_pct_height_per_s']['target_mean']:.2f} %h/s "
            f"(source {rep['sliding_pct_height_per_s']['source_mean']:.2f})")
        rep.update(check_limits(retarget_violations(res, mpu if mpu is not None else target.meters_per_unit),
                                strict))
        save_outputs(res.motion, outputs, out, mpu)
        if thumbnail:
            rep["thumbnail"] = _thumbnail(res, thumbnail, to, out)
        rep.update(provenance(options))
        if report:
            emit_json(rep, out.temp(report) if report != "-" else report)
    return rep


def _thumbnail(res, path, to, out):
    """The retargeted motion with its plant constraints drawn as held spots."""
    from .render import write_thumbnail

    plants = {}
    for c in res.constraints:
        plants.setdefault(c.point, []).append(c)
    held = []
    for point, cs in plants.items():
        cs.sort(key=lambda c: c.frame)
        run = [cs[0]]
        for c in cs[1:] + [None]:
            if c is not None and c.frame == run[-1].frame + 1:
                run.append(c)
                continue
            pos = sum(r.position for r in run) / len(run)
            held.append(_Plant(point, run[0].frame, run[-1].frame + 1, pos))
            if c is not None:
                run = [c]
    return write_thumbnail(path, [res.motion], out=out, labels=[f"retargeted onto {Path(to).name}"], contacts=held)


@click.command()
@click.argument("src", type=click.Path(dir_okay=False))
@click.option("--to", "to", required=True, type=click.Path(dir_okay=False), metavar="TARGET",
              help="BVH or USD whose hierarchy and rest offsets define the character.")
@click.option("-o", "--output", "outputs", multiple=True, type=click.Path(dir_okay=False),
              help="Output motion file; repeat for several formats (by extension: .bvh, .usda, .usdc, "
                   ".usdz). Required unless --show-map.")
@click.option("--map", "map_path", default=None, type=click.Path(dir_okay=False), metavar="MAP.json",
              help='Joint map override: {"map": {"SourceJoint": "TargetJoint" | null}, "auto": true}.')
@click.option("--report", default=None, type=click.Path(dir_okay=False), metavar="R.json",
              help="Write the JSON report (map, scale, plants, levels, measured errors).")
@thumbnail_option
@click.option("--show-map", is_flag=True, help="Print the joint map and the unmapped joints, then stop.")
@click.option("--source-rest-frame", type=int, default=None, metavar="N",
              help="Take the source's rest pose from its frame N (CMU: 0, the T-pose) instead of its offsets.")
@click.option("--target-rest-frame", type=int, default=None, metavar="N",
              help="Take the target's rest pose from frame N of TARGET (or of --target-rest).")
@click.option("--source-rest", default=None, type=click.Path(dir_okay=False), metavar="FILE",
              help="Take the source's rest pose from FILE (same joint names), frame --source-rest-frame or 0.")
@click.option("--target-rest", default=None, type=click.Path(dir_okay=False), metavar="FILE",
              help="Take the target's rest pose from FILE (same joint names), frame --target-rest-frame or 0.")
@click.option("--levels", default=7, show_default=True, type=click.IntRange(1, 12),
              help="At most this many fitter levels for the foot plants.")
@click.option("--tolerance", default=None, type=FiniteFloat(min=0, min_open=True),
              help="Plant constraint tolerance in target file units (default: the fitter's).")
@click.option("--plants/--no-plants", default=True, show_default=True,
              help="Enforce the source's foot plants on the target with the fitter.")
@click.option("--align/--no-align", default=True, show_default=True,
              help="Align the rest poses bone by bone (T-pose source onto A-pose target); "
                   "--no-align copies world rotation changes only.")
@click.option("--hands", is_flag=True,
              help="Also hold both hands at the source's hand positions relative to the hips, scaled "
                   "(arms of other proportions bend to reach).")
@units_option
@strict_option
@click.option("--json", "as_json", is_flag=True, help="Print the report (or the map) as JSON on stdout.")
@quiet_option
def retarget(src, to, outputs, map_path, report, thumbnail, show_map, source_rest_frame, target_rest_frame,
             source_rest, target_rest, levels, tolerance, plants, align, hands, units, strict, as_json):
    """Retarget SRC onto the skeleton of TARGET; write OUT in TARGET's layout."""
    rep = run_retarget(src, to, outputs, map_path=map_path, report=report, thumbnail=thumbnail,
                       show_map=show_map, source_rest_frame=source_rest_frame,
                       target_rest_frame=target_rest_frame, source_rest=source_rest, target_rest=target_rest,
                       levels=levels, tolerance=tolerance, plants=plants, align=align, units=units, hands=hands,
                       strict=strict)
    if show_map:
        if as_json:
            emit_json({k: v for k, v in rep.items() if k != "text"})
        else:
            click.echo(rep["text"])
        return
    if as_json:
        emit_json(rep)
