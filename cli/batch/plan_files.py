"""Reading a plan file, and naming a plan's values in error lines.

A plan file comes from anywhere (an editor on another system, a generator, stdin), so
reading it is strict: a fault is one InputError line naming the file, never a
traceback or a silently different plan. Its values can be hostile too (a megabyte
string, a deep list), which is why errors describe them by kind and cut them short.
"""

import sys
from pathlib import Path

from mocapfit.errors import InputError
from mocapfit.textinput import MAX_INT_DIGITS, check_tree, decode, parse_json, read_bytes, shown

__all__ = ["kind_of", "load_plan", "shown"]


def load_plan(path):
    """The plan dict from a .json or .toml file ("-": JSON on stdin). Strict
    (``mocapfit.textinput``): UTF-8, bounded size and depth, no repeated keys, no
    NaN/Infinity; any fault is one InputError line naming the file (and the field)."""
    if str(path) == "-":
        stream = getattr(sys.stdin, "buffer", None)
        data, suffix = (stream.read() if stream is not None else sys.stdin.read().encode("utf-8")), ".json"
    else:
        data = read_bytes(path, "plan")
        suffix = Path(path).suffix.lower()
    text = decode(data, path, "plan")
    if suffix == ".toml":
        import tomllib

        try:
            plan = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise InputError(str(e), path) from None
        except RecursionError:
            raise InputError("nested too deeply to be a plan", path) from None
        except ValueError:  # int() of an integer of thousands of digits
            raise InputError(f"an integer of thousands of digits (at most {MAX_INT_DIGITS})", path) from None
        check_tree(plan, path, "plan")
    else:
        plan = parse_json(text, path, "plan")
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
