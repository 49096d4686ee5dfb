"""BVH reader and writer.

Reading: the HIERARCHY is tokenised (keywords case-insensitive, any whitespace, line
endings CR/LF/CRLF/mixed); the MOTION block is converted to floats by vectorised numpy
(plain decimals by ``decimal_tokens``, anything else by loadtxt) and checked for shape
with byte-level array operations, never a Python loop per line.
Position channels on a joint replace its OFFSET for that frame, as Blender reads them.
Any file either becomes a Motion meeting ``validate.check_motion`` (at least one frame,
frame time 1e-4..10 s, lengths within ±1e9 units, Euler angles within ±1e6 degrees,
names without control characters, any nesting depth) or raises one ``InputError``
naming the file and line.

Writing: each joint keeps its channel order and End Sites; numbers get six decimals
(half a millionth of a unit at most); Euler triples follow ``Motion.euler_hint`` where
the reader left one, else stay continuous over frames. Output is deterministic, and a
motion whose text would not read back (non-finite or out-of-bound values, no frames,
names that do not tokenise back) is refused with a MocapfitError before any file is
made.
"""

import re
import sys
import warnings
from bisect import bisect_right
from fractions import Fraction
from pathlib import Path

import numpy as np

from mocapfit.errors import InputError, MocapfitError
from mocapfit.skeleton import Skeleton
from mocapfit.validate import MAX_JOINT_FRAMES, MAX_LENGTH, check_frame_time, check_motion

from .atomic import atomic_output
from .channels import CHANNEL_NAMES, build_motion, channel_values, dfs_order, joint_children

_TOKEN = re.compile(rb"[{}]|[^\s{}]+")
_NEWLINE = re.compile(rb"\r\n|\r|\n")
_EOL = re.compile(rb"[\r\n]")
# Euler angles beyond this many degrees are refused: no capture turns a joint 2,800
# times, and below it every angle, its double's spacing (1e-10 degrees) and the
# nearest-equivalent triple the writer picks stay exact enough and finite.
MAX_ANGLE = 1e6
# Characters that break a one-line message or a terminal (C0/C1 controls, line and
# paragraph separators); a joint name holding one is refused.
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")
_MAX_COUNT_DIGITS = 12  # a frame count with more digits is not a file's


def _show(tok):
    """A token quoted for a one-line message: at most 40 characters, controls escaped."""
    return repr(tok[:40] + ("..." if len(tok) > 40 else ""))


class _Tokens:
    """Header tokens; byte offsets and line numbers are worked out only for a message."""

    def __init__(self, data, path):
        self.path = path
        self.data = data
        self.header_end = _motion_end(data)
        self.items = [t.decode("utf-8", "replace") for t in _TOKEN.findall(data, 0, self.header_end)]
        self.pos = 0
        self._offsets = self._newlines = None

    def line_of(self, offset):
        """1-based line of a byte offset."""
        if self._newlines is None:
            self._newlines = [m.start() for m in _NEWLINE.finditer(self.data, 0, self.header_end + 2)]
        return bisect_right(self._newlines, offset - 1) + 1 if offset >= 0 else 1

    def error(self, message, index=None):
        """Raise InputError at the line of token ``index`` (default: the next one)."""
        if index is None:
            index = self.pos
        if self._offsets is None:
            self._offsets = [m.start() for m in _TOKEN.finditer(self.data, 0, self.header_end)]
        offset = self._offsets[index] if index < len(self._offsets) else len(self.data)
        raise InputError(message, self.path, self.line_of(offset))

    def peek(self):
        return self.items[self.pos] if self.pos < len(self.items) else None

    def next(self, expected):
        """The next token and its index (for ``error``)."""
        if self.pos >= len(self.items):
            self.error(f"file ends early, expected {expected}")
        self.pos += 1
        return self.items[self.pos - 1], self.pos - 1

    def expect(self, word, what=None):
        tok, off = self.next(what or f"'{word}'")
        if tok.lower() != word.lower():
            self.error(f"expected {what or repr(word)}, found {_show(tok)}", off)
        return off

    def number(self, what):
        tok, off = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            self.error(f"expected {what} (a number), found {_show(tok)}", off)
        if not np.isfinite(value):
            self.error(f"{what} is {_show(tok)}, expected a finite number", off)
        return value, tok


