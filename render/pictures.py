"""Filmstrip thumbnails (PNG) and animations (GIF, MP4) of one or more motions."""

import time
from pathlib import Path

import numpy as np

from mocapfit.errors import MocapfitError
from mocapfit.formats.atomic import atomic_output
from mocapfit.motion import Motion

from .scene import BACKGROUND, Stage, colour, darker

SEPARATOR = (0.55, 0.55, 0.55)


def _as_list(motions):
    return [motions] if isinstance(motions, Motion) else list(motions)


def strip_frames(num_frames, count, *, around=None, highlight=None, fps=30.0):
    """Frame indices of a filmstrip: ``count`` evenly spaced over the whole motion, or,
    with ``around``/``highlight``, spanning the transition and as much again around it
    (without a highlight, one second centred on ``around``)."""
    F = int(num_frames)
    count = max(1, min(int(count), F))
    if around is None and highlight is None:
        return np.unique(np.linspace(0, F - 1, count).round().astype(int))
    if highlight is not None:
        hs, he = int(highlight[0]), int(highlight[1])
        centre = (hs + he - 1) / 2 if around is None else float(around)
        span = max(2 * (he - hs), count - 1)
    else:
        centre = float(around)
        span = max(int(round(fps)), count - 1)
    if count == 1:
        return np.array([int(np.clip(round(centre), 0, F - 1))])
    span = min(span, F - 1)
    start = int(round(np.clip(centre - span / 2, 0, F - 1 - span)))
    return np.unique(np.linspace(start, start + span, count).round().astype(int))


