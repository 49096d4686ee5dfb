"""Fuzzing the text inputs (issue 22): constraints files, retarget/diff map files, batch
plans and ``--sequence`` strings, every case answered cleanly.

Seeded mutations of a valid document of each kind: bytes deleted, duplicated, swapped or
inserted; a number replaced by a hostile one (NaN, Infinity, 1e400, a 5000-digit
integer, -0, 1e-400, a huge string); a key given twice, a known key misspelt, a value
nested thousands deep; invalid UTF-8, a byte order mark, UTF-16, NUL; the document cut
short. Each case must either be accepted by the reader and the checks behind it
(``constraints.from_spec`` and ``limits.from_spec`` on the walk, ``load_map_file`` and
``check_essential`` walk -> run, the diff's map reader, ``load_plan`` and
``expand_plan``, ``parse_sequence``), or raise a ``MocapfitError`` whose message is one
line (and, for a file, starts with its path). Anything else, or a case running 30 s, is
a failure. In process; every 8th refused case also goes through the command (one stderr
line, exit 1 or 2, no output).
"""

import json
import random
import shutil

import pytest
from click.testing import CliRunner
from conftest import FIXTURES, time_limit

from mocapfit.body.mapping import check_essential, load_map_file
from mocapfit.cli import diff as diff_cli
from mocapfit.cli.batch.jobs import expand_plan, load_plan
from mocapfit.cli.main import cli
from mocapfit.errors import MocapfitError
from mocapfit.fitting import constraints as C
from mocapfit.fitting import limits as L
from mocapfit.formats import load_motion
from mocapfit.library.plan import parse_sequence
from mocapfit.textinput import check_option_text

SEED = 2207
CASES = {"constraints": 160, "map": 100, "diffmap": 60, "plan": 100, "sequence": 140}
WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"

BASES = {
    "constraints": [
        json.loads((FIXTURES / "fit_walk_constraints.json").read_text()),
        {"comment": "feet and a hand", "constraints": [
            {"joint": "LeftFoot", "frames": [10, 40], "hold": True, "weight": 2},
            {"joint": "RightHand", "frame": 100, "offset": [1.5, 0, 0.25]},
            {"joint": "Head", "frame": 50, "orientation": [0, 0, 0, 1]},
            {"joint": "LeftHand_End", "frame": 7, "position": [0.0, 17.2, 3.1], "note": "x"}],
         "limits": {"Spine": {"max_angle": 20, "from": "source"}}, "hinges": False},
    ],
    "map": [{"map": {"LeftHand": "LeftHand", "RightHand": None, "Head": "Head"}, "auto": True},
            {"map": {"Hips": "Hips", "LeftUpLeg": "LeftUpLeg"}, "comment": "override"},
            {"Hips": "Hips", "LeftUpLeg": "LeftUpLeg", "Head": "Head"}],  # diff's plain form
    "plan": [{"defaults": {"units": "cm"}, "jobs": [
        {"type": "convert", "input": "walk.bvh", "output": "out/{stem}.bvh"},
        {"type": "fit", "input": "walk.bvh", "constraints": "c.json", "output": "out/fit_{stem}.bvh",
         "levels": 2, "tolerance": 0.1, "report": "out/{stem}.json"},
        {"type": "stitch", "clips": [["walk.bvh", "run.bvh"]], "output": "out/{stems}.bvh", "blend": 0.25,
         "at": ["100:10"]},
        {"type": "diff", "input": "walk.bvh", "b": "run.bvh", "tolerance": "0.1%"}]}],
}
SEQUENCES = ["walk:3s, run:2s, turn-left, walk", "walk", "run:2.5, walk:1s", "jump:0.5s,walk:10s,run"]

HOSTILE_NUMBERS = [b"NaN", b"Infinity", b"-Infinity", b"1e400", b"-1e400", b"1e-400", b"-0", b"9" * 5000,
                   b"-" + b"9" * 30, b"1" * 19, b"0.1e", b"01", b"1_000", b"true", b"null", b'"3"', b"[]", b"{}",
                   b'"' + b"x" * 100000 + b'"']