def _motion_end(data):
    """Byte offset where the header ends: just past the Frame Time value's line.

    The MOTION keyword, frame count and Frame Time are looked for together, so a joint
    whose name holds the words "frame time" does not end the header early; a header
    without that sequence ends at the first "Frame Time" (the parser then says what
    it found instead)."""
    m = _HEADER_END.search(data) or re.search(rb"frame\s+time\s*:?\s*\S+", data, re.IGNORECASE)
    return m.end() if m else len(data)


_HEADER_END = re.compile(rb"motion\s+frames\s*:?\s*\S+\s+frame\s+time\s*:?\s*\S+", re.IGNORECASE)


def read_bvh(path):
    """Read a BVH file into a Motion (units as in the file; ``meters_per_unit`` None)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read file: {e.strerror}", path) from None
    return parse_bvh(data, path)


def parse_bvh(data, path="<bvh>"):
    """Parse BVH bytes (or text) into a Motion that meets ``validate.check_motion``;
    InputError names the line of a fault."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    if data.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte order mark (Windows tools)
        data = b"   " + data[3:]  # same length: byte offsets and lines stay the file's
    if not data.strip():
        raise InputError("file is empty, expected a BVH 'HIERARCHY'", path, 1)
    if b"\x00" in data[:4096]:
        raise InputError("file is binary, expected BVH text", path, 1)
    tokens = _Tokens(data, path)
    skel = _parse_hierarchy(tokens)
    frames, frame_time = _parse_motion_header(tokens, skel.num_joints)
    values = _parse_motion_block(data, tokens, skel, frames)
    return check_motion(build_motion(skel, values, frame_time), path)


def _parse_hierarchy(tk):
    """The Skeleton of the HIERARCHY block; joints nest by an explicit stack (any depth)."""
    tok, off = tk.next("'HIERARCHY'")
    if tok.lower() != "hierarchy":
        tk.error(f"expected 'HIERARCHY' at the start of a BVH file, found {_show(tok)}", off)
    tok, off = tk.next("'ROOT'")
    if tok.lower() != "root":
        tk.error(f"expected 'ROOT', found {_show(tok)}", off)
    names, parents, offsets, channels = [], [], [], []
    seen = set()
    es_parents, es_offsets = [], []

    def joint_name():
        parts = []
        first = tk.pos
        while tk.peek() is not None and tk.peek() != "{":
            if tk.peek() == "}":  # a name cannot hold a brace: the block is broken here
                tk.error("expected a joint name and '{', found '}'")
            parts.append(tk.next("a joint name")[0])
        if not parts:
            tk.error("expected a joint name before '{'")
        name = " ".join(parts)
        if _CONTROL.search(name):
            tk.error(f"joint name {_show(name)} holds a control character", first)
        if name in seen:
            tk.error(f"joint name {_show(name)} appears twice", first)
        return name

    def offset_triple():
        tk.expect("OFFSET")
        out = []
        for _ in range(3):
            value, tok = tk.number("an OFFSET value")
            if abs(value) > MAX_LENGTH:
                tk.error(f"OFFSET value {_show(tok)} is beyond ±{MAX_LENGTH:g} units", tk.pos - 1)
            out.append(value)
        return out

    def joint_head(parent):
        """Name, '{', OFFSET and CHANNELS of a joint; returns its index."""
        name = joint_name()
        tk.expect("{")
        index = len(names)
        names.append(name)
        seen.add(name)
        parents.append(parent)
        offsets.append(offset_triple())
        tk.expect("CHANNELS")
        n_tok, n_off = tk.next("a channel count")
        if not (n_tok.isascii() and n_tok.isdigit()) or int(n_tok) > 6:
            tk.error(f"expected a channel count from 0 to 6, found {_show(n_tok)}", n_off)
        chans = []
        for _ in range(int(n_tok)):
            c, c_off = tk.next("a channel name")
            if c.lower() not in CHANNEL_NAMES:
                tk.error(f"expected a channel name (Xposition ... Zrotation), found {_show(c)} "
                         f"(CHANNELS says {n_tok})", c_off)
            chans.append(CHANNEL_NAMES[c.lower()])
        rot = [c for c in chans if c.endswith("rotation")]
        pos = [c for c in chans if c.endswith("position")]
        if len(rot) not in (0, 3) or len(pos) not in (0, 3) or len(set(chans)) != len(chans):
            tk.error(f"joint {_show(name)} has channels {' '.join(chans)}, expected 0 or 3 distinct "
                     "position and 0 or 3 distinct rotation channels", n_off)
        channels.append(tuple(chans))
        return index

    open_joints = [joint_head(-1)]  # the joints whose '}' is still to come, innermost last
    while open_joints:
        tok, off = tk.next("'JOINT', 'End Site' or '}'")
        low = tok.lower()
        if low == "}":
            open_joints.pop()
        elif low == "joint":
            open_joints.append(joint_head(open_joints[-1]))
        elif low == "end":
            tk.expect("Site", "'Site' after 'End'")
            tk.expect("{")
            es_parents.append(open_joints[-1])
            es_offsets.append(offset_triple())
            tk.expect("}")
        else:
            tk.error(f"unknown keyword {_show(tok)} in joint {_show(names[open_joints[-1]])}, "
                     "expected 'JOINT', 'End Site' or '}'", off)
    return Skeleton(names, parents, offsets, es_parents, es_offsets, channels)


