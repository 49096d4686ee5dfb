"""Reading a plan file, and naming a plan's values in error lines.

A plan file comes from anywhere (an editor on another system, a generator, stdin), so
reading it is strict: a fault is one InputError line naming the file, never a
traceback or a silently different plan. Its values can be hostile too (a megabyte
string, a deep list), which is why errors describe them by kind and cut them short.
"""

import codecs
import json
import sys
from pathlib import Path

from mocapfit.errors import InputError


def _decode(data, path):
    """The text of a plan file's bytes: UTF-8 (a leading byte order mark is dropped),
    else one InputError line naming the file."""
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    utf16 = data.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)) or b"\x00" in data[:64]
    hint = " (it looks like UTF-16: save the plan as UTF-8)" if utf16 else ""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text: byte 0x{data[e.start]:02x} at offset {e.start}{hint}", path,
                         data[:e.start].count(b"\n") + 1) from None
    if "\x00" in text:
        raise InputError(f"contains NUL bytes{hint}", path, text[:text.index("\x00")].count("\n") + 1)
    return text


def _no_duplicate_keys(pairs):
    # JSON lets a later key silently replace an earlier one ("levels" twice): refused.
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"key '{shown(k)}' is given twice in one object")
        out[k] = v
    return out


def _not_json(constant):
    raise ValueError(f"{constant} is not a JSON value")


def load_plan(path):
    """The plan dict from a .json or .toml file ("-": JSON on stdin). Strict: UTF-8,
    no repeated keys, no NaN/Infinity; any fault is one InputError line naming the file."""
    if str(path) == "-":
        stream = getattr(sys.stdin, "buffer", None)
        data, suffix = (stream.read() if stream is not None else sys.stdin.read().encode("utf-8")), ".json"
    else:
        try:
            data = Path(path).read_bytes()
        except OSError as e:
            raise InputError(e.strerror or str(e), path) from None
        suffix = Path(path).suffix.lower()
    text = _decode(data, path)
    try:
        if suffix == ".toml":
            import tomllib

            try:
                plan = tomllib.loads(text)
            except tomllib.TOMLDecodeError as e:
                raise InputError(str(e), path) from None
        else:
            try:
                plan = json.loads(text, object_pairs_hook=_no_duplicate_keys, parse_constant=_not_json)
            except json.JSONDecodeError as e:
                raise InputError(e.msg, path, e.lineno) from None
    except RecursionError:
        raise InputError("nested too deeply to be a plan", path) from None
    except ValueError as e:  # a repeated key, NaN, an integer of thousands of digits
        raise InputError(str(e), path) from None
    if isinstance(plan, list):
        plan = {"jobs": plan}
    return plan


def kind_of(value):
    """How a plan value is described in an error: the JSON/TOML kind, not its repr
    (which could be megabytes)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return f"a {type(value).__name__}"  # TOML's dates and times


def shown(text, limit=120):
    """``text`` for an error line: a hostile plan's megabyte string is cut short."""
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"
