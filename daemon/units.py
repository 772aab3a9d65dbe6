"""The one place where quantities with explicit units are parsed (config files and CLI).

Inside the code and on the wire everything is SI: metres, radians, seconds. A value is a string
``"<number> <unit>"`` such as ``"985 um"``, ``"0.5 mm"``, ``"1.5 deg"``, ``"20 ms"``,
``"2 mm/s"``, ``"0.3 1/s"``; the unit may be any product or quotient of the units below, and its
dimension must be the expected one (``"1 mm"`` is not a speed). With ``unit_required=False`` (the
CLI's habit so far) a bare number, or a string holding only a number, is taken as SI.

Units and dimensions are pint's (its parser and dimensional algebra), on a small registry of our
own: the accepted units are exactly these, with the prefixes n, u/µ, m, c, k, and an angle is a
dimension of its own (pint's default registry makes the radian dimensionless, which would let a
pure number or a percentage pass as an angle). pint is imported on the first parse.

- length: m (metre); time: s, min, h; angle: rad, deg (or °), arcmin, arcsec; frequency: Hz.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Kind:
    """What a quantity measures: its ``name`` (in messages), its SI unit (the result's unit,
    which also fixes the dimension) and an ``example`` unit shown in messages."""

    name: str
    si_unit: str
    example: str
    units: str  # the usual units, listed in messages

    def __str__(self) -> str:
        return self.name


LENGTH = Kind("length", "m", "um", "m, mm, um, nm")
ANGLE = Kind("angle", "rad", "deg", "deg, rad, mrad")
TIME = Kind("time", "s", "ms", "s, ms, us, min")
FREQUENCY = Kind("frequency", "Hz", "Hz", "Hz, kHz")
SPEED = Kind("speed", "m/s", "mm/s", "mm/s, um/s")
ANGULAR_SPEED = Kind("angular speed", "rad/s", "deg/s", "deg/s, rad/s")
RATE = Kind("rate", "1/s", "/s", "1/s")  # a gain per second (same dimension as a frequency)

_DEFINITIONS = f"""
meter = [length] = m = metre
second = [time] = s = sec
radian = [angle] = rad
minute = 60 * second = min
hour = 60 * minute = h
degree = {math.pi / 180!r} * radian = deg
arcminute = degree / 60 = arcmin
arcsecond = arcminute / 60 = arcsec
hertz = 1 / second = Hz
nano- = 1e-9 = n-
micro- = 1e-6 = u- = µ- = μ-
milli- = 1e-3 = m-
centi- = 1e-2 = c-
kilo- = 1e3 = k-
"""

_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$", re.DOTALL)
# What a unit expression may hold before pint sees it: names, exponents, * / ^ ( ).
_UNIT_TEXT = re.compile(r"^[A-Za-zµμ_0-9\s*/^().+-]{1,40}$")


class UnitError(ValueError):
    """A value that is not a number with a known unit of the expected kind."""


@functools.cache
def _registry() -> Any:
    import pint

    registry = pint.UnitRegistry(None, cache_folder=None)
    for line in _DEFINITIONS.strip().splitlines():
        registry.define(line)
    return registry


@functools.cache
def _dimension(unit_text: str) -> Any:
    return _registry().parse_units(unit_text).dimensionality


def _describe(dimension: Any) -> str:
    """'a length', 'a speed', ... for messages; pint's notation for anything else."""
    for kind in (LENGTH, ANGLE, TIME, FREQUENCY, SPEED, ANGULAR_SPEED):
        if dimension == _dimension(kind.si_unit):
            article = "an" if kind.name[0] in "aeiou" else "a"
            return f"{article} {kind.name}"
    if not dimension:
        return "a pure number"
    return f"of dimension {dimension}"


def _example(kind: Kind, number: str = "12.5") -> str:
    return f"'{number} {kind.example}'"


