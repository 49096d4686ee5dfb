"""File formats: BVH and USD in and out of the core model, chosen by extension.

``io`` (load, save and read back by extension) over ``bvh`` and ``usd``, which share
``channels`` (BVH channel layout, Euler angles) and ``atomic`` (atomic output).
"""

from .atomic import atomic_output
from .io import BVH_EXTENSIONS, USD_EXTENSIONS, load_motion, save_motion

__all__ = ["load_motion", "save_motion", "atomic_output", "BVH_EXTENSIONS", "USD_EXTENSIONS"]
