"""Figures of the telemetry and recording paths (loopback zenoh, MCAP to a temp dir)."""

from __future__ import annotations

import statistics
import tempfile
import threading
import time
from pathlib import Path

from daemon.recording.reader import iter_messages
from daemon.recording.recorder import McapRecorder, RecorderOptions
from daemon.recording.recovery import prepare_path
from daemon.runtime.snapshot import CommandInbox, ok_reply
from daemon.telemetry.client import RigClient
from daemon.telemetry.server import TelemetryServer
from daemon.telemetry.session import daemon_config
from tests.bench.record import figure
from tests.telemetry.fakes import free_endpoint, make_frame, make_snapshot


def _percentiles(values: list[float]) -> str:
    q = statistics.quantiles(values, n=100)
    return f"p50 {q[49] * 1e3:.2f} ms, p99 {q[98] * 1e3:.2f} ms, max {max(values) * 1e3:.2f} ms"


def bench_commands(n: int = 300) -> None:
    ep = free_endpoint()
    inbox = CommandInbox()
    stop = threading.Event()

    def loop() -> None:  # a 50 Hz loop answering at its cycle boundaries, like the real one
        while not stop.is_set():
            for _, future in inbox.drain():
                future.set_result(ok_reply())
            time.sleep(0.02)

    with TelemetryServer(daemon_config([ep]), "bench", inbox) as server:
        t = threading.Thread(target=loop, daemon=True)
        t.start()
        with RigClient(ep, "bench") as client:
            client.command("status")
            times = []
            for _ in range(n):
                t0 = time.perf_counter()
                client.command("status")
                times.append(time.perf_counter() - t0)
            malformed = []
            for _ in range(n):
                t0 = time.perf_counter()
                client.command("goal", {"position_m": [1]})
                malformed.append(time.perf_counter() - t0)
        stop.set()
        t.join()
        q = statistics.quantiles(times, n=100)
        figure("`status` round trip over zenoh, through a 50 Hz loop, p50", q[49] * 1e3, "ms",
               f"p99 {q[98] * 1e3:.2f} ms, {n} calls; waits for the next cycle boundary")
        q = statistics.quantiles(malformed, n=100)
        figure("malformed command refused by the server, p50", q[49] * 1e3, "ms",
               f"p99 {q[98] * 1e3:.2f} ms")
        print(f"status round trip through a 50 Hz loop ({n}): {_percentiles(times)}")
        print(f"malformed command refused by the server ({n}): {_percentiles(malformed)}")
        publish = []
        for cycle in range(2000):
            t0 = time.perf_counter()
            server.publish(make_snapshot(cycle))
            publish.append(time.perf_counter() - t0)
        q = statistics.quantiles(publish, n=100)
        figure("`TelemetryServer.publish()` cost to the loop, p99", q[98] * 1e3, "ms",
               f"p50 {q[49] * 1e3:.3f} ms")
        print(f"TelemetryServer.publish() cost to the caller: {_percentiles(publish)}")


def bench_recording(n: int = 3000) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        counter = {"n": 0}

        def cam():
            counter["n"] += 1
            return make_frame(counter["n"], 1200, 1040)

        rec = McapRecorder(path, {"i": cam}, RecorderOptions(image_period_s=0.2))
        rec.start()
        t0 = time.perf_counter()
        for cycle in range(n):
            rec.publish(make_snapshot(cycle))
        rec.close()
        dt = time.perf_counter() - t0
        size = path.stat().st_size
        figure("MCAP recorder throughput", n / dt, "cycles/s", f"{n} snapshots, full frames every 0.2 s")
        print(
            f"recorder: {n} snapshots (+ scene, tf) in {dt:.2f} s = {n / dt:.0f} cycles/s; "
            f"{rec.stats.images} full 1040x1200 frames; file {size / 1e6:.1f} MB"
        )
        cut = Path(tmp) / "cut.mcap"
        data = path.read_bytes()
        cut.write_bytes(data[: int(len(data) * 0.9)])
        t0 = time.perf_counter()
        report = prepare_path(cut)
        dt = time.perf_counter() - t0
        kept = sum(1 for _ in iter_messages(report.moved_to, {"/microrig/state"}))
        figure("recovery of an unfinished recording", dt, "s",
               f"{len(data) * 0.9 / 1e6:.1f} MB, {kept}/{n} states kept")
        print(
            f"recovery of a {len(data) * 0.9 / 1e6:.1f} MB unfinished file: {dt:.2f} s, "
            f"{kept}/{n} states kept"
        )


def bench_frames(n: int = 20) -> None:
    from daemon.recording.images import downsample
    from drivers.image_channel import encode_frame

    frame = make_frame(1, 1200, 1040)
    t0 = time.perf_counter()
    for _ in range(n):
        data = encode_frame(frame, "i", 0)
    full = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        encode_frame(downsample(frame, 320), "i", 0)
    small = (time.perf_counter() - t0) / n
    figure("camera frame 1040x1200 to a recorded message", full * 1e3, "ms",
           f"live image (<= 320 px) {small * 1e3:.1f} ms")
    print(f"camera frame 1040x1200 mono8: recorded message {len(data) / 1e6:.2f} MB in {full * 1e3:.1f} ms; "
          f"live image (<= 320 px) {small * 1e3:.1f} ms")


def main() -> None:
    bench_commands()
    bench_recording()
    bench_frames()


if __name__ == "__main__":
    main()
