"""Fuzzing the BVH reader and writer (issue 12): every input gets a clear answer.

Seeded mutations of the fixture BVHs (cut to a few frames, or whole): truncation,
flipped or inserted bytes, deleted/duplicated/swapped lines, wrong channel counts and
names, wrong ``Frames:``, NaN/inf/1e308 and other hostile literals in values and
OFFSETs, zero frames, hostile frame times, odd joint names, CRLF/CR/tabs/blank lines,
trailing garbage, keyword case and spacing, and generated deep (up to 5000: beyond MAX_DEPTH refused) and wide
hierarchies. Each case must either

* read, describe (``info``'s numbers all finite), write as BVH and read back to the
  motion read (names, layout, frames, frame time exact; offsets, channel values and
  translations to 1e-6 units/degrees, rotations to 1e-6 degrees), and for a fixed
  subsample of accepted cases also write and read back as USD; or
* raise ``InputError`` whose message is one line starting with the file's path (and
  whose line number, if any, is a line of the file), leaving no file in the output
  folder.

Any other exception, a RuntimeWarning (an overflow), or a case running 30 s
(``signal.alarm``) is a failure. Cases run in process; a few go through the real CLI.
``make_case(i)`` rebuilds case ``i``'s bytes (the id names its base and mutations).
"""

import math
import random
import re
import subprocess
import sys
import time
import warnings
from fractions import Fraction

import numpy as np
import pytest

from mocapfit import quat
from mocapfit.cli.info import describe
from mocapfit.errors import InputError
from mocapfit.formats import load_motion, save_motion
from mocapfit.formats.bvh import channel_values, format_bvh, parse_bvh, read_bvh, write_bvh
from mocapfit.validate import MAX_DEPTH

from bvh_refusals import assert_refused_at
from conftest import FIXTURES, ROOT, time_limit

SEED = 1212
N_CASES = 760
N_USD = 50  # accepted cases also taken through USD (slower than BVH)
TIME_LIMIT = 30  # seconds per case
FIXTURE_FILES = sorted(FIXTURES.glob("*.bvh"))

# ------------------------------------------------------------------------ the bases
_FT = re.compile(rb"frame\s+time\s*:?[^\n]*\n", re.IGNORECASE)


def _split(data):
    """(header lines up to and including Frame Time, frame lines) of a well-formed file."""
    m = _FT.search(data)
    return data[:m.end()].split(b"\n")[:-1], data[m.end():].split(b"\n")


def _join(header, frames):
    header = [re.sub(rb"^(\s*Frames:\s*)\d+", rb"\g<1>%d" % len(frames), h, flags=re.I) for h in header]
    return b"\n".join(header + frames) + b"\n"


_BASE_CACHE = {}


def _fixture(name):
    if name not in _BASE_CACHE:
        data = (FIXTURES / name).read_bytes()
        header, frames = _split(data)
        _BASE_CACHE[name] = (header, [f for f in frames if f.strip()])
    return _BASE_CACHE[name]


