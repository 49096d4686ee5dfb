"""The MOTION block's channel values, after the header: converted to floats by
vectorised numpy (plain decimals by ``bvh.decimals.decimal_tokens``, anything else by
loadtxt) and checked for shape with byte-level array operations, never a Python loop
per line. Only when the fast paths decline does the checked path look line by line
for the fault, to name its line."""

import re
import warnings

import numpy as np

from mocapfit.errors import InputError
from mocapfit.validate import MAX_LENGTH

from .decimals import decimal_tokens
from .syntax import MAX_ANGLE, show

_EOL = re.compile(rb"[\r\n]")


# MOTION bytes per pass of the fast path (whole lines): its temporaries (some tens of
# bytes of arrays per byte of text) stay a few MB whatever the file's size; 512 kB
# measured as fast as one pass over a 2 MB block.
_BLOCK_BYTES = 1 << 19


def _fast_motion_block(data, start, C, frames):
    """(F, C) values by ``decimal_tokens`` when every frame line has exactly C plain
    decimals and there are ``frames`` of them; else None (the general path decides).

    The block goes a piece of whole lines at a time into one preallocated array, so
    the peak is the values plus a few MB, not several times the file."""
    # (find is a memchr; bytes.count with a start takes 1.4 ms per 2 MB)
    if data.find(b"\r", start) >= 0 and data.count(b"\r", start) != data.count(b"\r\n", start):
        return None  # old Mac line ends: the checked path splits lines at CR
    values = np.empty((frames, C))
    row, a, N = 0, start, len(data)
    view = memoryview(data)  # (pieces without copies)
    while a < N:
        b = data.find(b"\n", min(a + _BLOCK_BYTES, N))
        b = N if b < 0 else b + 1
        piece = view[a:b]
        got = decimal_tokens(piece)
        if got is None:
            return None
        v, starts = got
        breaks = np.flatnonzero(np.frombuffer(piece, np.uint8) == 10)
        per_line = np.diff(np.searchsorted(starts, breaks), prepend=0, append=len(starts))
        per_line = per_line[per_line != 0]
        n = len(per_line)
        if row + n > frames or (per_line != C).any():
            return None
        values[row:row + n] = v.reshape(n, C)
        row, a = row + n, b
    return values if row == frames else None


def parse_motion_block(data, tk, skel, frames):
    """(F, C) channel values from the bytes after the header, every value finite and
    within bounds (positions MAX_LENGTH units, rotations MAX_ANGLE degrees).

    Fast path: ``decimal_tokens`` (plain decimals, the usual case); then numpy's C
    loadtxt over the block's lines. Anything they reject, or a shape or value they
    return wrongly, goes to the checked path, which finds and names the offending line.
    """
    start = block_start(data, tk)
    C = sum(len(c) for c in skel.channels)
    if C == 0:  # a skeleton without channels: frame lines are blank (as the writer makes them)
        arr = np.frombuffer(data, np.uint8, offset=start)
        if (arr > 32).any():
            return _parse_motion_block_checked(data, tk, C, frames)
        lines = max(len(_block_lines(data, tk)[0]) - 1, 0)  # breaks after the Frame Time line's own
        if frames > lines:
            tk.error(f"'Frames: {frames}' but the file has {lines} (blank) frame lines", tk.pos - 1)
        return np.zeros((frames, 0))
    values = _fast_motion_block(data, start, C, frames)
    if values is None:
        values = _loadtxt_block(data[start:], C, frames)
    if values is None:
        values = _parse_motion_block_checked(data, tk, C, frames)
    _check_bounds(values, skel, data, tk)
    return values


def _loadtxt_block(block, C, frames):
    """(F, C) values by numpy's loadtxt (exponents, '+', CR line ends), or None."""
    try:
        text = block.decode("ascii")
        # Lines split as _block_lines splits them (str.splitlines also splits at
        # \v, \f and \x1c-\x1e), so row k is the k-th line holding numbers there.
        if "\r" in text:
            text = text.replace("\r\n", "\n").replace("\r", "\n")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            values = np.loadtxt(text.split("\n"), dtype=np.float64, comments=None, ndmin=2)
    except (ValueError, UnicodeDecodeError):
        return None
    return values if values.shape == (frames, C) and np.isfinite(values).all() else None


