"""Blend weights shared by the stitch (its crossfade and the warp's fade-out) and the
fitter (locality windows, the exact pass's fade)."""

import numpy as np


def smootherstep(x):
    """6x⁵ − 15x⁴ + 10x³ of ``x`` (any shape, dimensionless) clipped to [0, 1]: 0 at 0, 1
    at 1, with zero first and second derivatives at both ends (a C² ramp). Returns an
    array of ``x``'s shape."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)
