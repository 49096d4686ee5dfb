"""What the BVH reader and the writer agree a BVH text is, kept apart from both so that
they change together: the tokens (braces, and runs of anything but whitespace and
braces, so keywords split at any whitespace and any line ending: CR, LF, CRLF, mixed),
the characters a joint name may not hold, the words that end the header, the bound on
Euler angles. The writer refuses a motion by these same rules, so what it writes reads
back. ``Tokens`` holds a header's tokens for the reader's parser, working out byte
offsets and lines only when a message needs one."""

import re
from bisect import bisect_right

import numpy as np

from mocapfit.errors import InputError

TOKEN = re.compile(rb"[{}]|[^\s{}]+")
_NEWLINE = re.compile(rb"\r\n|\r|\n")
# Euler angles beyond this many degrees are refused: no capture turns a joint 2,800
# times, and below it every angle, its double's spacing (1e-10 degrees) and the
# nearest-equivalent triple the writer picks stay exact enough and finite.
MAX_ANGLE = 1e6
# Characters that break a one-line message or a terminal (C0/C1 controls, line and
# paragraph separators); a joint name holding one is refused.
CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def show(tok):
    """A token quoted for a one-line message: at most 40 characters, controls escaped."""
    return repr(tok[:40] + ("..." if len(tok) > 40 else ""))


class Tokens:
    """Header tokens; byte offsets and line numbers are worked out only for a message."""

    def __init__(self, data, path):
        self.path = path
        self.data = data
        self.header_end = _motion_end(data)
        self.items = [t.decode("utf-8", "replace") for t in TOKEN.findall(data, 0, self.header_end)]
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
            self._offsets = [m.start() for m in TOKEN.finditer(self.data, 0, self.header_end)]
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
            self.error(f"expected {what or repr(word)}, found {show(tok)}", off)
        return off

    def number(self, what):
        tok, off = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            self.error(f"expected {what} (a number), found {show(tok)}", off)
        if not np.isfinite(value):
            self.error(f"{what} is {show(tok)}, expected a finite number", off)
        return value, tok


def _motion_end(data):
    """Byte offset where the header ends: just past the Frame Time value's line.

    The MOTION keyword, frame count and Frame Time are looked for together, so a joint
    whose name holds the words "frame time" does not end the header early; a header
    without that sequence ends at the first "Frame Time" (the parser then says what
    it found instead)."""
    m = HEADER_END.search(data) or re.search(rb"frame\s+time\s*:?\s*\S+", data, re.IGNORECASE)
    return m.end() if m else len(data)


HEADER_END = re.compile(rb"motion\s+frames\s*:?\s*\S+\s+frame\s+time\s*:?\s*\S+", re.IGNORECASE)
