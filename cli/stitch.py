"""``mocapfit stitch``: natural transitions between clips (the main job).

    mocapfit stitch A.bvh B.bvh [C.bvh …] -o OUT.bvh [-o OUT.usda] [--report R.json]
        [--at A_FRAME:B_FRAME …] [--blend SECONDS] [--method warp|crossfade|inertialize|dead-blend]
        [--trim-start N] [--fps F] [--units U] [--levels N] [--tolerance T]
        [--thumbnail T.png] [--strict] [--json]
    mocapfit stitch --library LIB.sqlite --sequence "walk:3s, run:2s, turn-left, walk" -o OUT.bvh
        [--dry-run] (docs/library.md)
"""

import click

from mocapfit.errors import InputError, MocapfitError
from mocapfit.stitch import METHODS, StitchOptions

from .common import (
    FiniteFloat, OptionText, Progress, check_extras, emit_json, fps_type, job_outputs, level_logger, load, log,
    quiet_option, units_option
)
from .finish import finish_stitch, stitch_metres_per_unit, strict_option
from .render import thumbnail_option


def parse_at(values, junctions):
    """``--at`` values ("A:B" or "auto", one per junction in order) -> list of
    (a_frame, b_frame) or None per junction."""
    if not values:
        return None
    if len(values) != junctions:
        raise click.BadParameter(f"give one --at per junction: {junctions} for {junctions + 1} clips, "
                                 f"got {len(values)}", param_hint="--at")
    out = []
    for v in values:
        if v.strip().lower() == "auto":
            out.append(None)
            continue
        parts = v.split(":")
        try:
            a, b = (int(p) for p in parts)
        except ValueError:
            raise click.BadParameter(f"'{v}' is not A_FRAME:B_FRAME (two integers) or 'auto'",
                                     param_hint="--at") from None
        if a < 0 or b < 0:
            raise click.BadParameter(f"'{v}': frames are 0-based, not negative", param_hint="--at")
        out.append((a, b))
    return out


DEFAULTS = StitchOptions()


def run_stitch(inputs, outputs=(), report=None, at=None, blend=DEFAULTS.blend_seconds, method=DEFAULTS.method,
               trim_start=0, fps=None, units=None, levels=None, tolerance=None, thumbnail=None,
               search=DEFAULTS.search_seconds, library=None,
               sequence=None, dry_run=False, strict=False, allow_repeat=False, weights=None):
    """The whole job: load ``inputs`` (paths), stitch, write every output (by extension),
    the JSON report and an optional thumbnail PNG. Returns the report dict.

    at: None, or per junction None / (a_frame, b_frame) in file frames. units: a name
    or number as for --units (None: the files' own, else guessed from body height and
    said in the report). The stitch's limits (``violations``) are warnings and the
    report's ``ok``/``violations``; ``strict`` fails the job instead.
    """
    options = dict(locals())
    check_extras(outputs, [thumbnail])  # usd-core, pyvista: before a library is planned or a clip read
    if library is not None or sequence is not None:
        # Clips and transitions chosen from a library (docs/library.md).
        if inputs:
            raise MocapfitError("give input clips or --library with --sequence, not both")
        from .library import run_sequence

        return run_sequence(library, sequence, outputs, report=report, blend=blend, method=method, fps=fps,
                            units=units, levels=levels, tolerance=tolerance, thumbnail=thumbnail, dry_run=dry_run,
                            strict=strict, allow_repeat=allow_repeat, weights=weights)
    if dry_run:
        raise MocapfitError("--dry-run plans a --library --sequence stitch; without them there is nothing to plan")
    from mocapfit.body import body_height
    from mocapfit.fitting import default_levels
    from mocapfit.stitch import same_rig, stitch

    if len(inputs) < 2:
        raise MocapfitError("stitch needs at least two input clips")
    with job_outputs(outputs, report, thumbnail, inputs=inputs) as out:
        clips = [load(p) for p in inputs]
        for k, (p, c) in enumerate(zip(inputs, clips)):  # refused before the units line is printed
            if k and not same_rig(clips[0].skeleton, c.skeleton):
                raise InputError("joint hierarchy differs from the first clip's: stitch needs one skeleton", p)
        # The trimmed first clip's body height, measured only if the unit must be guessed.
        first = clips[0][min(int(trim_start), clips[0].num_frames - 1):]
        mpu, how = stitch_metres_per_unit(clips[0], units, lambda: body_height(first))
        log(f"units: 1 file unit = {mpu:.6g} m ({how}); constraint tolerance "
            f"{'given' if tolerance is not None else '1 mm'}")
        total = levels or default_levels(clips[0].num_frames, fps or clips[0].fps)
        with Progress(total if method == "warp" else 1, "stitch: fitting") as bar:
            opts = StitchOptions(at=at, blend_seconds=blend, method=method, fps=fps, trim_start=trim_start,
                                 meters_per_unit=mpu, max_levels=levels, tolerance=tolerance, search_seconds=search,
                                 fit_options={"on_level": level_logger(bar=bar)})
            res = stitch(clips, opts)
        rep = res.to_dict()
        rep["inputs"] = [str(p) for p in inputs]
        rep["units"]["assumed"] = how
        for c in res.clips:
            if c.retargeted:
                log(f"clip {c.clip} ({inputs[c.clip]}): {c.retargeted}")
        for t in res.transitions:
            log(f"transition clip {t.from_clip} frame {t.a_frame} -> clip {t.to_clip} frame "
                f"{t.b_frame}: output frames [{t.out_start}, {t.out_end}) "
                f"(pose match rms {t.match_rms_pct_height:.2f}% of body height)"
                + (f"; {t.note}" if t.note else ""))
        mo = rep["metrics"]["output"]
        line = (f"{method}: {res.motion.num_frames} frames, {len(res.constraints)} constraints, "
                f"max error {mo.get('max_constraint_error_mm', float('nan')):.3f} mm, "
                f"peak acceleration over the changed frames {mo['acceleration_ratio']:.2f}x the sources', "
                f"foot sliding in the transition {mo['foot_sliding_transition_pct_height_per_s']:.2f}% height/s")
        if "crossfade" in rep["metrics"]:
            line += f" (crossfade {rep['metrics']['crossfade']['foot_sliding_transition_pct_height_per_s']:.2f})"
        log(line)
        finish_stitch(res, rep, out, outputs, mpu, thumbnail, report, options, tolerance=tolerance, strict=strict)
    return rep


