"""BVH reader and writer.

The public face of BVH support: callers import from here, and the work is done in
modules of one job each, so that a change to reading cannot disturb the bytes written
and the numeric fast path can be changed without touching the grammar. Where each part
lives:

- ``bvh.read``: ``read_bvh`` and ``parse_bvh``, the HIERARCHY and the MOTION header,
  the Motion built from them (what a read accepts: its module doc).
- ``bvh.block``: the MOTION block's values, by the fast paths or, for a fault, the
  checked path that names its line; the value bounds.
- ``bvh.decimals``: ``decimal_tokens``, plain decimals to floats by SWAR arithmetic.
- ``bvh.syntax``: what reader and writer agree a BVH text is (tokens, what a joint name
  may not hold, the words that end the header, ``MAX_ANGLE``) and the header's tokens.
- ``bvh.write``: ``write_bvh``, ``format_bvh``, ``format_frame_time`` and
  ``fixed6_lines`` (what is written and refused: its module doc).

``channel_values`` (``formats.channels``) is here too, as it always was. A setting is
read where it lives, so a test that changes one (``_BLOCK_BYTES``, ``_TEXT_ROWS``) sets
it on ``bvh.block`` or ``bvh.write``.
"""

from mocapfit.formats.channels import channel_values

from .decimals import decimal_tokens
from .read import parse_bvh, read_bvh
from .syntax import MAX_ANGLE
from .write import fixed6_lines, format_bvh, format_frame_time, write_bvh

__all__ = [
    "read_bvh", "parse_bvh", "write_bvh", "format_bvh", "format_frame_time", "fixed6_lines", "decimal_tokens",
    "MAX_ANGLE", "channel_values",
]
