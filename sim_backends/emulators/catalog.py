"""Which emulator speaks for which driver, and a default set of simulated axes for desk use."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping

from sim_backends.emulators.base import EmulatorFaults, LineEmulator
from sim_backends.emulators.corvus import CorvusEmulator
from sim_backends.emulators.ds102 import Ds102Emulator
from sim_backends.emulators.shot import ShotEmulator
from sim_backends.motion import AxisDynamics, SimAxis

EMULATORS: dict[str, type[LineEmulator]] = {
    "suruga-ds102": Ds102Emulator,
    "sigma-shot": ShotEmulator,
    "micos-corvus": CorvusEmulator,
}

#: metres per native step of the default simulated axes (Corvus counts in µm floats; its
#: simulated resolution is 10 nm).
DEFAULT_STEP: dict[str, float] = {"suruga-ds102": 1e-6, "sigma-shot": 1e-6, "micos-corvus": 1e-8}


def default_axes(
    driver_name: str, channels: tuple[int, ...] = (1, 2), clock: Callable[[], float] = time.monotonic
) -> dict[int, SimAxis]:
    """Linear axes of ±5 mm travel, 2 mm/s, 20 mm/s², one native step per ``SimAxis`` step."""
    dynamics = AxisDynamics(
        max_velocity=2e-3,
        max_acceleration=2e-2,
        step=DEFAULT_STEP[driver_name],
        hard_min=-5e-3,
        hard_max=5e-3,
    )
    return {ch: SimAxis(f"{driver_name}-{ch}", dynamics, 0.0, clock) for ch in channels}


def build_emulator(
    driver_name: str,
    axes: Mapping[int, SimAxis] | None = None,
    faults: EmulatorFaults | None = None,
    **options: object,
) -> LineEmulator:
    """The emulator for ``driver_name`` over ``axes`` (default: ``default_axes``)."""
    try:
        cls = EMULATORS[driver_name]
    except KeyError:
        known = ", ".join(sorted(EMULATORS))
        raise KeyError(f"no emulator for driver {driver_name!r}; have {known}") from None
    return cls(axes if axes is not None else default_axes(driver_name), faults, **options)
