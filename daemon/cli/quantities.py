"""argparse types for quantity flags: ``--timeout "500 ms"``, ``--rate "5 Hz"``.

Parsing is :mod:`daemon.units`' (the one place quantities are read); this only adapts it to
argparse, so a bad value is argparse's usual one-line usage error naming the flag.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from daemon.units import Kind, UnitError, parse_quantity


def quantity(
    kind: Kind, *, bare_unit: str | None = None, positive: bool = False, minimum: float | None = None
) -> Callable[[str], float]:
    """An argparse ``type=`` giving the value in SI units.

    Args:
        kind: what the flag measures (``daemon.units.TIME``, ``FREQUENCY``, ...).
        bare_unit: the unit of a number given without one (default: the SI unit), for flags
            documented in another unit before they took units.
        positive: refuse zero and negative values.
        minimum: refuse values below this (SI).
    """

    def parse(text: str) -> float:
        given = f"{text} {bare_unit}" if bare_unit and _is_number(text) else text
        try:
            value = parse_quantity(given, kind, "value")
        except UnitError as err:
            raise argparse.ArgumentTypeError(str(err).removeprefix("value: ")) from None
        if positive and not value > 0:
            raise argparse.ArgumentTypeError(f"expected a {kind} > 0, got {text!r}")
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"expected a {kind} >= {minimum:g} (SI), got {text!r}")
        return value

    parse.__name__ = kind.name  # argparse names the type in its messages
    return parse


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