def deep_chain(n, frames=2, rng=None):
    """A chain of ``n`` joints below a root, each one unit above its parent."""
    rng = rng or random.Random(n)
    lines = [b"HIERARCHY", b"ROOT root", b"{", b"OFFSET 0 0 0",
             b"CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for i in range(n):
        lines += [b"JOINT j%d" % i, b"{", b"OFFSET 0 1 0", b"CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += [b"End Site", b"{", b"OFFSET 0 1 0", b"}"] + [b"}"] * (n + 1)
    lines += [b"MOTION", b"Frames: %d" % frames, b"Frame Time: 0.033333"]
    for _ in range(frames):
        lines.append(b" ".join(b"%.2f" % rng.uniform(-5, 5) for _ in range(6 + 3 * n)))
    return b"\n".join(lines) + b"\n"


def wide_tree(n, frames=2, rng=None):
    """A root with ``n`` children, each with an End Site."""
    rng = rng or random.Random(n)
    lines = [b"HIERARCHY", b"ROOT root", b"{", b"OFFSET 0 0 0", b"CHANNELS 3 Xposition Yposition Zposition"]
    for i in range(n):
        lines += [b"JOINT k%d" % i, b"{", b"OFFSET %d 1 0" % i, b"CHANNELS 3 Xrotation Yrotation Zrotation",
                  b"End Site", b"{", b"OFFSET 0 1 0", b"}", b"}"]
    lines += [b"}", b"MOTION", b"Frames: %d" % frames, b"Frame Time: 0.01"]
    for _ in range(frames):
        lines.append(b" ".join(b"%.3f" % rng.uniform(-90, 90) for _ in range(3 + 3 * n)))
    return b"\n".join(lines) + b"\n"


def _base(rng):
    """(name, bytes) of a case's starting file."""
    r = rng.random()
    if r < 0.012:
        n = rng.choice([998, 1000, 3000, 3000, 5000])
        return f"deep{n}", deep_chain(n, rng=rng)
    if r < 0.018:
        return "wide2000", wide_tree(2000, rng=rng)
    path = rng.choice(FIXTURE_FILES)
    short = path.stem.split("_")[0] + path.stem.split("_")[-1][:6]
    if r < 0.04:  # whole file: the block is long enough for the chunked fast path
        return short + "-all", path.read_bytes()
    header, frames = _fixture(path.name)
    k = rng.choice([1, 1, 2, 3, 5, 8])
    start = rng.randrange(0, max(1, len(frames) - k))
    return f"{short}-{k}f", _join(header, frames[start:start + k])


# -------------------------------------------------------------------- the mutations
HOSTILE_VALUES = [b"nan", b"NaN", b"inf", b"-inf", b"Infinity", b"1e308", b"-1e308", b"1.8e308", b"-1.8e308",
                  b"1e309", b"1e300", b"1e10", b"-1e9", b"999999999", b"1e6", b"-1000000", b"1000000.5",
                  b"1e-320", b"0x10", b"1,5", b"--1", b"1e", b"+5", b"5.", b".5", b"-0", b"1_0", b"\xd9\xa3",
                  b"1.2.3", b"-", b".", b"12345678901234567890", b"0.0000000000000001", b"1E+2"]
FRAME_TIMES = [b"0", b"-0.033333", b"1e300", b"86400", b"1e-9", b"0.00001", b"0.0001", b"10", b"10.000001",
               b"nan", b"inf", b"abc", b"1e-99999999999", b"0.0333333333333333333333333333333333333",
               b"1/30", b"0.008333", b"+0.04", b"4e-2", b"0." + b"0" * 3000 + b"1", b""]
FRAME_COUNTS = [b"0", b"-1", b"x", b"", b"3.0", b"1e3", b"99999999999999", b"9" * 5000, b"\xd9\xa3", b"\xc2\xb2"]
ODD_NAMES = [b"", b" ", b"a b", b"a  b", b"a\tb", "\u00fcn\u00efc\u00f8d\u00e9".encode(), "\u65e5\u672c".encode(),
             "\U0001f642".encode(), b"\xff\xfe", b"{", b"a{b", b"a}b", b"End", b"Site", b"JOINT", b"MOTION",
             b"Frame Time", b"MOTION Frames: 1 Frame Time: 0.1", b"\x01ctl", "\u2028".encode(), b"x" * 1000,
             b"mixamorig:Hips", b"l'epaule", b'a"b', b"\x1c", b"\xc2\x85"]
CHANNEL_WORDS = [b"Xrotation", b"xROTATION", b"Wrotation", b"Xposition", b"rotation", b"", b"Zrotation Zrotation"]


def _frame_rows(lines):
    """Indices of the frame lines (after Frame Time)."""
    for i, line in enumerate(lines):
        if re.match(rb"\s*frame\s+time", line, re.I):
            return list(range(i + 1, len(lines)))
    return []


def _pick(rng, lines, pattern):
    hits = [i for i, line in enumerate(lines) if re.search(pattern, line, re.I)]
    return rng.choice(hits) if hits else None


def m_del_line(rng, lines):
    if len(lines) > 1:
        del lines[rng.randrange(len(lines))]


def m_dup_line(rng, lines):
    i = rng.randrange(len(lines))
    lines.insert(i, lines[i])


def m_swap_lines(rng, lines):
    i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
    lines[i], lines[j] = lines[j], lines[i]


def m_del_frame(rng, lines):
    rows = _frame_rows(lines)
    if rows:
        del lines[rng.choice(rows)]


def m_channel_count(rng, lines):
    i = _pick(rng, lines, rb"channels")
    if i is not None:
        new = rng.choice([b"0", b"1", b"2", b"4", b"5", b"6", b"7", b"9", b"x", b"-3", b"3.0", b"\xc2\xb2", b""])
        lines[i] = re.sub(rb"(channels\s+)\S+", rb"\g<1>" + new, lines[i], flags=re.I)


def _replace_word(rng, lines, pattern, first, choices, indent=b""):
    """One word from index ``first`` on, of a line matching ``pattern``, replaced by one of
    ``choices``; the words before ``first`` (the keyword, the channel count) stay."""
    i = _pick(rng, lines, pattern)
    if i is not None:
        words = lines[i].split()
        if len(words) > first:
            words[rng.randrange(first, len(words))] = rng.choice(choices)
            lines[i] = indent + b" ".join(words)


def m_channel_name(rng, lines):
    _replace_word(rng, lines, rb"channels", 2, CHANNEL_WORDS)


def m_frames(rng, lines):
    i = _pick(rng, lines, rb"^\s*frames")
    if i is not None:
        rows = len(_frame_rows(lines))
        new = rng.choice(FRAME_COUNTS + [b"%d" % max(rows - 1, 0), b"%d" % (rows + 1), b"%d" % (2 * rows)])
        lines[i] = re.sub(rb"(frames\s*:?\s*)\S*", rb"\g<1>" + new.replace(b"\\", b"\\\\"), lines[i], flags=re.I)


def m_zero_frames(rng, lines):
    rows = _frame_rows(lines)
    keep = rng.random() < 0.3  # "Frames: 0" with the frame lines still there
    i = _pick(rng, lines, rb"^\s*frames")
    if i is not None:
        lines[i] = b"Frames: 0"
    if rows and not keep:
        del lines[rows[0]:]


def m_frame_time(rng, lines):
    i = _pick(rng, lines, rb"frame\s+time")
    if i is not None:
        lines[i] = b"Frame Time: " + rng.choice(FRAME_TIMES)


def _poke_token(rng, line, value):
    words = line.split()
    if not words:
        return line
    words[rng.randrange(len(words))] = value
    return b" ".join(words)


def m_value(rng, lines):
    rows = _frame_rows(lines)
    for _ in range(rng.choice([1, 1, 3])):
        if rows:
            i = rng.choice(rows)
            lines[i] = _poke_token(rng, lines[i], rng.choice(HOSTILE_VALUES))


def m_offset(rng, lines):
    _replace_word(rng, lines, rb"offset", 1, HOSTILE_VALUES, indent=b"\t")


def m_big_valid(rng, lines):
    """Large values inside the bounds: must be read and written back exactly."""
    rows = _frame_rows(lines)
    for i in rows[:3]:
        words = lines[i].split()
        if words:
            k = rng.randrange(len(words))
            words[k] = rng.choice([b"999999.5", b"-999999", b"123456.789", b"720.25", b"-3600"])
            lines[i] = b" ".join(words)


def m_name(rng, lines):
    i = _pick(rng, lines, rb"^\s*(joint|root)\b")
    if i is None:
        return
    if rng.random() < 0.25:  # a duplicate of another joint's name
        j = _pick(rng, lines, rb"^\s*joint\b")
        name = lines[j].split(None, 1)[1] if j is not None and len(lines[j].split()) > 1 else b"dup"
    else:
        name = rng.choice(ODD_NAMES)
    keyword = lines[i].split()[0] if lines[i].split() else b"JOINT"
    lines[i] = b"\t" + keyword + b" " + name


def m_whitespace(rng, lines):
    kind = rng.randrange(6)
    for i in range(len(lines)):
        if kind == 0:
            lines[i] = lines[i].replace(b" ", b"\t")
        elif kind == 1:
            lines[i] = lines[i].strip()
        elif kind == 2:
            lines[i] = b"  " + lines[i].replace(b" ", b"   ") + b" \t"
        elif kind == 3 and rng.random() < 0.2:
            lines[i] = lines[i] + b"\n"  # blank lines
        elif kind == 4 and rng.random() < 0.1:
            lines[i] = lines[i].replace(b" ", rng.choice([b"\x0b", b"\x0c", b"\x0c\x0b "]), 2) + b"\x0b\x0c"
        elif kind == 5 and rng.random() < 0.05:
            lines[i] = b"\t" * 40 + lines[i]


def m_trailing(rng, lines):
    lines.append(rng.choice([b"garbage", b"1 2 3", b"}", b"MOTION", b"\x00\x01\x02", b"\xff" * 20, b"# comment",
                             b" ".join([b"0"] * 5), b"\t", b"", b"end"]))


def m_header_junk(rng, lines):
    rows = _frame_rows(lines)
    i = rng.randrange(max(1, (rows[0] if rows else len(lines)) - 1))
    lines.insert(i, rng.choice([b"FOO 1 2", b"End Site", b"{", b"}", b"OFFSET 1 2 3", b"CHANNELS 3 Xrotation",
                                b"ROOT again", b"JOINT", b"MOTION", b"Frames: 2"]))


def m_number_format(rng, lines):
    """Same numbers in other spellings (exponents, '+', padding): the general path."""
    style = rng.choice([b"%.6e", b"%+.4f", b"%010.3f", b"%.14f", b"%g"])
    for i in _frame_rows(lines):
        try:
            lines[i] = b" ".join(style % float(w) for w in lines[i].split())
        except ValueError:
            pass


def m_keywords(rng, lines):
    kind = rng.randrange(4)
    for i, line in enumerate(lines):
        if kind == 0:
            lines[i] = line.lower()
        elif kind == 1:
            lines[i] = re.sub(rb"(frames|time):\s*", rb"\1:", line, flags=re.I)
        elif kind == 2:
            lines[i] = re.sub(rb"(frames|time):", rb"\1 :", line, flags=re.I)
        elif kind == 3:
            lines[i] = line.upper() if re.match(rb"\s*(hierarchy|root|joint|offset|channels|end|motion)", line, re.I) \
                else line


def m_end_site(rng, lines):
    i = _pick(rng, lines, rb"end\s+site")
    if i is not None and rng.random() < 0.5:
        del lines[i:i + 4]  # the End Site block
    elif i is not None:
        lines[i] = b"End"


STRUCTURED = [m_del_line, m_dup_line, m_swap_lines, m_del_frame, m_channel_count, m_channel_name, m_frames,
              m_zero_frames, m_frame_time, m_value, m_value, m_offset, m_big_valid, m_name, m_name,
              m_whitespace, m_trailing, m_header_junk, m_number_format, m_keywords, m_end_site]


def b_truncate(rng, data):
    return data[:rng.randrange(len(data))]


def b_flip(rng, data):
    a = bytearray(data)
    for _ in range(rng.choice([1, 2, 8])):
        a[rng.randrange(len(a))] = rng.randrange(256)
    return bytes(a)


def b_insert(rng, data):
    i = rng.randrange(len(data) + 1)
    return data[:i] + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 6))) + data[i:]


