"""The batch job runner behind ``mocapfit batch``: plans, jobs, local and Dask executors.

A plan (JSON or TOML) lists entries; each entry expands to jobs::

    {"defaults": {"units": "cm"},
     "jobs": [
       {"type": "convert", "input": "clips/*.bvh", "output": "out/{stem}.usda"},
       {"type": "stitch", "clips": [["walk.bvh", "run.bvh"]], "output": "out/{stems}.bvh",
        "report": "out/{stems}.json"}]}

A job is a plain dict (picklable and JSON-ready) naming the same ``run_<command>``
function the CLI command calls, with its keyword arguments. Planning refuses, as one
InputError line naming the plan's field, anything the command line would refuse: each
option goes through the click parameter of its command (``mocapfit.cli.<type>:<type>``)
and the parsing the command applies after it (``parse_units``, ``parse_at``, ...).
Templates take the documented fields only. Two jobs writing one file, or a job reading
what another writes, are found by real path (``x/../a.bvh`` and a symlink are
``a.bvh``).

``run_job`` runs one job and never raises: a failure becomes ``{"status": "failed",
"error": "<one line>"}``. It removes nothing: the run functions write their outputs as
one transaction (``formats.atomic.output_transaction``; render and diff write one file
atomically, or none), so a failed job has written no output and touched no existing
file, and ``--skip-existing`` runs it again. Jobs are independent processes' work: a
pool with one job per task (the local machine) or a Dask cluster.
"""

import ast
import codecs
import contextlib
import glob
import importlib
import importlib.util
import inspect
import io
import itertools
import json
import math
import os
import re
import resource
import signal
import string
import sys
import threading
import time
from pathlib import Path

from mocapfit import __version__
from mocapfit.errors import InputError, MocapfitError
from mocapfit.formats.atomic import file_keys

from .common import sigterm_interrupts

# type -> (function, name of its input parameter(s), whether it takes several clips).
# The functions are the ones the CLI commands call; a type whose module is not there
# yet is reported as unavailable when a plan uses it.
JOB_TYPES = {
    "convert": "mocapfit.cli.convert:run_convert",
    "fit": "mocapfit.cli.fit:run_fit",
    "stitch": "mocapfit.cli.stitch:run_stitch",
    "retarget": "mocapfit.cli.retarget:run_retarget",
    "render": "mocapfit.cli.render:run_render",
    "diff": "mocapfit.cli.diff:run_diff",
}
MULTI_INPUT = {"stitch"}
# Types that write nothing: a check, which fails its job when it does not pass.
CHECKS = {"diff"}
# Parameter names, in order of preference, that take the job's input(s) and output(s).
INPUT_PARAMS = ("src", "input", "inputs", "clips", "paths", "a", "file", "path")
OUTPUT_PARAMS = ("dst", "output", "outputs", "out", "output_path")
# Other parameters that name files the job writes (templates like outputs).
WRITTEN_PARAMS = ("report", "thumbnail", "picture", "image", "sheet", "video")
# Parameters that name files the job reads (templates too, relative to the plan).
READ_PARAMS = ("constraints", "to", "map", "map_path", "source_rest", "target_rest", "b", "library")
RESERVED = {"type", "input", "inputs", "clips", "output", "name"}
PLAN_KEYS = ("jobs", "defaults", "_path")
# Plan keys (the run function's names) whose click parameter is named otherwise.
CLI_NAMES = {("fit", "coarsest_frames_per_knot"): "coarsest", ("render", "trajectories"): "no_trajectories",
             ("diff", "map"): "map_path"}
# Run-function parameters with no command-line form (the Python API's): not plan options.
API_ONLY = {("render", "load_options")}
# Longest width or precision a template's format spec may ask for: a file name's limit.
MAX_TEMPLATE_WIDTH = 255
_FORMAT_SPEC = re.compile(r"(?:[^{}]?[<>=^])?[-+ ]?z?#?0?(?P<width>\d+)?[,_]?(?:\.(?P<precision>\d+))?"
                          r"[bcdeEfFgGnosxX%]?")


# ------------------------------------------------------------------------- planning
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
            raise ValueError(f"key '{_shown(k)}' is given twice in one object")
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


def _kind_of(value):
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


