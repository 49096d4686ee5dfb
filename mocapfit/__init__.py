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

# Skeleton and Motion load numpy; they are resolved on first access (PEP 562) so that
# `mocapfit --help`, the CLI's signal handler and `__version__` cost no numpy import.
_LAZY = {"Skeleton": "skeleton", "Motion": "motion"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["MocapfitError", "InputError", "Skeleton", "Motion", "__version__"]