def b_crlf(rng, data):
    return data.replace(b"\n", b"\r\n")


def b_cr(rng, data):
    return data.replace(b"\n", b"\r")


def b_mixed_eol(rng, data):
    return b"".join(line + rng.choice([b"\n", b"\r\n", b"\r"]) for line in data.split(b"\n"))


def b_bom(rng, data):
    return b"\xef\xbb\xbf" + data


def b_nul(rng, data):
    i = rng.randrange(len(data) + 1)
    return data[:i] + b"\x00" + data[i:]


BYTES = [b_truncate, b_truncate, b_flip, b_flip, b_insert, b_crlf, b_cr, b_mixed_eol, b_bom, b_nul]


def make_case(i):
    """(id, bytes) of fuzz case ``i``, the same on every run."""
    rng = random.Random(SEED * 1_000_003 + i)
    base, data = _base(rng)
    steps = []
    big = len(data) > 100_000
    n_struct = 0 if rng.random() < 0.15 else rng.choice([1, 1, 1, 2])
    if n_struct:
        lines = data.split(b"\n")
        for _ in range(n_struct):
            fn = rng.choice(STRUCTURED)
            if big and fn is m_number_format:
                fn = m_value  # re-spelling 10^5 numbers costs seconds
            fn(rng, lines)
            steps.append(fn.__name__[2:])
        data = b"\n".join(lines)
    if not n_struct or rng.random() < 0.35:
        fn = rng.choice(BYTES)
        if data:
            data = fn(rng, data)
        steps.append(fn.__name__[2:])
    return f"{i:03d}-{base}-{'+'.join(steps)}", data


