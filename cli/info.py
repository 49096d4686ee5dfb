"""``mocapfit info``: what a motion file holds."""

import click

from mocapfit.body import body_height as analysis_body_height
from mocapfit.body import up_axis_index
from mocapfit.formats import USD_EXTENSIONS

from .common import emit_json, load, quiet_option


def describe(motion, path):
    """A JSON-ready summary of a motion."""
    skel = motion.skeleton
    pos = motion.world_positions(include_end_sites=True)
    up = up_axis_index(motion, pos)
    height = analysis_body_height(motion, pos, up)
    return {
        "file": str(path),
        "frames": motion.num_frames,
        "fps": motion.nominal_fps,
        "frame_time": str(motion.frame_time) if motion.frame_time.denominator != 1 else int(motion.frame_time),
        "frame_time_seconds": float(motion.frame_time),
        "duration_seconds": motion.duration,
        "joints": [
            {"name": n, "parent": (skel.names[p] if p >= 0 else None), "channels": list(c)}
            for n, p, c in zip(skel.names, skel.parents, skel.channels)
        ],
        "num_joints": skel.num_joints,
        "num_end_sites": len(skel.end_site_parents),
        "num_channels": sum(len(c) for c in skel.channels),
        "rotation_orders": sorted(set(o for o in skel.rotation_orders() if o)),
        "up_axis": motion.up_axis or "XYZ"[up],
        "up_axis_source": "file" if motion.up_axis else "estimated",
        "body_height": height,
        "meters_per_unit": motion.meters_per_unit,
    }


@click.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option("--skeleton", default=None, metavar="PATH", help="USD: the Skeleton prim to read.")
@quiet_option
def info(file, as_json, skeleton):
    """Show joints, frames, frame rate, channel layout, up axis and body height of FILE."""
    options = {"skeleton": skeleton} if skeleton else {}
    d = describe(load(file, **options), file)
    if str(file).lower().endswith(USD_EXTENSIONS):
        from mocapfit.formats.usd import list_skeletons

        d["skeletons"] = list_skeletons(file, skeleton)
    if as_json:
        emit_json(d)
        return
    units = f"{d['meters_per_unit']} m per unit" if d["meters_per_unit"] else "units unknown (BVH)"
    click.echo(f"{d['file']}")
    click.echo(f"  frames      {d['frames']} at {d['fps']:g} fps ({d['duration_seconds']:.3f} s, frame time {d['frame_time_seconds']:.7g} s)")
    click.echo(f"  joints      {d['num_joints']} ({d['num_end_sites']} End Sites), {d['num_channels']} channels, rotation orders {', '.join(d['rotation_orders']) or '-'}")
    click.echo(f"  up axis     {d['up_axis']} ({d['up_axis_source']})")
    click.echo(f"  body height {d['body_height']:.4g} file units; {units}")
    for sk in d.get("skeletons", []):
        anim = f"animation {sk['animation']} ({sk['time_samples']} samples)" if sk["animation"] else "no animation"
        click.echo(f"  skeleton  {'*' if sk['selected'] else ' '} {sk['path']}: {sk['joints']} joints, {anim}")
    for j in d["joints"]:
        click.echo(f"    {j['name']:<24} parent {str(j['parent']):<24} {' '.join(j['channels'])}")
