"""UsdSkel reader and writer (``pxr`` from usd-core, imported lazily).

The public face of USD support: callers import from here, and the work is done in
modules of one job each, so that a change to reading cannot disturb the bytes written
and the export child's protocol sits in one place. Where each part lives:

- ``usd.layout``: the prim paths, customData key, channel-values attribute and format
  version that the writer and the reader share.
- ``usd.build``: ``build_stage`` (the stage written, described in its module doc) and
  ``joint_paths``.
- ``usd.export``: ``write_usd``, the export in this process or by a child process
  (``_call_in_child`` / ``_child_main``, stoppable by SIGTERM and Ctrl-C) and
  ``check_written``.
- ``usd.inspect``: ``list_skeletons`` (and the skeleton table a read selects from),
  ``validate_usd``.
- ``usd.read``: ``read_usd``, the lossless and generic readings, local transforms from
  UsdSkel's world transforms (what a read accepts: its module doc).
- ``usd.checks``: the checks of what a stage holds before it is used, the frame times
  and the read bounds (``READ_MAX_FRAMES``, ``READ_MAX_JOINT_FRAMES``), our customData.
- ``usd.pxr``: the lazy pxr import, opening a stage, an attribute's time samples and
  samples (from the root layer where it holds the one opinion), USD's diagnostics kept
  off the terminal, values from a file as message text.

The constants below are the same objects as in their modules, for reading. The export
child's tunables (``usd.export.IN_PROCESS_EXPORT_SECONDS``) are not re-exported: a
setting is read where it lives, and a copy here would take a change without effect.
"""

from .build import build_stage, joint_paths
from .checks import MAX_SCALE, READ_MAX_FRAMES, READ_MAX_JOINT_FRAMES
from .export import EXPORT_STARTED_FIFO_ENV, check_written, write_usd
from .inspect import list_skeletons, validate_usd
from .layout import (
    ANIMATION_PATH, CUSTOM_KEY, DEFAULT_METERS_PER_UNIT, FORMAT_VERSION, MAX_DECIMALS, ROOT_PATH, SKELETON_PATH,
    VALUES_ATTR
)
from .read import ORTHONORMAL_TOL, POSITION_CHANNELS, read_usd

__all__ = [
    "read_usd", "write_usd", "list_skeletons", "validate_usd", "build_stage", "joint_paths", "check_written",
    "ROOT_PATH", "SKELETON_PATH", "ANIMATION_PATH", "CUSTOM_KEY", "VALUES_ATTR", "FORMAT_VERSION", "MAX_DECIMALS",
    "DEFAULT_METERS_PER_UNIT", "POSITION_CHANNELS", "EXPORT_STARTED_FIFO_ENV",
    "READ_MAX_FRAMES", "READ_MAX_JOINT_FRAMES", "MAX_SCALE", "ORTHONORMAL_TOL",
]