def _signature(type_, where):
    if type_ not in JOB_TYPES:
        raise InputError(f"unknown job type '{type_}', expected one of {', '.join(JOB_TYPES)}", *where)
    module, attr = JOB_TYPES[type_].split(":")
    try:
        fn = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError):
        raise InputError(f"job type '{type_}' is not available in this mocapfit ({JOB_TYPES[type_]} is missing)",
                         *where) from None
    return fn, inspect.signature(fn)


def _pick(params, names):
    return next((n for n in names if n in params), None)


class _Kind:
    """What planning knows of one job type: its run function's parameters, its input
    and output parameters, and its click command's parameters (for each plan option,
    the one whose type converts it, as on the command line)."""

    def __init__(self, type_, where):
        import click

        from .main import COMMANDS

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
_PER_JOB = {("stitch", "at")}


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
    raise _bad(f"expected {_expected(ptype)}, got {_kind_of(value)}")


def _cli_parse(type_, key, value, inputs):
    """What the command does with an option after click's conversion (the same
    functions): returns what the run function gets."""
    if key == "units":
        from .common import parse_units

        parse_units(value)
    elif (type_, key) == ("stitch", "at"):
        from .stitch import parse_at

        return parse_at(value, len(inputs) - 1)
    elif (type_, key) == ("render", "size"):
        from .render import parse_size

        return parse_size(value, None)
    elif (type_, key) == ("render", "highlight"):
        from .render import parse_range

        return parse_range(value)
    elif (type_, key) == ("diff", "tolerance") and value is not None:
        from .diff import parse_tolerance

        parse_tolerance(value)
    return value


def _convert(kind, key, value, where, inputs=()):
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
                raise _bad(f"expected a list, got {_kind_of(value)}")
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


def _template_vars(inputs, index, type_):
    stems = [Path(p).stem for p in inputs]
    v = {"stem": stems[0] if stems else "", "stems": "_".join(stems), "index": index, "type": type_,
         "name": Path(inputs[0]).name if inputs else "", "ext": Path(inputs[0]).suffix.lstrip(".") if inputs else "",
         "dir": str(Path(inputs[0]).parent) if inputs else ""}
    for k, s in enumerate(stems):
        v[f"stem{k}"] = s
    return v


# The fields a template may use (docs/batch.md), besides {stem0}, {stem1}, ...
TEMPLATE_FIELDS = tuple(_template_vars([], 0, ""))


def _known_fields():
    return "{" + "}, {".join(TEMPLATE_FIELDS) + "}, {stem0}, {stem1}, ..."


def _shown(text, limit=120):
    """``text`` for an error line: a hostile plan's megabyte string is cut short."""
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"


def _check_template(template, where):
    """InputError at ``where`` unless ``template`` is a string whose fields are the
    documented ones, each plain (no attribute or index access, no conversion) with a
    simple format spec of bounded width: ``{index:03d}`` yes, ``{stem.__class__}``,
    ``{stem[0]}`` and ``{index:>100000000}`` no."""
    if not isinstance(template, str):
        raise InputError(f"expected a path template (a string), got {_kind_of(template)}", *where)
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as e:
        raise InputError(f"bad template '{_shown(template)}' ({e}); known: {_known_fields()}", *where) from None
    for _, field, spec, conversion in parts:
        if field is None:
            continue
        if not (field in TEMPLATE_FIELDS or re.fullmatch(r"stem\d{1,4}", field)):
            plain = re.fullmatch(r"\w*", field) is not None
            why = "unknown field" if plain else "only plain fields: no attribute or index access"
            raise InputError(f"bad template '{_shown(template)}' ({why} '{{{_shown(field)}}}'); "
                             f"known: {_known_fields()}", *where)
        if conversion is not None:
            raise InputError(f"bad template '{_shown(template)}' ('!{conversion}' conversions are not supported)",
                             *where)
        m = _FORMAT_SPEC.fullmatch(spec or "")
        if m is None:
            raise InputError(f"bad template '{_shown(template)}' (format spec '{_shown(spec)}' is not a simple "
                             "one such as '03d' or '>8')", *where)
        # (int() of thousands of digits would itself fail: the length says enough.)
        if any(n is not None and (len(n) > 3 or int(n) > MAX_TEMPLATE_WIDTH) for n in m.group("width", "precision")):
            raise InputError(f"bad template '{_shown(template)}' (format spec '{_shown(spec)}': a width or "
                             f"precision over {MAX_TEMPLATE_WIDTH} cannot be part of a file name)", *where)


