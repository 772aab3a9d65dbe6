"""Test helper: a stage driver wired to its wire-level emulator over a URL or a pty."""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.registry import create_stage_controller
from drivers.stage import AxisConfig, StageController
from sim_backends.emulators import PtyServer, register_url, unregister_url
from sim_backends.emulators.base import LineEmulator
from sim_backends.emulators.catalog import DEFAULT_STEP, build_emulator
from sim_backends.motion import AxisDynamics, SimAxis

_names = itertools.count()

# Fast axes so moves take a fraction of a second: 5 mm/s, 0.1 m/s², ±5 mm travel.
DYNAMICS = {
    driver: AxisDynamics(max_velocity=5e-3, max_acceleration=0.1, step=step, hard_min=-5e-3, hard_max=5e-3)
    for driver, step in DEFAULT_STEP.items()
}
#: native steps per metre the drivers use (Corvus: 1 nm steps; the others count pulses).
STEPS_PER_M = {"suruga-ds102": 1e6, "sigma-shot": 1e6, "micos-corvus": 1e9}


@dataclass
class EmulatedStage:
    driver: str
    controller: StageController
    emulator: LineEmulator
    sim: dict[int, SimAxis]
    axes: list[AxisConfig]
    _closers: list[Callable[[], None]] = field(default_factory=list)

    def close(self) -> None:
        self.controller.close()
        for closer in self._closers:
            closer()


def axis_configs(driver: str, soft: float = 4e-3) -> list[AxisConfig]:
    spu = STEPS_PER_M[driver]
    return [
        AxisConfig("a", 1, spu, 1, -soft, soft, 4e-3),
        AxisConfig("b", 2, spu, -1, -soft, soft, 4e-3),
    ]


def make_stage(
    driver: str,
    transport: str = "url",
    *,
    soft: float = 4e-3,
    emulator_driver: str | None = None,
    clock: Callable[[], float] = time.monotonic,
    **options: object,
) -> EmulatedStage:
    """Driver ``driver`` on a fresh emulator (of ``emulator_driver``, default the same); the
    simulated axes (and the DS102's busy-bit delay) run on ``clock``."""
    emu_name = emulator_driver or driver
    sim = {ch: SimAxis(f"{emu_name}-{ch}", DYNAMICS[emu_name], clock=clock) for ch in (1, 2)}
    emu_options = {"clock": clock} if emu_name == "suruga-ds102" else {}
    emulator = build_emulator(emu_name, sim, **emu_options)
    closers: list[Callable[[], None]] = []
    if transport == "url":
        name = f"{emu_name}-{next(_names)}"
        port = register_url(name, emulator)
        closers.append(lambda: unregister_url(name))
    elif transport == "pty":
        server = PtyServer(emulator)
        port = server.path
        closers.append(server.close)
    else:
        raise ValueError(transport)
    axes = axis_configs(driver, soft)
    options.setdefault("timeout", 0.3)
    controller = create_stage_controller(driver, port, axes, **options)
    return EmulatedStage(driver, controller, emulator, sim, axes, closers)


def wait_for(predicate: Callable[[], bool], timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()
