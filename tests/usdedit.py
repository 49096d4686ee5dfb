"""A USD file mocapfit wrote whose stored channel values were then edited elsewhere (shared
by the USD reader's tests and the command line's)."""

import numpy as np
import pytest
from conftest import FIXTURES


def edited_channels_usd(path):
    """Write the fairmotion fixture to ``path`` (.usda), then change one frame's stored
    difference (frame 3, channel 5, by 5e5): every later frame's values shift, so they
    disagree with the animation. Returns the motion written. Skips without pxr."""
    pxr = pytest.importorskip("pxr")
    from mocapfit.formats import usd as U
    from mocapfit.formats.bvh import read_bvh

    m = read_bvh(FIXTURES / "fairmotion_sinusoidal.bvh")
    U.write_usd(m, path)
    stage = pxr.Usd.Stage.Open(str(path))
    attr = stage.GetPrimAtPath(U.ANIMATION_PATH).GetAttribute(U.VALUES_ATTR)
    v = np.array(attr.Get(3))
    v[4] += 5e5
    attr.Set(pxr.Vt.DoubleArray.FromNumpy(v), 3)
    stage.GetRootLayer().Save()
    return m
