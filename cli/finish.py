"""How a ``fit``, ``stitch`` or ``retarget`` job finishes: the limits its result broke
(``mocapfit.fitting.violations``): one warning line each, ``"ok"`` and ``"violations"`` in the
report, and with ``--strict`` a failed job that writes nothing; and what every stitch job
(``mocapfit stitch`` of clips, or of a library sequence) does around the core's stitch: the
unit it assumes, and its outputs, thumbnail and report."""

import click

from mocapfit.errors import MocapfitError

from .common import emit_json, log, parse_units, provenance, save_outputs

strict_option = click.option(
    "--strict", is_flag=True,
    help="Fail (exit 1, no output written) when the result breaks one of its limits: a constraint "
         "beyond the tolerance, peak joint acceleration over the changed frames above 1.5x the "
         "sources', a held plant that moves. Without it each is a warning line and the report "
         "says \"ok\": false.")


def check_limits(violations, strict=False, quiet=False):
    """Log one warning line per violation record (``mocapfit.fitting.violations``; none when
    ``quiet``) and return the report's ``{"ok", "violations"}``; with ``strict``, any
    violation raises a one-line MocapfitError instead, inside the job's output
    transaction, so that the job fails and none of its outputs is written."""
    if not quiet:
        for v in violations:
            log(f"warning: {v['message']}")
    if strict and violations:
        n = len(violations)
        raise MocapfitError(f"--strict: {n} limit{'s' if n > 1 else ''} broken"
                            + (f" (the first: {violations[0]['message']})" if n > 1
                               else f" ({violations[0]['message']})") + "; nothing written")
    return {"ok": not violations, "violations": violations}


def stitch_metres_per_unit(motion, units_text, height):
    """(metres per unit, how it was decided) for the stitch: ``--units`` when given, else
    the file's own unit, else guessed from ``height``, the body height (file units): a
    number, or a function of no arguments that measures it, called only when the unit
    must be guessed (a body height is forward kinematics of the whole clip)."""
    from mocapfit.body import guess_meters_per_unit

    given = parse_units(units_text) if isinstance(units_text, str) else units_text
    if given is not None:
        return given, f"--units {units_text}"
    if motion.meters_per_unit:
        return motion.meters_per_unit, "from the input file"
    height = height() if callable(height) else height
    mpu, name = guess_meters_per_unit(height)
    return mpu, f"guessed '{name}' from the body height ({height:.3g} units = {height * mpu:.2f} m)"


def finish_stitch(res, rep, out, outputs, mpu, thumbnail, report, options, tolerance=None, strict=False):
    """A stitch job's last step (``run_stitch``'s and a library sequence's): its limits
    checked (``violations.stitch_violations`` with the ``tolerance`` it was given:
    warnings and the report's ``ok``/``violations``, or with ``strict`` a failed job),
    then the motion to every output, the thumbnail, provenance into the report ``rep``
    and the report itself, all into the job's transaction ``out``."""
    from mocapfit.fitting import stitch_violations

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
    import numpy as np

    from mocapfit.ground import Contact

    from .render import write_thumbnail

    t = res.transitions[0]
    held = [Contact(c.point, c.start, c.end, np.asarray(c.position)) for c in res.contacts if c.kind == "held"]
    hi = (t.out_start, max(t.out_end, t.out_start + 1))
    return write_thumbnail(path, [res.motion], out=out, labels=[f"stitch ({res.method})"], highlight=hi,
                           contacts=held)
