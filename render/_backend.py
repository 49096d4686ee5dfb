"""Lazy, off-screen pyvista.

VTK's Linux wheels (9.4 and later) pick their OpenGL window at run time: X when a
display is reachable, else EGL (Mesa's software rasteriser on a machine without a
GPU). Without a display VTK still tries X first and logs a warning, so when no
DISPLAY is set we ask for EGL directly.
"""

import os

from mocapfit.errors import MissingExtraError, MocapfitError

_PV = None


def pyvista():
    """The pyvista module, configured for off-screen rendering; MissingExtraError
    naming the ``render`` extra when it is not installed."""
    global _PV
    if _PV is not None:
        return _PV
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    try:
        import pyvista as pv
    except ImportError:
        raise MissingExtraError("Rendering", "render", "pyvista") from None
    pv.OFF_SCREEN = True
    try:  # VTK's own warnings (e.g. about the window system) are not the user's business
        from vtkmodules.vtkCommonCore import vtkLogger, vtkObject

        vtkObject.GlobalWarningDisplayOff()
        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    except Exception:  # pragma: no cover - older VTK
        pass
    _PV = pv
    return pv


def new_plotter(size, multi_samples=None):
    """An off-screen Plotter of ``size`` (width, height) pixels; a MocapfitError that
    says what to install when no OpenGL context can be made. multi_samples: MSAA
    samples (None: pyvista's default; 1 turns it off, about twice as fast with Mesa's
    software rasteriser)."""
    pv = pyvista()
    try:
        pl = pv.Plotter(off_screen=True, window_size=[int(size[0]), int(size[1])])
    except Exception as e:  # pragma: no cover - depends on the machine
        raise MocapfitError(f"cannot open an off-screen OpenGL window ({e}); {_HINT}") from None
    if multi_samples is not None:  # before the first render, which makes the window
        pl.ren_win.SetMultiSamples(0 if multi_samples <= 1 else int(multi_samples))
    return pl


_HINT = (
    "off-screen rendering needs Mesa's EGL (Debian: apt-get install libegl1 libegl-mesa0 "
    "libgl1-mesa-dri) or an X display"
)


def snapshot(plotter):
    """Render and return the image as a (H, W, 3) uint8 array, top row first."""
    try:
        plotter.render()  # pyvista renders by itself only the first picture
        img = plotter.screenshot(return_img=True)
    except Exception as e:  # pragma: no cover - depends on the machine
        raise MocapfitError(f"off-screen rendering failed ({e}); {_HINT}") from None
    return img[..., :3].copy()


def world_to_pixel(renderer, points):
    """Image (column, row) of world points ``(N, 3)`` through the renderer's camera,
    using VTK's own world-to-display transform; row 0 is the top of the image."""
    import numpy as np

    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    height = renderer.GetRenderWindow().GetSize()[1]
    out = np.empty((len(pts), 2))
    for i, p in enumerate(pts):
        renderer.SetWorldPoint(p[0], p[1], p[2], 1.0)
        renderer.WorldToDisplay()
        x, y, _ = renderer.GetDisplayPoint()
        out[i] = (x, height - 1 - y)
    return out
