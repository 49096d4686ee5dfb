"""``mocapfit render``: filmstrip PNGs, overlays and GIF/MP4 animations of motions.

Other commands add ``--thumbnail OUT.png`` with :data:`thumbnail_option` and call
:func:`write_thumbnail` (pyvista is imported only when a picture is asked for).
"""

from pathlib import Path

import click

from mocapfit.errors import MocapfitError

from .common import Progress, check_extras, emit_json, fps_type, load, log, quiet_option

PICTURE_KINDS = (".png",)
ANIMATION_KINDS = (".gif", ".mp4")


def parse_size(text, default):
    """(width, height) from "WxH" (e.g. 1280x480); ``default`` for None."""
    if text is None:
        return default
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"'{text}' is not WIDTHxHEIGHT, e.g. 1280x480", param_hint="--size") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise click.BadParameter(f"{w}x{h}: each side must be 16 to 8192 pixels", param_hint="--size")
    return w, h


def parse_range(text, option="--highlight"):
    """(start, end) from "START:END" (end exclusive); None for None."""
    if text is None:
        return None
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise click.BadParameter(f"'{text}' is not START:END frame numbers", param_hint=option) from None
    if not 0 <= a < b:
        raise click.BadParameter(f"'{text}': need 0 <= START < END", param_hint=option)
    return a, b


def run_render(inputs, output, *, frames=None, around=None, size=None, fps=None, highlight=None,
               camera="follow", trajectories=True, labels=None, load_options=None):
    """Render the motion files ``inputs`` (one: a filmstrip; several: overlaid in
    contrasting colours; a single path is one input) to ``output``: .png filmstrip,
    .gif or .mp4 animation. size: (width, height) or None for the default of the kind;
    highlight: (start, end). Returns the JSON-ready summary."""
    from mocapfit import render
    from mocapfit.formats.atomic import check_outputs

    inputs = [str(inputs)] if isinstance(inputs, (str, Path)) else [str(p) for p in inputs]
    if not inputs:
        raise MocapfitError("render needs at least one input motion")
    kind = Path(output).suffix.lower()
    if kind not in PICTURE_KINDS + ANIMATION_KINDS:
        raise MocapfitError(f"{output}: output must end in .png (filmstrip), .gif or .mp4 (animation)")
    check_extras(inputs, [output])  # pyvista, Pillow (imageio-ffmpeg, usd-core) before any file is read
    check_outputs([output], inputs)  # its folder, its name, not an input: before any work
    motions = [load(p, **(load_options or {})) for p in inputs]
    labels = list(labels) if labels else [Path(p).stem for p in inputs]
    if kind in PICTURE_KINDS:
        summary = render.thumbnail(motions, output, labels=labels, frames=frames, around=around,
                                   highlight=highlight, trajectories=trajectories, size=size or (1280, 480),
                                   camera=camera)
    else:
        if frames is not None or around is not None:
            raise MocapfitError("--frames and --around choose filmstrip poses; they do not apply to animations")
        with Progress(1, f"render {Path(output).name}") as bar:
            def on_frame(done, total):
                bar.total = total
                bar.set(done, what="frames")

            summary = render.animation(motions, output, fps=fps, size=size or (640, 480), labels=labels,
                                       highlight=highlight, trajectories=trajectories, camera=camera,
                                       on_frame=on_frame)
    summary["inputs"] = inputs
    return summary


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False), metavar="IN [IN2 ...]")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), metavar="OUT",
              help="OUT.png: a filmstrip; OUT.gif or OUT.mp4 (needs imageio-ffmpeg): an animation.")
@click.option("--frames", type=click.IntRange(1, 64), default=None, metavar="N",
              help="Poses in the filmstrip (default 8).")
@click.option("--around", type=click.IntRange(0), default=None, metavar="FRAME",
              help="Centre the filmstrip on this frame (one second around it, or the --highlight range).")
@click.option("--highlight", default=None, metavar="START:END",
              help="Frames of a transition (END exclusive), drawn on a tinted background.")
@click.option("--size", default=None, metavar="WxH", help="Image size in pixels (default 1280x480; GIF 640x480).")
@click.option("--fps", type=fps_type(), default=None,
              help="Animation frame rate (default the motion's, at most 25 for GIF, 30 for MP4).")
@click.option("--camera", type=click.Choice(["follow", "fixed"]), default="follow", show_default=True,
              help="follow: centred on the character; fixed: one view of the whole motion.")
@click.option("--no-trajectories", is_flag=True, help="Leave out the root path and the End Site trails.")
@click.option("--label", "labels", multiple=True, metavar="TEXT",
              help="Name of each input in the picture, in order (default the file names).")
@click.option("--skeleton", default=None, metavar="PATH", help="USD input: the Skeleton prim to read.")
@click.option("--json", "json_out", is_flag=True, help="Print the summary as JSON on stdout.")
@quiet_option
def render(inputs, output, frames, around, highlight, size, fps, camera, no_trajectories, labels, skeleton,
           json_out):
    """Draw IN (and IN2 ... overlaid) as a filmstrip PNG or a GIF/MP4 animation.

    One input: N evenly spaced poses (or the poses around --around / --highlight).
    Several: drawn together at the same frame, in contrasting colours (blue, orange,
    green, ...). The skeleton is drawn as tubes and joint spheres over a gridded
    ground, with the root's path and the End Sites' trails.
    """
    summary = run_render(inputs, output, frames=frames, around=around, size=parse_size(size, None),
                         fps=fps, highlight=parse_range(highlight), camera=camera,
                         trajectories=not no_trajectories, labels=labels,
                         load_options={"skeleton": skeleton} if skeleton else None)
    what = f"{len(summary['frames'])} poses" if isinstance(summary["frames"], list) else f"{summary['frames']} frames"
    log(f"wrote {output} ({what}, {summary['seconds']:.2f} s)")
    if json_out:
        emit_json(summary)


# -- for other commands' --thumbnail ------------------------------------------------------
def _check_png(ctx, param, value):
    if value is not None and Path(value).suffix.lower() != ".png":
        raise click.BadParameter(f"'{value}': the thumbnail is a PNG; name it .png", param_hint="--thumbnail")
    return value


thumbnail_option = click.option(
    "--thumbnail", "thumbnail", default=None, type=click.Path(dir_okay=False), metavar="OUT.png",
    callback=_check_png,
    help="Also write a filmstrip PNG of the result (needs the render extra: pyvista).",
)


def write_thumbnail(path, motions, out, **options):
    """Write ``mocapfit.render.thumbnail(motions, path, **options)``, for the
    ``--thumbnail`` option of fit, stitch, retarget and convert, into ``out.temp(path)``
    (``out``: the job's ``formats.atomic.Outputs``, which renames and logs it). Returns the
    summary (its "path" is ``path``)."""
    from mocapfit.render import thumbnail

    if Path(path).suffix.lower() != ".png":
        raise MocapfitError(f"{path}: --thumbnail writes a PNG; name it .png")
    summary = thumbnail(motions, out.temp(path), **options)
    summary["path"] = str(path)
    return summary