def write_png(path, image, palette=True):
    """Write an RGB image as PNG, atomically; palette=True stores it as 255 colours
    (a third of the bytes, no visible change on these flat-shaded pictures)."""
    from PIL import Image

    im = Image.fromarray(np.ascontiguousarray(image[..., :3]))
    if palette:
        im = im.quantize(colors=255, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    with atomic_output(path) as tmp:
        im.save(tmp, format="PNG", optimize=True)


def thumbnail(motions, path, *, labels=None, frames=None, around=None, highlight=None, contacts=None,
              trajectories=True, size=(1280, 480), camera="follow"):
    """Write a filmstrip PNG of one motion, or an overlay of several, to ``path``.

    motions: a Motion or a list of them (1: N poses of it; 2+: all drawn together at the
        same frame index, in contrasting colours, clip i always in COLOURS[i]).
    frames: number of poses (panels), default 8 (fewer for short clips); around: a frame
        to centre the strip on; highlight: (start, end) frames of a transition, end
        exclusive: those panels get a tinted background (and the strip centres on them).
    contacts: foot plants, objects with ``.point`` (a column of
        ``world_positions(include_end_sites=True)``), ``.start``, ``.end`` (exclusive) and
        ``.position (3,)``: a disc on the ground, dark while the plant holds.
    trajectories: draw the root's path on the ground and the End Sites' trails.
    size: (width, height) of the whole image in pixels; camera: "follow" (each panel
        centred on the pose, all at one scale) or "fixed" (one view of the whole motion).
    Frames are the first motion's indices. Returns a summary dict (path, frames,
    size, seconds).
    """
    t0 = time.perf_counter()
    motions = _as_list(motions)
    if not motions:
        raise MocapfitError("nothing to render: no motions given")
    width, height = int(size[0]), int(size[1])
    if width < 16 or height < 16:
        raise MocapfitError(f"image size {width}x{height} is too small")
    F = motions[0].num_frames
    count = 8 if frames is None else int(frames)
    if count < 1:
        raise MocapfitError("a filmstrip needs at least one frame")
    if around is not None and not 0 <= int(around) < F:
        raise MocapfitError(f"--around frame {around} is outside the motion's 0..{F - 1}")
    if highlight is not None and not (0 <= int(highlight[0]) < int(highlight[1]) <= F):
        raise MocapfitError(f"highlight {tuple(highlight)} is not a frame range inside 0..{F}")
    chosen = strip_frames(F, count, around=around, highlight=highlight, fps=motions[0].fps or 30.0)
    n = len(chosen)
    edges = np.linspace(0, width, n + 1).round().astype(int)
    panel_w = int(np.diff(edges).max())
    spacing = int(np.diff(chosen).min()) if n > 1 else 2 * int(round(motions[0].fps or 30))
    stage = Stage(motions, (panel_w, height), labels=None, contacts=contacts, highlight=highlight,
                  trajectories=trajectories, camera=camera, fit_frames=chosen,
                  trail_frames=max(1, min(spacing // 2, int(round(0.4 * (motions[0].fps or 30))))))
    image = np.empty((height, width, 3), dtype=np.uint8)
    try:
        for i, f in enumerate(chosen):
            stage.show(f)
            shot = stage.snapshot()
            w = edges[i + 1] - edges[i]
            off = (panel_w - w) // 2
            image[:, edges[i]:edges[i + 1]] = shot[:, off:off + w]
    finally:
        stage.close()
    sep = (np.array(SEPARATOR) * 255).astype(np.uint8)
    for x in edges[1:-1]:
        image[:, x - 1:x + 1] = sep
    if labels:
        image = _draw_labels(image, labels)
    write_png(path, image)
    return {"path": str(path), "frames": [int(f) for f in chosen], "size": [width, height],
            "seconds": round(time.perf_counter() - t0, 3)}


def _draw_labels(image, labels):
    """The clips' names bottom left, across panels, each in its clip's colour."""
    from PIL import Image, ImageDraw, ImageFont

    im = Image.fromarray(image)
    draw = ImageDraw.Draw(im)
    size = max(11, min(16, image.shape[0] // 30))
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: a fixed bitmap font
        font = ImageFont.load_default()
    lines = [str(t) for t in labels]
    widths = [draw.textlength(t, font=font) for t in lines]
    pad, step = 4, size + 3
    top = image.shape[0] - 3 - 2 * pad - step * len(lines)
    box = (2, top, 2 + 2 * pad + int(max(widths)), image.shape[0] - 3)
    draw.rectangle(box, fill=tuple(int(255 * c) for c in BACKGROUND), outline=(160, 160, 160))
    for i, t in enumerate(lines):
        rgb = tuple(int(255 * c) for c in darker(colour(i), 0.1))
        draw.text((2 + pad, top + pad + step * i), t, font=font, fill=rgb)
    return np.asarray(im)


def animation(motions, path, *, fps=None, size=(640, 480), labels=None, contacts=None, highlight=None,
              trajectories=True, camera="follow", frames=None, on_frame=None):
    """Write an animation of the motions to ``path``: GIF, or MP4 when the name ends in
    .mp4 (needs imageio-ffmpeg). The camera follows the root (camera="fixed": one view
    of everything). fps: output frames per second (default: the motion's, at most 25
    for GIF, 30 for MP4); the motion is resampled by nearest frame. frames: (start, end)
    range of the first motion's frames to show, end exclusive (default all).
    on_frame: None, or a callable given (frames drawn so far, frames in all) after each
    frame, for a progress bar. Returns a summary dict (path, frames written, fps, seconds)."""
    t0 = time.perf_counter()
    motions = _as_list(motions)
    if not motions:
        raise MocapfitError("nothing to render: no motions given")
    kind = Path(path).suffix.lower()
    if kind not in (".gif", ".mp4"):
        raise MocapfitError(f"{path}: animations are .gif or .mp4, not '{kind or '(none)'}'")
    if kind == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise MocapfitError(f"{path}: MP4 output needs the 'imageio-ffmpeg' package "
                                "(pip install imageio-ffmpeg), or write a .gif") from None
    src = motions[0]
    src_fps = src.fps or 30.0
    out_fps = float(fps) if fps else min(src_fps, 25.0 if kind == ".gif" else 30.0)
    if out_fps <= 0:
        raise MocapfitError("fps must be positive")
    lo, hi = (0, src.num_frames) if frames is None else (int(frames[0]), int(frames[1]))
    if not 0 <= lo < hi <= src.num_frames:
        raise MocapfitError(f"frame range {lo}..{hi} is not inside 0..{src.num_frames}")
    # Output frame k shows the source frame nearest to time k / out_fps.
    n_out = int(np.floor((hi - 1 - lo) / src_fps * out_fps + 1e-9)) + 1
    chosen = np.minimum(lo + np.round(np.arange(n_out) * src_fps / out_fps).astype(int), hi - 1)
    stage = Stage(motions, size, labels=labels, contacts=contacts, highlight=highlight,
                  trajectories=trajectories, camera=camera, fit_frames=chosen[:: max(1, len(chosen) // 200)],
                  trail_frames=int(round(0.5 * src_fps)), centre_on="root", future_trails=False, margin=1.2,
                  multi_samples=1)  # a GIF's palette hides what MSAA would smooth; twice the speed
    def images():
        for k, f in enumerate(chosen):
            yield _frame(stage, f)
            if on_frame is not None:
                on_frame(k + 1, len(chosen))

    try:
        with atomic_output(path) as tmp:
            if kind == ".gif":
                _write_gif(tmp, images(), out_fps)
            else:
                _write_mp4(tmp, images(), out_fps)
    finally:
        stage.close()
    return {"path": str(path), "frames": int(n_out), "fps": out_fps,
            "source_frames": [int(chosen[0]), int(chosen[-1])],
            "seconds": round(time.perf_counter() - t0, 3)}


def _frame(stage, f):
    stage.show(f)
    return stage.snapshot()


def _write_gif(path, images, fps):
    from PIL import Image

    # Pillow keeps every frame until it writes; a palette image is a third of RGB.
    frames = [Image.fromarray(img).quantize(colors=255, method=Image.Quantize.FASTOCTREE) for img in images]
    if not frames:
        raise MocapfitError("no frames to write")
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:], loop=0,
                   duration=int(round(1000.0 / fps)), disposal=1, optimize=False)


def _write_mp4(path, images, fps):
    import imageio.v2 as iio2

    writer = iio2.get_writer(path, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                             macro_block_size=2)
    try:
        for img in images:
            writer.append_data(img)
    finally:
        writer.close()
