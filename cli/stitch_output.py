"""What every stitch job (``mocapfit stitch`` of clips, or of a library sequence) does
around the core's stitch: the unit it assumes, and its outputs, thumbnail and report."""

from .common import emit_json, parse_units, provenance, save_outputs


def stitch_metres_per_unit(motion, units_text, height):
    """(metres per unit, how it was decided) for the stitch."""
    from mocapfit.analysis import guess_meters_per_unit

    given = parse_units(units_text) if isinstance(units_text, str) else units_text
    if given is not None:
        return given, f"--units {units_text}"
    if motion.meters_per_unit:
        return motion.meters_per_unit, "from the input file"
    mpu, name = guess_meters_per_unit(height)
    return mpu, f"guessed '{name}' from the body height ({height:.3g} units = {height * mpu:.2f} m)"


def finish_stitch(res, rep, out, outputs, mpu, thumbnail, report, options, tolerance=None, strict=False):
    """A stitch job's last step (``run_stitch``'s and a library sequence's): its limits
    checked (``violations.stitch_violations`` with the ``tolerance`` it was given:
    warnings and the report's ``ok``/``violations``, or with ``strict`` a failed job),
    then the motion to every output, the thumbnail, provenance into the report ``rep``
    and the report itself, all into the job's transaction ``out``."""
    from mocapfit.violations import stitch_violations

    from .strict import check_limits

    rep.update(check_limits(stitch_violations(res, tolerance), strict))
    if outputs:
        save_outputs(res.motion, outputs, out, mpu)
        rep["outputs"] = [str(p) for p in outputs]
    if thumbnail:
        rep["thumbnail"] = _thumbnail(res, thumbnail, out)
    rep.update(provenance(options))
    if report:
        emit_json(rep, out.temp(report) if report != "-" else report)


def _thumbnail(res, path, out):
    """A filmstrip of the output around the first transition, plants drawn."""
    from mocapfit.contacts import Contact
    import numpy as np

    from .render import write_thumbnail

    t = res.transitions[0]
    held = [Contact(c["point"], c["start"], c["end"], np.asarray(c["position"]))
            for c in res.contacts if c["kind"] == "held"]
    hi = (t["out_start"], max(t["out_end"], t["out_start"] + 1))
    return write_thumbnail(path, [res.motion], out=out, labels=[f"stitch ({res.method})"], highlight=hi,
                           contacts=held)