# ---------------------------------------------------------------------- the checks
def _eol_count(data):
    return len(re.findall(rb"\r\n|\r|\n", data))


def rot_error_deg(a, b):
    """Largest rotation angle between quaternion arrays (degrees)."""
    return float(np.degrees(np.linalg.norm(quat.log(quat.mul(quat.conj(a), quat.align(b, a))), axis=-1).max()))


def assert_same_motion(m, back, usd=False):
    """``back`` (read from what ``m`` was written as) is ``m`` to the writer's precision:
    six decimals in BVH (5e-7 units or degrees), doubles in USD's lossless route."""
    s, b = m.skeleton, back.skeleton
    assert b.names == s.names and np.array_equal(b.parents, s.parents)
    assert back.num_frames == m.num_frames
    assert np.array_equal(b.end_site_parents, s.end_site_parents)
    if usd:
        assert abs(float(back.frame_time) - float(m.frame_time)) <= 1e-12 * float(m.frame_time)
        tol = dict(rtol=1e-9, atol=1e-9)
    else:
        assert b.channels == s.channels
        exact = m.frame_time * 10**30
        if exact.denominator == 1:  # a decimal of up to 30 places is written exactly
            assert back.frame_time == m.frame_time
        else:
            assert abs(float(back.frame_time) - float(m.frame_time)) <= 1e-15 * float(m.frame_time)
        tol = dict(rtol=1e-12, atol=1e-6)
        got, _ = channel_values(back)
        want, _ = channel_values(m)
        assert np.allclose(got, want, **tol)
    assert np.allclose(b.offsets, s.offsets, **tol)
    assert np.allclose(b.end_site_offsets, s.end_site_offsets, **tol)
    assert np.allclose(back.translations, m.translations, **tol)
    # Three angles each rounded to 5e-7 degrees compose to at most 1.5e-6 degrees.
    assert rot_error_deg(back.rotations, m.rotations) <= 1.5e-6