def _keyword_value(tk, keyword, what):
    """The value after ``keyword:`` as written "Kw:", "Kw :", "Kw" ":" or "Kw:value"
    (tokens split at whitespace only, so only the last of several words can carry the
    colon); returns the value and its token index. A wrong last word is shown after the
    keyword's other words as spelled here, whatever their case in the file."""
    *lead, last = keyword.split()
    for word in lead:
        tk.expect(word, f"'{keyword}:'")
    tok, off = tk.next(f"'{last}:'")
    head, colon, rest = tok.partition(":")
    if head.lower() != last.lower():
        tk.error(f"expected '{keyword}:', found {_show(' '.join([*lead, tok]))}", off)
    if rest:
        return rest, off
    if not colon and tk.peek() == ":":
        tk.next("':'")
    return tk.next(what)


def _parse_motion_header(tk, joints):
    """(frame count >= 1, frame time as the exact Fraction the file states); ``joints``
    bounds the frame count (MAX_JOINT_FRAMES)."""
    tok, off = tk.next("'MOTION'")
    if tok.lower() != "motion":
        tk.error(f"expected 'MOTION' after the hierarchy, found {_show(tok)}", off)
    n_tok, n_off = _keyword_value(tk, "Frames", "the frame count")
    if not (n_tok.isascii() and n_tok.isdigit()) or len(n_tok) > _MAX_COUNT_DIGITS:
        tk.error(f"expected a whole frame count after 'Frames:', found {_show(n_tok)}", n_off)
    frames = int(n_tok)
    if frames == 0:
        tk.error("'Frames: 0', expected at least one frame", n_off)
    if frames * joints > MAX_JOINT_FRAMES:
        tk.error(f"{frames} frames x {joints} joints is more than mocapfit holds in memory "
                 f"({MAX_JOINT_FRAMES:.0e} joint-frames)", n_off)
    ft_tok, ft_off = _keyword_value(tk, "Frame Time", "the frame time")
    try:
        ft = float(ft_tok)
    except ValueError:
        tk.error(f"expected the frame time (a number), found {_show(ft_tok)}", ft_off)
    # The exact Fraction of the text, unless the text is long or its exponent far out
    # (Fraction("1e-99999999999") would build a 10^11-digit integer): then its double.
    exact = ft_tok if len(ft_tok) <= 64 and 1e-30 < abs(ft) < 1e30 else ft
    try:
        frame_time = check_frame_time(exact, tk.path)
    except InputError as e:
        tk.error(f"frame time: {e.message}", ft_off)
    if tk.pos != len(tk.items):
        tk.error(f"unexpected {_show(tk.peek())} after the frame time")
    rest = tk.data[tk.header_end:_block_start(tk.data, tk)]
    if rest.strip():
        tk.error(f"unexpected {_show(rest.strip().decode('utf-8', 'replace'))} after the frame time", ft_off)
    return frames, frame_time


