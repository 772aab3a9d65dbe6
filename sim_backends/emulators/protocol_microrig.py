"""pyserial URL handler ``microrig://<name>``: a serial port wired to a registered emulator.

pyserial imports ``<package>.protocol_<scheme>`` for a URL ``<scheme>://``; this package is
added to ``serial.protocol_handler_packages`` by ``transport.install_url_handler()``.
"""

from __future__ import annotations

import numbers
import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from sim_backends.emulators.transport import SCHEME, ReplySchedule, lookup


class Serial(SerialBase):
    """A serial port whose far end is an emulator in this process."""

    def __init__(self, *args, **kwargs) -> None:
        self._schedule: ReplySchedule | None = None
        super().__init__(*args, **kwargs)

    def open(self) -> None:
        if self.is_open:
            raise SerialException("port is already open")
        if self._port is None:
            raise SerialException("port must be configured before it can be used")
        parts = urllib.parse.urlsplit(self._port)
        if parts.scheme != SCHEME or not parts.netloc:
            raise SerialException(f"expected {SCHEME}://<name>, got {self._port!r}")
        emulator = lookup(parts.netloc)
        if emulator is None:
            raise SerialException(f"no emulator registered as {parts.netloc!r}")
        if emulator.faults.disconnected:
            raise SerialException(f"could not open port {self._port}: No such device")
        self._schedule = ReplySchedule(emulator)
        self._reconfigure_port()
        self.is_open = True

    def close(self) -> None:
        self.is_open = False
        self._schedule = None
        super().close()

    def _reconfigure_port(self) -> None:
        if not isinstance(self._baudrate, numbers.Integral) or not 0 < self._baudrate < 2**32:
            raise ValueError(f"invalid baudrate: {self._baudrate!r}")

    def _live(self) -> ReplySchedule:
        if not self.is_open or self._schedule is None:
            raise PortNotOpenError()
        if self._schedule.emulator.faults.disconnected:
            raise SerialException("device disconnected (emulated unplug)")
        return self._schedule

    @property
    def in_waiting(self) -> int:
        return self._live().available()

    def read(self, size: int = 1) -> bytes:
        return self._live().take(size, self._timeout)

    def write(self, data: bytes) -> int:
        data = bytes(data)
        self._live().from_host(data)
        return len(data)

    def reset_input_buffer(self) -> None:
        self._live().clear_input()

    def reset_output_buffer(self) -> None:
        self._live()

    def flush(self) -> None:
        self._live()