def _fill(template, variables, where):
    try:
        return template.format_map(variables)
    except (KeyError, IndexError, ValueError, TypeError) as e:
        raise InputError(f"bad template '{_shown(template)}' ({e}); known for this job: "
                         f"{{{'}, {'.join(sorted(variables))}}}", *where) from None


def _resolve(base, p):
    p = Path(os.path.expanduser(str(p)))
    return str(p if p.is_absolute() else base / p)


def _paths(value, field, where, allow_lists=False):
    """The path strings of an input/output field: a string or a non-empty list of
    strings (with ``allow_lists``, also a list of such lists: stitch's clip groups)."""
    what = "a list of paths, or a list of such lists" if allow_lists else "a path or a list of paths"
    if isinstance(value, str) and not allow_lists:
        return [value]
    if isinstance(value, list) and value:
        for i, v in enumerate(value):
            if isinstance(v, str):
                continue
            if allow_lists and isinstance(v, list):
                for j, x in enumerate(v):
                    if not isinstance(x, str):
                        raise InputError(f"expected a path (a string), got {_kind_of(x)}", where[0], None,
                                         f"{field}[{i}][{j}]")
                continue
            raise InputError(f"expected a path (a string){' or a list of paths' if allow_lists else ''}, "
                             f"got {_kind_of(v)}", where[0], None, f"{field}[{i}]")
        return value
    raise InputError(f"expected {what}, got {_kind_of(value) if value != [] else 'an empty list'}",
                     where[0], None, field)


def _check_plan(plan, plan_path):
    """The plan's entries and defaults, or an InputError naming the faulty field."""
    if not isinstance(plan, dict) or not isinstance(plan.get("jobs"), list):
        raise InputError('expected {"jobs": [ ... ]}', plan_path, field="jobs")
    unknown = [k for k in plan if k not in PLAN_KEYS]
    if unknown:
        key = _shown(str(unknown[0]))
        raise InputError(f"unknown key '{key}' (a plan has {', '.join(PLAN_KEYS[:2])})", plan_path, field=key)
    defaults = plan.get("defaults")
    if defaults is None:
        defaults = {}
    if not isinstance(defaults, dict):
        raise InputError(f"expected a table of options such as {{\"units\": \"cm\"}}, got {_kind_of(defaults)}",
                         plan_path, field="defaults")
    for k in defaults:
        if k in RESERVED:
            raise InputError(f"'{k}' belongs in each job, not in the defaults", plan_path, field=f"defaults.{k}")
    for e, entry in enumerate(plan["jobs"]):
        if not isinstance(entry, dict) or "type" not in entry:
            raise InputError('each job needs a "type"', plan_path, None, f"jobs[{e}]")
    return plan["jobs"], defaults