# ------------------------------------------------------------ MOTION block numbers
# Fast path: BVH writers emit plain decimals ([-]ddd[.ddd]). Each one is converted from
# the 16 bytes at its start with SWAR arithmetic (eight digit bytes to an integer in
# three multiplies, as in simdjson's parse_eight_digits), vectorised over tokens: the
# mantissa is an integer below 10^15 and the divisor an exact power of ten, so one
# IEEE division gives the correctly rounded double, bit for bit what float() gives.
# Longer decimals go by float() one by one; anything else (exponents, '+',
# 'nan') returns None and numpy's loadtxt takes over. (numpy defines a shift by 64 or
# more as giving 0, which the alignment shifts below rely on for empty digit runs.)
_U = np.uint64
_ONES = _U(0x0101010101010101)
_BIT4 = _U(0x1010101010101010)
_P10 = 10.0 ** np.arange(16)
_DEC_CHUNK = 1 << 17  # bytes per pass: the per-token temporaries stay in cache


def _eight_digits(v):
    """Integers of eight digit bytes per element (first digit in the low byte; bytes
    that are zero count as leading zeros)."""
    v = ((v & _U(0x0F0F0F0F0F0F0F0F)) * _U(2561)) >> _U(8)
    v = ((v & _U(0x00FF00FF00FF00FF)) * _U(6553601)) >> _U(16)
    return ((v & _U(0x0000FFFF0000FFFF)) * _U(42949672960001)) >> _U(32)


def _decimals16(lo, hi, length):
    """Values of tokens given their first 16 bytes (``lo``, ``hi`` little-endian words)
    and lengths; bytes are known to be digits, '.', or a leading '-'. Returns the
    values, the 0/1 dot flags, and the indices of tokens outside the fast form (their
    values and flags are garbage: the caller converts them otherwise)."""
    neg = ((lo & _U(0xFF)) - _U(0x2E)) >> _U(63)  # first byte below '.': a '-'
    lo = lo + neg * _U(3)  # '-' becomes '0', a leading zero of the integer digits
    z = ~lo & _BIT4  # bit 4 is clear on '.' and on whitespace, set on digits
    a = ((((~z & (z - _U(1))) >> _U(4)) & _ONES) * _ONES) >> _U(56)  # bytes before '.'/end
    dot = (a - length) >> _U(63)  # 1 where byte a is a '.' inside the token
    b = length - a - dot  # digits after the dot
    n = a + b  # digits, with the sign's zero
    bad = np.flatnonzero((a > _U(7)) | (b > _U(8)) | (n <= neg))
    if len(bad):
        b[bad] = n[bad] = 1  # keep the arithmetic below in range
    a8 = a << _U(3)
    frac = ((lo >> a8) >> _U(8)) | (hi << (_U(56) - a8))  # the bytes after the dot
    p = _P10[b.view(np.int64)]
    if not n.size or n.max() <= 8:  # all digits fit one word: close the gap of the dot
        digits = (lo & ((_U(1) << a8) - _U(1))) | (frac << a8)
        v = _eight_digits(digits << (_U(64) - (n << _U(3)))).astype(np.float64)
    else:
        v = _eight_digits(lo << (_U(64) - a8)).astype(np.float64)
        v *= p
        v += _eight_digits(frac << (_U(64) - (b << _U(3)))).astype(np.float64)
    v /= p
    v.view(np.uint64)[...] |= neg << _U(63)  # -0.0 stays -0.0, as in float()
    return v, dot, bad


