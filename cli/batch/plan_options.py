"""A plan's options, refused or converted exactly as the command line would.

Planning refuses, as one InputError line naming the plan's field, anything the command
line would refuse: each option goes through the click parameter of its command
(``mocapfit.cli.<type>:<type>``) and the parsing the command applies after it
(``parse_units``, ``parse_at``, ...), so a plan and a command line never disagree on
what a value means.
"""

import importlib
import inspect
import math

from mocapfit.errors import InputError

from .job_types import CHECKS, JOB_TYPES, run_function
from .plan_files import kind_of

# Parameter names, in order of preference, that take the job's input(s) and output(s).
INPUT_PARAMS = ("src", "input", "inputs", "clips", "paths", "a", "file", "path")
OUTPUT_PARAMS = ("dst", "output", "outputs", "out", "output_path")
# An entry's own keys: never options, nor defaults.
RESERVED = {"type", "input", "inputs", "clips", "output", "name"}
# Plan keys (the run function's names) whose click parameter is named otherwise.
CLI_NAMES = {("fit", "coarsest_frames_per_knot"): "coarsest", ("render", "trajectories"): "no_trajectories",
             ("diff", "map"): "map_path"}
# Run-function parameters with no command-line form (the Python API's): not plan options.
API_ONLY = {("render", "load_options")}


def _signature(type_, where):
    if type_ not in JOB_TYPES:
        raise InputError(f"unknown job type '{type_}', expected one of {', '.join(JOB_TYPES)}", *where)
    try:
        fn = run_function(type_)
    except (ImportError, AttributeError):
        raise InputError(f"job type '{type_}' is not available in this mocapfit ({JOB_TYPES[type_]} is missing)",
                         *where) from None
    return fn, inspect.signature(fn)


def _pick(params, names):
    return next((n for n in names if n in params), None)


class JobKind:
    """What planning knows of one job type: its run function's parameters, its input
    and output parameters, and its click command's parameters (for each plan option,
    the one whose type converts it, as on the command line)."""

    def __init__(self, type_, where):
        import click

        from mocapfit.cli.main import COMMANDS

        self.type = type_
        self.fn, sig = _signature(type_, where)
        self.params = sig.parameters
        self.in_param = _pick(self.params, INPUT_PARAMS)
        self.out_param = _pick(self.params, OUTPUT_PARAMS)
        if self.in_param is None or (self.out_param is None and type_ not in CHECKS):
            raise InputError(f"job type '{type_}' has no input/output parameter in {JOB_TYPES[type_]}", *where)
        module, attr = COMMANDS[type_][0].split(":")
        command = getattr(importlib.import_module(module), attr)
        self.ctx = click.Context(command, info_name=type_)
        by_name = {p.name: p for p in command.params}
        self.cli = {}  # run-function parameter -> click parameter
        for k in self.params:
            name = CLI_NAMES.get((type_, k), k)
            if (type_, k) not in API_ONLY and name in by_name:
                self.cli[k] = by_name[name]
        missing = [p for p in (self.in_param, self.out_param) if p is not None and p not in self.cli]
        if missing:
            raise InputError(f"job type '{type_}': {COMMANDS[type_][0]} has no parameter '{missing[0]}'", *where)
        self.options = sorted(k for k in self.cli if k not in (self.in_param, self.out_param) and k not in RESERVED)


def _pair_text(sep, shape):
    """A plan's [A, B] form of a command-line "A<sep>B" value, as that text."""
    def to_text(value):
        if not isinstance(value, list):
            return value
        if len(value) == 2 and all(type(x) is int for x in value):
            return f"{value[0]}{sep}{value[1]}"
        raise _bad(f"expected {shape}, got a list of {len(value)}")
    return to_text


