"""Pictures of motions with pyvista (extra ``render``): thumbnails, GIFs, plots.

Used by the CLI; the core never imports it. pyvista is imported lazily, on the first
picture, so ``from mocapfit.render import thumbnail`` is cheap and works without it
(the call then raises MissingExtraError naming the extra).

    thumbnail(motions, path, *, labels, frames, around, highlight, contacts, trajectories, size)
    animation(motions, path, *, fps, size)
    plot_levels(fit_report, path)
    plot_curves({name: (F,) array}, path, *, title, ylabel, highlight)

Colours are fixed per position: the first motion (or curve) is blue, the second
orange, then green, purple, red (``mocapfit.render.scene.COLOURS``).
"""

from .pictures import animation, strip_frames, thumbnail
from .plots import plot_curves, plot_levels

__all__ = ["thumbnail", "animation", "plot_levels", "plot_curves", "strip_frames"]