HOSTILE_TEXT = [b"\xff", b"\xc3", b"\xed\xa0\x80", b"\x00", b"\xef\xbb\xbf", b"\\ud800", b'\\"', b"\t", b"\r\n",
                "\u00fcn\u00efc\u00f8d\u00e9".encode(), "\u202e".encode(), b"{", b"}", b"[", b"]", b",", b":"]
TYPOS = {"constraints": ["constraint", "Constraints", "limit", "hinge", "joints", "frame", "hlod", "weigth"],
         "map": ["maps", "Map", "automatic", "aut"], "plan": ["job", "default", "typ", "inputs", "outputt"]}
SEQUENCE_BITS = ["walk:nan", "walk:1e309s", "walk:-1", "walk:inf", ":", ",", ", ,", "walk:" + "9" * 5000, "w" * 5000,
                 "\u65e5\u672c:2s", "walk:3ss", "walk::3", " walk : 3 s ", "walk:3600s", "walk:0", "walk:1e-9",
                 "run:2s," * 70, "\x00", "\x1b[31m", "walk:0x10", "walk:\u0663s"]


def _mutate(rng, data, kind):
    """One seeded mutation of ``data`` (bytes of a JSON document) and its name."""
    k = rng.randrange(14)
    n = len(data)
    i, j = sorted(rng.randrange(n + 1) for _ in range(2))
    if k == 0:
        return data[:i] + data[j:], "delete"
    if k == 1:
        return data[:j] + data[i:j] + data[j:], "duplicate"
    if k == 2:
        return data[:i] + rng.choice(HOSTILE_TEXT) + data[i:], "insert"
    if k == 3:  # a number replaced
        spots = [m for m in range(n) if data[m:m + 1].isdigit() and (m == 0 or not data[m - 1:m].isdigit())]
        if spots:
            m = rng.choice(spots)
            e = m
            while e < n and data[e:e + 1] in b"0123456789.eE+-":
                e += 1
            return data[:m] + rng.choice(HOSTILE_NUMBERS) + data[e:], "number"
        return data + rng.choice(HOSTILE_NUMBERS), "number"
    if k == 4:  # a key given twice (the first object's first pair copied after it)
        start = data.find(b"{")
        end = data.find(b",", start)
        if start >= 0 and end > start:
            return data[:end] + b"," + data[start + 1:end] + data[end:], "key twice"
        return data, "key twice"
    if k == 5:  # a known key misspelt
        key = rng.choice(TYPOS[kind]).encode()
        start = data.find(b"{")
        return data[:start + 1] + b'"' + key + b'": ' + rng.choice([b"false", b"1", b"{}", b"[]"]) + b", " + \
            data[start + 1:], "typo"
    if k == 6:  # a value nested deep
        depth = rng.choice([63, 65, 200, 5000, 100000])
        at = data.find(b":", rng.randrange(n)) + 1 or data.find(b":") + 1
        cut = data.find(b",", at)
        tail = data[cut:] if cut >= 0 else b"}"
        return data[:at] + b"[" * depth + b"0" + b"]" * depth + tail, "deep"
    if k == 7:
        return data[:i], "truncate"
    if k == 8:
        return rng.choice([b"\xef\xbb\xbf" + data, data.decode("utf-8", "replace").encode("utf-16"),
                           data.decode("utf-8", "replace").encode("utf-16-le"), data.replace(b'"', b"'", 1)]), "encoding"
    if k == 9:  # swap two spans
        a, b = sorted(rng.randrange(n + 1) for _ in range(2))
        return data[:i] + data[a:b] + data[j:] if b <= i or a >= j else data[::-1], "swap"
    if k == 10:  # laid out otherwise: the same document
        return json.dumps(json.loads(data), indent=rng.choice([None, 1, "\t"]), ensure_ascii=rng.random() < 0.5,
                          separators=rng.choice([None, (",", ":")])).encode() if k == 10 and _is_json(data) else data, \
            "layout"
    if k == 11:  # whitespace between tokens
        spots = [m for m in range(n) if data[m:m + 1] in b",:[]{}"]
        m = rng.choice(spots) + 1 if spots else 0
        return data[:m] + rng.choice([b" ", b"\n", b"\r\n", b"\t", b"  \n  "]) + data[m:], "whitespace"
    return data, "none"  # the document itself: accepted


def _is_json(data):
    try:
        json.loads(data)
        return True
    except (ValueError, RecursionError):
        return False


