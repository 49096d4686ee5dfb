"""Writing a motion as BVH text.

Each joint keeps its channel order and End Sites; numbers get six decimals (half a
millionth of a unit at most); Euler triples follow ``Motion.euler_hint`` where the
reader left one, else stay continuous over frames. Output is deterministic, and a
motion whose text would not read back (non-finite or out-of-bound values, no frames,
names that do not tokenise back: the rules of ``bvh.syntax``) is refused with a
MocapfitError before any file is made. The MOTION text is made a block of frames at a
time and streamed to the file, so the whole of it is never in memory.
"""

from fractions import Fraction

import numpy as np

from mocapfit.errors import InputError, MocapfitError
from mocapfit.formats.atomic import atomic_output
from mocapfit.formats.channels import channel_values, dfs_order, joint_children
from mocapfit.validate import MAX_LENGTH, check_motion

from .syntax import CONTROL, HEADER_END, MAX_ANGLE, TOKEN, show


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
            tokens = [t.decode("utf-8") for t in TOKEN.findall(name.encode("utf-8"))]
        except UnicodeError:
            tokens = None
        if (tokens is None or " ".join(tokens) != name or "{" in tokens or "}" in tokens
                or CONTROL.search(name) or HEADER_END.search(name.encode("utf-8", "replace"))):
            raise MocapfitError(f"{where}: cannot write as BVH: joint name {show(name)} would not read back "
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
            raise MocapfitError(f"{where}: cannot write as BVH: frame {row} {chan} of joint {show(name)} is "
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
