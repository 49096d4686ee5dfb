"""``mocapfit diff``: how far apart two motions are; exit 0 within the tolerance, 1 beyond
it, 2 for bad input."""

import math

import click

from mocapfit import __version__
from mocapfit.compare import compare_motions
from mocapfit.errors import InputError, MocapfitError
from mocapfit.textinput import shown

from .common import emit_json, load, quiet_option


def parse_tolerance(text):
    """``(tolerance, tolerance_pct)`` from "0.5" (file units) or "0.1%" (of body height):
    a finite number, not negative."""
    if text is None:
        return None, None
    s = str(text).strip()
    pct = s.endswith("%")
    try:
        value = float(s[:-1] if pct else s)
    except ValueError:
        raise InputError(f"'{shown(str(text), 60)}' is not a number of file units or a percentage like 0.1%",
                         field="--tolerance") from None
    if not math.isfinite(value):
        raise InputError(f"'{text}' is not a finite number", field="--tolerance")
    if value < 0:
        raise InputError("must not be negative", field="--tolerance")
    return (None, value) if pct else (value, None)


class ToleranceType(click.ParamType):
    """``diff --tolerance``: checked by :func:`parse_tolerance`, passed on as its text."""

    name = "tolerance"

    def convert(self, value, param, ctx):
        try:
            parse_tolerance(value)
        except InputError as e:
            self.fail(e.message, param, ctx)
        return value


def _read_map(path):
    """The joint map of the file ``path`` (None for None): ``{"a": "b"}`` or, as a
    retarget map file, ``{"map": {"a": "b"}}``; read strictly (``textinput.load_json``)."""
    if path is None:
        return None
    from mocapfit.body import MAP_KEYS
    from mocapfit.textinput import check_keys, load_json

    data = load_json(path, "map file")
    if isinstance(data, dict) and "map" in data:
        check_keys(data, MAP_KEYS, path)
        data = data["map"]
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise InputError('expected {"joint in A": "joint in B", ...}', path)
    return data


def run_diff(a, b, tolerance=None, map=None, skeleton_a=None, skeleton_b=None,
             ignore_frame_rate=False, ignore_frame_count=False):
    """Compare files ``a`` (reference) and ``b``; returns the JSON-ready comparison with
    ``"within_tolerance"``. ``tolerance``: file units, or a string "N%" of body height."""
    tol, tol_pct = parse_tolerance(tolerance)
    ma = load(a, **({"skeleton": skeleton_a} if skeleton_a else {}))
    mb = load(b, **({"skeleton": skeleton_b} if skeleton_b else {}))
    c = compare_motions(ma, mb, tolerance=tol, tolerance_pct=tol_pct, mapping=_read_map(map),
                        check_frame_count=not ignore_frame_count, check_frame_rate=not ignore_frame_rate)
    d = {"a": str(a), "b": str(b), **c.to_dict(),
         "units": ma.meters_per_unit, "mocapfit_version": __version__}
    d["summary"] = c.summary()
    return d


@click.command()
@click.argument("a", type=click.Path(dir_okay=False))
@click.argument("b", type=click.Path(dir_okay=False))
@click.option("--tolerance", "-t", default=None, metavar="T", type=ToleranceType(),
              help="Allowed max joint distance: file units of A (e.g. 0.05) or percent of A's body height "
                   "(e.g. 0.1%). Default: 1 mm when A's units are known, else 0.05% of its body height.")
@click.option("--json", "as_json", is_flag=True, help="Print the comparison as JSON on stdout.")
@click.option("--map", "map_path", default=None, metavar="MAP.json",
              help='Joint map {"joint in A": "joint in B"} for differently named skeletons '
                   "(default: same hierarchy by index, else matching names).")
@click.option("--skeleton-a", default=None, metavar="PATH", help="USD A: the Skeleton prim to read.")
@click.option("--skeleton-b", default=None, metavar="PATH", help="USD B: the Skeleton prim to read.")
@click.option("--ignore-frame-rate", is_flag=True, help="A different frame rate alone does not fail.")
@click.option("--ignore-frame-count", is_flag=True, help="A different frame count alone does not fail.")
@click.option("--top", default=5, show_default=True, help="Worst joints listed in the text output.")
@quiet_option
@click.pass_context
def diff(ctx, a, b, tolerance, as_json, map_path, skeleton_a, skeleton_b, ignore_frame_rate,
         ignore_frame_count, top):
    """Compare motions A (reference) and B in any formats: max and mean joint-position
    difference, per-joint worst, first differing frame, frame count and rate.

    Exit 0 when within the tolerance, 1 when they differ, 2 on bad input or a usage
    error (as diff(1)), so a script can tell "different" from "could not compare"."""
    try:
        d = run_diff(a, b, tolerance, map_path, skeleton_a, skeleton_b, ignore_frame_rate, ignore_frame_count)
    except MocapfitError as e:
        click.echo(f"mocapfit: error: {e}", err=True)
        ctx.exit(2)
    summary = d["summary"]
    if as_json:
        emit_json(d)
    else:
        click.echo(f"{a} vs {b}")
        for line in summary.splitlines():
            click.echo(f"  {line}")
        for j in sorted(d["joints"], key=lambda j: -j["max"])[:top]:
            click.echo(f"    {j['joint']:<28} max {j['max']:.6g} ({j['max_pct_height']:.4g} %) at frame {j['frame']}, "
                       f"mean {j['mean']:.6g}")
    ctx.exit(0 if d["within_tolerance"] else 1)
