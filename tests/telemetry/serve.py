"""A stand-alone telemetry server for tests that need it in another process:
``python -m tests.telemetry.serve --listen EP --rig R [--security FILE --dictionary FILE]``.
Prints ``READY`` once serving, publishes a state every 20 ms, and exits when stdin closes."""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

from daemon.runtime.snapshot import CommandInbox
from daemon.telemetry.server import TelemetryServer
from daemon.telemetry.session import daemon_config
from tests.telemetry.fakes import AnsweringLoop, make_snapshot


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--listen", action="append", required=True)
    p.add_argument("--rig", default="sim")
    p.add_argument("--security", type=Path)
    p.add_argument("--dictionary", type=Path)
    args = p.parse_args()
    conf = daemon_config(args.listen, args.security)
    if args.dictionary is not None:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(args.dictionary)))
    inbox = CommandInbox()
    stop = threading.Event()
    with TelemetryServer(conf, args.rig, inbox) as server, AnsweringLoop(inbox):
        def feed() -> None:
            cycle = 0
            while not stop.is_set():
                server.publish(make_snapshot(cycle))
                cycle += 1
                time.sleep(0.02)

        threading.Thread(target=feed, daemon=True).start()
        print("READY", flush=True)
        sys.stdin.read()
        stop.set()
    return 0


if __name__ == "__main__":
    sys.exit(main())
