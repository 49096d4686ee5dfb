"""What ``fit``, ``stitch`` and ``retarget`` do with the limits their result broke
(``mocapfit.violations``): one warning line each, ``"ok"`` and ``"violations"`` in the
report, and with ``--strict`` a failed job that writes nothing."""

import click

from mocapfit.errors import MocapfitError

from .common import log

strict_option = click.option(
    "--strict", is_flag=True,
    help="Fail (exit 1, no output written) when the result breaks one of its limits: a constraint "
         "beyond the tolerance, peak joint acceleration over the changed frames above 1.5x the "
         "sources', a held plant that moves. Without it each is a warning line and the report "
         "says \"ok\": false.")


def check_limits(violations, strict=False, quiet=False):
    """Log one warning line per violation record (``mocapfit.violations``; none when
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
