"""A hand-written ``sd_notify(3)`` client (no libsystemd): tells systemd the daemon is ready,
alive, what it is doing and that it is stopping.

Protocol: one ``AF_UNIX`` datagram of newline-separated ``KEY=value`` lines to the socket named
by ``$NOTIFY_SOCKET``; a leading ``@`` names an abstract socket (the ``@`` becomes a NUL byte).
When ``NOTIFY_SOCKET`` is unset (not run by systemd, or in tests) every call is a no-op.

Contract with the loop (see ``deploy/microrig.service``, ``Type=notify`` + ``WatchdogSec=``):
``ready()`` once after the first *healthy* cycle, ``watchdog()`` only from healthy cycles (so a
stuck or faulty loop lets the watchdog fire and systemd restarts the service), ``status(text)``
on mode changes, ``stopping()`` at shutdown. ``watchdog()`` rate-limits itself to half the
``$WATCHDOG_USEC`` period, so calling it every cycle costs a clock read.
"""

from __future__ import annotations

import logging
import os
import socket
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
        # Ping at half the timeout, as sd_watchdog_enabled(3) recommends.
        self._ping_interval = None if period is None else period / 2.0
        self._last_ping: float | None = None
        self._sock: socket.socket | None = None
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
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto("\n".join(fields).encode(), self._address)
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
        """``READY=1`` (once; later calls only update STATUS). Call after the first healthy cycle."""
        fields = [] if self._ready_sent else ["READY=1"]
        if status is not None:
            fields.append(f"STATUS={_one_line(status)}")
        if not fields:
            return False
        ok = self.notify(*fields)
        self._ready_sent = self._ready_sent or ok
        return ok

    def watchdog(self) -> bool:
        """``WATCHDOG=1`` if half the watchdog period has passed since the last ping. Call it
        from healthy cycles only; never from a free-running helper thread."""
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