def make_case(kind, index):
    rng = random.Random(f"{SEED}-{kind}-{index}")
    if kind == "sequence":
        parts = [rng.choice(SEQUENCES)] + [rng.choice(SEQUENCE_BITS) for _ in range(rng.randrange(3))]
        rng.shuffle(parts)
        return ", ".join(parts) if rng.random() < 0.7 else "".join(parts), "sequence"
    base = "map" if kind == "diffmap" else kind
    data = json.dumps(rng.choice(BASES[base])).encode()
    names = []
    for _ in range(rng.choice([1, 1, 2, 3])):
        data, name = _mutate(rng, data, base)
        names.append(name)
    return data, "+".join(names)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz_text")
    shutil.copy(WALK, folder / "walk.bvh")
    shutil.copy(RUN, folder / "run.bvh")
    shutil.copy(FIXTURES / "fit_walk_constraints.json", folder / "c.json")
    return folder, load_motion(WALK), load_motion(RUN)


def _read(kind, case, path, world):
    """Read ``case`` as a ``kind`` input, with every check behind the reader."""
    folder, walk, run = world
    if kind == "sequence":
        return parse_sequence(check_option_text(case, "--sequence"))
    if kind == "constraints":
        spec = C.read_spec(path)
        return C.from_spec(walk, spec, source=path), L.from_spec(walk, spec, source=path)
    if kind == "map":
        return check_essential(load_map_file(path, walk.skeleton, run.skeleton))
    if kind == "diffmap":
        return diff_cli._read_map(path)
    return expand_plan(load_plan(path), str(path))


def _command(kind, case, path, folder):
    return {"constraints": ["fit", folder / "walk.bvh", "-c", path, "-o", folder / "out" / "o.bvh"],
            "map": ["retarget", folder / "walk.bvh", "--to", folder / "run.bvh", "--map", path, "-o",
                    folder / "out" / "o.bvh"],
            "diffmap": ["diff", folder / "walk.bvh", folder / "walk.bvh", "--map", path],
            "plan": ["batch", path, "--dry-run"],
            "sequence": ["stitch", "--library", folder / "nope.sqlite", "--sequence", case, "--dry-run"]}[kind]


@pytest.mark.parametrize("kind", sorted(CASES))
def test_fuzz_text(kind, world, record_property):
    folder = world[0]
    path = folder / ("plan.json" if kind == "plan" else f"{kind}.json")
    shutil.rmtree(folder / "out", ignore_errors=True)
    outcomes = {"accepted": 0, "refused": 0}
    for index in range(CASES[kind]):
        case, name = make_case(kind, index)
        if kind != "sequence":
            path.write_bytes(case)
        where = f"{kind} case {index} ({name})"
        with time_limit(30):
            try:
                _read(kind, case, path, world)
                outcomes["accepted"] += 1
                continue
            except MocapfitError as e:
                message = str(e)
            except Exception as e:  # noqa: BLE001 - what the test is for
                pytest.fail(f"{where}: {type(e).__name__}: {str(e)[:300]}")
        outcomes["refused"] += 1
        assert message.strip() and "\n" not in message, f"{where}: {message[:300]!r}"
        if kind != "sequence":
            assert message.startswith(f"{path}:"), f"{where}: {message[:300]}"
        if outcomes["refused"] % 8 == 1:
            (folder / "out").mkdir(exist_ok=True)
            r = CliRunner().invoke(cli, [str(a) for a in _command(kind, case, path, folder)])
            assert r.exception is None or isinstance(r.exception, SystemExit), f"{where}: {r.exception!r}"
            assert r.exit_code == (2 if kind == "diffmap" else 1) and r.stderr.count("\n") == 1, \
                f"{where}: {r.stderr[:500]}"
            assert r.stderr.startswith("mocapfit: error: ") and list((folder / "out").iterdir()) == [], where
    record_property("outcomes", outcomes)
    # The mutations reach both answers: a fuzzer that only ever refuses tests one path.
    assert outcomes["accepted"] >= CASES[kind] // 20 and outcomes["refused"] >= CASES[kind] // 3, outcomes


def test_a_mutated_case_is_rebuilt_from_its_index():
    assert make_case("constraints", 7) == make_case("constraints", 7)
    assert make_case("sequence", 3) == make_case("sequence", 3)
