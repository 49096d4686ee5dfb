"""Reading a BVH file: the HIERARCHY and the MOTION header, and the Motion built from
them and the block's values.

Any file either becomes a Motion meeting ``validate.check_motion`` (at least one frame,
frame time 1e-4..10 s, lengths within ±1e9 units, Euler angles within ±1e6 degrees,
names without control characters, joints nested at most MAX_DEPTH levels) or raises one ``InputError``
naming the file and line. The header's tokens (keywords case-insensitive, any
whitespace, line endings CR/LF/CRLF/mixed) come from ``bvh.syntax``, the MOTION block's
values from ``bvh.block``. Position channels on a joint replace its OFFSET for that
frame, as Blender reads them (``channels.build_motion``).
"""

from pathlib import Path

from mocapfit.errors import InputError
from mocapfit.formats.channels import CHANNEL_NAMES, build_motion
from mocapfit.skeleton import Skeleton
from mocapfit.validate import MAX_DEPTH, MAX_JOINT_FRAMES, MAX_LENGTH, check_frame_time, check_motion

from .block import block_start, parse_motion_block
from .syntax import CONTROL, Tokens, show

_MAX_COUNT_DIGITS = 12  # a frame count with more digits is not a file's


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
    tokens = Tokens(data, path)
    skel = _parse_hierarchy(tokens)
    frames, frame_time = _parse_motion_header(tokens, skel.num_joints)
    values = parse_motion_block(data, tokens, skel, frames)
    return check_motion(build_motion(skel, values, frame_time), path)


def _parse_hierarchy(tk):
    """The Skeleton of the HIERARCHY block; joints nest by an explicit stack (at most MAX_DEPTH levels)."""
    tok, off = tk.next("'HIERARCHY'")
    if tok.lower() != "hierarchy":
        tk.error(f"expected 'HIERARCHY' at the start of a BVH file, found {show(tok)}", off)
    tok, off = tk.next("'ROOT'")
    if tok.lower() != "root":
        tk.error(f"expected 'ROOT', found {show(tok)}", off)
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
        if CONTROL.search(name):
            tk.error(f"joint name {show(name)} holds a control character", first)
        if name in seen:
            tk.error(f"joint name {show(name)} appears twice", first)
        return name

    def offset_triple():
        tk.expect("OFFSET")
        out = []
        for _ in range(3):
            value, tok = tk.number("an OFFSET value")
            if abs(value) > MAX_LENGTH:
                tk.error(f"OFFSET value {show(tok)} is beyond ±{MAX_LENGTH:g} units", tk.pos - 1)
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
            tk.error(f"expected a channel count from 0 to 6, found {show(n_tok)}", n_off)
        chans = []
        for _ in range(int(n_tok)):
            c, c_off = tk.next("a channel name")
            if c.lower() not in CHANNEL_NAMES:
                tk.error(f"expected a channel name (Xposition ... Zrotation), found {show(c)} "
                         f"(CHANNELS says {n_tok})", c_off)
            chans.append(CHANNEL_NAMES[c.lower()])
        rot = [c for c in chans if c.endswith("rotation")]
        pos = [c for c in chans if c.endswith("position")]
        if len(rot) not in (0, 3) or len(pos) not in (0, 3) or len(set(chans)) != len(chans):
            tk.error(f"joint {show(name)} has channels {' '.join(chans)}, expected 0 or 3 distinct "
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
            if len(open_joints) >= MAX_DEPTH:  # refused here, before reading thousands more levels
                tk.error(f"joints nest more than {MAX_DEPTH} levels deep (the most mocapfit reads)", off)
            open_joints.append(joint_head(open_joints[-1]))
        elif low == "end":
            tk.expect("Site", "'Site' after 'End'")
            tk.expect("{")
            es_parents.append(open_joints[-1])
            es_offsets.append(offset_triple())
            tk.expect("}")
        else:
            tk.error(f"unknown keyword {show(tok)} in joint {show(names[open_joints[-1]])}, "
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
        tk.error(f"expected '{keyword}:', found {show(' '.join([*lead, tok]))}", off)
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
        tk.error(f"expected 'MOTION' after the hierarchy, found {show(tok)}", off)
    n_tok, n_off = _keyword_value(tk, "Frames", "the frame count")
    if not (n_tok.isascii() and n_tok.isdigit()) or len(n_tok) > _MAX_COUNT_DIGITS:
        tk.error(f"expected a whole frame count after 'Frames:', found {show(n_tok)}", n_off)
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
        tk.error(f"expected the frame time (a number), found {show(ft_tok)}", ft_off)
    # The exact Fraction of the text, unless the text is long or its exponent far out
    # (Fraction("1e-99999999999") would build a 10^11-digit integer): then its double.
    exact = ft_tok if len(ft_tok) <= 64 and 1e-30 < abs(ft) < 1e30 else ft
    try:
        frame_time = check_frame_time(exact, tk.path)
    except InputError as e:
        tk.error(f"frame time: {e.message}", ft_off)
    if tk.pos != len(tk.items):
        tk.error(f"unexpected {show(tk.peek())} after the frame time")
    rest = tk.data[tk.header_end:block_start(tk.data, tk)]
    if rest.strip():
        tk.error(f"unexpected {show(rest.strip().decode('utf-8', 'replace'))} after the frame time", ft_off)
    return frames, frame_time
