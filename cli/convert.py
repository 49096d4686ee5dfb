"""``mocapfit convert``: BVH and USD in any direction."""

import click

from mocapfit.formats import save_motion

from .common import load, log, parse_units, units_option, with_units


@click.command()
@click.argument("src", type=click.Path(dir_okay=False))
@click.argument("dst", type=click.Path(dir_okay=False))
@units_option
@click.option("--skeleton", default=None, metavar="PATH", help="USD input: the Skeleton prim to read.")
def convert(src, dst, units, skeleton):
    """Convert SRC to DST; formats by extension (.bvh, .usda, .usdc, .usdz)."""
    options = {"skeleton": skeleton} if skeleton else {}
    motion = with_units(load(src, **options), parse_units(units))
    save_motion(motion, dst)
    log(f"wrote {dst} ({motion.num_frames} frames, {motion.num_joints} joints)")