def decimal_tokens(data, start=0):
    """Floats of the whitespace-separated decimals in ``data[start:]`` (bytes) and each
    token's byte offset from ``start``, bit for bit as float() reads them.

    Tokens of the form ``[-]ddd[.ddd]`` go by SWAR; those it does not cover (more than
    7 characters before the dot, more than 8 digits after it) go by float(), one by
    one. Returns None when a byte is not whitespace or one
    of ``-.0123456789``, or a token is not a finite number (exponents, ``+``, ``nan``,
    ``1-2``, ``1.2.3``): then the caller's general path converts or reports."""
    if sys.byteorder != "little":  # the SWAR words below are read little-endian
        return None
    arr = np.frombuffer(data, np.uint8, offset=start)
    if len(arr) < 64:  # short input: pad a copy so 16-byte reads stay inside it
        data, start = arr.tobytes() + b" " * 64, 0
        arr = np.frombuffer(data, np.uint8)
    N = len(arr)
    if arr.max() > 57:  # above '9'
        return None
    # Bytes allowed: whitespace as bytes.split() knows it (\t\n\v\f\r and ' '), - . 0-9.
    u = np.uint8
    if ((arr - u(33) < u(12)) | (arr - u(14) < u(18)) | (arr < u(9)) | (arr == u(47))).any():
        return None
    solid = arr > 32
    if ((arr[1:] == 45) & solid[:-1]).any():
        return None  # a '-' inside a token
    window = np.ndarray((N - 15,), dtype="V16", buffer=data, offset=start, strides=(1,))
    tail = np.ndarray((33,), dtype="V16", buffer=arr[N - 32:].tobytes() + b" " * 16, strides=(1,))
    values, starts, dots = [], [], 0
    c0 = 0
    while c0 < N:
        c1 = min(c0 + _DEC_CHUNK, N)
        while c1 < N and solid[c1 - 1]:  # do not cut a token
            c1 += 1
        first = max(c0, 1)
        edges = np.flatnonzero(solid[first:c1] != solid[first - 1:c1 - 1]) + first
        if c0 == 0 and solid[0]:
            edges = np.insert(edges, 0, 0)
        if c1 == N and solid[N - 1]:
            edges = np.append(edges, N)
        s = edges[0::2]
        words = np.empty((len(s), 2), np.uint64)
        w16 = words.view("V16").reshape(len(s))
        k = int(np.searchsorted(s, N - 16, side="right"))  # tokens near the end read the tail copy
        w16[:k] = window[s[:k]]
        w16[k:] = tail[s[k:] - (N - 32)]
        length = (edges[1::2] - s).view(np.uint64)
        v, dot, bad = _decimals16(words[:, 0], words[:, 1], length)
        dots += int(dot.sum())
        if len(bad) > len(s) // 32:  # many long decimals: numpy converts the chunk
            try:
                v = np.array(arr[c0:c1].tobytes().split(), dtype=np.float64)
            except ValueError:
                return None
            if len(v) != len(s) or not np.isfinite(v).all():
                return None
            dots += np.count_nonzero(arr[c0:c1] == 46) - int(dot.sum())
        else:  # a few tokens outside the SWAR form (e.g. one value with 14 decimals)
            for i in bad.tolist():
                o = start + int(s[i])
                token = data[o:o + int(length[i])]
                try:
                    v[i] = float(token)
                except ValueError:
                    return None  # '-', '.', '-.': not a number
                if not np.isfinite(v[i]):
                    return None
                dots += token.count(b".") - int(dot[i])
        values.append(v)
        starts.append(s)
        c0 = c1
    if dots != np.count_nonzero(arr == 46):
        return None  # some token has a second '.'
    if not values:
        return np.zeros(0), np.zeros(0, np.intp)
    return np.concatenate(values), np.concatenate(starts)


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
    while a < N:
        b = data.find(b"\n", min(a + _BLOCK_BYTES, N))
        b = N if b < 0 else b + 1
        piece = data[a:b]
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


def _parse_motion_block(data, tk, skel, frames):
    """(F, C) channel values from the bytes after the header, every value finite and
    within bounds (positions MAX_LENGTH units, rotations MAX_ANGLE degrees).

    Fast path: ``decimal_tokens`` (plain decimals, the usual case); then numpy's C
    loadtxt over the block's lines. Anything they reject, or a shape or value they
    return wrongly, goes to the checked path, which finds and names the offending line.
    """
    start = _block_start(data, tk)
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
    raise InputError(f"{chan} value {float(values[row, col])!r} of joint {_show(name)} (channel {col + 1}) is beyond "
                     f"±{limits[col]:g} {unit}" + ("" if line else f" (frame {row + 1})"), tk.path, line,
                     field=None if line else "MOTION")


