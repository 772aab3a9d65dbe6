"""Reading the tables of a parsed TOML document while collecting every problem.

:class:`Table` accessors never raise: a bad value is recorded in the shared :class:`Report`
(with the key's line when the text is at hand) and the accessor returns None, so one pass over
the file finds every error. A table that is not a table is recorded once and then reads as
empty without further complaints. :meth:`Table.done` refuses keys nobody asked for, and
suggests the closest known key ("did you mean 'margin'?"); a required key that is missing
because it was misspelled is reported once, at the misspelled key's line.

Why not pydantic or msgspec for this: msgspec stops at the first error; pydantic would collect
them, but nearly every rule here is a per-key unit, dimension and range (pint) or a rule across
keys (an axis's kind by its name, a driver's options by its driver, start positions inside soft
limits, the calibration covering every camera), so each field would be a custom validator, and
its locations and messages would still need mapping to ``file:line: key`` with our wording. This
reader is that mapping, and small.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable
from typing import Any

from daemon import units
from daemon.config_keys import Integer, Number, Quantity
from daemon.config_schema import ConfigError, Problem
from daemon.toml_lines import KeyPath, line_of

MISSING: Any = object()


class Report:
    """The problems found in one file so far."""

    def __init__(self, source: str, lines: dict[KeyPath, int] | None) -> None:
        self.source = source
        self.lines = lines
        self.problems: list[Problem] = []
        self.failures = 0  # problems, plus required keys found missing (reported at done())

    def add(self, path: KeyPath, message: str, counted: bool = False) -> None:
        """Record a problem of ``path`` (``counted``: already counted as a failure)."""
        line = None if self.lines is None else line_of(self.lines, path)
        problem = Problem(self.source, ".".join(path), message, line)
        if problem in self.problems:  # one cause reached by two checks
            return
        self.problems.append(problem)
        if not counted:
            self.failures += 1

    def mark(self) -> int:
        """A position to ask :meth:`since` about."""
        return self.failures

    def since(self, mark: int) -> bool:
        """Whether anything failed after ``mark``."""
        return self.failures > mark

    def raise_if_any(self) -> None:
        """Raise one :class:`ConfigError` with every problem, in the file's order."""
        if self.problems:
            order = sorted(
                range(len(self.problems)),
                key=lambda k: (self.problems[k].line is None, self.problems[k].line or 0, k),
            )
            raise ConfigError.of([self.problems[k] for k in order])


