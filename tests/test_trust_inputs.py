"""One reader for every text input (issue 22): constraints files, map files and plans
read by ``mocapfit.textinput`` (strict UTF-8, bounded size, depth and integer digits,
finite numbers, no key twice, unknown keys refused with the closest suggested), and
option values through the shared one-line ParamTypes of ``cli/common.py``. Every
refusal is one line naming the file and the field (or line), no traceback, no output."""

import hashlib
import json
import shutil

import pytest
from clirun import mocapfit, one_line
from conftest import FIXTURES

from mocapfit import textinput
from mocapfit.errors import InputError

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"
RUN = FIXTURES / "cmu_02_03_run_mb.bvh"
CONSTRAINTS = FIXTURES / "fit_walk_constraints.json"
GOOD = json.loads(CONSTRAINTS.read_text())["constraints"]


# ----------------------------------------------------------------- the reader
@pytest.mark.parametrize("data, where, message", [
    (b'{"a": 1, "a": 2}', None, "key 'a' is given twice in one object"),
    (b'{"jobs": [{"type": "fit", "x": {"k": 1, "k": 1}}]}', "jobs[0].x", "key 'k' is given twice in one object"),
    (b'{"frame": ' + b"9" * 5000 + b"}", "frame", "an integer of 5000 digits (at most 18)"),
    (b'{"frame": -' + b"9" * 19 + b"}", "frame", "an integer of 19 digits"),
    (b'{"p": [0, 1e400]}', "p[1]", "1e400 is too large to be a finite number"),
    (b'{"p": [0, -1e309]}', "p[1]", "-1e309 is too large to be a finite number"),
    (b'{"p": ' + b"9" * 400 + b'.5}', "p", "9999999999999999999999999999999999999999... (402 characters) is too large"),
    (b'{"w": NaN}', "w", "NaN is not a JSON value"),
    (b'{"w": Infinity}', "w", "Infinity is not a JSON value"),
    (b'[-Infinity]', "[0]", "-Infinity is not a JSON value"),
    (b'{"a": ' + b"[" * 70 + b"]" * 70 + b"}", "a" + "[0]" * 63, "nested too deeply to be a file (more than 64"),
    (b"[" * 100000, None, "nested too deeply to be a file"),
    (b'{"a": 1,}', 1, "invalid JSON: Expecting property name"),
    (b'{\n"a": "caf\xe9"}', 2, "not UTF-8 text: byte 0xe9 at offset 11"),
    ('{"a": 1}'.encode("utf-16"), 1, "not UTF-8 text: byte 0xff at offset 0 (it looks like UTF-16"),
    (b'{"a": 1}\x00', 1, "contains NUL bytes"),
])
def test_a_document_is_read_strictly_one_line_naming_the_field(tmp_path, data, where, message):
    path = tmp_path / "doc.json"
    path.write_bytes(data)
    with pytest.raises(InputError) as e:
        textinput.load_json(path)
    at = "" if where is None else (f":{where}" if isinstance(where, int) else f": {where}")
    assert str(e.value) == f"{path}{at}: {message}" or str(e.value).startswith(f"{path}{at}: {message}"), e.value
    assert "\n" not in str(e.value)


def test_a_document_of_the_bounds_is_read(tmp_path):
    path = tmp_path / "doc.json"
    deep = "[" * 64 + "]" * 64  # 64 levels: the bound itself
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps({"n": 10**18 - 1, "m": -(10**18 - 1), "x": 1.5e308,
                                                      "s": "\u65e5\u672c"}).encode()[:-1] + b', "d": ' +
                     deep[2:-2].encode() + b"}")
    doc = textinput.load_json(path)
    assert doc["n"] == 10**18 - 1 and doc["x"] == 1.5e308 and doc["s"] == "\u65e5\u672c"


def test_a_document_is_read_with_a_bounded_size(tmp_path):
    path = tmp_path / "doc.json"
    path.write_bytes(b"[" + b"0," * 600 + b"0]")
    assert len(textinput.load_json(path)) == 601
    with pytest.raises(InputError, match=r"doc\.json: larger than 0 MiB"):
        textinput.read_bytes(path, limit=1000)
    with pytest.raises(InputError, match="cannot read file: is a folder"):
        textinput.read_bytes(tmp_path)


@pytest.mark.parametrize("word, known, hint", [
    ("limit", {"constraints", "limits", "hinges"}, " (did you mean 'limits'?)"),
    ("hinge", {"constraints", "limits", "hinges"}, " (did you mean 'hinges'?)"),
    ("zzz", {"constraints", "limits", "hinges"}, ""),
])
def test_the_closest_known_key_is_suggested(word, known, hint):
    assert textinput.suggestion(word, known) == hint


