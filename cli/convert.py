"""``mocapfit convert``: BVH and USD in any direction."""

from pathlib import Path

import click

from mocapfit.errors import MocapfitError
from mocapfit.formats import save_motion

from .common import (
    emit_json, ensure_units, job_outputs, load, log, parse_units, quiet_option, units_option, with_units
)
from .render import thumbnail_option, write_thumbnail


@click.command()
@click.argument("src", type=click.Path(dir_okay=False))
@click.argument("dst", type=click.Path(dir_okay=False))
@units_option
@click.option("--skeleton", default=None, metavar="PATH", help="USD input: the Skeleton prim to read.")
@thumbnail_option
@click.option("--json", "as_json", is_flag=True, help="Print what was written (frames, joints, fps, units) "
                                                     "as JSON on stdout.")
@quiet_option
def convert(src, dst, units, skeleton, thumbnail, as_json):
    """Convert SRC to DST; formats by extension (.bvh, .usda, .usdc, .usdz)."""
    parse_units(units)  # a bad --units is a usage error (exit 2) before any work
    report = run_convert(src, dst, units=units, skeleton=skeleton, thumbnail=thumbnail, quiet=True)
    log(f"wrote {dst} ({report['frames']} frames, {report['joints']} joints)"
        + (f" and {thumbnail}" if thumbnail else ""))
    if as_json:
        emit_json(report)


def run_convert(src, dst, units=None, skeleton=None, thumbnail=None, quiet=False):
    """Convert ``src`` to ``dst`` (formats by extension); ``units``: a --units name or
    metres per unit; ``thumbnail``: also write a filmstrip PNG there. Both outputs are
    one transaction (neither exists after a failure). Returns a JSON-ready summary of
    what was written."""
    try:
        mpu = parse_units(None if units is None else str(units))
    except click.BadParameter as e:
        raise MocapfitError(f"units: {e.message}") from None
    with job_outputs([dst], thumbnail=thumbnail, inputs=[src], quiet=quiet) as out:
        options = {"skeleton": skeleton} if skeleton else {}
        motion = ensure_units(with_units(load(src, **options), mpu), [dst])
        save_motion(motion, out.temp(dst), name=dst)
        report = {"input": str(src), "output": str(dst), "frames": motion.num_frames, "joints": motion.num_joints,
                  "fps": motion.nominal_fps, "meters_per_unit": motion.meters_per_unit}
        if thumbnail:
            report["thumbnail"] = write_thumbnail(thumbnail, [motion], out=out, labels=[Path(dst).name])["path"]
    return report