class Table:
    """One TOML table being read (``path`` from the top of the document)."""

    def __init__(self, report: Report, data: object, path: KeyPath = ()) -> None:
        self.report = report
        self.path = path
        self.dead = not isinstance(data, dict)
        self.data: dict[str, Any] = data if isinstance(data, dict) else {}
        self.used: set[str] = set()
        self.missing: set[str] = set()

    # ------------------------------------------------------------------ basics
    def key(self, name: str = "") -> str:
        return ".".join((*self.path, name) if name else self.path)

    def error(self, name: str, message: str, counted: bool = False) -> None:
        """Record a problem of key ``name`` ("": of the table itself; ``"axes.bx.channel"``: of a
        key in a sub-table, so that its own line is found)."""
        if not self.dead:
            self.report.add((*self.path, *name.split(".")) if name else self.path, message, counted)

    def key_error(self, name: str, message: str, counted: bool = False) -> None:
        """Record a problem of the key literally named ``name`` (a quoted key may hold dots)."""
        if not self.dead:
            self.report.add((*self.path, name), message, counted)

    def has(self, name: str) -> bool:
        return name in self.data

    def get(self, name: str, default: Any = MISSING) -> Any:
        """The raw value, or ``default``; a missing required key is recorded (at :meth:`done`,
        which may find it misspelled) and gives None."""
        self.used.add(name)
        if name in self.data:
            return self.data[name]
        if default is MISSING:
            if not self.dead and name not in self.missing:
                self.missing.add(name)
                self.report.failures += 1
            return None
        return default

    def table(self, name: str, required: bool = True) -> Table:
        value = self.get(name, MISSING if required else {})
        path = (*self.path, name)
        if value is not None and not isinstance(value, dict):
            self.error(name, f"expected a table, got {_short(value)}")
            value = None
        return Table(self.report, value, path)

    def tables(self, name: str, required: bool = True) -> dict[str, Table]:
        """The named sub-tables of table ``name`` (``[name.<sub>]``), each name checked."""
        outer = self.table(name, required)
        out = {}
        for sub, value in outer.data.items():
            outer.used.add(sub)
            if not _is_name(sub):
                outer.key_error(sub, "names must be letters, digits, '_' or '-', starting with a letter")
            elif not isinstance(value, dict):
                outer.key_error(sub, f"expected a table [{outer.key(sub)}], got {_short(value)}")
            else:
                out[sub] = Table(self.report, value, (*outer.path, sub))
        return out

    # ------------------------------------------------------------------ typed values
    def quantity(self, name: str, spec: Quantity) -> float | None:
        """A dimensioned value (quoted, with its unit) within ``spec``'s range; left out:
        ``spec.default_si`` (None if there is none), or a problem if ``spec.required``."""
        if name not in self.data and not spec.required:
            self.used.add(name)
            return spec.default_si
        value = self.get(name)
        if value is None:
            return None
        result = self._units(
            name, lambda: units.parse_quantity(value, spec.kind, self.key(name), unit_required=True)
        )
        if result is None:
            return None
        lo, hi = spec.bounds
        if not lo <= result <= hi:
            self.error(name, f"{value!r} is outside the plausible range {spec.range_text()}")
            return None
        return result

    def number(self, name: str, spec: Number) -> float | None:
        """A bare number in ``spec.unit`` (or, if ``spec.kind``, a quoted value with a unit of
        that kind) within ``spec``'s range."""
        value = self.get(name, MISSING if spec.default is None else spec.default)
        return None if value is None else self._number(name, value, spec)

    def gains(self, name: str, n: int, spec: Number) -> tuple[float, ...] | None:
        """A diagonal gain: one value (every element) or a list of ``n``, each as :meth:`number`."""
        value = self.get(name, spec.default)
        items = value if isinstance(value, list) else [value]
        if len(items) not in (1, n):
            self.error(name, f"expected one number or a list of {n}, got {len(items)} values")
            return None
        out = [
            self._number(name, item, spec, index=k if len(items) > 1 else None)
            for k, item in enumerate(items)
        ]
        if any(v is None for v in out):
            return None
        values = tuple(float(v) for v in out if v is not None)
        return values * n if len(values) == 1 else values

    def integer(self, name: str, spec: Integer) -> int | None:
        value = self.get(name, MISSING if spec.default is None else spec.default)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int) or not spec.lo <= value <= spec.hi:
            self.error(name, f"expected an integer from {spec.range_text()}, got {_short(value)}")
            return None
        return value

    def string(self, name: str, default: Any = MISSING, choices: tuple[str, ...] | None = None) -> str | None:
        value = self.get(name, default)
        if value is None:
            return None
        if not isinstance(value, str) or not value:
            self.error(name, f"expected a non-empty string, got {_short(value)}")
            return None
        if choices is not None and value not in choices:
            self.error(name, f"expected one of {', '.join(choices)}, got {value!r}{_suggest(value, choices)}")
            return None
        return value

    def boolean(self, name: str, default: Any = MISSING) -> bool | None:
        value = self.get(name, default)
        if value is None:
            return None
        if not isinstance(value, bool):
            self.error(name, f"expected true or false, got {_short(value)}")
            return None
        return value

    # ------------------------------------------------------------------ the end of a table
    def done(self) -> None:
        """Record every key nobody asked for, with a suggestion, and every required key left
        out (once: a misspelled required key is reported at the misspelling)."""
        if self.dead:
            return
        missing = set(self.missing)
        known = sorted(self.used)
        for name in sorted(set(self.data) - self.used):
            guess = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
            if guess and guess[0] in missing:
                missing.discard(guess[0])
                self.key_error(
                    name, f"unknown key; did you mean {guess[0]!r}? ({guess[0]!r} is required)", counted=True
                )
            elif guess:
                self.key_error(name, f"unknown key; did you mean {guess[0]!r}?")
            else:
                where = f"[{self.key()}]" if self.path else "the top level"
                self.key_error(name, f"unknown key ({where} takes {', '.join(known) or 'nothing'})")
        for name in sorted(missing):
            self.error(name, "missing (required)", counted=True)

    # ------------------------------------------------------------------ helpers
    def _units(self, name: str, parse: Callable[[], float]) -> float | None:
        try:
            return parse()
        except units.UnitError as err:
            self.error(name, str(err).removeprefix(f"{self.key(name)}: "))
            return None

    def _number(self, name: str, value: object, spec: Number, index: int | None = None) -> float | None:
        what = "" if index is None else f"element {index}: "
        if isinstance(value, str) and spec.kind is not None:
            kind = spec.kind
            try:
                result = units.parse_quantity(value, kind, "", unit_required=True)
            except units.UnitError as err:
                self.error(name, what + str(err).removeprefix(": "))
                return None
        elif isinstance(value, bool) or not isinstance(value, int | float):
            hint = f" (or a quoted value such as '0.3 {spec.kind.example}')" if spec.kind else ""
            self.error(name, f"{what}expected a bare number in {spec.unit}{hint}, got {_short(value)}")
            return None
        else:
            result = float(value)
        if not (math.isfinite(result) and spec.lo <= result <= spec.hi):
            self.error(name, f"{what}{value!r} is outside the plausible range {spec.range_text()}")
            return None
        return result


def _suggest(value: str, choices: tuple[str, ...]) -> str:
    guess = difflib.get_close_matches(value, choices, n=1, cutoff=0.6)
    return f"; did you mean {guess[0]!r}?" if guess else ""


def is_name(text: object) -> bool:
    """Letters, digits, '_' or '-', starting with a letter (a zenoh key chunk), 1-64 chars."""
    return (
        isinstance(text, str)
        and 0 < len(text) <= 64
        and text[0].isascii()
        and text[0].isalpha()
        and all(ch.isascii() and (ch.isalnum() or ch in "_-") for ch in text)
    )


_is_name = is_name


def short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


_short = short
