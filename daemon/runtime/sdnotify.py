"""A hand-written ``sd_notify(3)`` client (no libsystemd): tells systemd the daemon is ready,
alive, what it is doing and that it is stopping.

Protocol: one ``AF_UNIX`` datagram of newline-separated ``KEY=value`` lines to the socket named
by ``$NOTIFY_SOCKET``; a leading ``@`` names an abstract socket (the ``@`` becomes a NUL byte).
When ``NOTIFY_SOCKET`` is unset (not run by systemd, or in tests) every call is a no-op.

Contract with the loop (see ``deploy/microrig.service``, ``Type=notify`` + ``WatchdogSec=``):
``ready()`` once after the first cycle the loop counts as alive, ``watchdog()`` from every such
cycle, in any mode, hold and estop included (the loop stops calling it only when it is stuck or
overrunning badly, so that is what lets the watchdog fire and systemd restart the service: a
hold is the loop doing its job), ``status(text)`` on every mode change, ``stopping()`` at
shutdown. ``watchdog()`` rate-limits itself to a quarter of the ``$WATCHDOG_USEC`` period, so
calling it every cycle costs a clock read. Before ``READY=1``, :class:`StartupExtender` sends
``EXTEND_TIMEOUT_USEC`` while start-up (numba compiling on a cold cache) is under way.

The socket is non-blocking: a send never stalls the loop thread (a full queue is a counted
failure).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Mapping

_logger = logging.getLogger(__name__)


class SdNotifyError(OSError):
    """``NOTIFY_SOCKET`` is set but malformed (a relative path, or empty)."""


def socket_address(value: str) -> str | bytes:
    """The ``connect()`` address for a ``NOTIFY_SOCKET`` value: an absolute path, or
    ``@name`` for the abstract namespace (returned as bytes starting with NUL)."""
    if value.startswith("@"):
        if len(value) < 2:
            raise SdNotifyError("NOTIFY_SOCKET: '@' without an abstract socket name")
        return b"\0" + value[1:].encode()
    if not value.startswith("/"):
        raise SdNotifyError(f"NOTIFY_SOCKET: expected an absolute path or '@name', got {value!r}")
    return value


def watchdog_period_s(environ: Mapping[str, str], pid: int) -> float | None:
    """The watchdog timeout from ``$WATCHDOG_USEC`` in seconds, or ``None`` when the watchdog
    is off or addressed to another process (``$WATCHDOG_PID`` set and not ``pid``)."""
    usec = environ.get("WATCHDOG_USEC")
    if not usec:
        return None
    target = environ.get("WATCHDOG_PID")
    if target and target.strip() != str(pid):
        return None
    try:
        value = int(usec)
    except ValueError:
        _logger.warning("WATCHDOG_USEC=%r is not an integer; watchdog pings disabled", usec)
        return None
    return value / 1e6 if value > 0 else None


class SdNotifier:
    """Sends notifications to systemd; every method is a cheap no-op without ``NOTIFY_SOCKET``.

    Sending never raises into the caller (the loop): a failed send is logged once and counted
    in ``errors``. A malformed ``NOTIFY_SOCKET`` raises :class:`SdNotifyError` at construction,
    since that is a deployment mistake worth failing start-up for.
    """

    def __init__(
        self,
        environ: Mapping[str, str] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        env = os.environ if environ is None else environ
        raw = env.get("NOTIFY_SOCKET", "")
        self._address = socket_address(raw) if raw else None
        self._clock = clock
        period = watchdog_period_s(env, os.getpid()) if self._address is not None else None
        self.watchdog_timeout_s = period
        # Ping at a quarter of the timeout: sd_watchdog_enabled(3) asks for at least every half,
        # and pinging exactly at the half leaves no room for the cycle's own period and jitter.
        self._ping_interval = None if period is None else period / 4.0
        self._last_ping: float | None = None
        self._sock: socket.socket | None = None
        self._sock_lock = threading.Lock()  # the loop and the start-up thread both send
        self._ready_sent = False
        self.errors = 0
        self.sent = 0

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def notify(self, *fields: str) -> bool:
        """Send ``KEY=value`` lines in one datagram; returns False when disabled or failed."""
        if self._address is None:
            return False
        for f in fields:
            if "=" not in f or "\n" in f:
                raise ValueError(f"sd_notify field: expected one 'KEY=value' line, got {f!r}")
        try:
            with self._sock_lock:
                if self._sock is None:
                    self._sock = socket.socket(
                        socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
                    )
                sock = self._sock
            sock.sendto("\n".join(fields).encode(), self._address)
        except OSError as err:
            self.errors += 1
            if self.errors == 1:
                _logger.warning(
                    "sd_notify to %r failed: %s (further failures not logged)", self._address, err
                )
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (once; later calls only update STATUS). Call after the first alive cycle."""
        fields = [] if self._ready_sent else ["READY=1"]
        if status is not None:
            fields.append(f"STATUS={_one_line(status)}")
        if not fields:
            return False
        ok = self.notify(*fields)
        self._ready_sent = self._ready_sent or ok
        return ok

    def watchdog(self) -> bool:
        """``WATCHDOG=1`` if a quarter of the watchdog period has passed since the last ping. Call
        it from the loop's alive cycles only; never from a free-running helper thread."""
        if self._ping_interval is None:
            return False
        now = self._clock()
        if self._last_ping is not None and now - self._last_ping < self._ping_interval:
            return False
        ok = self.notify("WATCHDOG=1")
        if ok:
            self._last_ping = now
        return ok

    def status(self, text: str) -> bool:
        """``STATUS=<one line>``, shown by ``systemctl status``."""
        return self.notify(f"STATUS={_one_line(text)}")

    @property
    def is_ready(self) -> bool:
        return self._ready_sent

    def extend_timeout(self, seconds: float, status: str | None = None) -> bool:
        """``EXTEND_TIMEOUT_USEC``: systemd's start (or stop) timeout becomes ``seconds`` from
        now, if that is later than it already is (systemd >= 236)."""
        if not seconds > 0:
            raise ValueError(f"extend_timeout: expected seconds > 0, got {seconds!r}")
        fields = [f"EXTEND_TIMEOUT_USEC={round(seconds * 1e6)}"]
        if status is not None:
            fields.append(f"STATUS={_one_line(status)}")
        return self.notify(*fields)

    def stopping(self, status: str | None = None) -> bool:
        fields = ["STOPPING=1"]
        if status is not None:
            fields.append(f"STATUS={_one_line(status)}")
        return self.notify(*fields)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    return " ".join(text.split())


