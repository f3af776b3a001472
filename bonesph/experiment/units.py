"""Quantities with units in case files.

A case-file key names its unit (``diameter_mm``, ``youngs_modulus_mpa``); its value is
either a plain number in that unit or a string with a number and any unit of the same
dimension, converted on load (``diameter_mm = "0.5 cm"`` is 5 mm). A unit of the wrong
dimension (``diameter_mm = "5 MPa"``) or one bonesph does not know is an error naming
the key, the unit and what to give instead.

bonesph's unit system (docs/conventions.md): mm, N, MPa, s, tonne.
"""

from __future__ import annotations

import math
import re

__all__ = ["DIMENSIONS", "SUFFIX_DIMENSION", "convert", "parse_quantity"]

#: dimension -> {unit spelling: factor to the bonesph unit}
DIMENSIONS: dict[str, dict[str, float]] = {
    "length": {"mm": 1.0, "um": 1e-3, "µm": 1e-3, "micron": 1e-3, "cm": 10.0, "m": 1000.0},
    "stress": {"mpa": 1.0, "n/mm2": 1.0, "n/mm^2": 1.0, "pa": 1e-6, "kpa": 1e-3, "gpa": 1e3},
    "density": {"t/mm3": 1.0, "t/mm^3": 1.0, "g/cm3": 1e-9, "g/cm^3": 1e-9, "kg/m3": 1e-12, "kg/m^3": 1e-12,
                "g/mm3": 1e-6, "g/mm^3": 1e-6},
    "speed": {"mm/s": 1.0, "mm/min": 1.0 / 60.0, "m/s": 1000.0, "um/s": 1e-3},
    "angle": {"deg": 1.0, "degree": 1.0, "degrees": 1.0, "rad": 180.0 / math.pi},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0},
    "force": {"n": 1.0, "kn": 1e3, "mn": 1e-3},
    "stiffness": {"n/mm": 1.0, "kn/mm": 1e3, "n/m": 1e-3},
}

#: key suffix -> dimension (the key's own unit is factor 1 of that dimension)
SUFFIX_DIMENSION = {
    "_mm": "length", "_mpa": "stress", "_t_per_mm3": "density", "_mm_s": "speed", "_deg": "angle",
    "_s": "time", "_n": "force", "_n_per_mm": "stiffness",
}

_NUMBER_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\s\d].*?)?\s*$")


def dimension_of(key: str) -> str | None:
    """The dimension a key's suffix names (longest matching suffix), or None."""
    best = None
    for suffix, dim in SUFFIX_DIMENSION.items():
        if key.endswith(suffix) and (best is None or len(suffix) > len(best[0])):
            best = (suffix, dim)
    return None if best is None else best[1]


def parse_quantity(text: str, dimension: str, where: str) -> float:
    """A number with a unit, in bonesph units.

    Args:
        text: e.g. '5 mm', '0.3 GPa', '0.5 mm/min'.
        dimension: the expected dimension (a key of :data:`DIMENSIONS`).
        where: the case-file key, for the message.

    Raises:
        ValueError: unparsable, an unknown unit, or a unit of another dimension (the
            message names the key and the units accepted).
    """
    m = _NUMBER_UNIT.match(text)
    units = DIMENSIONS[dimension]
    accepted = ", ".join(sorted({u for u in units if u.isascii()}))
    if m is None:
        raise ValueError(f"{where} = {text!r} is not a number with a unit; give e.g. {_example(dimension)}")
    value = float(m.group(1))
    unit = (m.group(2) or "").strip().lower().replace(" ", "")
    if not unit:
        return value
    if unit in units:
        return value * units[unit]
    for other, table in DIMENSIONS.items():
        if unit in table and other != dimension:
            raise ValueError(f"{where} = {text!r}: {m.group(2)} is a unit of {other}, not of {dimension}; "
                             f"give one of {accepted}")
    raise ValueError(f"{where} = {text!r}: unknown unit {m.group(2)!r}; give one of {accepted}")


def convert(value, key: str, where: str):
    """A case-file value for ``key`` in bonesph units (numbers and lists pass through;
    strings with units are converted when the key names a dimension)."""
    dim = dimension_of(key)
    if dim is None:
        return value
    if isinstance(value, str):
        return parse_quantity(value, dim, where)
    if isinstance(value, list):
        return [parse_quantity(v, dim, f"{where}[{k}]") if isinstance(v, str) else v for k, v in enumerate(value)]
    return value


def _example(dimension: str) -> str:
    return {"length": "'5 mm'", "stress": "'300 MPa'", "density": "'1.9 g/cm3'", "speed": "'0.5 mm/min'",
            "angle": "'55 deg'", "time": "'1 s'", "force": "'5 N'", "stiffness": "'100 N/mm'"}[dimension]
