"""Driver registry: one name per stage controller, looked up by configuration and the CLI.

Adding a driver is one line in ``_DRIVERS``: ``"name": "module:Class"``. The class must be a
``drivers.stage.StageController`` whose constructor is ``Class(port, axes, **options)``;
modules are imported lazily so a missing optional dependency only affects its own driver.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Mapping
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