def _check_bounds(values, skel, data, tk):
    """InputError at the frame line of the first value beyond MAX_LENGTH (position
    channels) or MAX_ANGLE (rotation channels). One pass over ``values`` (F, C); the
    line is worked out only for the message."""
    if -MAX_ANGLE <= values.min() and values.max() <= MAX_ANGLE:  # within every channel's limit
        return
    chans = [(name, c) for name, ch in zip(skel.names, skel.channels) for c in ch]
    limits = np.array([MAX_LENGTH if c.endswith("position") else MAX_ANGLE for _, c in chans])
    if (np.maximum(values.max(axis=0), -values.min(axis=0)) <= limits).all():
        return
    row, col = (int(i) for i in np.argwhere(~(np.abs(values) <= limits))[0])
    name, chan = chans[col]
    unit = "units" if chan.endswith("position") else "degrees"
    _, data_lines, first_line = _block_lines(data, tk)[2:]
    line = first_line + int(data_lines[row]) if row < len(data_lines) else None
    raise InputError(f"{chan} value {float(values[row, col])!r} of joint {show(name)} (channel {col + 1}) is beyond "
                     f"±{limits[col]:g} {unit}" + ("" if line else f" (frame {row + 1})"), tk.path, line,
                     field=None if line else "MOTION")


def _is_float(word):
    try:
        float(word)
        return True
    except ValueError:
        return False


def block_start(data, tk):
    """Offset of the line break that ends the Frame Time line."""
    # A regex stops at the first CR or LF; data.find(b"\r") read a whole LF file for none.
    m = _EOL.search(data, tk.header_end)
    return m.start() if m else len(data)


def _block_lines(data, tk):
    """Line layout of the MOTION block, by byte-level array operations.

    Returns (line break offsets, token start offsets, tokens per block line, the
    block lines holding tokens, the file line of block line 0 (the Frame Time line)),
    offsets counted from the block's start. Lines end at LF, or at a CR not followed
    by LF (old Mac endings); tokens are runs of bytes above 32, as bytes.split() makes
    them once control bytes are ruled out.
    """
    start = block_start(data, tk)
    arr = np.frombuffer(data, dtype=np.uint8, offset=start)
    if data.count(b"\r", start) != data.count(b"\r\n", start):
        breaks = np.flatnonzero((arr == 10) | ((arr == 13) & np.append(arr[1:] != 10, True)))
    else:
        breaks = np.flatnonzero(arr == 10)
    solid = arr > 32
    tok_start = np.flatnonzero(solid[1:] & ~solid[:-1]) + 1
    if len(arr) and solid[0]:
        tok_start = np.insert(tok_start, 0, 0)
    # Tokens per line: how many token starts fall between consecutive line breaks.
    before_break = np.searchsorted(tok_start, breaks)
    counts = np.diff(np.concatenate([[0], before_break, [len(tok_start)]]))
    return breaks, tok_start, counts, np.flatnonzero(counts), tk.line_of(start)


def _parse_motion_block_checked(data, tk, C, frames):
    """(F, C) channel values, checked line by line with byte-level array operations;
    raises InputError naming the first bad line."""
    breaks, tok_start, counts, data_lines, first_line = _block_lines(data, tk)
    block = data[block_start(data, tk):]
    arr = np.frombuffer(block, dtype=np.uint8)

    def err(block_line, message):
        raise InputError(message, tk.path, first_line + int(block_line))

    # Bytes below 32 other than \t\n\v\f\r: bytes.split() would not split at them
    # (and a message must not carry them).
    control = np.flatnonzero((arr < 9) | ((arr > 13) & (arr < 32)))
    if len(control):
        err(np.searchsorted(breaks, control[0]), f"control byte 0x{arr[control[0]]:02x} in the MOTION block, "
            "expected numbers")
    bad = data_lines[counts[data_lines] != C]
    if len(bad):
        b = bad[0]
        last = b == data_lines[-1]
        hint = " (truncated last frame?)" if last and counts[b] < C else ""
        err(b, f"expected {C} channel values on a frame line, found {counts[b]}{hint}")
    if len(data_lines) != frames:
        where = data_lines[-1] if len(data_lines) else 0
        kind = "truncated?" if len(data_lines) < frames else "extra lines?"
        err(where, f"'Frames: {frames}' but the file has {len(data_lines)} frame lines ({kind})")

    def line_of_token(i):
        return np.searchsorted(breaks, tok_start[i])

    words = block.split()
    try:
        values = np.array(words, dtype=np.float64)
    except ValueError:
        # Error path only: find the first word that is not a number.
        i = next((k for k, w in enumerate(words) if not _is_float(w)), 0)
        err(line_of_token(i), f"expected a number, found {show(words[i].decode('utf-8', 'replace'))}")
    finite = np.isfinite(values)
    if not finite.all():
        i = int(np.argmin(finite))
        err(line_of_token(i), f"value {show(words[i].decode('ascii', 'replace'))} in channel {i % C + 1} is "
            f"{values[i]}, expected a finite number")
    return values.reshape(frames, C)
