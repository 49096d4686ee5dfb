"""One reader for every text document a user hands mocapfit (constraints files, joint
map files, batch plans) and the checks option strings share.

Such a document comes from anywhere (an editor on another system, a generator, a
hostile fuzzer), so reading it is strict and bounded, and every fault is one
``InputError`` line naming the file and the field: strict UTF-8 (a leading byte order
mark is dropped), at most ``MAX_TEXT_BYTES``, nested at most ``MAX_DEPTH`` deep,
integers of at most ``MAX_INT_DIGITS`` digits, finite numbers only (``NaN``,
``Infinity`` and ``1e400`` refused), no key given twice in one object, and (with
:func:`check_keys`) no unknown key, the closest known one suggested.
"""

import codecs
import difflib
import json
import math

from .errors import InputError, MissingFileError

MAX_TEXT_BYTES = 64 * 2**20  # far above any real constraints file, map or plan
MAX_DEPTH = 64  # a plan nests 5 deep, a constraints file 4
MAX_INT_DIGITS = 18  # every integer a document means (a frame, a count) fits in 64 bits
MAX_OPTION_CHARS = 65536  # an option's text (a --sequence, a --skeleton path)


def read_bytes(path, what="file", limit=MAX_TEXT_BYTES):
    """The bytes of the file ``path`` (at most ``limit``: a link to /dev/zero is refused,
    not read for ever); a missing file is a :class:`MissingFileError` (also a
    FileNotFoundError), any other refusal an InputError naming ``path``."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)
    except FileNotFoundError:
        raise MissingFileError(f"cannot read {what}: no such file", path) from None
    except IsADirectoryError:
        raise InputError(f"cannot read {what}: is a folder", path) from None
    except OSError as e:
        raise InputError(f"cannot read {what}: {e.strerror or e}", path) from None
    if len(data) > limit:
        raise InputError(f"larger than {limit // 2**20} MiB: not a {what} mocapfit reads", path)
    return data


def decode(data, source, what="file"):
    """The text of ``data`` (bytes): UTF-8, a leading byte order mark dropped, no NUL;
    else one InputError line naming ``source`` and the line."""
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    utf16 = data.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)) or b"\x00" in data[:64]
    hint = f" (it looks like UTF-16: save the {what} as UTF-8)" if utf16 else ""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text: byte 0x{data[e.start]:02x} at offset {e.start}{hint}", source,
                         data[:e.start].count(b"\n") + 1) from None
    if "\x00" in text:
        raise InputError(f"contains NUL bytes{hint}", source, text[:text.index("\x00")].count("\n") + 1)
    return text


class _Refused:
    """A value the JSON parser met that a document may not hold (found by :func:`check_tree`
    with its field, which the parser's hooks do not know)."""

    def __init__(self, why):
        self.why = why


class _Twice(dict):
    """An object with a key given twice (JSON would silently keep the last)."""

    key = None


def _pairs(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            twice = _Twice(out)
            twice.key = k
            return twice
        out[k] = v
    return out


def _int(text):
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        return _Refused(f"an integer of {digits} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _float(text):
    value = float(text)
    return value if math.isfinite(value) else _Refused(f"{shown(text, 40)} is too large to be a finite number")


def _constant(name):
    return _Refused(f"{name} is not a JSON value")


def parse_json(text, source, what="file"):
    """The value of the JSON ``text`` (see the module's checks); InputError naming
    ``source`` and the line (a syntax error) or the field (a refused value)."""
    try:
        value = json.loads(text, object_pairs_hook=_pairs, parse_int=_int, parse_float=_float,
                           parse_constant=_constant)
    except json.JSONDecodeError as e:
        raise InputError(f"invalid JSON: {e.msg}", source, e.lineno) from None
    except RecursionError:
        raise InputError(f"nested too deeply to be a {what}", source) from None
    check_tree(value, source, what)
    return value


def _field(at, key):
    key = shown(str(key), 60)
    return f"{at}.{key}" if at else key


def check_tree(value, source, what="file"):
    """InputError naming ``source`` and the field unless ``value`` (parsed JSON or TOML)
    nests at most MAX_DEPTH deep and holds only finite numbers, integers of at most
    MAX_INT_DIGITS digits and objects without a repeated key."""
    stack = [(value, None, 0)]
    limit = 10 ** MAX_INT_DIGITS
    while stack:
        v, at, depth = stack.pop()
        if isinstance(v, dict):
            if isinstance(v, _Twice):
                raise InputError(f"key '{shown(str(v.key))}' is given twice in one object", source, field=at)
            items = v.items()
        elif isinstance(v, list):
            items = enumerate(v)
        elif type(v) is float:
            if not math.isfinite(v):
                raise InputError(f"{v} is not a finite number", source, field=at)
            continue
        elif type(v) is int:
            if not -limit < v < limit:
                raise InputError(f"an integer of {len(str(abs(v)))} digits (at most {MAX_INT_DIGITS})", source,
                                 field=at)
            continue
        elif isinstance(v, _Refused):
            raise InputError(v.why, source, field=at)
        else:
            continue
        if depth >= MAX_DEPTH:
            raise InputError(f"nested too deeply to be a {what} (more than {MAX_DEPTH} levels)", source, field=at)
        for k, x in items:
            if isinstance(x, (dict, list, float, int, _Refused)):
                stack.append((x, f"{at or ''}[{k}]" if isinstance(k, int) else _field(at, k), depth + 1))


def load_json(path, what="file"):
    """The checked JSON value of the file ``path`` (``what`` names its kind in errors)."""
    return parse_json(decode(read_bytes(path, what), path, what), path, what)


def suggestion(word, known):
    """" (did you mean 'limits'?)" for the known word closest to ``word``, or ""."""
    close = difflib.get_close_matches(str(word), [str(k) for k in known], n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def check_keys(obj, known, source, at=None, what="key"):
    """InputError naming the first key of the dict ``obj`` not in ``known``, with the
    closest known key suggested and the known ones listed."""
    for k in obj:
        if k not in known:
            raise InputError(f"unknown {what} '{shown(str(k), 60)}'{suggestion(k, known)}; known: "
                             f"{', '.join(sorted(known))}", source, field=_field(at, k))


def check_option_text(text, option):
    """InputError unless an option's text is at most MAX_OPTION_CHARS characters without
    NUL or other control characters (tabs and newlines aside)."""
    if len(text) > MAX_OPTION_CHARS:
        raise InputError(f"{len(text)} characters; at most {MAX_OPTION_CHARS}", field=option)
    bad = next((c for c in text if ord(c) < 32 and c not in "\t\n\r"), None)
    if bad is not None:
        raise InputError(f"contains the control character U+{ord(bad):04X}", field=option)
    return text


def shown(text, limit=120):
    """``text`` for an error line: a hostile document's megabyte string is cut short."""
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"