class StartupExtender:
    """Keeps systemd's start timeout ahead of a slow start-up: every ``interval_s`` until
    :meth:`stop` (call it at ``READY=1``), ``EXTEND_TIMEOUT_USEC`` of ``step_s`` with the current
    phase as ``STATUS=``. It gives up after ``budget_s`` in total, so a start-up that hangs still
    ends in systemd's timeout (a cold numba cache took 100 s on a 2-core PC, 312 s with the machine
    loaded 6x over; warm, seconds).
    This thread only runs before the loop: liveness afterwards is the loop's watchdog alone."""

    def __init__(
        self,
        notifier: SdNotifier,
        *,
        interval_s: float = 10.0,
        step_s: float = 30.0,
        budget_s: float = 600.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0 < interval_s < step_s:
            raise ValueError(f"StartupExtender: expected 0 < interval_s < step_s, got {interval_s}, {step_s}")
        self.notifier = notifier
        self.interval_s = interval_s
        self.step_s = step_s
        self.budget_s = budget_s
        self._clock = clock
        self._phase = "starting"
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self.extensions = 0

    def start(self, phase: str = "starting") -> None:
        """Start extending (no-op without ``NOTIFY_SOCKET``); when already started, a new phase."""
        if self._thread is not None:
            self.phase(phase)
            return
        self._phase = phase
        if not self.notifier.enabled:
            return
        self._thread = threading.Thread(target=self._run, name="sd-notify-startup", daemon=True)
        self._thread.start()

    def phase(self, text: str) -> None:
        """Name what start-up is doing now; sent as ``STATUS=`` with the next extension."""
        self._phase = text
        self.notifier.status(text)

    def stop(self) -> None:
        """No more extensions (cheap, from any thread: the loop calls it at ``READY=1``)."""
        self._done.set()

    def join(self, timeout: float = 1.0) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def _run(self) -> None:
        started = self._clock()
        while not self._done.is_set() and self._clock() - started < self.budget_s:
            if self.notifier.extend_timeout(self.step_s, self._phase):
                self.extensions += 1
            self._done.wait(self.interval_s)
