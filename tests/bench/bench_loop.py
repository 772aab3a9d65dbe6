"""The 50 Hz loop on the embedded simulated rig (real drivers over the emulators): compute time
per cycle, period jitter, overruns and CPU share while b runs the demo goal around a.

``MICRORIG_BENCH_LOOP_S`` sets the run length (default 60 s; the issue's 10-minute figure is
``MICRORIG_BENCH_LOOP_S=600``)."""

from __future__ import annotations

import os
import time

import numpy as np

from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from daemon.runtime.assemble import build_loop
from daemon.runtime.snapshot import CommandInbox, SetGoal
from tests.bench.record import figure

GOAL = (1619e-6, 1314e-6, -500e-6)


class _Counter:
    def __init__(self) -> None:
        self.snapshots = 0
        self.events: list[str] = []

    def offer(self, snapshot) -> None:
        self.snapshots += 1

    def event(self, event) -> None:
        self.events.append(f"{event.old_mode}->{event.new_mode}: {event.reason}")


def vision_at_roi(config, n: int = 50) -> None:
    """daemon.vision's estimator (what the hardware path runs each cycle) on rendered frames of
    the start pose at the configured ROIs: its share of the cycle on real images."""
    import math

    from daemon.runtime.assemble import rig_kinematics
    from daemon.vision.camera_model import CameraModel, default_rig_cameras
    from daemon.vision.estimator import BodySpec, VisionPoseEstimator
    from drivers.camera import Frame
    from sim_backends.render import render

    start = {**dict.fromkeys(("bx", "by", "bz", "az", "arx", "ary", "arz"), 0.0), **config.sim.start_axes}
    a, b = rig_kinematics(config).poses(start)
    models = [
        CameraModel(n, m.J, m.c, m.width, m.height)
        for n, m in zip(config.cameras, default_rig_cameras(), strict=True)
    ]
    rng = np.random.default_rng(0)
    frames = {}
    for m in models:
        roi = config.cameras[m.name].roi
        frames[m.name] = Frame(render([*a.cylinders, *b.cylinders], m, roi, rng), 0, 0, 0.0, roi[:2])
    specs = [BodySpec(x.name, x.diameter_m, math.inf, x.arm == "upper") for x in config.bodies.values()]
    estimator = VisionPoseEstimator(models, specs)
    estimator.estimate(frames)  # first call: coarse search
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        m = estimator.estimate(frames)
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    err = {
        k: np.linalg.norm(v.cylinders[0].base - {"a": a, "b": b}[k].cylinders[0].base) * 1e6
        for k, v in m.bodies.items()
    }
    figure("vision estimate at the ROIs, rendered start pose (p50)", float(np.percentile(ms, 50)), "ms",
           f"p99 {np.percentile(ms, 99):.1f} ms, {n} calls, tracking")
    print(
        f"daemon.vision at the ROIs ({', '.join(str(c.roi) for c in config.cameras.values())}): "
        f"tracking p50 {np.percentile(ms, 50):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms per cycle; "
        f"rejected {m.rejected}; end error {', '.join(f'{k} {e:.2f} um' for k, e in err.items())}"
    )


def main() -> None:
    duration = float(os.environ.get("MICRORIG_BENCH_LOOP_S", "60"))
    config = load_config()
    sim = SimRig(config)
    sim.start()
    inbox = CommandInbox()
    sink = _Counter()
    loop = build_loop(
        config, sim.cameras, sim.vision, sim.kinematics, sim.controllers, inbox, sink,
        frame_trigger=sim.frame_trigger,
    )  # fmt: skip
    try:
        loop.warm_up()
        wall0, cpu0 = time.monotonic(), time.process_time()
        children0 = os.times().children_user + os.times().children_system
        loop.start()
        while loop.last_snapshot is None or "b" not in loop.last_snapshot.bodies:
            time.sleep(0.02)
        reply = inbox.submit(SetGoal(GOAL)).result(timeout=5)
        loop.run_until_stopped(duration)
        wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    finally:
        sim.close()  # waits for the render workers: their CPU time is then the children's
    children = os.times().children_user + os.times().children_system - children0
    s = loop.stats
    compute = np.array(s.compute_s) * 1e3
    period = np.array(s.period_s[1:]) * 1e3
    dev = np.abs(period - config.loop.period_s * 1e3)
    rois = ", ".join(f"{n} {c.roi}" for n, c in config.cameras.items())
    print(f"rig {config.rig_name}: {duration:.0f} s at {1 / config.loop.period_s:.0f} Hz, {loop.realtime}")
    print(f"vision: {sim.vision_source}; ROIs {rois}")
    print(f"goal reply: {reply}")
    print(f"cycles {s.cycles}, overruns {s.overruns}, holds {s.holds}, events {sink.events}")
    p50, p99 = np.percentile(compute, [50, 99])
    run = f"{duration:.0f} s run, {s.cycles} cycles"
    figure("loop compute per cycle, p50", p50, "ms", run)
    figure("loop compute per cycle, p99", p99, "ms", run)
    figure("loop compute per cycle, max", compute.max(), "ms", run)
    figure("loop period, standard deviation", period.std(), "ms", f"mean {period.mean():.3f} ms; {run}")
    figure("loop overruns", s.overruns, "cycles", run)
    figure("holds on the demo goal", s.holds, "holds", run)
    print(f"compute per cycle: p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {compute.max():.2f} ms")
    print(
        f"period: mean {period.mean():.3f} ms, std {period.std():.3f} ms, "
        f"|dev| p99 {np.percentile(dev, 99):.3f} ms, max {dev.max():.3f} ms"
    )
    loop_share, process_share = 100 * s.thread_cpu_s / wall, 100 * cpu / wall
    print(
        f"CPU share: loop thread {loop_share:.1f} %, whole process {process_share:.1f} % of one core; "
        f"the simulated cameras' render workers {100 * children / wall:.1f} %"
    )
    figure("CPU, loop thread", loop_share, "% of a core", run)
    figure("CPU, daemon process", process_share, "% of a core", run)
    figure("CPU, simulated cameras' render workers", 100 * children / wall, "% of a core", run)
    figure("closest approach on the demo goal", s.min_distance_m * 1e6, "µm", run)
    print(f"minimum distance {s.min_distance_m * 1e6:.1f} um")
    vision_at_roi(config)


if __name__ == "__main__":
    main()
