"""Serial stage drivers over their emulators on a pty: how fresh the state is, how fast a
command reaches the wire, how well the servo form tracks a velocity, how long a reconnect takes.

The emulators answer at once (no baud-rate delay), so these figures are the drivers' own
overheads; on hardware add the measured round trips (DS102 ~56 ms per query, devices.md).
"""

from __future__ import annotations

import logging
import statistics
import time

from drivers.registry import create_stage_controller
from drivers.stage import AxisConfig
from sim_backends.emulators import PtyServer, register_url, unregister_url
from sim_backends.emulators.catalog import DEFAULT_STEP, build_emulator
from sim_backends.motion import AxisDynamics, SimAxis
from tests.bench.record import figure

STEPS_PER_M = {"suruga-ds102": 1e6, "sigma-shot": 1e6, "micos-corvus": 1e9}
MM = 1e-3


def _rig(driver: str, latency: float = 0.0):
    dyn = AxisDynamics(
        max_velocity=5e-3, max_acceleration=0.1, step=DEFAULT_STEP[driver], hard_min=-5e-3, hard_max=5e-3
    )
    sim = {ch: SimAxis(f"{driver}-{ch}", dyn) for ch in (1, 2)}
    emulator = build_emulator(driver, sim)
    emulator.faults.latency = latency
    return sim, emulator


def _axes(driver: str) -> list[AxisConfig]:
    spu = STEPS_PER_M[driver]
    return [AxisConfig("a", 1, spu, 1, -4e-3, 4e-3, 4e-3), AxisConfig("b", 2, spu, 1, -4e-3, 4e-3, 4e-3)]


def _wait(pred, timeout: float = 5.0) -> float:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            return float("nan")
        time.sleep(0.0005)
    return time.monotonic() - t0


def bench_driver(driver: str, latency: float, **options: object) -> dict[str, float]:
    sim, emulator = _rig(driver, latency)
    with PtyServer(emulator) as server:
        ctl = create_stage_controller(driver, server.path, _axes(driver), poll_interval=0.0, **options)
        ctl.configure()
        ctl.activate()
        try:
            # Refresh period of one axis's state while idle.
            stamps = []
            last = ctl.state().axes["a"].timestamp
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                ts = ctl.state().axes["a"].timestamp
                if ts != last:
                    stamps.append(ts - last)
                    last = ts
                time.sleep(0.0005)
            # Cost of the non-blocking calls the 50 Hz loop makes.
            n = 2000
            t0 = time.perf_counter()
            for _ in range(n):
                ctl.state()
            state_us = (time.perf_counter() - t0) / n * 1e6
            t0 = time.perf_counter()
            for i in range(n):
                ctl.command_velocity({"a": 0.0 if i % 2 else 1e-6})
            velocity_us = (time.perf_counter() - t0) / n * 1e6
            ctl.command_velocity({"a": 0.0})
            ctl.wait_until_idle(5.0)
            # Command -> motion in the world, and -> state shows moving.
            t0 = time.monotonic()
            ctl.move_to({"a": 2 * MM})
            to_world = _wait(lambda: sim[1].moving)
            to_state = _wait(lambda: ctl.state().axes["a"].moving) + to_world
            ctl.wait_until_idle(5.0)
            # Servo tracking: 1 mm/s for 2 s, re-sent every 20 ms as the 50 Hz loop does; mean
            # world velocity over the second second.
            t_servo = time.monotonic()
            start = None
            while time.monotonic() < t_servo + 2.0:
                ctl.command_velocity({"a": -1 * MM})
                if start is None and time.monotonic() >= t_servo + 1.0:
                    start, t_start = sim[1].position, time.monotonic()
                time.sleep(0.02)
            moved = (sim[1].position - start) / (time.monotonic() - t_start)
            ctl.command_velocity({"a": 0.0})
            ctl.wait_until_idle(5.0)
            # Emergency stop: call -> the world axis stands still.
            ctl.move_to({"a": 3.5 * MM})
            _wait(lambda: sim[1].moving)
            time.sleep(0.05)
            t0 = time.monotonic()
            ctl.emergency_stop()
            estop = _wait(lambda: not sim[1].moving)
            ctl.wait_until_idle(5.0)
        finally:
            ctl.close()
    # Reconnect after an unplug (URL transport: the port really disappears).
    sim, emulator = _rig(driver)
    url = register_url(f"bench-{driver}", emulator)
    ctl = create_stage_controller(driver, url, _axes(driver), timeout=0.2)
    ctl.configure()
    try:
        emulator.faults.disconnected = True
        _wait(lambda: not ctl.state().connected)
        t0 = time.monotonic()
        emulator.faults.disconnected = False
        reconnect = _wait(lambda: ctl.state().connected, 10.0)
    finally:
        ctl.close()
        unregister_url(f"bench-{driver}")
    return {
        "refresh_ms": statistics.median(stamps) * 1e3 if stamps else float("nan"),
        "state_us": state_us,
        "velocity_us": velocity_us,
        "cmd_to_world_ms": to_world * 1e3,
        "cmd_to_state_ms": to_state * 1e3,
        "servo_mean_mm_s": -moved / MM,
        "reconnect_ms": reconnect * 1e3,
        "estop_ms": estop * 1e3,
    }


# The figures recorded for the JSON: the call costs the loop pays (emulator answering at once)
# and the latencies with the DS102's measured 56 ms round trip.
FIGURES_AT_0 = {"state_us": ("`state()` call", "µs"), "velocity_us": ("`command_velocity()` call", "µs")}
FIGURES_AT_56 = {
    "cmd_to_world_ms": ("command to motion", "ms"),
    "estop_ms": ("e-stop to standstill", "ms"),
    "servo_mean_mm_s": ("servo at 1.000 mm/s commanded", "mm/s"),
    "reconnect_ms": ("reconnect after unplug", "ms"),
}


def main() -> None:
    logging.getLogger("drivers").setLevel(logging.ERROR)  # the unplug test logs on purpose
    cols = (
        "refresh_ms",
        "state_us",
        "velocity_us",
        "cmd_to_world_ms",
        "cmd_to_state_ms",
        "servo_mean_mm_s",
        "reconnect_ms",
        "estop_ms",
    )
    print("per-axis refresh (median), call costs, latencies;")
    print("servo: 1.000 mm/s commanded every 20 ms, mean world speed over 1-2 s after the first")
    for latency in (0.0, 0.056):
        print(f"\nemulated reply latency {latency * 1e3:.0f} ms")
        print(f"{'driver':14s} " + " ".join(f"{c:>15s}" for c in cols))
        for label, driver, options in (
            ("suruga-ds102", "suruga-ds102", {}),
            ("ds102 jog", "suruga-ds102", {"servo": "jog"}),
            ("sigma-shot", "sigma-shot", {}),
            ("shot jog", "sigma-shot", {"servo": "jog"}),
            ("micos-corvus", "micos-corvus", {}),
        ):
            row = bench_driver(driver, latency, **options)
            for col, (what, unit) in (FIGURES_AT_0 if latency == 0 else FIGURES_AT_56).items():
                figure(f"{label}: {what}", row[col], unit, f"emulated reply latency {latency * 1e3:.0f} ms")
            print(f"{label:14s} " + " ".join(f"{row[c]:15.3f}" for c in cols), flush=True)


if __name__ == "__main__":
    main()