def _at_texts(value):
    """stitch's "at": per junction [A_FRAME, B_FRAME], "A:B", or null / "auto"."""
    if not isinstance(value, list):
        return value
    pair = _pair_text(":", "[A_FRAME, B_FRAME], 'A_FRAME:B_FRAME' or 'auto' per junction")
    return ["auto" if v is None else pair(v) for v in value]


# Plan forms of options whose command-line text the command parses itself.
_PLAN_FORMS = {("render", "size"): _pair_text("x", "[WIDTH, HEIGHT] or 'WIDTHxHEIGHT'"),
               ("render", "highlight"): _pair_text(":", "[START, END] or 'START:END'"),
               ("stitch", "at"): _at_texts}
# Options whose value depends on the job's inputs (checked per job).
PER_JOB = {("stitch", "at")}


def _bad(message):
    import click

    return click.BadParameter(message)


def _expected(ptype):
    import click

    if isinstance(ptype, click.Path):
        return "a path (a string)"
    if isinstance(ptype, click.types.BoolParamType):
        return "true or false"
    if isinstance(ptype, click.types.IntParamType):
        return "an integer"
    if isinstance(ptype, click.types.FloatParamType):
        return "a number"
    return "a string"


def _cli_text(value, ptype):
    """One plan value as the command line would carry it: click converts text, so a
    plan's 3.5 for an integer is refused as "--levels 3.5" is, not truncated to 3."""
    import click

    if isinstance(value, str):
        if "\x00" in value:
            raise _bad("contains a NUL character")
        return value
    if isinstance(value, bool):
        if isinstance(ptype, click.types.BoolParamType):
            return "true" if value else "false"
    elif isinstance(value, (int, float)) and not isinstance(ptype, (click.Path, click.types.BoolParamType)):
        if isinstance(value, float) and not math.isfinite(value):
            raise _bad(f"{value} is not a finite number")
        return str(value)
    raise _bad(f"expected {_expected(ptype)}, got {kind_of(value)}")


def _cli_parse(type_, key, value, inputs):
    """What the command does with an option after click's conversion (the same
    functions): returns what the run function gets."""
    if key == "units":
        from mocapfit.cli.common import parse_units

        parse_units(value)
    elif (type_, key) == ("stitch", "at"):
        from mocapfit.cli.stitch import parse_at

        return parse_at(value, len(inputs) - 1)
    elif (type_, key) == ("render", "size"):
        from mocapfit.cli.render import parse_size

        return parse_size(value, None)
    elif (type_, key) == ("render", "highlight"):
        from mocapfit.cli.render import parse_range

        return parse_range(value)
    elif (type_, key) == ("diff", "tolerance") and value is not None:
        from mocapfit.cli.diff import parse_tolerance

        parse_tolerance(value)
    return value


def convert_option(kind, key, value, where, inputs=()):
    """``value`` of option ``key`` converted exactly as the command line converts it
    (the click parameter's type and callback, then the command's own parsing); a bad
    one is an InputError at ``where`` with click's message."""
    import click

    param = kind.cli[key]
    if value is None:
        default = kind.params[key].default
        if default is None or ((param.multiple or param.nargs == -1) and default == ()):
            return default
        raise InputError(f"null is not a value (leave the key out for the default, {default!r})", *where)
    try:
        value = _PLAN_FORMS.get((kind.type, key), lambda v: v)(value)
        if param.multiple or param.nargs == -1:
            items = [value] if isinstance(value, str) else value
            if not isinstance(items, list):
                raise _bad(f"expected a list, got {kind_of(value)}")
            text = [_cli_text(v, param.type) for v in items]
        else:
            text = _cli_text(value, param.type)
        value = param.type_cast_value(kind.ctx, text)
        if param.callback is not None and param.expose_value:
            value = param.callback(kind.ctx, param, value)
        value = _cli_parse(kind.type, key, value, inputs)
    except click.BadParameter as e:
        raise InputError(e.message, *where) from None
    except InputError as e:
        raise InputError(e.message, *where) from None
    return list(value) if isinstance(value, tuple) else value
