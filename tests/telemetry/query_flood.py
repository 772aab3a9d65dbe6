"""Load generator for tests/reliability/test_query_flood.py, run as a separate process:
``python -m tests.telemetry.query_flood --connect EP --rig R [--pid DAEMON_PID]``. Prints one
JSON object.

Phase ``baseline``: only observe the daemon's state for ``--window`` seconds. Phase ``flood``:
the same observation while one session (a viewer's: it only queries ``status``) fires
``--rate`` status queries per second, from ``--threads`` threads (one ``get`` call takes ~3 ms
of wall time on a loaded 2-core machine, so one thread cannot keep 1 kHz), and another sends
``--big`` payloads of ``--big-bytes`` bytes, spread evenly over the window, alternately to
``status`` and ``goal``. Replies are
counted by callback, never awaited in line. Phase ``after``: a second quiet window, once every
query has been answered, so that the verdict can tell a flood that reached the loop from a
machine whose other load changed meanwhile. Then a fresh session's ``status`` must still answer.
The generator runs at nice 5: it must not win the CPU from the daemon it loads (the question is
whether the daemon's own handling of queries reaches its loop, not how the kernel shares two
cores with a competing process); when that leaves it too slow to send its load in time, the test
skips, saying so.
Every state message observed yields (cycle, compute_s, overruns) of that loop cycle; with
``--pid`` the daemon's resident memory (VmRSS, bytes) is sampled too.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import zenoh

from daemon.telemetry.session import client_config


class Observer:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[int, float, int]] = []
        self.recording = False

    def __call__(self, sample: zenoh.Sample) -> None:
        if not self.recording:
            return
        state = json.loads(sample.payload.to_bytes())
        loop = state["loop"]
        with self.lock:
            self.samples.append((state["cycle"], loop["compute_s"], loop["overruns"]))

    def window(self, seconds: float) -> list[tuple[int, float, int]]:
        with self.lock:
            self.samples = []
        self.recording = True
        time.sleep(seconds)
        self.recording = False
        with self.lock:
            return list(self.samples)


class Replies:
    """Counts replies by kind: ``ok``, ``refused`` (``ok: false``, with each distinct error's
    first 60 characters kept), ``zenoh_errors``."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.counts = {"sent": 0, "ok": 0, "refused": 0, "zenoh_errors": 0}
        self.errors: dict[str, int] = {}

    def __call__(self, reply: zenoh.Reply) -> None:
        with self.lock:
            if reply.ok is None:
                self.counts["zenoh_errors"] += 1
                return
            body = json.loads(reply.ok.payload.to_bytes())
            if body["ok"]:
                self.counts["ok"] += 1
            else:
                self.counts["refused"] += 1
                key = body["error"][:60]
                self.errors[key] = self.errors.get(key, 0) + 1

    def to_json_dict(self) -> dict[str, object]:
        with self.lock:
            return {**self.counts, "errors": dict(self.errors)}


def rss_bytes(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def paced(n: int, seconds: float, action) -> float:
    """Call ``action(i)`` for i < n at an even pace over ``seconds``; the time it took (s)."""
    start = time.perf_counter()
    for i in range(n):
        action(i)
        delay = start + (i + 1) * seconds / n - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    return time.perf_counter() - start


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--rig", default="sim")
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--window", type=float, default=5.0)
    p.add_argument("--big", type=int, default=20)
    p.add_argument("--big-bytes", type=int, default=50_000_000)
    p.add_argument("--pid", type=int)
    p.add_argument("--threads", type=int, default=8)
    args = p.parse_args()
    os.nice(5)
    key = f"microrig/{args.rig}"
    observer_s = zenoh.open(client_config(args.connect))
    viewer_s = zenoh.open(client_config(args.connect))
    big_s = zenoh.open(client_config(args.connect))
    observer = Observer()
    observer_s.declare_subscriber(f"{key}/state", observer)
    time.sleep(0.5)

    rss: list[int] = []
    sampling = threading.Event()

    def sample_rss() -> None:
        while not sampling.wait(0.05):
            value = rss_bytes(args.pid) if args.pid else None
            if value is not None:
                rss.append(value)

    rss_before = rss_bytes(args.pid) if args.pid else None
    baseline = observer.window(args.window)

    status, big = Replies(), Replies()
    payload = b"x" * args.big_bytes
    result: dict[str, object] = {}

    def fire_status(i: int) -> None:
        viewer_s.get(f"{key}/cmd/status", status, timeout=3.0)
        with status.lock:
            status.counts["sent"] += 1

    def fire_big(i: int) -> None:
        name = ("status", "goal")[i % 2]
        big_s.get(f"{key}/cmd/{name}", big, payload=payload, timeout=5.0)
        with big.lock:
            big.counts["sent"] += 1

    took: dict[str, list[float]] = {"status": [], "big": []}

    def run(label: str, n: int, action) -> None:
        took[label].append(paced(n, args.window, action))

    n_status = int(args.rate * args.window)
    shares = [n_status // args.threads + (k < n_status % args.threads) for k in range(args.threads)]
    senders = [threading.Thread(target=run, args=("status", n, fire_status)) for n in shares]
    senders.append(threading.Thread(target=run, args=("big", args.big, fire_big)))
    for t in [*senders, threading.Thread(target=sample_rss, daemon=True)]:
        t.start()
    flood = observer.window(args.window)
    for t in senders:
        t.join()
    result.update(status_seconds=max(took["status"]), big_seconds=max(took["big"]))
    time.sleep(0.5)  # the daemon answers (or refuses) within this; the client times out later
    after = observer.window(args.window)  # by its end (5.5 s) every query is answered or timed out
    sampling.set()
    final_s = zenoh.open(client_config(args.connect))
    final = [
        json.loads(r.ok.payload.to_bytes())
        for r in final_s.get(f"{key}/cmd/status", timeout=5.0)
        if r.ok is not None
    ]
    result.update(
        status=status.to_json_dict(),
        big=big.to_json_dict(),
        baseline=baseline,
        flood=flood,
        after=after,
        rss_before=rss_before,
        rss_max_flood=max(rss) if rss else None,
        rss_after=rss_bytes(args.pid) if args.pid else None,
        final_status=final,
    )
    print(json.dumps(result), flush=True)
    # Skip session teardown: closing with queries still pending can take seconds.
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
