"""Sequence requests (docs/library.md, "Sequences"): ``"walk:3s, turn-left:90deg,
walk/happy:10m, run"`` -> [:class:`SequenceEntry`].

An entry is ``TAG[/STYLE][:AMOUNT]``: the amount is a duration (``3s``, ``2.5``,
``500ms``), an angle for a turn tag (``90deg``, ``90°``) or a distance (``10m``,
``250cm``), which needs the clips' units (the file's, else the library's guess from
the body height; the plan says which).
"""

import re
from dataclasses import dataclass

from mocapfit.errors import MocapfitError

MAX_SEGMENTS = 64  # entries in a sequence
MAX_SEGMENT_SECONDS = 3600  # a segment's longest duration
MAX_SEGMENT_DEGREES = 3600  # a turn's largest angle (ten turns)
MAX_SEGMENT_METRES = 10000  # a segment's longest distance
TURN_TAGS = ("turn", "turn-left", "turn-right")

_AMOUNT = re.compile(r"^\s*(?P<v>\d+(?:\.\d*)?|\.\d+)\s*(?P<u>[a-zA-Z°]*)\s*$")
_UNITS = {"": ("s", 1.0), "s": ("s", 1.0), "sec": ("s", 1.0), "secs": ("s", 1.0), "second": ("s", 1.0),
          "seconds": ("s", 1.0), "ms": ("s", 0.001), "deg": ("deg", 1.0), "degs": ("deg", 1.0),
          "degree": ("deg", 1.0), "degrees": ("deg", 1.0), "°": ("deg", 1.0), "m": ("m", 1.0),
          "metre": ("m", 1.0), "metres": ("m", 1.0), "meter": ("m", 1.0), "meters": ("m", 1.0),
          "cm": ("m", 0.01)}
_LIMITS = {"s": (MAX_SEGMENT_SECONDS, "s"), "deg": (MAX_SEGMENT_DEGREES, "°"), "m": (MAX_SEGMENT_METRES, " m")}


@dataclass
class SequenceEntry:
    """One entry of a sequence: frames answering ``tag`` (and ``style`` if given) for
    ``amount`` ``unit``s ("s", "deg" or "m"; None: the clip's natural length)."""

    tag: str
    seconds: float = None  # the amount when unit is "s" (None otherwise)
    amount: float = None
    unit: str = None
    style: str = None

    def __post_init__(self):
        if self.seconds is not None and self.amount is None:
            self.amount, self.unit = float(self.seconds), "s"

    def text(self):
        """The entry as written back ("walk/happy:3s")."""
        amount = "" if self.amount is None else f":{self.amount:g}{'s' if self.unit == 's' else self.unit}"
        return f"{self.tag}{'/' + self.style if self.style else ''}{amount}"


def parse_sequence(text):
    """``"walk:3s, run:2s, turn-left:90deg, walk/happy:10m"`` -> [SequenceEntry]; a bad entry
    is one MocapfitError naming it."""
    from .tags import canonical_tag

    out = []
    parts = [p.strip() for p in str(text).split(",")]
    if not any(parts):
        raise MocapfitError("--sequence: empty (give e.g. 'walk:3s, turn-left:90deg, walk')")
    if len(parts) > MAX_SEGMENTS:
        raise MocapfitError(f"--sequence: {len(parts)} entries, at most {MAX_SEGMENTS}")
    for i, p in enumerate(parts):
        where = f"--sequence: entry {i + 1} {p!r}"  # repr: a newline in it stays on the line
        if not p:
            raise MocapfitError(f"--sequence: entry {i + 1} is empty")
        name, _, amount = p.partition(":")
        tag, _, style = name.strip().partition("/")
        slash = "/" in name
        tag, style = tag.strip(), style.strip() or None
        if not tag or not re.fullmatch(r"[\w][\w\- ]*", tag) or (slash and not re.fullmatch(r"\w+", style or "")):
            raise MocapfitError(f"{where}: expected TAG[/STYLE][:AMOUNT] (e.g. walk:3s, walk/happy:10m, "
                                "turn-left:90deg)")
        seg = SequenceEntry(tag, style=style)
        if amount.strip():
            m = _AMOUNT.match(amount)
            unit = _UNITS.get(m["u"].lower()) if m else None
            if unit is None:
                raise MocapfitError(f"{where}: {amount.strip()!r} is not an amount such as 3s, 500ms, 90deg or 10m")
            value = float(m["v"]) * unit[1]
            limit, sym = _LIMITS[unit[0]]
            if not 0 < value <= limit:
                raise MocapfitError(f"{where}: an amount from 0 to {limit}{sym}")
            if unit[0] == "deg" and canonical_tag(tag) not in TURN_TAGS:
                raise MocapfitError(f"{where}: an angle is for turn, turn-left or turn-right")
            seg.amount, seg.unit = value, unit[0]
            seg.seconds = value if unit[0] == "s" else None
        out.append(seg)
    return out