def _is_float(word):
    try:
        float(word)
        return True
    except ValueError:
        return False


def _block_start(data, tk):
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
    start = _block_start(data, tk)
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
    block = data[_block_start(data, tk):]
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
        err(line_of_token(i), f"expected a number, found {_show(words[i].decode('utf-8', 'replace'))}")
    finite = np.isfinite(values)
    if not finite.all():
        i = int(np.argmin(finite))
        err(line_of_token(i), f"value {_show(words[i].decode('ascii', 'replace'))} in channel {i % C + 1} is "
            f"{values[i]}, expected a finite number")
    return values.reshape(frames, C)


# ---------------------------------------------------------------------------- writing
def format_frame_time(ft):
    """Exact decimal text of a frame time whose expansion ends within 30 digits (every
    time a BVH file wrote), else 17 significant digits."""
    ft = Fraction(ft)
    for digits in range(1, 31):
        scaled = ft * 10**digits
        if scaled.denominator == 1:
            whole, frac = divmod(int(scaled), 10**digits)
            return f"{whole}.{frac:0{digits}d}"
    return f"{float(ft):.17g}"


def _fmt(x):
    s = f"{x:.6f}"
    return "0.000000" if s == "-0.000000" else s


# Indentation stops growing here: BVH readers ignore it, and a 5000-deep chain would
# otherwise write 12.5 million tabs per hierarchy line count.
_MAX_INDENT = 64


def _check_writable(motion, where):
    """MocapfitError (naming ``where``) unless ``motion`` meets ``validate.check_motion``'s
    contract and its joint names tokenise back to themselves."""
    try:
        check_motion(motion, where)
    except InputError as e:
        raise MocapfitError(f"{where}: cannot write as BVH: {e.field or 'motion'}: {e.message}") from None
    for name in motion.skeleton.names:
        try:
            tokens = [t.decode("utf-8") for t in _TOKEN.findall(name.encode("utf-8"))]
        except UnicodeError:
            tokens = None
        if (tokens is None or " ".join(tokens) != name or "{" in tokens or "}" in tokens
                or _CONTROL.search(name) or _HEADER_END.search(name.encode("utf-8", "replace"))):
            raise MocapfitError(f"{where}: cannot write as BVH: joint name {_show(name)} would not read back "
                                "(braces, control characters, or spaces other than single ones between words)")


def _check_values(motion, values, where):
    """MocapfitError (naming ``where``) unless channel values ``values`` (F, C) are within
    the reader's bounds (MAX_LENGTH units, MAX_ANGLE degrees): no non-finite number is
    written, and none the reader would refuse."""
    if values.size and not (-MAX_ANGLE <= values.min() and values.max() <= MAX_ANGLE):
        skel = motion.skeleton
        chans = [(skel.names[j], c) for j in dfs_order(skel) for c in skel.channels[j]]
        limits = np.array([MAX_LENGTH if c.endswith("position") else MAX_ANGLE for _, c in chans])
        bad = ~(np.abs(values) <= limits)
        if bad.any():
            row, col = (int(i) for i in np.argwhere(bad)[0])
            name, chan = chans[col]
            raise MocapfitError(f"{where}: cannot write as BVH: frame {row} {chan} of joint {_show(name)} is "
                                f"{float(values[row, col])!r}, beyond ±{limits[col]:g}")


def format_bvh(motion, where="<bvh>"):
    """The BVH text of a motion (LF line endings, tab indentation); MocapfitError naming
    ``where`` for a motion whose text would not read back (see ``_check_writable``)."""
    return "".join(_bvh_pieces(motion, where))


# Frames of MOTION text per piece: the digit arithmetic's temporaries (about 100 bytes
# per value) stay some tens of MB.
_TEXT_ROWS = 8192


