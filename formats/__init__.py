"""File formats: BVH and USD in and out of the core model, chosen by extension.

``atomic`` (atomic output) needs no numpy; the readers and writers (``io``, ``bvh``,
``usd``, ``channels``) load it, so ``io``'s names are resolved on first access (PEP
562): ``from mocapfit.formats.atomic import ...`` costs the CLI's start-up nothing.
"""

from .atomic import atomic_output

_LAZY = {"load_motion": "io", "save_motion": "io", "BVH_EXTENSIONS": "io", "USD_EXTENSIONS": "io"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["load_motion", "save_motion", "atomic_output", "BVH_EXTENSIONS", "USD_EXTENSIONS"]
