"""Expanding a plan into jobs, every check made before anything runs.

A plan (JSON or TOML) lists entries; each entry expands to jobs::

    {"defaults": {"units": "cm"},
     "jobs": [
       {"type": "convert", "input": "clips/*.bvh", "output": "out/{stem}.usda"},
       {"type": "stitch", "clips": [["walk.bvh", "run.bvh"]], "output": "out/{stems}.bvh",
        "report": "out/{stems}.json"}]}

A fault anywhere in a plan refuses the whole plan, before any job runs: a batch of
hours should not stop at its thousandth job over a typo.
"""

import glob
import os
from pathlib import Path

from mocapfit.errors import InputError

from .collisions import check_reads, claim_outputs
from .job_types import CHECKS, MULTI_INPUT
from .plan_files import kind_of, shown
from .plan_options import PER_JOB, RESERVED, JobKind, convert_option
from .templates import check_template, fill_template, template_vars

# Other parameters that name files the job writes (templates like outputs).
WRITTEN_PARAMS = ("report", "thumbnail", "picture", "image", "sheet", "video")
# Parameters that name files the job reads (templates too, relative to the plan).
READ_PARAMS = ("constraints", "to", "map", "map_path", "source_rest", "target_rest", "b", "library")
PLAN_KEYS = ("jobs", "defaults", "_path")


def _resolve(base, p):
    p = Path(os.path.expanduser(str(p)))
    return str(p if p.is_absolute() else base / p)


def job_reads(inputs, kwargs):
    """Every file a job reads: its inputs and the files its options name (READ_PARAMS)."""
    return list(inputs) + [kwargs[rp] for rp in READ_PARAMS if isinstance(kwargs.get(rp), str)]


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
                        raise InputError(f"expected a path (a string), got {kind_of(x)}", where[0], None,
                                         f"{field}[{i}][{j}]")
                continue
            raise InputError(f"expected a path (a string){' or a list of paths' if allow_lists else ''}, "
                             f"got {kind_of(v)}", where[0], None, f"{field}[{i}]")
        return value
    raise InputError(f"expected {what}, got {kind_of(value) if value != [] else 'an empty list'}",
                     where[0], None, field)


def _check_plan(plan, plan_path):
    """The plan's entries and defaults, or an InputError naming the faulty field."""
    if not isinstance(plan, dict) or not isinstance(plan.get("jobs"), list):
        raise InputError('expected {"jobs": [ ... ]}', plan_path, field="jobs")
    unknown = [k for k in plan if k not in PLAN_KEYS]
    if unknown:
        key = shown(str(unknown[0]))
        raise InputError(f"unknown key '{key}' (a plan has {', '.join(PLAN_KEYS[:2])})", plan_path, field=key)
    defaults = plan.get("defaults")
    if defaults is None:
        defaults = {}
    if not isinstance(defaults, dict):
        raise InputError(f"expected a table of options such as {{\"units\": \"cm\"}}, got {kind_of(defaults)}",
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
            raise InputError(f'expected a job type such as "convert", got {kind_of(type_)}', plan_path, None,
                             f"jobs[{e}].type")
        if type_ not in kinds:
            kinds[type_] = JobKind(type_, where)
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
                raise InputError(f"unknown option '{shown(k)}' for {type_} (options: {', '.join(kind.options)})",
                                 *where)
            options[k] = v
        templated = [k for k in options if k in WRITTEN_PARAMS + READ_PARAMS and options[k] is not None]
        for k in templated:
            check_template(options[k], at(k))
        for k in options:
            if k not in templated and (type_, k) not in PER_JOB:
                options[k] = convert_option(kind, k, options[k], at(k))
        outs = [] if type_ in CHECKS else _paths(entry["output"], f"jobs[{e}].output", where)
        for i, t in enumerate(outs):
            check_template(t, (plan_path, None, f"jobs[{e}].output" + (f"[{i}]" if len(outs) > 1 else "")))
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
            v = template_vars(inputs, k, type_)
            kwargs = dict(options)
            job_outs = []
            for i, t in enumerate(outs):
                field = (plan_path, None, f"jobs[{e}].output" + (f"[{i}]" if len(outs) > 1 else ""))
                job_outs.append(_resolve(base, fill_template(t, v, field)))
            writes = list(job_outs)
            for key in templated:
                kwargs[key] = convert_option(kind, key, _resolve(base, fill_template(options[key], v, at(key))),
                                             at(key))
                if key in WRITTEN_PARAMS:
                    writes.append(kwargs[key])
            for key in options:
                if (type_, key) in PER_JOB:
                    kwargs[key] = convert_option(kind, key, options[key], at(key), inputs)
            if kind.out_param is not None:
                plural = kind.out_param.endswith("s")
                kwargs[kind.out_param] = convert_option(kind, kind.out_param, job_outs if plural else job_outs[0],
                                                        (plan_path, None, f"jobs[{e}].output"))
            multi_in = kind.in_param.endswith("s") or type_ in MULTI_INPUT
            kwargs[kind.in_param] = convert_option(kind, kind.in_param, inputs if multi_in else inputs[0],
                                                   (plan_path, None, in_field))
            label = f"jobs[{e}] #{k}"
            claim_outputs(writers, writes, label, where)
            reads = job_reads(inputs, kwargs)
            names = "+".join(Path(p).name for p in inputs) or _library_id(kwargs)
            jobs.append({"index": len(jobs), "entry": e, "id": f"{type_}:{names}", "type": type_, "inputs": inputs,
                         "outputs": writes, "kwargs": kwargs, "_reads": reads, "_label": label})
    check_reads(jobs, writers, plan_path)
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