def run_case(case_id, data, folder, usd=False):
    """'accepted' or 'refused'; AssertionError or any other exception is a failure."""
    src = folder / "in" / f"{case_id[:3]}.bvh"
    out_dir = folder / "out"
    src.write_bytes(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # an overflow or invalid value is a bug
            with time_limit(TIME_LIMIT):
                try:
                    m = load_motion(src)
                except InputError as e:
                    msg = str(e)
                    assert msg.startswith(f"{src}:"), msg
                    assert len(msg.splitlines()) == 1 and "\n" not in msg and "\r" not in msg, repr(msg)
                    assert e.line is None or 1 <= e.line <= _eol_count(data) + 1, (e.line, msg)
                    assert not list(out_dir.iterdir())
                    return "refused"
                d = describe(m, src)
                for key in ("fps", "frame_time_seconds", "duration_seconds", "body_height"):
                    assert math.isfinite(d[key]), (key, d[key])
                assert d["frames"] >= 1 and d["fps"] > 0
                out = out_dir / "out.bvh"
                save_motion(m, out)
                assert_same_motion(m, read_bvh(out))
                if usd:
                    out_usd = out_dir / "out.usda"
                    save_motion(m, out_usd)
                    assert_same_motion(m, load_motion(out_usd), usd=True)
                return "accepted"
    finally:
        for p in out_dir.iterdir():
            p.unlink()


def test_fuzz_bvh(tmp_path, record_property):
    (tmp_path / "in").mkdir()
    (tmp_path / "out").mkdir()
    counts = {"accepted": 0, "refused": 0}
    failures = []
    usd_done = 0
    t0 = time.perf_counter()
    for i in range(N_CASES):
        case_id, data = make_case(i)
        # USD for every third accepted small case until N_USD (deep/wide/whole files are slow in USD)
        small = len(data) < 100_000 and not case_id[4:].startswith(("deep", "wide"))
        usd = small and usd_done < N_USD and counts["accepted"] % 3 == 0
        try:
            answer = run_case(case_id, data, tmp_path, usd=usd)
        except Exception as e:  # noqa: BLE001 - any other exception is what this test looks for
            failures.append(f"{case_id}: {type(e).__name__}: {str(e)[:300]}")
            continue
        counts[answer] += 1
        usd_done += usd and answer == "accepted"
    elapsed = time.perf_counter() - t0
    summary = (f"fuzz_bvh: {N_CASES} cases, {counts['accepted']} accepted ({usd_done} also via USD), "
               f"{counts['refused']} refused, {len(failures)} failures, {elapsed:.1f} s")
    print(summary)
    record_property("fuzz_bvh", summary)
    assert not failures, summary + "\n" + "\n".join(failures[:30])
    # Both answers are exercised in earnest, and the USD subsample is full.
    assert counts["accepted"] >= 150 and counts["refused"] >= 300, summary
    assert usd_done == N_USD, summary


# ------------------------------------------------ the brief's cases, answers pinned
SINE = FIXTURES / "fairmotion_sinusoidal.bvh"  # 4 joints, 120 frames; frame line 1 is file line 25


def _sine(*edits):
    """The sine fixture with each (old, new) bytes pair replaced at its first occurrence."""
    data = SINE.read_bytes()
    for old, new in edits:
        assert old in data
        data = data.replace(old, new, 1)
    return data


_FIRST_ROW = b"\t-3.0 6.0 5.0 0.0 0.0 0.0 0.0 0.0 0.0 -90.0 0.0 0.0 0.0 0.0 0.0\n"
PINNED = {
    # name: (bytes, line or None, text in the message)
    "root_pos_1e308": (_sine((_FIRST_ROW, _FIRST_ROW.replace(b"-3.0", b"1e308"))), 25,
                       "Xposition value 1e+308 of joint 'base' (channel 1) is beyond ±1e+09 units"),
    "root_rot_m1e308": (_sine((_FIRST_ROW, _FIRST_ROW.replace(b"5.0 0.0", b"5.0 -1e308"))), 25,
                        "Xrotation value -1e+308 of joint 'base' (channel 4) is beyond ±1e+06 degrees"),
    "root_rot_1.8e308": (_sine((_FIRST_ROW, _FIRST_ROW.replace(b"5.0 0.0", b"5.0 1.8e308"))), 25,
                         "value '1.8e308' in channel 4 is inf, expected a finite number"),
    "offset_1e308": (_sine((b"OFFSET 0.0 5.0 0.0", b"OFFSET 0.0 1e308 0.0")), 8,
                     "OFFSET value '1e308' is beyond ±1e+09 units"),
    "frames_0": (_sine((b"Frames: 120", b"Frames: 0")), 23, "'Frames: 0', expected at least one frame"),
    "frames_0_no_lines": (SINE.read_bytes().split(b"Frames: 120")[0] + b"Frames: 0\nFrame Time: 0.01\n", 23,
                          "'Frames: 0', expected at least one frame"),
    "frame_time_1e300": (_sine((b"Frame Time: 0.016666666666666666", b"Frame Time: 1e300")), 24,
                         "frame time: 1e+300 s is outside 0.0001..10 s"),
    "frame_time_86400": (_sine((b"Frame Time: 0.016666666666666666", b"Frame Time: 86400")), 24,
                         "frame time: 86400 s is outside 0.0001..10 s"),
    "frame_time_0": (_sine((b"Frame Time: 0.016666666666666666", b"Frame Time: 0")), 24,
                     "frame time: 0 s is outside"),
    "frame_time_nan": (_sine((b"Frame Time: 0.016666666666666666", b"Frame Time: nan")), 24,
                       "frame time: 'nan' is not a frame time"),
    "frame_time_junk": (_sine((b"Frame Time: 0.016666666666666666", b"Frame Time: 0.01 fps")), 24,
                        "unexpected 'fps' after the frame time"),
    "control_byte": (_sine((_FIRST_ROW, _FIRST_ROW.replace(b"6.0 5.0", b"6.0\x01 5.0"))), 25,
                     "control byte 0x01 in the MOTION block"),
    "name_control": (_sine((b"JOINT child2", b"JOINT chi\x1bld2")), 10, "holds a control character"),
    "name_duplicate": (_sine((b"JOINT child2", b"JOINT child1")), 10, "joint name 'child1' appears twice"),
    "name_empty": (_sine((b"JOINT child2", b"JOINT")), 11, "expected a joint name before '{'"),
    "frames_unicode_digit": (_sine((b"Frames: 120", "Frames: \u00b2".encode())), 23,
                             "expected a whole frame count"),
    "frames_huge_no_channels": (b"HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 100000000000\n"
                                b"Frame Time: 0.01\n\n\n", 8, "100000000000 frames x 1 joints is more than"),
    "frames_over_blank_lines": (b"HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 3\n"
                                b"Frame Time: 0.01\n\n\n", 9, "'Frames: 3' but the file has 2 (blank) frame lines"),
    "angle_over_1e6": (_sine((_FIRST_ROW, _FIRST_ROW.replace(b"-90.0", b"1000000.5"))), 25,
                       "Xrotation value 1000000.5 of joint 'child2' (channel 10) is beyond ±1e+06 degrees"),
}


@pytest.mark.parametrize("name", sorted(PINNED))
def test_pinned_hostile_inputs_refused_at_their_line(name, tmp_path):
    data, line, text = PINNED[name]
    assert_refused_at(tmp_path / f"{name}.bvh", data, line, text)


def test_deep_wide_odd_names_and_bounds_accepted(tmp_path):
    # MAX_DEPTH nested joints, the most read (was a RecursionError at ~1000; deeper is
    # refused, tests/test_depth.py): FK reaches one unit per joint.
    m = parse_bvh(deep_chain(MAX_DEPTH - 1, frames=1))
    assert m.num_joints == MAX_DEPTH and m.skeleton.parents[-1] == MAX_DEPTH - 2
    rest = m.replace(rotations=quat.identity(m.rotations.shape[:2]))
    assert rest.world_positions(True)[0, -1, 1] == pytest.approx(MAX_DEPTH + m.translations[0, 0, 1])
    text = format_bvh(m)
    # Indentation stops at 64 tabs (+2 inside an End Site): linear, not quadratic, text.
    assert max(len(line) - len(line.lstrip("\t")) for line in text.splitlines()) == 66
    again = parse_bvh(text)
    assert_same_motion(m, again)
    # Names with spaces and unicode, a UTF-8 BOM, CRLF, angles up to 1e6 degrees and
    # positions up to 1e9 units: all read, and read back from what the writer writes.
    data = _sine((b"JOINT child1", "JOINT l\u00e9ft  \u624b arm".encode()), (b"ROOT base", b"ROOT my root"),
                 (_FIRST_ROW, _FIRST_ROW.replace(b"-3.0 6.0", b"999999999.5 6.0").replace(b"-90.0", b"-999999.75")))
    m = parse_bvh(b"\xef\xbb\xbf" + data.replace(b"\n", b"\r\n"), "odd.bvh")
    assert m.skeleton.names[:2] == ("my root", "l\u00e9ft \u624b arm")
    assert m.translations[0, 0, 0] == 999999999.5 and m.euler_hint[0, 2, 0] == -999999.75
    out = tmp_path / "odd.bvh"
    write_bvh(m, out)
    back = read_bvh(out)
    assert_same_motion(m, back)
    assert back.translations[0, 0, 0] == 999999999.5 and back.euler_hint[0, 2, 0] == -999999.75


def test_channel_less_skeleton_round_trips():
    # No channels at all: a static pose of blank frame lines, as the writer writes it.
    data = (b"HIERARCHY\nROOT r\n{\nOFFSET 1 2 3\nCHANNELS 0\nJOINT a b\n{\nOFFSET 0 4 0\nCHANNELS 0\n"
            b"End Site\n{\nOFFSET 0 1 0\n}\n}\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n\n\n")
    m = parse_bvh(data)
    assert m.num_frames == 2 and m.frame_time == Fraction(1, 2)
    assert np.array_equal(m.world_positions(True)[1], [[1, 2, 3], [1, 6, 3], [1, 7, 3]])
    text = format_bvh(m)
    assert text.endswith("Frame Time: 0.5\n\n\n")
    assert_same_motion(m, parse_bvh(text))


def test_writer_refuses_what_would_not_read_back(tmp_path):
    from mocapfit.errors import MocapfitError

    m = read_bvh(SINE)
    out = tmp_path / "out.bvh"
    bad = {
        "inf translation": m.replace(translations=np.where(np.arange(4)[None, :, None] == 0, np.inf, m.translations)),
        "no frames": m[:0],
        "frame time 86400": m.replace(frame_time=Fraction(86400)),
        "spinning joint": m.replace(euler_hint=np.where(np.isnan(m.euler_hint), 0, m.euler_hint) + 2e6),
        "name with a brace": m.replace(skeleton=m.skeleton.replace(names=("base", "a{b", "child2", "child3"))),
    }
    for what, motion in bad.items():
        with pytest.raises(MocapfitError) as info:
            write_bvh(motion, out)
        msg = str(info.value)
        assert msg.startswith(f"{out}: cannot write as BVH: ") and len(msg.splitlines()) == 1, (what, msg)
        assert list(tmp_path.iterdir()) == [], what


def test_random_motions_write_read_identity():
    # Write -> read identity over random skeletons (tree shapes, channel layouts and
    # orders, names) and random rotations and translations within the bounds: a seeded
    # property test; hypothesis would add shrinking, not coverage, at a new dependency.
    from mocapfit import Motion, Skeleton

    rng = np.random.default_rng(SEED)
    orders = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
    for trial in range(60):
        J = int(rng.integers(1, 40))
        tree = [-1] + [int(rng.integers(0, j)) for j in range(1, J)]
        # Relabelled in depth-first pre-order, the order a BVH file lists joints in.
        kids = [[c for c in range(J) if tree[c] == j] for j in range(J)]
        order, stack = [], [0]
        while stack:
            order.append(stack.pop())
            stack.extend(reversed(kids[order[-1]]))
        label = {old: new for new, old in enumerate(order)}
        parents = [-1] + [label[tree[old]] for old in order[1:]]
        channels = []
        for j in range(J):
            rot = tuple(f"{a}rotation" for a in orders[rng.integers(6)]) if rng.random() < 0.9 else ()
            pos = tuple(f"{a}position" for a in "XYZ") if (j == 0 or rng.random() < 0.1) else ()
            channels.append(pos + rot if rng.random() < 0.7 else rot + pos)
        names = [f"j{j}" + ("" if rng.random() < 0.8 else " \u00e9 x") for j in range(J)]
        # End Sites in file order: a joint's come when it closes, after its children's.
        closed = []
        stack = [(0, False)]
        while stack:
            j, done = stack.pop()
            if done:
                closed.append(j)
                continue
            stack.append((j, True))
            stack.extend((c, False) for c in reversed(range(j + 1, J)) if parents[c] == j)
        rank = np.argsort(closed)
        ends = rng.integers(0, J, int(rng.integers(0, J + 1)))
        ends = ends[np.argsort(rank[ends], kind="stable")]
        skel = Skeleton(names, parents, rng.uniform(-1e3, 1e3, (J, 3)), ends,
                        rng.uniform(-10, 10, (len(ends), 3)), channels)
        F = int(rng.integers(1, 30))
        trans = np.broadcast_to(skel.offsets, (F, J, 3)).copy()
        animated = skel.has_position_channels()
        trans[:, animated] = rng.uniform(-1e4, 1e4, (F, int(animated.sum()), 3))
        q = rng.normal(size=(F, J, 4))
        rots = q / np.linalg.norm(q, axis=-1, keepdims=True)
        rots[:, [not any(c.endswith("rotation") for c in ch) for ch in channels]] = [0, 0, 0, 1]  # BVH: fixed
        ft = Fraction(int(rng.integers(1, 1000)), int(rng.choice([24, 30, 60, 100, 120, 1000])))
        ft = min(max(ft, Fraction(1, 10000)), Fraction(10))
        m = Motion(skel, trans, rots, ft)
        back = parse_bvh(format_bvh(m))
        assert_same_motion(m, back)
        assert back.skeleton.channels == skel.channels, trial


# ------------------------------------------------------------------ through the CLI
CLI_CASES = [
    ("info", "frames_0", None),
    ("convert", "root_pos_1e308", ".bvh"),
    ("convert", "frame_time_86400", ".usda"),
    ("convert", "control_byte", ".bvh"),
    ("info", "name_control", None),
    ("convert", "frames_0", ".usda"),
]


@pytest.mark.parametrize("command,case,ext", CLI_CASES, ids=[f"{c}-{n}{e or ''}" for c, n, e in CLI_CASES])
def test_cli_one_line_exit_1_no_output(command, case, ext, tmp_path):
    data, line, text = PINNED[case]
    src = tmp_path / "in.bvh"
    src.write_bytes(data)
    args = [command, str(src)] + ([str(tmp_path / f"out{ext}")] if ext else [])
    r = subprocess.run([sys.executable, "-m", "mocapfit", *args], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"{src}:{line}: " in lines[0] and text in lines[0], lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.bvh"]
