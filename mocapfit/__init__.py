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
  on the right of joint j's local rotation: ``q_j * exp(v_j)`` (ALGORITHM.md §1).
* Positions are in the file's own units unless a name says otherwise; times are
  frame indices (0-based) unless a name says seconds.
"""

__version__ = "0.1.0"

from .errors import MocapfitError, InputError  # noqa: E402
from .skeleton import Skeleton  # noqa: E402
from .motion import Motion  # noqa: E402

__all__ = ["MocapfitError", "InputError", "Skeleton", "Motion", "__version__"]
