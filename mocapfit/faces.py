"""Package faces: a family's public names, each imported from its module on first use.

A family package (``mocapfit.body``, ``mocapfit.fitting``, …) is imported from outside
only through its ``__init__``. Its ``__getattr__`` (PEP 562) comes from
:func:`lazy_names`, so ``from mocapfit.ground import contact_mask`` imports the
contacts module and not the plants, and a family's modules never import one another
through their own face.
"""

import importlib


def lazy_names(package, public):
    """A module ``__getattr__`` for the package named ``package`` that loads each name
    of ``public`` ({public name: "module" or "module:attribute"}, modules relative to the
    package) from that submodule when it is first asked for."""

    def __getattr__(name):
        if name not in public:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module, _, attr = public[name].partition(":")
        return getattr(importlib.import_module(f".{module}", package), attr or name)

    return __getattr__
