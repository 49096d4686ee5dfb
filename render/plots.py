"""Line plots as PNG: the fitter's error per level, and per-frame curves (foot sliding,
joint acceleration) of an output against a crossfade.

Drawn with pyvista's 2-D charts (VTK's chart module), so plots need nothing beyond
the ``render`` extra and share its off-screen window; curve i has the colour of
motion i in the thumbnails.
"""

import numpy as np

from mocapfit.errors import MocapfitError

from ._backend import new_plotter, pyvista, snapshot
from .pictures import write_png
from .scene import HIGHLIGHT_BACKGROUND, colour

PLOT_SIZE = (800, 450)


def _chart(title, xlabel, ylabel):
    pv = pyvista()
    ch = pv.Chart2D()
    ch.title = title
    ch.x_label = xlabel
    ch.y_label = ylabel
    return ch


def _save(chart, path, size):
    pl = new_plotter(size)
    try:
        pl.set_background("white")
        pl.add_chart(chart)
        img = snapshot(pl)
    finally:
        pl.close()
    write_png(path, img)
    return img


def plot_levels(report, path, *, size=PLOT_SIZE):
    """Plot the fitter's max and mean constraint error per level from its report dict
    (``report["levels"]``: dicts with ``level``, ``max_error``, ``mean_error``; optional
    ``report["tolerance"]`` and ``report["units"]``). The error axis is logarithmic when
    the errors span more than a factor of 20. Returns a summary dict."""
    try:
        levels = report["levels"]
        x = np.array([float(lv["level"]) for lv in levels])
        mx = np.array([float(lv["max_error"]) for lv in levels])
        mean = np.array([float(lv.get("mean_error", np.nan)) for lv in levels])
    except (KeyError, TypeError, ValueError) as e:
        raise MocapfitError(f"fit report has no usable 'levels' list ({e})") from None
    if len(x) == 0:
        raise MocapfitError("fit report has no levels to plot")
    units = report.get("units") or "file units"
    ch = _chart("Constraint error per level", "level", f"error ({units})")
    positive = np.concatenate([mx, mean[np.isfinite(mean)]])
    tol = report.get("tolerance")
    if tol is not None:
        positive = np.append(positive, float(tol))
    log = bool(np.all(positive > 0) and positive.max() / positive.min() > 20)
    if tol is not None:
        ch.line([x.min(), x.max()] if len(x) > 1 else [x[0] - 0.5, x[0] + 0.5], [float(tol)] * 2,
                color=(0.45, 0.45, 0.45), width=1.5, style="--", label="tolerance")
    ch.line(x, mx, color=colour(0), width=2.5, label="max")
    ch.scatter(x, mx, color=colour(0), size=9, style="o")
    if np.isfinite(mean).any():
        ch.line(x, mean, color=colour(1), width=2.5, label="mean")
        ch.scatter(x, mean, color=colour(1), size=9, style="d")
    ch.x_axis.tick_locations = [float(v) for v in x]
    ch.x_axis.tick_labels = [str(int(v)) if float(v).is_integer() else str(v) for v in x]
    if log:
        ch.y_axis.log_scale = True
    _save(ch, path, size)
    return {"path": str(path), "levels": len(x), "log_scale": log}


def plot_curves(curves, path, *, title, ylabel, highlight=None, xlabel="frame", size=PLOT_SIZE):
    """Plot per-frame curves ``{name: (F,) array}`` against frame index; curve i drawn
    in the colour of motion i. highlight: (start, end) frames (end exclusive) shaded,
    e.g. the transition. Returns a summary dict with each curve's max."""
    if not curves:
        raise MocapfitError("no curves to plot")
    ch = _chart(title, xlabel, ylabel)
    arrays = {}
    for name, y in curves.items():
        y = np.asarray(y, dtype=float).reshape(-1)
        if y.size == 0:
            raise MocapfitError(f"curve '{name}' is empty")
        arrays[str(name)] = y
    finite = np.concatenate([y[np.isfinite(y)] for y in arrays.values()])
    ymax = float(finite.max()) if finite.size else 1.0
    ymin = min(0.0, float(finite.min())) if finite.size else 0.0
    if highlight is not None:
        hs, he = float(highlight[0]), float(highlight[1]) - 1
        top = ymax + 0.05 * (ymax - ymin or 1.0)
        # (VTK draws no area through only two x values.)
        ch.area([hs, (hs + he) / 2, he], [ymin] * 3, [top] * 3, color=HIGHLIGHT_BACKGROUND, label="transition")
    for i, (name, y) in enumerate(arrays.items()):
        x = np.arange(len(y), dtype=float)
        ok = np.isfinite(y)
        ch.line(x[ok], y[ok], color=colour(i), width=2.0, label=name)
    _save(ch, path, size)
    return {"path": str(path), "curves": {k: float(np.nanmax(v)) for k, v in arrays.items()}}