def expand_plan(plan, plan_path):
    """Jobs (dicts) of a plan, in plan order. Relative paths are relative to the plan's
    folder (the working folder for a plan on stdin). Raises InputError naming the entry
    (and field) for an unknown type or option, a value the command line would refuse,
    a missing output, a bad template, two jobs writing the same file or a job reading
    a file that a job of the plan writes. An input glob matching nothing becomes one
    failed job."""
    base = Path.cwd() if str(plan_path) == "-" else Path(plan_path).resolve().parent
    entries, defaults = _check_plan(plan, plan_path)
    kinds = {}
    jobs, writers = [], {}  # writers: file key (real path or inode) -> "jobs[E] #K"
    for e, entry in enumerate(entries):
        where = (plan_path, None, f"jobs[{e}]")
        type_ = entry["type"]
        if not isinstance(type_, str):
            raise InputError(f'expected a job type such as "convert", got {_kind_of(type_)}', plan_path, None,
                             f"jobs[{e}].type")
        if type_ not in kinds:
            kinds[type_] = _Kind(type_, where)
        kind = kinds[type_]

        def at(key):
            # Where an option's value came from: the entry, else the plan's defaults.
            return (plan_path, None, f"jobs[{e}].{key}" if key in entry else f"defaults.{key} (for jobs[{e}], {type_})")

        if type_ in CHECKS and "output" in entry:
            raise InputError(f'a {type_} job writes no file: drop "output"', *where)
        if "output" not in entry and type_ not in CHECKS:
            raise InputError('needs "output" (a path template such as "out/{stem}.bvh")', *where)
        options = {k: v for k, v in defaults.items() if k in kind.options}
        for k, v in entry.items():
            if k in RESERVED:
                continue
            if k not in kind.options:
                raise InputError(f"unknown option '{_shown(k)}' for {type_} (options: {', '.join(kind.options)})",
                                 *where)
            options[k] = v
        templated = [k for k in options if k in WRITTEN_PARAMS + READ_PARAMS and options[k] is not None]
        for k in templated:
            _check_template(options[k], at(k))
        for k in options:
            if k not in templated and (type_, k) not in _PER_JOB:
                options[k] = _convert(kind, k, options[k], at(k))
        outs = [] if type_ in CHECKS else _paths(entry["output"], f"jobs[{e}].output", where)
        for i, t in enumerate(outs):
            _check_template(t, (plan_path, None, f"jobs[{e}].output" + (f"[{i}]" if len(outs) > 1 else "")))
        if kind.out_param is not None and not kind.out_param.endswith("s") and len(outs) != 1:
            raise InputError(f"{type_} writes one output, got {len(outs)}", *where)
        given = [k for k in ("input", "inputs", "clips") if k in entry]
        if len(given) > 1:
            raise InputError(f'give one of "input", "inputs" and "clips", not {" and ".join(given)}', *where)
        # A stitch from a library (docs/library.md) chooses its own clips.
        from_library = type_ == "stitch" and not given and options.get("library") is not None
        if from_library:
            given = ["library"]
        elif not given or (given[0] == "clips" and type_ not in MULTI_INPUT):
            raise InputError('needs "clips": a list of clip paths, or a list of such lists' if type_ in MULTI_INPUT
                             else 'needs "input": a path or glob (or a list of them)', *where)
        in_field = f"jobs[{e}].{given[0]}"
        # Input groups: one job per file (globs expanded, sorted), or per clip list.
        if from_library:
            groups = [[]]
        elif type_ in MULTI_INPUT:
            groups = _paths(entry[given[0]], in_field, where, allow_lists=True)
            if all(isinstance(g, str) for g in groups):
                groups = [groups]
            elif any(isinstance(g, str) for g in groups):
                raise InputError("give one list of clip paths, or a list of such lists, not a mixture",
                                 plan_path, None, in_field)
            groups = [[_resolve(base, p) for p in g] for g in groups]
        else:
            groups = []
            for pat in _paths(entry[given[0]], in_field, where):
                full = _resolve(base, pat)
                if "\x00" in full:
                    raise InputError("contains a NUL character", plan_path, None, in_field)
                if glob.has_magic(full):
                    hits = sorted(glob.glob(full))
                    if not hits:
                        jobs.append({"index": len(jobs), "entry": e, "id": f"{type_}:{pat}", "type": type_,
                                     "inputs": [], "outputs": [], "kwargs": {},
                                     "error": f"{plan_path}: jobs[{e}].input: no file matches '{pat}'"})
                    groups.extend([h] for h in hits)
                else:
                    groups.append([full])
        for k, inputs in enumerate(groups):
            v = _template_vars(inputs, k, type_)
            kwargs = dict(options)
            job_outs = []
            for i, t in enumerate(outs):
                field = (plan_path, None, f"jobs[{e}].output" + (f"[{i}]" if len(outs) > 1 else ""))
                job_outs.append(_resolve(base, _fill(t, v, field)))
            writes = list(job_outs)
            for key in templated:
                kwargs[key] = _convert(kind, key, _resolve(base, _fill(options[key], v, at(key))), at(key))
                if key in WRITTEN_PARAMS:
                    writes.append(kwargs[key])
            for key in options:
                if (type_, key) in _PER_JOB:
                    kwargs[key] = _convert(kind, key, options[key], at(key), inputs)
            if kind.out_param is not None:
                plural = kind.out_param.endswith("s")
                kwargs[kind.out_param] = _convert(kind, kind.out_param, job_outs if plural else job_outs[0],
                                                  (plan_path, None, f"jobs[{e}].output"))
            multi_in = kind.in_param.endswith("s") or type_ in MULTI_INPUT
            kwargs[kind.in_param] = _convert(kind, kind.in_param, inputs if multi_in else inputs[0],
                                             (plan_path, None, in_field))
            label = f"jobs[{e}] #{k}"
            mine = set()
            for w in writes:
                keys = file_keys(w)
                if mine.intersection(keys):
                    raise InputError(f"'{w}' is named twice as an output of one job", *where)
                other = next((writers[x] for x in keys if x in writers), None)
                if other is not None:
                    raise InputError(f"'{w}' is written by two jobs (also {other})", *where)
                mine.update(keys)
            for w in writes:
                for x in file_keys(w):
                    writers[x] = label
            reads = list(inputs) + [kwargs[rp] for rp in READ_PARAMS if isinstance(kwargs.get(rp), str)]
            names = "+".join(Path(p).name for p in inputs) or _library_id(kwargs)
            jobs.append({"index": len(jobs), "entry": e, "id": f"{type_}:{names}", "type": type_, "inputs": inputs,
                         "outputs": writes, "kwargs": kwargs, "_reads": reads, "_label": label})
    # Jobs run in any order, at once: one that reads another's output would race it.
    for j in jobs:
        label = j.pop("_label", None)
        for r in j.pop("_reads", ()):
            other = next((writers[x] for x in file_keys(r) if x in writers), None)
            if other is None:
                continue
            if other == label:
                raise InputError(f"writes its own input '{r}': refusing to overwrite it", plan_path, None,
                                 f"jobs[{j['entry']}]")
            raise InputError(f"reads '{r}', which {other} writes: the jobs of a plan run in any "
                             "order, so run the jobs that use outputs in a later plan",
                             plan_path, None, f"jobs[{j['entry']}]")
    if kinds:
        _check_defaults_used(defaults, kinds, plan_path)
    return jobs


