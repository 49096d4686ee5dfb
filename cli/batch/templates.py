"""The path templates of a plan (``out/{stem}.usda``): the documented fields only.

A template is filled with ``str.format``, which could otherwise reach attributes and
items of its values or ask for a width of gigabytes: only plain documented fields with
a simple, bounded format spec are taken.
"""

import re
import string
from pathlib import Path

from mocapfit.errors import InputError

from .plan_files import kind_of, shown

# Longest width or precision a template's format spec may ask for: a file name's limit.
MAX_TEMPLATE_WIDTH = 255
_FORMAT_SPEC = re.compile(r"(?:[^{}]?[<>=^])?[-+ ]?z?#?0?(?P<width>\d+)?[,_]?(?:\.(?P<precision>\d+))?"
                          r"[bcdeEfFgGnosxX%]?")


def template_vars(inputs, index, type_):
    """The fields one job's templates are filled with; with no inputs, every field
    name, so that TEMPLATE_FIELDS and the filling cannot drift apart."""
    stems = [Path(p).stem for p in inputs]
    v = {"stem": stems[0] if stems else "", "stems": "_".join(stems), "index": index, "type": type_,
         "name": Path(inputs[0]).name if inputs else "", "ext": Path(inputs[0]).suffix.lstrip(".") if inputs else "",
         "dir": str(Path(inputs[0]).parent) if inputs else ""}
    for k, s in enumerate(stems):
        v[f"stem{k}"] = s
    return v


# The fields a template may use (docs/batch.md), besides {stem0}, {stem1}, ...
TEMPLATE_FIELDS = tuple(template_vars([], 0, ""))


def _known_fields():
    return "{" + "}, {".join(TEMPLATE_FIELDS) + "}, {stem0}, {stem1}, ..."


def check_template(template, where):
    """InputError at ``where`` unless ``template`` is a string whose fields are the
    documented ones, each plain (no attribute or index access, no conversion) with a
    simple format spec of bounded width: ``{index:03d}`` yes, ``{stem.__class__}``,
    ``{stem[0]}`` and ``{index:>100000000}`` no."""
    if not isinstance(template, str):
        raise InputError(f"expected a path template (a string), got {kind_of(template)}", *where)
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as e:
        raise InputError(f"bad template '{shown(template)}' ({e}); known: {_known_fields()}", *where) from None
    for _, field, spec, conversion in parts:
        if field is None:
            continue
        if not (field in TEMPLATE_FIELDS or re.fullmatch(r"stem\d{1,4}", field)):
            plain = re.fullmatch(r"\w*", field) is not None
            why = "unknown field" if plain else "only plain fields: no attribute or index access"
            raise InputError(f"bad template '{shown(template)}' ({why} '{{{shown(field)}}}'); "
                             f"known: {_known_fields()}", *where)
        if conversion is not None:
            raise InputError(f"bad template '{shown(template)}' ('!{conversion}' conversions are not supported)",
                             *where)
        m = _FORMAT_SPEC.fullmatch(spec or "")
        if m is None:
            raise InputError(f"bad template '{shown(template)}' (format spec '{shown(spec)}' is not a simple "
                             "one such as '03d' or '>8')", *where)
        # (int() of thousands of digits would itself fail: the length says enough.)
        if any(n is not None and (len(n) > 3 or int(n) > MAX_TEMPLATE_WIDTH) for n in m.group("width", "precision")):
            raise InputError(f"bad template '{shown(template)}' (format spec '{shown(spec)}': a width or "
                             f"precision over {MAX_TEMPLATE_WIDTH} cannot be part of a file name)", *where)


def fill_template(template, variables, where):
    try:
        return template.format_map(variables)
    except (KeyError, IndexError, ValueError, TypeError) as e:
        raise InputError(f"bad template '{shown(template)}' ({e}); known for this job: "
                         f"{{{'}, {'.join(sorted(variables))}}}", *where) from None
