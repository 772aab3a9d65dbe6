"""Rendered cameras of the default simulated rig (``[sim] cameras = "rendered"``): frames
delivered per second per camera, age of the paired frames when read at 50 Hz, daemon.vision's
estimate time on them, and the accuracy of the poses against the world (axes at rest).

Run: ``.venv/bin/python -m tests.bench.bench_rendered_rig`` (``MICRORIG_BENCH_RENDER_S``, 5 s).
"""

from __future__ import annotations

import os
import time
from dataclasses import replace

import numpy as np

from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from tests.bench.record import figure


def main() -> None:
    duration = float(os.environ.get("MICRORIG_BENCH_RENDER_S", "5"))
    config = load_config(None)
    assert config.sim is not None
    config = replace(config, sim=replace(config.sim, cameras="rendered"))
    with SimRig(config) as rig:
        a, b = rig.true_poses()
        truth = {"a": a.cylinders[0].base, "b": b.cylinders[0].base}
        ids0 = {n: c.latest().frame_id for n, c in rig.sensors.items()}
        ages, compute, errors, rejected = [], [], [], 0
        t_end = time.monotonic() + duration
        next_cycle = time.monotonic()
        while time.monotonic() < t_end:
            next_cycle += 0.02
            time.sleep(max(0.0, next_cycle - time.monotonic()))
            now = time.monotonic()
            frames = {n: c.latest() for n, c in rig.cameras.items()}
            if rig.frame_trigger is not None:  # as the loop does: the next cycle's exposures
                rig.frame_trigger()
            ages.append(max(now - f.host_timestamp for f in frames.values()))
            t0 = time.perf_counter()
            m = rig.vision.estimate(frames)
            compute.append(time.perf_counter() - t0)
            rejected += bool(m.rejected)
            for name, body in m.bodies.items():
                errors.append(float(np.linalg.norm(body.cylinders[0].base - truth[name])))
        rates = {n: (c.latest().frame_id - ids0[n]) / duration for n, c in rig.sensors.items()}
        dropped = {n: c.dropped_frames for n, c in rig.sensors.items()}
    age, comp = np.array(ages) * 1e3, np.array(compute) * 1e3
    err = np.array(errors) * 1e6
    a50, a99, c50, c99 = (*np.percentile(age, [50, 99]), *np.percentile(comp, [50, 99]))
    run = f"{duration:.0f} s, {len(age)} reads at 50 Hz"
    figure("rendered cameras, frames delivered (slowest camera)", min(rates.values()), "frames/s",
           f"dropped {sum(dropped.values())}; {run}")
    figure("paired frame age at read, p99", a99, "ms", f"p50 {a50:.1f} ms; {run}")
    figure("vision estimate on rendered frames, p50", c50, "ms", f"p99 {c99:.2f} ms; {run}")
    figure("pose error against the world, max", err.max(), "µm", f"p50 {np.median(err):.2f} µm; {run}")
    print(f"rendered rig, {duration:.0f} s: frames/s {rates}, dropped {dropped}")
    print(
        f"  paired frame age at read: p50 {a50:.1f} ms, p99 {a99:.1f} ms, max {age.max():.1f} ms, "
        f"> 40 ms in {np.mean(age > 40) * 100:.1f} % of {len(age)} reads"
    )
    print(
        f"  vision estimate: p50 {c50:.2f} ms, p99 {c99:.2f} ms; rejections {rejected}; "
        f"end error p50 {np.median(err):.2f} um, max {err.max():.2f} um"
    )


if __name__ == "__main__":
    main()
