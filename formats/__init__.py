"""File formats: BVH and USD in and out of the core model, chosen by extension."""

from .io import load_motion, save_motion, atomic_output, BVH_EXTENSIONS, USD_EXTENSIONS

__all__ = ["load_motion", "save_motion", "atomic_output", "BVH_EXTENSIONS", "USD_EXTENSIONS"]
