import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
from bvh_refusals import assert_refused_at
from conftest import FIXTURES, corpus_files, need_corpus
from rawbvh import raw_fk, read_raw

from mocapfit.body import analysis
from mocapfit.errors import InputError
from mocapfit.formats.bvh import decimal_tokens, fixed6_lines, format_bvh, parse_bvh, read_bvh, write_bvh
from mocapfit.formats.channels import channel_values

CORPUS_BVH = corpus_files("bvh", "*.bvh")


def all_bvh():
    return CORPUS_BVH or sorted(FIXTURES.glob("*.bvh"))


@pytest.mark.parametrize("path", all_bvh(), ids=lambda p: p.name)
def test_read_matches_raw_and_round_trips(path, tmp_path):
    m = read_bvh(path)
    names, parents, offsets, channels, ends, raw_values = read_raw(path)
    assert list(m.skeleton.names) == names
    assert list(m.skeleton.parents) == parents
    assert np.array_equal(m.skeleton.offsets, offsets)
    assert [list(c) for c in m.skeleton.channels] == channels
    assert list(m.skeleton.end_site_parents) == [e[0] for e in ends]
    values, order = channel_values(m)
    assert order == list(range(m.num_joints))
    assert np.abs(values - raw_values).max() <= 1e-9
    # Positions and the Euler hint are the file's numbers exactly, as float() reads them.
    col = 0
    for j, chans in enumerate(channels):
        for i, c in enumerate(chans):
            if c.endswith("position"):
                assert np.array_equal(m.translations[:, j, "XYZ".index(c[0])], raw_values[:, col + i])
        rot = [col + i for i, c in enumerate(chans) if c.endswith("rotation")]
        if rot:
            assert np.array_equal(m.euler_hint[:, j], raw_values[:, rot])
        col += len(chans)

    out = tmp_path / "out.bvh"
    write_bvh(m, out)
    m2 = read_bvh(out)
    assert m2.skeleton.names == m.skeleton.names
    assert np.array_equal(m2.skeleton.parents, m.skeleton.parents)
    assert np.abs(m2.skeleton.offsets - m.skeleton.offsets).max() <= 1e-6
    assert np.allclose(m2.skeleton.end_site_offsets, m.skeleton.end_site_offsets, rtol=0, atol=1e-6)
    assert m2.skeleton.channels == m.skeleton.channels
    assert m2.num_frames == m.num_frames
    assert m2.frame_time == m.frame_time
    v2, _ = channel_values(m2)
    assert np.abs(v2 - raw_values).max() <= 1e-6
    h = analysis.body_height(m)
    assert np.abs(m2.world_positions(True) - m.world_positions(True)).max() <= 1e-6 * h
    # Deterministic, and stable under a second write.
    assert format_bvh(m) == out.read_text()
    assert format_bvh(m2) == out.read_text()


def _same_floats(got, words):
    want = np.array([float(w) for w in words])
    return got.shape == want.shape and np.array_equal(got.view(np.uint64), want.view(np.uint64))


def test_decimal_tokens_equal_float_bit_for_bit():
    rng = np.random.default_rng(11)
    words = []
    for _ in range(20000):
        sign = "-" if rng.random() < 0.5 else ""
        whole = "".join(str(d) for d in rng.integers(0, 10, rng.integers(0, 7 - len(sign))))
        frac = "".join(str(d) for d in rng.integers(0, 10, rng.integers(0, 9)))
        w = sign + whole + ("." + frac if rng.random() < 0.8 else "")
        words.append(w if any(ch.isdigit() for ch in w) else w + "7")
    words += ["0", "-0", "-0.0", ".5", "-.5", "5.", "9999999", "-999999.99999999", "0.00000001"]
    seps = [" ", "\t", "\n", "\r\n", "  \t "]
    text = "".join(w + seps[rng.integers(0, len(seps))] for w in words).encode()
    short = b" ".join(w.encode() for w in words if len(w.strip("-.")) <= 7)  # one-word path
    # Whole text; ending inside a token; starting at an offset; inputs shorter than a read.
    for data, start in [(text, 0), (text.rstrip(), 0), (b"HEADER\n" + text, 7), (short, 0),
                        (b"-12.5", 0), (b" 3 -4.25\n", 0)]:
        values, starts = decimal_tokens(data, start)
        body = data[start:]
        assert _same_floats(values, body.split())
        assert [body[s:s + 1] for s in starts[:50]] == [w[:1] for w in body.split()[:50]]
    assert decimal_tokens(b"")[0].shape == (0,)
    # Decimals longer than the SWAR form go by float(), one by one or, when a stretch
    # has many, all of it: still exact.
    long = [b"12345678", b"1.123456789", b"-1234567.5", b"-0.00709999999999", b"1" * 30, b"." + b"0" * 40 + b"1"]
    for w in long:
        data = text[:300000] + b" " + w + b" " + text[300000:]
        values, starts = decimal_tokens(data)
        assert _same_floats(values, data.split())
        assert len(starts) == len(values)
    data = text[:200000] + b" ".join(long * 2000) + text[200000:]
    assert _same_floats(decimal_tokens(data)[0], data.split())