@click.command()
@click.argument("inputs", nargs=-1, type=click.Path(dir_okay=False))
@click.option("-o", "--output", "outputs", multiple=True, type=click.Path(dir_okay=False),
              help="Output motion file; repeat to write several formats (by extension: .bvh, .usda, .usdc, "
                   ".usdz). Required, except with --dry-run.")
@click.option("--report", default=None, type=click.Path(dir_okay=False),
              help="Write the JSON report (segments, transitions, constraints, levels, metrics) here.")
@click.option("--at", "at", multiple=True, metavar="A_FRAME:B_FRAME",
              help="Transition frames per junction (file frames, 0-based): A plays to A_FRAME where the "
                   "blend starts with B's B_FRAME. Repeat per junction; 'auto' searches. Default: search.")
@click.option("--blend", default=DEFAULTS.blend_seconds, show_default=True, type=FiniteFloat(min=0.0),
              metavar="SECONDS",
              help="Length of the blend window at each junction (0: a cut).")
@click.option("--method", type=click.Choice(METHODS), default=DEFAULTS.method,
              show_default=True,
              help="warp: crossfade corrected by the multilevel warp holding the foot plants; the blends on "
                   "the same cut, for comparison: crossfade (aligned slerp), inertialize (Bollo's quintic "
                   "offset decay), dead-blend (Holden's extrapolate-and-crossfade).")
@click.option("--trim-start", default=0, show_default=True, type=click.IntRange(min=0), metavar="N",
              help="Drop the first N frames of every clip (CMU files start with a T-pose frame: use 1).")
@click.option("--fps", default=None, type=fps_type(),
              help="Output frame rate; clips are resampled to it (default: the first clip's).")
@units_option
@click.option("--levels", default=None, type=click.IntRange(min=1),
              help="Maximum fitter levels [default: down to one frame per knot: 5 at 30 fps, 7 at 120 fps].")
@click.option("--tolerance", default=None, type=FiniteFloat(min=0.0, min_open=True),
              help="Constraint tolerance in file units (default 1 mm).")
@click.option("--search", default=DEFAULTS.search_seconds, show_default=True,
              type=FiniteFloat(min=0.0, min_open=True),
              metavar="SECONDS", help="How far from A's end and B's start to search for transition frames.")
@thumbnail_option
@click.option("--library", default=None, type=click.Path(dir_okay=False), metavar="LIB.sqlite",
              help="Choose the clips and transitions from this library (mocapfit index) by --sequence.")
@click.option("--sequence", default=None, metavar="TEXT", type=OptionText(),
              help="With --library: segments 'TAG[/STYLE][:AMOUNT], ...', e.g. 'walk:3s, turn-left:90deg, "
                   "walk/happy:10m, run'.")
@click.option("--dry-run", is_flag=True, help="With --library: print the plan (clips, frames, costs); stitch nothing.")
@click.option("--allow-repeat", is_flag=True,
              help="With --library: a plan may play a clip's frames more than once (loops).")
@click.option("--weights", default=None, metavar="NAME=W,...", type=OptionText(),
              help="With --library: the plan cost's weights (junction, style, performer, duration, turn; "
                   "docs/library.md).")
@strict_option
@click.option("--json", "as_json", is_flag=True, help="Print the report on stdout.")
@quiet_option
def stitch(inputs, outputs, report, at, blend, method, trim_start, fps, units, levels, tolerance, search,
           thumbnail, library, sequence, dry_run, allow_repeat, weights, strict, as_json):
    """Join clips INPUTS (two or more, same skeleton) into one motion with natural transitions;
    or, with --library and --sequence, clips chosen from a library."""
    if library is not None or sequence is not None:
        if inputs:
            raise click.UsageError("give input clips or --library with --sequence, not both")
        if not outputs and not dry_run:
            raise click.UsageError("Missing option '-o' / '--output' (or give --dry-run).")
        rep = run_stitch((), outputs, report=report, blend=blend, method=method, fps=fps, units=units,
                         levels=levels, tolerance=tolerance, thumbnail=thumbnail, library=library,
                         sequence=sequence, dry_run=dry_run, strict=strict, allow_repeat=allow_repeat,
                         weights=weights)
        if as_json:
            emit_json(rep)
        return
    if len(inputs) < 2:
        raise click.UsageError("give at least two input clips")
    if not outputs:
        raise click.UsageError("Missing option '-o' / '--output'.")
    if dry_run or allow_repeat or weights is not None:
        raise click.UsageError("--dry-run, --allow-repeat and --weights need --library and --sequence")
    rep = run_stitch(inputs, outputs, report=report, at=parse_at(at, len(inputs) - 1), blend=blend,
                     method=method, trim_start=trim_start, fps=fps, units=units, levels=levels,
                     tolerance=tolerance, thumbnail=thumbnail, search=search, strict=strict)
    if as_json:
        emit_json(rep)