def parse_quantity(value: object, kind: Kind, where: str = "value", *, unit_required: bool = False) -> float:
    """Parse ``value`` as a quantity of ``kind`` and return it in SI units.

    Args:
        value: a string ``"<number> <unit>"``, or (``unit_required=False``) an int/float or a
            string holding only a number, both taken as SI.
        kind: one of ``LENGTH``, ``ANGLE``, ``TIME``, ``FREQUENCY``, ``SPEED``,
            ``ANGULAR_SPEED``, ``RATE``.
        where: the name of the field, used in error messages.
        unit_required: refuse a value without a unit (the config files do).

    Raises:
        UnitError: naming ``where``, the text given and the unit expected.
    """
    if isinstance(value, bool):
        raise UnitError(f"{where}: expected a {kind}, got a boolean {value!r}")
    if isinstance(value, int | float):
        if unit_required:
            meant = _si_in_example_unit(float(value), kind)
            raise UnitError(
                f"{where}: {value!r} has no unit; write the {kind} with its unit in quotes, "
                f"e.g. '{meant}' if {_plain(value)} was in {kind.si_unit} ({kind.units})"
            )
        return _finite(float(value), value, where)
    if not isinstance(value, str):
        raise UnitError(f"{where}: expected a {kind} such as {_example(kind)}, got {value!r}")
    match = _NUMBER.match(value)
    if not match:
        raise UnitError(f"{where}: expected a {kind} such as {_example(kind)}, got {value!r}")
    number, unit_text = float(match.group(1)), match.group(2)
    if not unit_text:
        if unit_required:
            raise UnitError(
                f"{where}: {value!r} has no unit; a {kind} needs one, e.g. "
                f"{_example(kind, match.group(1))} ({kind.units})"
            )
        return _finite(number, value, where)
    unit_text = unit_text.replace("°", " deg ").strip()
    if unit_text.startswith("/"):  # "0.3 /s"
        unit_text = "1" + unit_text
    if not _UNIT_TEXT.match(unit_text):
        raise UnitError(f"{where}: cannot read the unit of {value!r}; a {kind} takes e.g. {kind.units}")
    registry = _registry()
    try:
        unit = registry.parse_units(unit_text)
    except Exception as err:  # pint's expression parser raises whatever its internals hit on
        # malformed text (AssertionError, TokenError, ...): the text was ours to refuse.
        names = getattr(err, "unit_names", None)
        if names:
            unknown = names if isinstance(names, str) else ", ".join(names)
            raise UnitError(
                f"{where}: unknown {kind} unit {unknown!r} in {value!r}; use one of {kind.units}"
            ) from None
        raise UnitError(
            f"{where}: cannot read the unit of {value!r}; a {kind} takes e.g. {kind.units}"
        ) from None
    if unit.dimensionality != _dimension(kind.si_unit):
        raise UnitError(
            f"{where}: {value!r} is {_describe(unit.dimensionality)}, expected a {kind} such as "
            f"{_example(kind, match.group(1))}"
        )
    result = float(registry.Quantity(number, unit).to(kind.si_unit).magnitude)
    return _finite(result, value, where)


def parse_vector(
    value: object, kind: Kind, length: int, where: str = "value", *, unit_required: bool = False
) -> tuple[float, ...]:
    """Parse a list of quantities (each as in :func:`parse_quantity`), or a string
    ``"[x, y, z] um"`` / ``"x y z um"`` whose unit applies to every element."""
    if isinstance(value, str):
        text = value.strip()
        unit = ""
        m = re.match(r"^\[?([^\]]*?)\]?\s*([A-Za-zµμ°][A-Za-zµμ°/0-9]*)?$", text)
        if m:
            text, unit = m.group(1), m.group(2) or ""
        parts = [p for p in re.split(r"[,\s]+", text) if p]
        for i, part in enumerate(parts):
            if not _NUMBER.match(part) or _NUMBER.match(part).group(2):
                raise UnitError(f"{where}: element {i + 1} of {value!r}, {part!r}, is not a number")
        if unit and len(parts) != length and not _is_unit(unit):
            raise UnitError(
                f"{where}: {unit!r} in {value!r} is neither a number nor a {kind} unit ({kind.units})"
            )
        items: list[object] = [f"{p} {unit}".strip() for p in parts]
    elif isinstance(value, list | tuple):
        items = list(value)
    else:
        raise UnitError(f"{where}: expected a list of {length} {kind}s, got {value!r}")
    if len(items) != length:
        raise UnitError(f"{where}: expected {length} elements, got {len(items)} in {value!r}")
    return tuple(
        parse_quantity(v, kind, f"{where}[{i}]", unit_required=unit_required) for i, v in enumerate(items)
    )


def _is_unit(text: str) -> bool:
    try:
        _registry().parse_units(text)
    except Exception:  # pint raises assorted types on text it cannot read
        return False
    return True


def format_quantity(si_value: float, kind: Kind, unit: str | None = None) -> str:
    """``si_value`` in ``unit`` (default: the kind's example unit), 4 significant figures."""
    unit = unit or kind.example
    value = _registry().Quantity(si_value, kind.si_unit).to(unit).magnitude
    return f"{value:.4g} {unit}"


def _si_in_example_unit(value: float, kind: Kind) -> str:
    """An old config's bare number was SI: what it meant, in the kind's usual unit."""
    if math.isfinite(value):
        converted = float(_registry().Quantity(value, kind.si_unit).to(kind.example).magnitude)
        if math.isfinite(converted):
            return f"{converted:.4g} {kind.example}"
    return f"{value:g} {kind.example}"


def _plain(value: float) -> str:
    return f"{value:g}"


def _finite(result: float, value: object, where: str) -> float:
    if not math.isfinite(result):
        raise UnitError(f"{where}: {value!r} is not finite")
    return result