def _bvh_pieces(motion, where):
    """The BVH text of a motion in pieces: the header, then the MOTION block a few
    thousand frames at a time (what ``format_bvh`` joins and ``write_bvh`` streams).
    The checks all run before the first piece."""
    skel = motion.skeleton
    _check_writable(motion, where)
    values, _ = channel_values(motion)
    _check_values(motion, values, where)
    kids = joint_children(skel)
    ends = [[] for _ in range(skel.num_joints)]
    for e, j in enumerate(skel.end_site_parents.tolist()):
        ends[j].append(e)
    lines = ["HIERARCHY"]
    # Pre-order walk by an explicit stack (any depth): a joint is opened when popped and
    # closed ("}" after its children and End Sites) when its closing marker is popped.
    stack = [(0, 0, False)]
    while stack:
        j, depth, closing = stack.pop()
        ind = "\t" * min(depth, _MAX_INDENT)
        if closing:
            for e in ends[j]:
                lines.append(f"{ind}\tEnd Site")
                lines.append(f"{ind}\t{{")
                lines.append(f"{ind}\t\tOFFSET {' '.join(_fmt(v) for v in skel.end_site_offsets[e])}")
                lines.append(f"{ind}\t}}")
            lines.append(f"{ind}}}")
            continue
        lines.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {skel.names[j]}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {' '.join(_fmt(v) for v in skel.offsets[j])}")
        ch = skel.channels[j]
        lines.append(f"{ind}\tCHANNELS {len(ch)}{''.join(' ' + c for c in ch)}")
        stack.append((j, depth, True))
        stack.extend((c, depth + 1, False) for c in reversed(kids[j]))
    lines.append("MOTION")
    lines.append(f"Frames: {motion.num_frames}")
    lines.append(f"Frame Time: {format_frame_time(motion.frame_time)}")
    return _pieces(lines, values)


def _pieces(header_lines, values):
    yield "\n".join(header_lines) + "\n"
    if not values.shape[1]:
        yield "\n" * len(values)
        return
    for r in range(0, len(values), _TEXT_ROWS):
        yield fixed6_lines(values[r:r + _TEXT_ROWS])


_POW10 = 10 ** np.arange(16, dtype=np.int64)


def fixed6_lines(values):
    """``(F, C)`` floats (|x| < 1e9) -> their text as ``"%.6f"`` would write them, C per
    line separated by spaces, each line ending in a newline; -0.000000 is written
    0.000000. Digits are produced by integer arithmetic over the whole array, one pass
    per digit position, instead of one format call per frame.

    The digits are those of ``rint(x * 1e6)``, which is what ``"%.6f" % round(x, 6)``
    prints (the rounded double is within 1e-16 of k/1e6, far from a rounding boundary),
    the text this writer has always produced."""
    k = np.rint(np.asarray(values, dtype=float) * 1e6).reshape(-1)
    neg = k < 0  # a value that rounds to -0.0 is not negative here
    k = np.abs(k).astype(np.int64)
    whole, frac = np.divmod(k, 1_000_000)
    digits = 1 + (whole[:, None] >= _POW10[None, 1:10]).sum(axis=1)  # |x| < 1e9: at most 9
    width = neg + digits + 8  # sign, digits, '.', six decimals, then ' ' or '\n'
    ends = np.cumsum(width)
    starts = ends - width
    buf = np.full(int(ends[-1]) if len(ends) else 0, ord(" "), dtype=np.uint8)
    cols = np.shape(values)[1]
    buf[ends[cols - 1::cols] - 1] = ord("\n")
    buf[starts[neg]] = ord("-")
    lead = starts + neg
    for d in range(int(digits.max(initial=1))):
        has = digits > d
        buf[(lead + digits - 1 - d)[has]] = 48 + (whole[has] // _POW10[d]) % 10
    dot = lead + digits
    buf[dot] = ord(".")
    for d in range(6):
        buf[dot + 1 + d] = 48 + (frac // _POW10[5 - d]) % 10
    return buf.tobytes().decode("ascii")


def write_bvh(motion, path):
    """Write ``motion`` to ``path`` as BVH, atomically; MocapfitError (and no file) for
    a motion whose text would not read back. The text goes to the file a piece at a
    time (the whole of it is never in memory)."""
    pieces = _bvh_pieces(motion, path)  # (checks the motion: no file for a refused one)
    with atomic_output(path) as tmp:
        try:
            with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
                for piece in pieces:
                    fh.write(piece)
        except OSError as e:  # a full disk, a quota
            raise InputError(f"cannot write the file: {e.strerror}", path) from None