@pytest.mark.parametrize("text", [b"1e5", b"1 +2", b"1 1-2", b"1 --1", b"1 -", b"1 .", b"-.", b"1 1.2.3",
                                  b"nan", b"inf", b"1" * 400, b"1/2", b"1:2", b"1,2", b"\xff", b"1\x01 2",
                                  b"1.2345678901.2", b"-12345678.9.1"])
def test_decimal_tokens_refuse_other_forms(text):
    assert decimal_tokens(b"1 2 " + text + b" 3\n") is None
    assert decimal_tokens(b"1 2 " + text + b" 3\n" + b"4.5 " * 100000) is None


def test_motion_block_fast_path_agrees_with_corpus():
    # Every corpus/fixture MOTION block: the fast conversion is float() exactly, or
    # declines (exponents, long decimals) and the general path reads the file.
    fast = 0
    for path in all_bvh():
        data = path.read_bytes()
        start = data.find(b"\n", data.lower().find(b"frame time"))
        got = decimal_tokens(data, start)
        if got is not None:
            fast += 1
            assert _same_floats(got[0], data[start:].split()), path.name
    assert fast >= len(all_bvh()) // 2


def test_motion_block_in_pieces_equals_whole(monkeypatch):
    """The fast path converts the MOTION block a piece of whole lines at a time into one
    array: pieces of a few lines read every file exactly as one piece does, and a fault
    in any piece (a short line, a word, too many or too few lines) is still named at its
    line by the checked path."""
    import mocapfit.formats.bvh.block as bvh_block

    # The fixtures (real files of every layout the corpus has, 1 to ~1000 frames): piece
    # boundaries fall everywhere in them; the corpus' long clips would only repeat that.
    files = sorted(FIXTURES.glob("*.bvh"))
    whole = {p: read_bvh(p) for p in files}
    monkeypatch.setattr(bvh_block, "_BLOCK_BYTES", 300)  # a few frame lines per piece
    for p, m in whole.items():
        m2 = read_bvh(p)
        assert np.array_equal(m2.translations, m.translations), p.name
        assert np.array_equal(m2.rotations, m.rotations), p.name
        assert np.array_equal(m2.euler_hint, m.euler_hint, equal_nan=True), p.name
    text = (FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh").read_bytes()
    head, _, body = text.partition(b"Frame Time: .0083333\n")
    lines = body.split(b"\n")
    first = head.count(b"\n") + 2  # file line of frame line 0
    cases = {
        200: (lines[200].rsplit(b" ", 1)[0], "expected 96 channel values on a frame line, found 95"),
        250: (b"x " + lines[250].split(b" ", 1)[1], "expected a number, found 'x'"),
    }
    for k, (line, message) in cases.items():
        bad = head + b"Frame Time: .0083333\n" + b"\n".join(lines[:k] + [line] + lines[k + 1:])
        with pytest.raises(InputError) as e:
            parse_bvh(bad, "bad.bvh")
        assert e.value.line == first + k and message in e.value.message
    short = head + b"Frame Time: .0083333\n" + b"\n".join(lines[:300])
    with pytest.raises(InputError, match="'Frames: 344' but the file has 300 frame lines"):
        parse_bvh(short, "short.bvh")
    extra = head + b"Frame Time: .0083333\n" + b"\n".join(lines + lines[:5])
    with pytest.raises(InputError, match="'Frames: 344' but the file has 349 frame lines"):
        parse_bvh(extra, "extra.bvh")


def test_writer_in_blocks_gives_the_same_text(monkeypatch, tmp_path):
    """The writer converts hinted frames to Euler angles and formats the MOTION block a
    block of frames at a time, and streams it to the file: blocks of a few frames give
    the very text of one block, with a hint on every frame, none, or some missing."""
    import mocapfit.formats.bvh.write as bvh_write
    import mocapfit.formats.channels as channels

    motions = []
    for p in sorted(FIXTURES.glob("*.bvh")):
        m = read_bvh(p)[:150]  # enough frames for many blocks of 5 and 7
        hint = m.euler_hint.copy()
        hint[1:4, 0] = np.nan
        motions += [m, m.replace(euler_hint=None), m.replace(euler_hint=hint)]
    whole = [format_bvh(m) for m in motions]
    monkeypatch.setattr(channels, "_EULER_BLOCK", 7)
    monkeypatch.setattr(bvh_write, "_TEXT_ROWS", 5)
    for k, (m, text) in enumerate(zip(motions, whole)):
        assert format_bvh(m) == text
        out = tmp_path / f"m{k}.bvh"
        write_bvh(m, out)
        assert out.read_bytes() == text.encode("utf-8")


def test_frame_time_kept_exactly():
    m = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    assert m.frame_time == Fraction("0.0083333")
    assert m.nominal_fps == 120.0
    assert "Frame Time: 0.0083333\n" in format_bvh(m)
    # Slicing 100 frames keeps the exact frame time (no float drift).
    assert m[1:101].duration == float(99 * Fraction("0.0083333"))


@pytest.mark.parametrize("name", ["eyesjapan_sample_6ch_all_joints.bvh", "cmu_131_01_startwalkstop_max.bvh",
                                  "cmu_02_01_walk_mb_bartekk.bvh"])
def test_fk_matches_independent_matrices(name):
    path = FIXTURES / name
    m = read_bvh(path)
    ours = m.world_positions()
    ref = raw_fk(path)
    scale = np.abs(ref).max()
    assert np.abs(ours - ref).max() <= 1e-9 * scale


def test_writer_keeps_angles_continuous_without_hint():
    # Without the reader's hint (e.g. a motion from USD or a fit), the writer chooses
    # continuous angles; on a clip that is continuous at the source they are the source's.
    src = read_bvh(FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh")
    m = src.replace(euler_hint=None)
    values, _ = channel_values(m)
    assert np.abs(values - channel_values(src)[0]).max() < 1e-9
    assert np.abs(np.diff(values[1:], axis=0)).max() < 30.0
    # A clip through gimbal lock and past +-180: every frame-to-frame step is the
    # smallest of the equivalent triples (both branches, any multiple of 360).
    m = read_bvh(FIXTURES / "cmu_131_03_starthopstop_max.bvh").replace(euler_hint=None)
    values, _ = channel_values(m)
    e = values[:, 3:].reshape(len(values), -1, 3)
    step = np.abs(np.diff(e, axis=0)).sum(-1)
    other = e[1:] + np.array([180.0, 0, 180.0])
    other[..., 1] = 180.0 - e[1:, :, 1]
    alt = np.abs((other - e[:-1] + 180.0) % 360.0 - 180.0).sum(-1)
    same = np.abs((e[1:] - e[:-1] + 180.0) % 360.0 - 180.0).sum(-1)
    assert np.all(step <= np.minimum(alt, same) + 1e-6)
    again = parse_bvh(format_bvh(m))
    h = analysis.body_height(m)
    assert np.abs(again.world_positions() - m.world_positions()).max() <= 1e-6 * h


LENIENT = dict(
    crlf_tabs_blank=b"HIERARCHY\r\n\r\nROOT Hips\r\n{\r\n\tOFFSET 0 0 0\r\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\r\n"
    b"\tJOINT mixamorig:Spine\r\n\t{\r\n\t\tOFFSET 0 1e1 0\r\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\r\n\t\tEnd Site\r\n\t\t{\r\n\t\t\tOFFSET 0 5 0\r\n\t\t}\r\n\t}\r\n}\r\n"
    b"MOTION\r\nFrames:\t 2\r\nFrame Time:\t0.033333\r\n1 2 3 10 20 30 1 2 3\r\n\r\n4 5 6 -10 -20 -30 4e0 5 6\r\n",
)


def test_lenient_inputs():
    m = parse_bvh(LENIENT["crlf_tabs_blank"], "mem.bvh")
    assert m.skeleton.names == ("Hips", "mixamorig:Spine")
    assert m.num_frames == 2 and m.frame_time == Fraction("0.033333")
    assert np.allclose(m.skeleton.offsets[1], [0, 10, 0])
    assert np.allclose(m.root_positions, [[1, 2, 3], [4, 5, 6]])
    assert np.allclose(channel_values(m)[0][1], [4, 5, 6, -10, -20, -30, 4, 5, 6])


GOOD = LENIENT["crlf_tabs_blank"].replace(b"\r\n", b"\n")
# name -> (bytes, expected line, text in the message)
MALFORMED = {
    "truncated_last_frame": (GOOD.rsplit(b" ", 3)[0] + b"\n", 22, "found 6 (truncated last frame?)"),
    "wrong_count_line": (GOOD.replace(b"1 2 3 10 20 30 1 2 3", b"1 2 3 10 20 30 1 2"), 20, "expected 9 channel values"),
    "frames_disagree": (GOOD.replace(b"Frames:\t 2", b"Frames: 3"), 22, "'Frames: 3' but the file has 2"),
    "nan_value": (GOOD.replace(b"-20 -30", b"nan -30"), 22, "expected a finite number"),
    "not_a_number": (GOOD.replace(b"-20 -30", b"x7 -30"), 22, "expected a number, found 'x7'"),
    "unknown_keyword": (GOOD.replace(b"\t\tEnd Site", b"\t\tBONE Site"), 11, "unknown keyword 'BONE'"),
    "bad_channel": (GOOD.replace(b"Zrotation Xrotation Yrotation\n\t\tEnd", b"Zrotation Xrotation Wrotation\n\t\tEnd"), 10, "found 'Wrotation'"),
    "empty": (b"", 1, "file is empty"),
    "binary": (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)), 1, "file is binary"),
    "no_motion": (GOOD.split(b"MOTION")[0], 17, "expected 'MOTION'"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_errors_name_the_line(case, tmp_path):
    data, line, text = MALFORMED[case]
    assert_refused_at(tmp_path / f"{case}.bvh", data, line, text)


@pytest.mark.parametrize("path", corpus_files("bvh_malformed", "*.bvh"), ids=lambda p: p.name)
def test_corpus_malformed_files_rejected_with_line(path):
    expected = {"bvhanim_nonstandard_formatting.bvh": 46, "bvhio_hist_a_motion_only_no_hierarchy.bvh": 1,
                "bvhio_hist_bar_header_only_no_motion.bvh": 134}
    with pytest.raises(InputError) as info:
        read_bvh(path)
    assert info.value.line == expected[path.name]


@pytest.mark.parametrize("case", ["truncated_last_frame", "nan_value", "binary"])
def test_cli_bad_input_one_line_exit_1_no_output(case, tmp_path):
    data, line, text = MALFORMED[case]
    src = tmp_path / "in.bvh"
    src.write_bytes(data)
    out = tmp_path / "out.bvh"
    r = subprocess.run([sys.executable, "-m", "mocapfit", "convert", str(src), str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"in.bvh:{line}:" in lines[0] and "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.bvh"]  # no output, no temp file


def test_corpus_present_in_ci():
    need_corpus()
    assert len(CORPUS_BVH) >= 15


def test_fixed6_lines_is_printf_six_decimals():
    rng = np.random.default_rng(5)
    cases = [rng.normal(0, 100, (300, 7)), rng.uniform(-1e9 + 1, 1e9 - 1, (200, 3)), rng.normal(0, 1e-6, (200, 4)),
             np.round(rng.normal(0, 10, (200, 6)), 6),
             np.array([[0.0, -0.0, -4e-7, 5e-7, -5e-7, 1.5e-6, -2.5e-6, 999999999.9999994, 0.1234565]])]
    for v in cases:
        # The writer's text before it was vectorised: numpy's round to 6 places, then %.6f.
        rounded = np.round(v, 6) + 0.0
        expected = "".join(" ".join("%.6f" % x for x in row) + "\n" for row in rounded.tolist())
        assert fixed6_lines(v) == expected