def _library_id(kwargs):
    """A library stitch's job id: the library's name and the sequence."""
    return f"{Path(str(kwargs.get('library'))).name}[{kwargs.get('sequence')}]"


def _check_defaults_used(defaults, kinds, plan_path):
    """A default that no job of the plan takes is a typo, not a silent no-op."""
    for k in defaults:
        if not any(k in kind.options for kind in kinds.values()):
            raise InputError(f"not an option of any job type in this plan ({', '.join(sorted(kinds))})",
                             plan_path, field=f"defaults.{k}")


# ------------------------------------------------------------------------- one job
def _one_line(e):
    if isinstance(e, MocapfitError):
        text = str(e)
    elif isinstance(e, OSError) and e.strerror:
        # The file system's refusal (a long name, a full disk) in the words the CLI uses.
        text = f"{e.filename}: {e.strerror}" if e.filename is not None else e.strerror
    else:
        text = f"internal error: {type(e).__name__}: {e}"
    return " ".join(text.split())


def key_metrics(report):
    """The scalar facts of a run function's report worth a column in a batch log."""
    out = {}
    if not isinstance(report, dict):
        return out
    for k, v in report.items():
        if isinstance(v, (bool, int, float)):
            out[k] = v
    levels = report.get("levels")
    if isinstance(levels, list) and levels and isinstance(levels[-1], dict):
        out["levels"] = len(levels)
        for k in ("max_error", "max_error_pct_height"):
            if k in levels[-1]:
                out[k] = levels[-1][k]
    for name in ("metrics", "summary"):
        sub = report.get(name)
        if isinstance(sub, dict):
            for k, v in sub.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    out[f"{name}.{k}"] = v
    return out


def _peak_rss_mb():
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(kb / (1024 * 1024 if sys.platform == "darwin" else 1024), 1)


