"""``mocapfit fit``: warp a motion to meet constraints (hierarchical B-spline fitting)."""

import click

from .common import (
    FiniteFloat, Progress, emit_json, job_outputs, level_logger, load, log, parse_units, provenance, quiet_option,
    save_outputs, units_option, with_units
)
from .finish import check_limits, strict_option
from .render import thumbnail_option, write_thumbnail


def run_fit(input, constraints, outputs=(), report=None, levels=None, tolerance=None, units=None,
            coarsest_frames_per_knot=None, skeleton=None, thumbnail=None, quiet=False, strict=False):
    """Do the whole ``fit`` job: read ``input`` and the ``constraints`` JSON file, fit,
    write every output motion, the report (if ``report``) and a thumbnail (if
    ``thumbnail``: the source and the fitted motion overlaid around the constrained
    frames), all as one transaction, and return the report dict. ``units``: metres per
    file unit (float) or a unit name, or None. The fit's limits (``violations``) are
    warnings and the report's ``ok``/``violations``; ``strict`` fails the job instead."""
    options = {k: v for k, v in locals().items() if k != "quiet"}
    from mocapfit.fitting import (
        MEASURE_FRAMES, FitOptions, constraints_from_spec, default_levels, fit, fit_violations, limits_from_spec,
        read_spec, source_peak
    )

    with job_outputs(outputs, report, thumbnail, inputs=[input, constraints], quiet=quiet) as out:
        mpu = parse_units(units) if isinstance(units, str) else units
        spec = read_spec(constraints)  # a few bytes of text, refused before the clip is read
        motion = with_units(load(input, **({"skeleton": skeleton} if skeleton else {})), mpu)
        cons = constraints_from_spec(motion, spec, source=constraints)
        lim = limits_from_spec(motion, spec, source=constraints)
        if not quiet:
            log(f"fit {input}: {len(cons)} constraints on {len(set(c.frame for c in cons))} frames")
        # The source's world positions once, for its peak, its calibration pose and the
        # fit, where the fit would compute them all itself (a clip up to MEASURE_FRAMES;
        # a longer one's are computed where each looks: the constrained stretch).
        pos = motion.world_positions(include_end_sites=True) if motion.num_frames <= MEASURE_FRAMES else None
        # Before the fit, which in place overwrites the source.
        peak = source_peak(motion, near=[c.frame for c in cons], positions=pos)
        with Progress(levels or default_levels(motion.num_frames, motion.fps), "fit") as bar:
            # Only the thumbnail shows the source after the fit: otherwise the result
            # may take over its arrays (no second copy of a long clip in memory).
            settings = FitOptions(max_levels=levels, tolerance=tolerance, meters_per_unit=mpu,
                                  coarsest_frames_per_knot=coarsest_frames_per_knot, limits=lim,
                                  in_place=not thumbnail)
            result = fit(motion, cons, settings, on_level=level_logger(quiet, bar), positions=pos)
        if not quiet:
            unmet = sum(not c["satisfied"] for c in result.constraints)
            log(f"{'all constraints met' if not unmet else f'{unmet} constraints NOT met (see report)'} "
                f"(tolerance {result.tolerance:.4g} units, initial max error {result.initial['max_error']:.4g}) "
                f"in {result.seconds:.3f} s")
        limits = check_limits(fit_violations(result, peak, motion.meters_per_unit), strict, quiet)
        save_outputs(result.motion, outputs, out, quiet=quiet)
        data = result.to_dict()
        data.update(limits)
        data["input"] = str(input)
        data["outputs"] = [str(p) for p in outputs]
        if thumbnail:
            frames = sorted({c.frame for c in cons})
            data["thumbnail"] = write_thumbnail(thumbnail, [motion, result.motion], out=out,
                                                labels=["source", "fitted"],
                                                highlight=(frames[0], frames[-1] + 1) if frames else None)
        data.update(provenance(options))
        if report:
            emit_json(data, out.temp(report) if report != "-" else report)
    return data


@click.command()
@click.argument("input", type=click.Path(dir_okay=False))
@click.option("--constraints", "-c", "constraints", required=True, type=click.Path(dir_okay=False),
              help="JSON constraint file (see README: hold / offset / position / orientation / weight).")
@click.option("-o", "--output", "outputs", multiple=True, required=True, type=click.Path(dir_okay=False),
              help="Output motion (.bvh, or .usda/.usdc/.usdz); repeat for several.")
@click.option("--report", default=None, type=click.Path(dir_okay=False),
              help="Write the JSON report here ('-' for stdout).")
@click.option("--levels", default=None, type=click.IntRange(1, 12),
              help="Maximum fitter levels [default: down to one frame per knot: 5 at 30 fps, 7 at 120 fps].")
@click.option("--tolerance", default=None, type=FiniteFloat(min=0, min_open=True),
              help="Position error (file units) that counts as met. Default: 1 mm with --units, "
                   "else 0.05 % of the body height.")
@click.option("--frames-per-knot", "coarsest", default=None, type=FiniteFloat(min=1),
              help="Knot spacing of the coarsest level (default: about 0.5 s).")
@units_option
@click.option("--skeleton", default=None, metavar="PATH", help="USD input: the Skeleton prim to read.")
@thumbnail_option
@strict_option
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@quiet_option
def fit(input, constraints, outputs, report, levels, tolerance, coarsest, units, skeleton, thumbnail, strict,
        as_json):
    """Warp INPUT so that the constraints hold, keeping the motion's detail.

    Levels of B-spline displacement maps, coarse to fine (Lee & Shin 1999), with
    per-frame IK at the constrained frames. One summary line per level on stderr."""
    data = run_fit(input, constraints, outputs, report=report, levels=levels, tolerance=tolerance,
                   units=parse_units(units), coarsest_frames_per_knot=coarsest, skeleton=skeleton,
                   thumbnail=thumbnail, strict=strict)
    if as_json:
        emit_json(data)