# ----------------------------------------------------------------- constraints files
@pytest.fixture
def walk():
    from mocapfit.formats import load_motion

    return load_motion(WALK)


@pytest.mark.parametrize("text, where, message", [
    ('{"constraints": %s, "constraints": []}' % json.dumps(GOOD), "", "key 'constraints' is given twice"),
    ('{"constraints": %s, "limit": {}}' % json.dumps(GOOD), " limit:", "unknown key 'limit' (did you mean 'limits'?)"),
    ('{"constraints": %s, "hinge": false}' % json.dumps(GOOD), " hinge:",
     "unknown key 'hinge' (did you mean 'hinges'?); known: comment, constraints, hinges, limits, name, note"),
    ('{"constraint": []}', " constraint:", "unknown key 'constraint' (did you mean 'constraints'?)"),
    ('{"constraints": [{"joint": "LeftFoot", "frame": 3, "hlod": true}]}', " constraints[0].hlod:",
     "unknown field 'hlod' (did you mean 'hold'?)"),
    ('{"constraints": [{"joint": "LeftFoot", "frame": 3, "hold": true, "hold": true}]}', " constraints[0]:",
     "key 'hold' is given twice"),
    ('{"constraints": [{"joint": "LeftFoot", "frame": %s, "hold": true}]}' % ("1" * 5000), " constraints[0].frame:",
     "an integer of 5000 digits"),
    ('{"constraints": [{"joint": "LeftFoot", "frame": 3, "position": [0, 1e999, 0]}]}',
     " constraints[0].position[1]:", "1e999 is too large to be a finite number"),
])
def test_a_bad_constraints_file_is_one_line_and_nothing_is_written(tmp_path, walk, text, where, message):
    from mocapfit.fitting import constraints as C

    path = tmp_path / "c.json"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        C.from_spec(walk, C.read_spec(path), source=path)
    assert str(e.value).startswith(f"{path}:{where} {message}"), e.value
    one_line(mocapfit("fit", WALK, "-c", path, "-o", tmp_path / "o.bvh", "--report", tmp_path / "r.json"), 1,
             f"{path}:{where} {message}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]


def test_a_constraints_file_with_notes_limits_and_hinges_is_read(walk, tmp_path):
    from mocapfit.fitting import constraints as C

    path = tmp_path / "c.json"
    path.write_text(json.dumps({"comment": "pinned feet", "name": "take 3", "constraints": GOOD,
                                "limits": {"Spine": {"max_angle": 20}}, "hinges": False}))
    assert len(C.from_spec(walk, C.read_spec(path), source=path)) == len(C.from_spec(walk, {"constraints": GOOD}))


# ----------------------------------------------------------------- map files
@pytest.mark.parametrize("data, message", [
    (b'{"map": {"LeftHand": "LeftHand"}, "map": {}}', "key 'map' is given twice"),
    (b'{"map": {}, "automatic": false}', "unknown key 'automatic' (did you mean 'auto'?)"),
    (b'{"map": {"Hips": "Hips", "Hips": "Hips"}}', "map: key 'Hips' is given twice"),
    (b'{"map": {"Hips": ' + b"7" * 5000 + b"}}", "map.Hips: an integer of 5000 digits"),
    (b'{"map": {"Hips": "H\xfcfte"}}', ":1: not UTF-8 text: byte 0xfc"),
    (b'{"map": ' + b"[" * 5000 + b"}", "nested too deeply to be a map file"),
])
def test_a_bad_map_file_is_one_line_for_retarget_exit_1_and_for_diff_exit_2(tmp_path, data, message):
    path = tmp_path / "m.json"
    path.write_bytes(data)
    one_line(mocapfit("retarget", WALK, "--to", RUN, "--map", path, "-o", tmp_path / "o.bvh"), 1, "m.json", message)
    one_line(mocapfit("diff", WALK, WALK, "--map", path), 2, "m.json", message)  # 2: could not compare
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_an_unreadable_or_missing_map_is_bad_input_for_diff(tmp_path):
    one_line(mocapfit("diff", WALK, WALK, "--map", tmp_path / "nope.json"), 2,
             "nope.json: cannot read map file: no such file")
    one_line(mocapfit("diff", WALK, WALK, "--map", tmp_path), 2, "cannot read map file: is a folder")
    (tmp_path / "m.json").write_text('{"map": {"Hips": "Hips"}}')
    assert mocapfit("diff", WALK, WALK, "--map", tmp_path / "m.json")[0] == 0


# ----------------------------------------------------------------- option values
@pytest.mark.parametrize("args, option, words", [
    (["convert", WALK, "{tmp}/o.bvh", "--units", "nan"], "--units", ["finite number", "got 'nan'"]),
    (["fit", WALK, "-c", CONSTRAINTS, "-o", "{tmp}/o.bvh", "--units", "inf"], "--units", ["got 'inf'"]),
    (["stitch", WALK, RUN, "-o", "{tmp}/o.bvh", "--units", "-1"], "--units", ["got '-1'"]),
    (["retarget", WALK, "--to", RUN, "-o", "{tmp}/o.bvh", "--units", "furlong"], "--units", ["neither a unit"]),
    (["diff", WALK, WALK, "-t", "inf"], "'--tolerance' / '-t'", ["'inf' is not a finite number"]),
    (["diff", WALK, WALK, "-t", "1e309"], "'--tolerance' / '-t'", ["'1e309' is not a finite number"]),
    (["diff", WALK, WALK, "-t", "+inf"], "'--tolerance' / '-t'", ["'+inf' is not a finite number"]),
    (["diff", WALK, WALK, "-t", "nan%"], "'--tolerance' / '-t'", ["'nan%' is not a finite number"]),
    (["diff", WALK, WALK, "-t", "-1"], "'--tolerance' / '-t'", ["must not be negative"]),
    (["fit", WALK, "-c", CONSTRAINTS, "-o", "{tmp}/o.bvh", "--tolerance", "nan"], "--tolerance", ["not a finite"]),
    (["stitch", WALK, RUN, "-o", "{tmp}/o.bvh", "--fps", "1e-9"], "--fps", ["not in the range 0.1<=x<=10000"]),
    (["stitch", WALK, RUN, "-o", "{tmp}/o.bvh", "--fps", "inf"], "--fps", ["inf is not in the range"]),
    (["stitch", WALK, RUN, "-o", "{tmp}/o.bvh", "--fps", "nan"], "--fps", ["'nan' is not a finite number"]),
    (["stitch", WALK, RUN, "-o", "{tmp}/o.bvh", "--blend", "nan"], "--blend", ["not a finite number"]),
    (["render", WALK, "-o", "{tmp}/o.gif", "--fps", "1e9"], "--fps", ["not in the range"]),
    (["index", FIXTURES, "-o", "{tmp}/lib.sqlite", "--window", "nan"], "--window", ["not a finite number"]),
    (["batch", "{tmp}/plan.json", "--scheduler", "nonsense"], "--scheduler", ["not a Dask scheduler address"]),
    (["index", FIXTURES, "-o", "{tmp}/lib.sqlite", "--scheduler", "tcp://head:99999"], "--scheduler",
     ["port 99999 is not 1 to 65535"]),
    (["stitch", "--library", "{tmp}/lib.sqlite", "--sequence", "walk\x07", "--dry-run"], "--sequence",
     ["control character U+0007"]),
    (["stitch", "--library", "{tmp}/lib.sqlite", "--sequence", "w" * 70000, "--dry-run"], "--sequence",
     ["70000 characters; at most 65536"]),
])
def test_a_refused_option_value_is_one_line_exit_2_before_any_work(tmp_path, args, option, words):
    err = one_line(mocapfit(*[str(a).format(tmp=tmp_path) for a in args]), 2,
                   f"Invalid value for {option if option.startswith(chr(39)) else repr(option)}", *words)
    assert "Usage:" not in err and "units:" not in err
    assert list(tmp_path.iterdir()) == []


def test_a_plan_option_is_refused_by_the_same_type(tmp_path):
    from mocapfit.cli.batch.jobs import expand_plan

    plan = {"jobs": [{"type": "diff", "input": str(WALK), "b": str(WALK), "tolerance": "1e309"}]}
    with pytest.raises(InputError, match=r"plan\.json: jobs\[0\]\.tolerance: '1e309' is not a finite number"):
        expand_plan(plan, str(tmp_path / "plan.json"))


def test_the_frame_rate_bounds_are_the_frame_times_every_motion_keeps():
    from mocapfit.cli.common import MAX_FPS, MIN_FPS
    from mocapfit.validate import MAX_FRAME_TIME, MIN_FRAME_TIME

    assert (MIN_FPS, MAX_FPS) == (float(1 / MAX_FRAME_TIME), float(1 / MIN_FRAME_TIME))


def test_a_stitch_of_two_skeletons_is_refused_before_its_units_line(tmp_path):
    other = FIXTURES / "eyesjapan_sample_6ch_all_joints.bvh"
    a = tmp_path / "a.bvh"
    shutil.copy(WALK, a)
    before = hashlib.sha256(a.read_bytes()).hexdigest()
    one_line(mocapfit("stitch", a, other, "-o", tmp_path / "o.bvh"), 1,
             "joint hierarchy differs from the first clip's")
    assert hashlib.sha256(a.read_bytes()).hexdigest() == before and sorted(p.name for p in tmp_path.iterdir()) == ["a.bvh"]


@pytest.mark.parametrize("address", ["tcp://farm-head:8786", "farm-head:8786", "tls://10.0.0.1:8786",
                                     "tcp://[::1]:8786", "ws://h:80"])
def test_a_scheduler_address_is_taken_as_given(address):
    from mocapfit.cli.common import SchedulerAddress

    assert SchedulerAddress().convert(f" {address} ", None, None) == address


@pytest.mark.parametrize("args, message", [
    (["fit", WALK, "-c", CONSTRAINTS, "-o", "{tmp}/o.bvh", "--levels", "0"],
     "Invalid value for '--levels': 0 is not in the range 1<=x<=12."),
    (["render", WALK, "-o", "{tmp}/o.png", "--size", "5x5"], "Invalid value for --size: 5x5: each side must be 16"),
    (["stitch", WALK, RUN, "-o", "{tmp}/o.bvh", "--at", "1:2:3"], "Invalid value for --at: '1:2:3' is not A_FRAME"),
    (["fit", WALK, "-c", CONSTRAINTS, "-o", "{tmp}/o.bvh", "--thumbnail", "{tmp}/t.gif"],
     "Invalid value for --thumbnail: "),
    (["fit", WALK, "-c", CONSTRAINTS], "Missing option '-o' / '--output'."),
])
def test_click_s_own_refusals_are_one_line_too(tmp_path, args, message):
    err = one_line(mocapfit(*[str(a).format(tmp=tmp_path) for a in args]), 2, message)
    assert err.startswith(f"mocapfit: error: {message}")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("text, message", [
    ('[[jobs]]\ntype = "fit"\nlevels = 99999999999999999999999\n', "jobs[0].levels: an integer of 23 digits"),
    ('[[jobs]]\ntype = "fit"\ntolerance = nan\n', "jobs[0].tolerance: nan is not a finite number"),
    ('[[jobs]]\ntype = "fit"\ntolerance = -inf\n', "jobs[0].tolerance: -inf is not a finite number"),
    ("a = " + "9" * 5000 + "\n", "an integer of thousands of digits (at most 18)"),
    ("a = " + "[" * 70 + "]" * 70 + "\n", "nested too deeply to be a plan (more than 64 levels)"),
])
def test_a_toml_plan_is_read_as_strictly_as_json(tmp_path, text, message):
    from mocapfit.cli.batch.jobs import load_plan

    path = tmp_path / "plan.toml"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        load_plan(path)
    assert str(e.value).startswith(f"{path}: ") and message in str(e.value) and "\n" not in str(e.value), e.value


@pytest.mark.parametrize("argv, words", [
    (["stitch", "--bogus"], "No such option '--bogus'. (see 'mocapfit stitch --help')"),
    (["nosuchcommand"], "No such command 'nosuchcommand'. (see 'mocapfit --help')"),
])
def test_an_unknown_option_or_command_is_one_line_exit_2(capsys, argv, words):
    from mocapfit.cli.main import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    out, err = capsys.readouterr()
    assert e.value.code == 2 and out == "" and err == f"mocapfit: error: {words}\n"


def test_a_readers_warning_is_one_line_on_the_log(tmp_path):
    """A reader's note on a file (here: a USD whose stored channel values were edited
    elsewhere, so the animation is read instead) is one ``warning:`` line naming the
    file, not Python's two lines naming mocapfit's source; ``-q`` silences it with the
    rest of the log; the job still succeeds."""
    from usdedit import edited_channels_usd

    path = tmp_path / "edited.usda"
    edited_channels_usd(path)
    code, _, err = mocapfit("convert", path, tmp_path / "out.bvh")
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(lines) == 1 and str(path) in lines[0] and "disagree" in lines[0], err
    assert "UserWarning" not in err and ".py:" not in err, err
    code, _, err = mocapfit("-q", "convert", path, tmp_path / "quiet.bvh")
    assert code == 0 and err == "", err


def test_a_readers_warning_in_a_batch_job_is_one_line_of_its_log(tmp_path):
    """The same warning from a batch job (run by a pool worker): one ``warning:`` line of
    the job's log, as the command line shows it."""
    import json

    from usdedit import edited_channels_usd

    edited_channels_usd(tmp_path / "e.usda")
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"jobs": [{"type": "convert", "input": "e.usda", "output": "out/e.bvh"}]}))
    code, out, err = mocapfit("batch", plan, "--json")
    assert code == 0, err
    log = [json.loads(ln) for ln in out.splitlines() if ln.startswith("{") and '"log"' in ln][0]["log"]
    warned = [ln for ln in log if ln.startswith("warning:")]
    assert len(warned) == 1 and "disagree" in warned[0] and "e.usda" in warned[0], log
    assert not any("UserWarning" in ln or ".py:" in ln for ln in log), log
