"""The one place where quantities with explicit units are parsed (config files and CLI).

Inside the code and on the wire everything is SI: metres, radians, seconds. A config or CLI value
may be a bare number (taken as SI) or a string such as ``"985 um"``, ``"0.5 mm"``, ``"1.5 deg"``,
``"20 ms"``.
"""

from __future__ import annotations

import math
import re

LENGTH = "length"
ANGLE = "angle"
TIME = "time"
FREQUENCY = "frequency"

_FACTORS: dict[str, dict[str, float]] = {
    LENGTH: {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "μm": 1e-6, "nm": 1e-9, "cm": 1e-2},
    ANGLE: {"rad": 1.0, "mrad": 1e-3, "urad": 1e-6, "deg": math.pi / 180.0, "°": math.pi / 180.0},
    TIME: {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "min": 60.0},
    FREQUENCY: {"Hz": 1.0, "kHz": 1e3},
}

_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\s\d.+-][^\s]*)?\s*$")


class UnitError(ValueError):
    """A value that is not a number with a known unit of the expected kind."""


def parse_quantity(value: object, kind: str, where: str = "value") -> float:
    """Parse ``value`` as a quantity of ``kind`` and return it in SI units.

    Args:
        value: an int/float (already SI) or a string ``"<number> <unit>"``.
        kind: one of ``LENGTH``, ``ANGLE``, ``TIME``, ``FREQUENCY``.
        where: the name of the field, used in error messages.

    Raises:
        UnitError: naming ``where``, the text given and the units accepted.
    """
    units = _FACTORS[kind]
    if isinstance(value, bool):
        raise UnitError(f"{where}: expected a {kind}, got a boolean {value!r}")
    if isinstance(value, int | float):
        number, factor = float(value), 1.0
    elif isinstance(value, str):
        match = _QUANTITY.match(value)
        if not match:
            raise UnitError(
                f"{where}: expected a {kind} such as '12.5 {next(iter(units))}', got {value!r}"
            )
        number = float(match.group(1))
        unit = match.group(2) or ""
        if unit == "":
            factor = 1.0
        elif unit in units:
            factor = units[unit]
        else:
            accepted = ", ".join(units)
            raise UnitError(f"{where}: unknown {kind} unit {unit!r} in {value!r}; use one of {accepted}")
    else:
        raise UnitError(f"{where}: expected a {kind} (number or string with unit), got {value!r}")
    result = number * factor
    if not math.isfinite(result):
        raise UnitError(f"{where}: {value!r} is not finite")
    return result


def parse_vector(value: object, kind: str, length: int, where: str = "value") -> tuple[float, ...]:
    """Parse a list of quantities (each as in :func:`parse_quantity`), or a string
    ``"[x, y, z] um"`` / ``"x y z um"`` whose unit applies to every element."""
    if isinstance(value, str):
        text = value.strip()
        unit = ""
        m = re.match(r"^\[?([^\]]*?)\]?\s*([A-Za-zµμ°]+)?$", text)
        if m:
            text, unit = m.group(1), m.group(2) or ""
        parts = [p for p in re.split(r"[,\s]+", text) if p]
        items: list[object] = [f"{p} {unit}".strip() for p in parts]
    elif isinstance(value, list | tuple):
        items = list(value)
    else:
        raise UnitError(f"{where}: expected a list of {length} {kind}s, got {value!r}")
    if len(items) != length:
        raise UnitError(f"{where}: expected {length} elements, got {len(items)} in {value!r}")
    return tuple(parse_quantity(v, kind, f"{where}[{i}]") for i, v in enumerate(items))
