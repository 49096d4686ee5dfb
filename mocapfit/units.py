"""Length units, one table: metres per file unit by the names users and files give.

BVH carries no unit; USD's ``metersPerUnit`` does. The names here serve ``--units``,
the fit report's ``units`` field and the guess from a body's height.
"""

# Metres per unit, by every accepted name (the first of each group is the short name).
UNITS = {
    "m": 1.0, "meters": 1.0, "metres": 1.0,
    "cm": 0.01, "centimeters": 0.01, "centimetres": 0.01,
    "mm": 0.001, "millimeters": 0.001, "millimetres": 0.001,
    "in": 0.0254, "inches": 0.0254, "ft": 0.3048, "feet": 0.3048,
    # CMU's ASF length unit: 1/0.45 inch (the ASF "length 0.45" header).
    "cmu": 0.0254 / 0.45,
}

# The short names a report states (the CMU unit is reported as a number of metres).
_SHORT = ("m", "cm", "mm", "in", "ft")

# Candidate file units when a file states none, most common first (see
# analysis.guess_meters_per_unit).
GUESSES = ("cm", "m", "in", "cmu", "mm")


def unit_name(meters_per_unit):
    """The short name of a unit (``"cm"``), else ``"<x> m"``; None for None."""
    if meters_per_unit is None:
        return None
    for name in _SHORT:
        v = UNITS[name]
        if abs(meters_per_unit - v) <= 1e-12 * v:
            return name
    return f"{meters_per_unit:g} m"
