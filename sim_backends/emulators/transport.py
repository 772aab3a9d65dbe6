"""Transports that put an emulator behind a serial port.

* URL: ``register_url(name, emulator)`` then ``serial.serial_for_url("microrig://name")``
  (after ``install_url_handler()``, which adds this package to pyserial's handler packages).
  ``EmulatorFaults.disconnected`` makes I/O and opening fail like an unplugged USB adapter.
* pty: ``PtyServer(emulator)`` opens a pseudo-terminal pair and serves the emulator on the
  master side from a thread; ``.path`` (``/dev/pts/N``) opens with a real ``serial.Serial``.

Replies are delivered ``faults.latency`` seconds after the command arrived.
"""

from __future__ import annotations

import collections
import os
import select
import threading
import time
import tty

import serial

from sim_backends.emulators.base import LineEmulator

_REGISTRY: dict[str, LineEmulator] = {}
_REGISTRY_LOCK = threading.Lock()
SCHEME = "microrig"


def install_url_handler() -> None:
    """Make ``serial.serial_for_url`` understand ``microrig://<name>``."""
    if "sim_backends.emulators" not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append("sim_backends.emulators")


def register_url(name: str, emulator: LineEmulator) -> str:
    """Publish ``emulator`` as ``microrig://<name>`` and return that URL."""
    install_url_handler()
    with _REGISTRY_LOCK:
        _REGISTRY[name] = emulator
    return f"{SCHEME}://{name}"


def unregister_url(name: str) -> None:
    with _REGISTRY_LOCK:
        _REGISTRY.pop(name, None)


def lookup(name: str) -> LineEmulator | None:
    with _REGISTRY_LOCK:
        return _REGISTRY.get(name)


class ReplySchedule:
    """Feeds host bytes to an emulator and releases its reply bytes when their latency passed."""

    def __init__(self, emulator: LineEmulator) -> None:
        self.emulator = emulator
        self._pending: collections.deque[tuple[float, bytes]] = collections.deque()
        self._ready = bytearray()
        self.cond = threading.Condition()

    def from_host(self, data: bytes) -> None:
        if b"\x03" in data and hasattr(self.emulator, "force_abort"):
            self.emulator.force_abort()  # Ctrl-C bypasses the line discipline (Corvus)
            data = data.replace(b"\x03", b"")
        frames = self.emulator.feed(data)
        due = time.monotonic() + max(0.0, self.emulator.faults.latency)
        with self.cond:
            for frame in frames:
                self._pending.append((due, frame))
            self.cond.notify_all()

    def _release(self, now: float) -> None:
        while self._pending and self._pending[0][0] <= now:
            self._ready += self._pending.popleft()[1]

    def next_due(self) -> float | None:
        with self.cond:
            return self._pending[0][0] if self._pending else None

    def take(self, size: int, timeout: float | None) -> bytes:
        """Up to ``size`` ready bytes, waiting at most ``timeout`` s (None: forever) for one."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self.cond:
            while True:
                now = time.monotonic()
                self._release(now)
                if self._ready:
                    out = bytes(self._ready[:size])
                    del self._ready[:size]
                    return out
                waits = []
                if deadline is not None:
                    if now >= deadline:
                        return b""
                    waits.append(deadline - now)
                if self._pending:
                    waits.append(max(0.0, self._pending[0][0] - now))
                self.cond.wait(min(waits) if waits else None)

    def available(self) -> int:
        with self.cond:
            self._release(time.monotonic())
            return len(self._ready)

    def clear_input(self) -> None:
        """Drop replies not yet read by the host (its ``reset_input_buffer``)."""
        with self.cond:
            self._release(time.monotonic())
            self._ready.clear()


class PtyServer:
    """Serve ``emulator`` on a pty; the host opens ``self.path``. Use as a context manager or
    call ``close()``."""

    def __init__(self, emulator: LineEmulator) -> None:
        self.emulator = emulator
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/LF translation before the host sets its modes
        self.path = os.ttyname(self._slave)
        self._schedule = ReplySchedule(emulator)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"pty-{self.path}", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            due = self._schedule.next_due()
            wait = 0.05 if due is None else min(0.05, max(0.0, due - time.monotonic()))
            try:
                readable, _, _ = select.select([self._master], [], [], wait)
            except (OSError, ValueError):
                return
            if readable:
                try:
                    data = os.read(self._master, 4096)
                except OSError:
                    return
                if not self.emulator.faults.disconnected:
                    self._schedule.from_host(data)
            out = self._schedule.take(65536, 0.0)
            if out:
                try:
                    os.write(self._master, out)
                except OSError:
                    return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> PtyServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
