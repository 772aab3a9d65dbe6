"""Load generator for tests/reliability/test_load_zenoh.py, run as a separate process:
``python -m tests.telemetry.flood --connect EP --rig R``. Prints one JSON object.

Phase ``baseline``: only observe the daemon's state for ``--window`` seconds. Phase ``flood``:
the same observation while one session fires ``--rate`` queries per second (status, stop,
malformed goals, unknown commands; replies counted by callback, never awaited in line) and
another session subscribes to the state with a callback that sleeps ``--slow`` seconds per
sample (a subscriber far slower than 50 Hz). Then a final ``status`` must still answer.
Every message observed yields (cycle, period_s, overruns) of that loop cycle."""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

import zenoh

from daemon.telemetry.session import client_config

PAYLOADS = [
    ("status", b""),
    ("stop", b""),
    ("goal", b'{"position_m": [1, 2]}'),
    ("goal", b"\xff not json"),
    ("launch", b""),  # no such queryable
]


class Observer:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[int, float, int]] = []
        self.recording = False

    def __call__(self, sample: zenoh.Sample) -> None:
        if not self.recording:
            return
        state = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.samples.append((state["cycle"], state["loop"]["period_s"], state["loop"]["overruns"]))

    def window(self, seconds: float) -> list[tuple[int, float, int]]:
        with self.lock:
            self.samples = []
        self.recording = True
        time.sleep(seconds)
        self.recording = False
        with self.lock:
            return list(self.samples)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--rig", default="sim")
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--window", type=float, default=2.0)
    p.add_argument("--slow", type=float, default=0.2)
    args = p.parse_args()
    key = f"microrig/{args.rig}"
    observer_s = zenoh.open(client_config(args.connect))
    flood_s = zenoh.open(client_config(args.connect))
    slow_s = zenoh.open(client_config(args.connect))
    observer = Observer()
    observer_s.declare_subscriber(f"{key}/state", observer)
    time.sleep(0.3)
    baseline = observer.window(args.window)

    counts = {"sent": 0, "ok": 0, "refused": 0, "error_replies": 0}
    lock = threading.Lock()

    def on_reply(reply: zenoh.Reply) -> None:
        with lock:
            if reply.ok is None:
                counts["error_replies"] += 1
            elif json.loads(reply.ok.payload.to_bytes())["ok"]:
                counts["ok"] += 1
            else:
                counts["refused"] += 1

    slow_seen = [0]

    def slow(sample: zenoh.Sample) -> None:
        slow_seen[0] += 1
        time.sleep(args.slow)

    slow_s.declare_subscriber(f"{key}/state", slow)
    n = int(args.rate * args.window)
    result: dict[str, object] = {}

    def fire() -> None:
        start = time.perf_counter()
        for i in range(n):
            name, payload = PAYLOADS[i % len(PAYLOADS)]
            flood_s.get(f"{key}/cmd/{name}", on_reply, payload=payload, timeout=3.0)
            counts["sent"] += 1
            target = start + (i + 1) / args.rate
            delay = target - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        result["flood_seconds"] = time.perf_counter() - start

    firer = threading.Thread(target=fire)
    firer.start()
    flood = observer.window(args.window)
    firer.join()
    time.sleep(3.5)  # every query has either been answered or timed out by now
    final = [
        json.loads(r.ok.payload.to_bytes())
        for r in observer_s.get(f"{key}/cmd/status", timeout=5.0)
        if r.ok is not None
    ]
    result.update(counts=counts, baseline=baseline, flood=flood, slow_seen=slow_seen[0], final_status=final)
    print(json.dumps(result), flush=True)
    # Skip session teardown: closing behind the slow subscriber's backlog takes seconds.
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
