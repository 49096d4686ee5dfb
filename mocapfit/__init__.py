"""mocapfit: motion-capture fitting, stitching and retargeting.

Conventions, stated once for the whole project
----------------------------------------------
* Quaternions are unit quaternions stored **scalar last**, ``(x, y, z, w)``, as
  scipy's ``Rotation.as_quat()``; arrays of them have shape ``(..., 4)``.
* ``quat.exp``/``quat.log`` map between unit quaternions and **full-angle rotation
  vectors** (``exp(v)`` rotates by ``|v|`` radians about ``v/|v|``, scipy's
  ``from_rotvec``).
* A displacement (warp) of a motion with J joints is an array ``(F, J+1, 3)``:
  slot 0 is the root translation offset, slot ``1 + j`` the rotation vector applied
  on the right of joint j's local rotation: ``q_j * exp(v_j)`` (docs/algorithm.md §1).
* Positions are in the file's own units unless a name says otherwise; times are
  frame indices (0-based) unless a name says seconds.
"""

__version__ = "0.1.0"

from .errors import InputError, MocapfitError  # noqa: E402


def lazy_names(package, public):
    """A module ``__getattr__`` (PEP 562) for the package named ``package`` that loads
    each name of ``public`` ({public name: "module" or "module:attribute"}, modules
    relative to the package) from that submodule when it is first asked for: the faces
    of the family packages (``mocapfit.stitch``, ``mocapfit.body``, ...) name their
    public names this way, so importing one name imports its module and not the family."""

    def __getattr__(name):
        if name not in public:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        import importlib

        module, _, attr = public[name].partition(":")
        return getattr(importlib.import_module(f".{module}", package), attr or name)

    return __getattr__


# Skeleton and Motion load numpy; they are resolved on first access so that
# `mocapfit --help`, the CLI's signal handler and `__version__` cost no numpy import.
__getattr__ = lazy_names(__name__, {"Skeleton": "skeleton", "Motion": "motion"})


__all__ = ["MocapfitError", "InputError", "Skeleton", "Motion", "__version__", "lazy_names"]