def _rss_mb():
    """This process's resident memory now (None where /proc is absent): what a job
    leaves behind, so a leak would show as growth from job to job."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return round(pages * os.sysconf("SC_PAGE_SIZE") / 2**20, 1)


_jobs_run = itertools.count(1)  # jobs run by this worker process (next() is atomic)


class _JobStderr:
    """sys.stderr for a process running jobs: what a job writes (its command's log
    lines, warnings) goes to that job's buffer, so that jobs running side by side (Dask
    worker threads) never interleave and the batch decides what to show; writes outside
    a job pass through."""

    def __init__(self, stream):
        self.stream = stream
        self.local = threading.local()

    def write(self, text):
        buf = getattr(self.local, "buf", None)
        return (buf or self.stream).write(text)

    def flush(self):
        if getattr(self.local, "buf", None) is None:
            self.stream.flush()

    @property
    def encoding(self):
        # A job's buffer takes any text (click would otherwise rewrap an ASCII stream's
        # binary buffer and write past the capture).
        return "utf-8" if getattr(self.local, "buf", None) is not None else self.stream.encoding

    def __getattr__(self, name):
        return getattr(self.stream, name)


_capture_lock = threading.Lock()


@contextlib.contextmanager
def _captured_stderr():
    with _capture_lock:
        if not isinstance(sys.stderr, _JobStderr):
            sys.stderr = _JobStderr(sys.stderr)
        proxy = sys.stderr
    buf = proxy.local.buf = io.StringIO()
    try:
        yield buf
    finally:
        proxy.local.buf = None


def run_job(job):
    """Run one job; returns its result dict (never raises for the job's own failure).
    The result's "log" holds the lines the job's command wrote to stderr. Nothing is
    removed after a failure: the run function's outputs are one transaction, so a
    failed job wrote none of them, and a file that changed meanwhile is someone else's."""
    t0 = time.perf_counter()
    result = {"index": job["index"], "id": job["id"], "type": job["type"], "inputs": job["inputs"],
              "outputs": job["outputs"]}
    if job.get("error"):
        return {**result, "status": "failed", "error": job["error"], "seconds": 0.0}
    with _captured_stderr() as buf:
        try:
            module, attr = JOB_TYPES[job["type"]].split(":")
            fn = getattr(importlib.import_module(module), attr)
            report = fn(**job["kwargs"])
            result.update(status="ok", metrics=key_metrics(report))
            if job["type"] in CHECKS and isinstance(report, dict) and report.get("within_tolerance") is False:
                # A regression check that does not pass fails its job (and the batch).
                text = f"{report['a']} vs {report['b']}: " + "; ".join(report["summary"].splitlines())
                result.update(status="failed", error=" ".join(text.split()))
        except Exception as e:  # noqa: BLE001 - a job's failure is data, not a crash
            result.update(status="failed", error=_one_line(e))
    result["seconds"] = round(time.perf_counter() - t0, 4)
    result["log"] = buf.getvalue().splitlines()
    result["worker_rss_mb"] = _rss_mb()
    result["worker_peak_rss_mb"] = max(_peak_rss_mb(), result["worker_rss_mb"] or 0.0)
    result["pid"] = os.getpid()
    result["worker_job"] = next(_jobs_run)
    return result


def outputs_exist(job):
    return bool(job["outputs"]) and all(os.path.exists(p) for p in job["outputs"])


# ------------------------------------------------------------------------- executors
def worker_init():
    # Ctrl-C is the parent's to handle (it terminates the pool); SIGTERM unwinds the job
    # so that atomic_output removes its temporary file: no stray partial files.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def _term(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _term)


def _preload_modules(jobs):
    mods = {"numpy", "scipy.spatial.transform", "mocapfit.cli.jobs", "mocapfit.formats.bvh"}
    for j in jobs:
        mods.add(JOB_TYPES[j["type"]].split(":")[0])
        if any(str(p).lower().endswith((".usd", ".usda", ".usdc", ".usdz")) for p in j["inputs"] + j["outputs"]):
            mods.add("mocapfit.formats.usd")
    found = []
    for m in sorted(mods):
        try:
            if importlib.util.find_spec(m) is not None:
                found.append(m)
        except ImportError:
            pass
    return found


def run_local(jobs, processes, tasks_per_worker=None):
    """Yield results as jobs finish, on a process pool of ``processes`` workers, one job
    per task. ``tasks_per_worker``: restart a worker after that many jobs (None: never);
    workers fork from a server that has already imported mocapfit (POSIX), so a restart
    costs milliseconds."""
    import multiprocessing as mp

    methods = mp.get_all_start_methods()
    ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
    if ctx.get_start_method() == "forkserver":
        ctx.set_forkserver_preload(_preload_modules(jobs))
    pool = ctx.Pool(processes, initializer=worker_init, maxtasksperchild=tasks_per_worker)
    finished = False
    try:
        yield from pool.imap_unordered(run_job, jobs, chunksize=1)
        finished = True
    finally:
        if finished:
            # Every job is done: the workers leave on their own (no signals, nothing to race).
            pool.close()
            pool.join()
        else:
            stop_pool(pool)


def stop_pool(pool, grace=3.0):
    """Interrupted: SIGTERM the workers (a running job unwinds and atomic_output removes
    its temporary file), then SIGKILL whatever is left after ``grace`` seconds. A SIGTERM
    can be lost on a worker idle in the task queue's semaphore wait (CPython checks
    for signals only around the wait), and Pool.join would then wait for ever."""
    first = list(pool._pool)

    def kill_rest():
        for proc in first + list(pool._pool):
            if proc.is_alive():
                proc.kill()

    killer = threading.Timer(grace, kill_rest)
    killer.daemon = True
    killer.start()
    try:
        pool.terminate()
        pool.join()
    finally:
        killer.cancel()


def run_dask(jobs, scheduler):
    """Yield results as jobs finish on the Dask cluster at ``scheduler`` (an address
    like tcp://host:8786, or a ``distributed.Client``); the workers need mocapfit
    installed and the plan's paths visible (a shared file system)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        from mocapfit.errors import MissingExtraError

        raise MissingExtraError("--scheduler", "distributed", "distributed") from None
    own = not hasattr(scheduler, "submit")
    try:
        client = Client(scheduler, set_as_default=False) if own else scheduler
    except OSError as e:
        raise MocapfitError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    try:
        token = f"{os.getpid()}-{time.time_ns()}"
        futures = client.map(run_job, jobs, pure=False, key=[f"mocapfit-job-{token}-{j['index']}" for j in jobs])
        index_of = {f.key: j for f, j in zip(futures, jobs)}
        # The client is not the default one: as_completed needs its event loop.
        for fut in as_completed(futures, loop=client.loop):
            job = index_of[fut.key]
            try:
                yield fut.result()
            except Exception as e:  # noqa: BLE001 - e.g. the worker died: that job failed
                yield {"index": job["index"], "id": job["id"], "type": job["type"], "inputs": job["inputs"],
                       "outputs": job["outputs"], "status": "failed", "error": _one_line(e), "seconds": 0.0}
            fut.release()
    finally:
        if own:
            client.close()


# ------------------------------------------------------------------------- the batch
def _make_folders(job, results):
    """Create the folders of ``job``'s outputs; where the file system refuses (a name
    too long, a file in the way, a read-only folder), record the job as failed (one
    line) and return True: that job does not run, the others do."""
    for d in sorted({os.path.dirname(p) for p in job["outputs"]}):
        try:
            os.makedirs(d, exist_ok=True)
        except OSError as e:
            results[job["index"]] = {"index": job["index"], "id": job["id"], "type": job["type"],
                                     "inputs": job["inputs"], "outputs": job["outputs"], "status": "failed",
                                     "error": _one_line(InputError(f"cannot create the output folder: {e.strerror}",
                                                                   d)),
                                     "seconds": 0.0}
            return True
    return False


GUARD_MESSAGE = ('run_batch() called at the top level of {where}, which every worker process re-imports '
                 '(and would start the batch again, without end): put the call under '
                 'if __name__ == "__main__":')


def _guarded(tree, line):
    """Whether the top-level statement at ``line`` of a module's ``tree`` sits inside an
    ``if`` that tests ``__name__`` (the ``__main__`` guard, in any spelling)."""
    body = tree.body
    while True:
        stmt = next((s for s in body if s.lineno <= line <= (s.end_lineno or s.lineno)), None)
        if stmt is None:
            return False
        if isinstance(stmt, ast.If) and any(isinstance(n, ast.Name) and n.id == "__name__"
                                            for n in ast.walk(stmt.test)):
            return True
        body = [c for field in ("body", "orelse", "finalbody", "handlers") for c in getattr(stmt, field, None) or ()]
        body += [c for case in getattr(stmt, "cases", None) or () for c in case.body]
        if not body:
            return False


def check_main_guard():
    """Refuse (MocapfitError, one line) a local pool started by a script's unguarded top
    level. The pool's workers start as forkserver/spawn children, which re-import the
    caller's ``__main__`` file; unguarded, that import calls run_batch again in every
    worker, which dies and is replaced without end (a hang and a flood of tracebacks)."""
    import multiprocessing as mp

    if getattr(mp.current_process(), "_inheriting", False):
        # We are that re-import, in a worker being born (the check below was fooled).
        raise MocapfitError(GUARD_MESSAGE.format(where="the script that started this worker"))
    main = sys.modules.get("__main__")
    spec_name = getattr(getattr(main, "__spec__", None), "name", None)
    # What multiprocessing.spawn re-imports: a -m module by name (but no package's
    # __main__), else the script by path; nothing for -c, stdin or a REPL.
    if spec_name is not None:
        if spec_name == "__main__" or spec_name.endswith(".__main__"):
            return
    elif getattr(main, "__file__", None) is None:
        return
    frame = sys._getframe(1)
    while frame is not None and not (frame.f_globals is vars(main) and frame.f_code.co_name == "<module>"):
        frame = frame.f_back
    if frame is None:
        return  # called after the script's top level ran (a callback, a thread): no re-import reaches it
    filename, line = frame.f_code.co_filename, frame.f_lineno
    try:
        tree = ast.parse(Path(filename).read_bytes(), filename)
    except (OSError, SyntaxError, ValueError):
        return  # no source to judge by: assume the caller knows
    if not _guarded(tree, line):
        raise MocapfitError(GUARD_MESSAGE.format(where=f"{filename}:{line}"))


def run_batch(plan, jobs=None, scheduler=None, skip_existing=False, dry_run=False, on_result=None,
              on_plan=None, tasks_per_worker=None):
    """Run a plan (a path, "-" or an already loaded dict with ``"_path"``).

    jobs: local worker processes (default: the CPU count); scheduler: a Dask scheduler
    address (the local pool when None). on_result(result): called for each job in plan
    order as soon as it and every job before it are done (for streaming JSON lines);
    on_plan(count): called once the plan is expanded.
    Returns the batch report: version, options, every job's result, a summary.
    From a script, a local run must be under ``if __name__ == "__main__":`` (its
    workers re-import the script); unguarded, it raises MocapfitError at once.
    """
    t0 = time.perf_counter()
    if scheduler is None and not dry_run:
        check_main_guard()
    if isinstance(plan, dict):
        plan_path = plan.get("_path", "-")
        data = plan
    else:
        plan_path, data = str(plan), load_plan(plan)
    todo = expand_plan(data, plan_path)
    if on_plan:
        on_plan(len(todo))
    processes = jobs or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()) or 1
    options = {"jobs": None if scheduler else processes, "scheduler": str(scheduler) if scheduler else None,
               "skip_existing": skip_existing, "dry_run": dry_run, "tasks_per_worker": tasks_per_worker}
    results = [None] * len(todo)
    pending = []
    for j in todo:
        if skip_existing and not j.get("error") and outputs_exist(j):
            results[j["index"]] = {"index": j["index"], "id": j["id"], "type": j["type"], "inputs": j["inputs"],
                                   "outputs": j["outputs"], "status": "skipped", "seconds": 0.0}
        elif dry_run:
            results[j["index"]] = {"index": j["index"], "id": j["id"], "type": j["type"], "inputs": j["inputs"],
                                   "outputs": j["outputs"], "status": "planned" if not j.get("error") else "failed",
                                   "kwargs": j["kwargs"], **({"error": j["error"]} if j.get("error") else {})}
        else:
            pending.append(j)
    emitted = 0

    def flush():
        nonlocal emitted
        while emitted < len(results) and results[emitted] is not None:
            if on_result:
                on_result(results[emitted])
            emitted += 1

    pending = [j for j in pending if not _make_folders(j, results)]
    flush()
    if pending:
        stream = run_dask(pending, scheduler) if scheduler else run_local(pending, min(processes, len(pending)),
                                                                          tasks_per_worker)
        with sigterm_interrupts():
            try:
                for r in stream:
                    results[r["index"]] = r
                    flush()
            finally:
                stream.close()  # on an interrupt: terminate the workers before returning
    seconds = time.perf_counter() - t0
    counts = {s: sum(1 for r in results if r["status"] == s) for s in ("ok", "failed", "skipped", "planned")}
    ran = counts["ok"] + counts["failed"]
    summary = {"total": len(results), **counts, "seconds": round(seconds, 3),
               "jobs_per_second": round(ran / seconds, 3) if ran and seconds > 0 else None,
               "max_worker_peak_rss_mb": max((r["worker_peak_rss_mb"] for r in results if "worker_peak_rss_mb" in r),
                                             default=None)}
    # The report states every job's own options too (what the run function was called
    # with), so that a report is enough to run any job again.
    jobs_out = [{**r, "options": todo[r["index"]]["kwargs"]} if "kwargs" not in r else r for r in results]
    return {"mocapfit_version": __version__, "plan": str(plan_path), "options": options,
            "jobs": jobs_out, "summary": summary}
