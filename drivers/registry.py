"""Driver registry: one name per stage controller, looked up by configuration and the CLI.

Adding a driver is one line in ``_DRIVERS``: ``"name": "module:Class"``. The class must be a
``drivers.stage.StageController`` whose constructor is ``Class(port, axes, **options)``;
modules are imported lazily so a missing optional dependency only affects its own driver.

A driver's options are its constructor's keyword parameters (and those of the base classes it
passes ``**options`` on to), with their type hints: :func:`driver_options` reads them with
``inspect``, so the options a config may set are by construction the ones the constructor takes.
A constructor does no I/O (it builds; ``configure()`` opens), so building a controller is also a
way to run its own checks of channels and option values without a device.
"""

from __future__ import annotations

import importlib
import inspect
import math
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from drivers.stage import AxisConfig, StageController

_DRIVERS: dict[str, str] = {
    "suruga-ds102": "drivers.suruga_ds102:SurugaDs102",
    "sigma-shot": "drivers.sigma_shot:SigmaShot",
    "micos-corvus": "drivers.micos_corvus:MicosCorvus",
    "cia402": "drivers.cia402:Cia402",
}


def driver_names() -> tuple[str, ...]:
    """Every registered driver name, sorted."""
    return tuple(sorted(_DRIVERS))


def stage_controller_class(driver_name: str) -> type[StageController]:
    """The class registered under ``driver_name`` (``KeyError`` naming the known ones)."""
    try:
        target = _DRIVERS[driver_name]
    except KeyError:
        raise KeyError(f"unknown stage driver {driver_name!r}; known: {', '.join(driver_names())}") from None
    module_name, _, class_name = target.partition(":")
    cls = getattr(importlib.import_module(module_name), class_name)
    if not (isinstance(cls, type) and issubclass(cls, StageController)):
        raise TypeError(f"{target} registered as {driver_name!r} is not a StageController")
    return cls


def create_stage_controller(
    driver_name: str,
    port: str,
    axes: Mapping[str, AxisConfig] | Iterable[AxisConfig],
    **options: Any,
) -> StageController:
    """Build (not configure) the controller ``driver_name`` on ``port`` with ``axes``.

    ``options`` go to the driver's constructor (e.g. ``baudrate=``, ``timeout=``)."""
    return stage_controller_class(driver_name)(port, axes, **options)


@dataclass(frozen=True)
class DriverOption:
    """A keyword option of a driver's constructor: ``name``, type ``hint`` (resolved;
    ``typing.Any`` when unannotated) and ``default`` (``inspect.Parameter.empty``: required)."""

    name: str
    hint: Any
    default: Any

    def describe(self) -> str:
        """The accepted type in words, e.g. ``"int"``, ``"a table of str -> int"``."""
        return _describe(self.hint)

    def summary(self) -> str:
        """``"name (type, default value)"``."""
        default = "required" if self.default is inspect.Parameter.empty else f"default {self.default!r}"
        return f"{self.name} ({self.describe()}, {default})"

    def problem(self, value: object) -> str | None:
        """Why ``value`` (as read from TOML, which has no None) does not fit the hint, or None."""
        return None if _fits(value, self.hint) else f"expected {self.describe()}, got {value!r}"


def driver_options(driver_name: str) -> dict[str, DriverOption]:
    """The options of driver ``driver_name``: the keyword parameters of its ``__init__``, and of
    each base class's while the one before passes ``**options`` on (``KeyError`` for an
    unknown driver)."""
    out: dict[str, DriverOption] = {}
    for klass in stage_controller_class(driver_name).__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        try:
            hints = typing.get_type_hints(init)
        except Exception:  # an annotation that does not resolve: accept any value for it
            hints = {}
        forwards = False
        for param in inspect.signature(init).parameters.values():
            if param.kind is inspect.Parameter.VAR_KEYWORD:
                forwards = True
            elif param.kind is inspect.Parameter.KEYWORD_ONLY or (
                param.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD and param.default is not param.empty
            ):
                out.setdefault(
                    param.name, DriverOption(param.name, hints.get(param.name, Any), param.default)
                )
        if not forwards:
            break
    return out


def _members(hint: Any) -> tuple[Any, ...]:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return typing.get_args(hint)
    return (hint,)


def _describe(hint: Any) -> str:
    parts = []
    for member in _members(hint):
        origin = typing.get_origin(member)
        if member is type(None):
            continue
        if member is Any:
            parts.append("any value")
        elif origin is typing.Literal:
            parts.append(" or ".join(repr(a) for a in typing.get_args(member)))
        elif origin is not None and isinstance(origin, type) and issubclass(origin, Mapping):
            key, value = (typing.get_args(member) + (Any, Any))[:2]
            parts.append(f"a table of {_describe(key)} -> {_describe(value)}")
        elif origin is not None and isinstance(origin, type) and issubclass(origin, Iterable):
            (item,) = (typing.get_args(member) + (Any,))[:1]
            parts.append(f"a list of {_describe(item)}")
        else:
            parts.append(getattr(member, "__name__", str(member)))  # a class, or a typing form
    return " or ".join(parts) or "nothing"


def _fits(value: object, hint: Any) -> bool:
    for member in _members(hint):
        origin = typing.get_origin(member)
        args = typing.get_args(member)
        if member is Any:
            return True
        if member is bool:
            ok = isinstance(value, bool)
        elif member is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif member is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        elif origin is typing.Literal:
            ok = any(type(value) is type(a) and value == a for a in args)
        elif origin is not None and isinstance(origin, type) and issubclass(origin, Mapping):
            key, item = (args + (Any, Any))[:2]
            ok = isinstance(value, dict) and all(_fits(k, key) and _fits(v, item) for k, v in value.items())
        elif origin is not None and isinstance(origin, type) and issubclass(origin, Iterable):
            (item,) = (args + (Any,))[:1]
            ok = isinstance(value, list) and all(_fits(v, item) for v in value)
        elif isinstance(member, type):
            ok = isinstance(value, member)
        else:  # a hint this check does not know: the constructor will judge the value
            ok = True
        if ok:
            return True
    return False
