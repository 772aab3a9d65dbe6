"""A connection that has a serial port: framing, one transaction at a time, timeouts, reopen.

The driver owns a ``SerialLink``; the link owns the ``serial.Serial`` (opened with
``serial.serial_for_url``, so a device path, ``socket://host:port`` or an emulator URL all
work). Every exchange runs under one lock, so a reply is never read by the wrong request
(without it a DS102 ``POS?`` reply was misread as ``SB1?`` bits). Stale input is discarded
before each request. Replies are returned as raw bytes without the terminator; decoding and
validation are the reply parsers' job.

Errors: port missing / I/O failure -> ``DisconnectedError``; no byte within ``timeout`` ->
``DeviceTimeoutError``; bytes but no terminator (a truncated reply) -> ``ProtocolError`` naming
the bytes; a reply with bytes no ASCII controller sends (outside printable ASCII, tab, CR,
LF), which is what a wrong baud rate or a bad cable gives -> ``GarbledReplyError``, at once.

``clear_partial_command()`` sends a bare line ending and drops what it provokes, so bytes of a
command a previous client left without its line ending are not glued to the next request.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

import serial

from drivers.errors import DeviceTimeoutError, DisconnectedError, GarbledReplyError, ProtocolError

#: the bytes of a text reply; any other byte in a reply is noise.
_TEXT = bytes(range(0x20, 0x7F)) + b"\t\r\n"


def is_noise(raw: bytes) -> bool:
    """``raw`` holds a byte outside printable ASCII, tab, CR and LF."""
    return bool(raw.translate(None, _TEXT))


class SerialLink:
    """Line-framed request/reply over one serial port.

    Args:
        device: name used in error messages (``"suruga-ds102 /dev/ttyUSB0"``).
        port: device path or pyserial URL.
        baudrate: bits per second (8N1 framing).
        tx_terminator: bytes appended to each command (``b"\\r"``, ``b"\\r\\n"``, ``b" "``).
        rx_terminator: bytes that end each reply line.
        timeout: seconds to wait for a complete reply line.
        rtscts: hardware flow control.
    """

    def __init__(
        self,
        device: str,
        port: str,
        *,
        baudrate: int,
        tx_terminator: bytes,
        rx_terminator: bytes,
        timeout: float = 0.5,
        rtscts: bool = False,
    ) -> None:
        self.device = device
        self.port = port
        self.baudrate = baudrate
        self.tx_terminator = tx_terminator
        self.rx_terminator = rx_terminator
        self.timeout = timeout
        self.rtscts = rtscts
        self._serial: serial.SerialBase | None = None
        self._lock = threading.RLock()
        self._rxbuf = bytearray()

    # ----------------------------------------------------------------- open / close
    @property
    def is_open(self) -> bool:
        return self._serial is not None and self._serial.is_open

    def open(self) -> None:
        """Open the port (``DisconnectedError`` naming the port if it cannot be opened)."""
        with self._lock:
            self.close()
            try:
                self._serial = serial.serial_for_url(
                    self.port,
                    baudrate=self.baudrate,
                    bytesize=serial.EIGHTBITS,
                    parity=serial.PARITY_NONE,
                    stopbits=serial.STOPBITS_ONE,
                    timeout=min(self.timeout, 0.02),
                    write_timeout=self.timeout,
                    rtscts=self.rtscts,
                )
            except (serial.SerialException, OSError, ValueError) as err:
                self._serial = None
                raise DisconnectedError(self.device, f"cannot open port {self.port}: {err}") from err

    def close(self) -> None:
        """Close the port; never raises."""
        with self._lock:
            ser, self._serial = self._serial, None
            if ser is not None:
                with contextlib.suppress(Exception):
                    ser.close()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[SerialLink]:
        """Hold the link for a multi-request sequence (e.g. a poll of several status words)."""
        with self._lock:
            yield self

    # ----------------------------------------------------------------- requests
    def send(self, command: str) -> None:
        """Write one command that has no reply."""
        with self._lock:
            ser = self._require_open()
            self._write(ser, command)

    def send_raw(self, payload: bytes) -> None:
        """Write bytes as they are (no terminator), e.g. a Ctrl-C abort byte."""
        with self._lock:
            ser = self._require_open()
            try:
                ser.write(payload)
                ser.flush()
            except (serial.SerialException, OSError) as err:
                self.close()
                raise DisconnectedError(self.device, f"write of {payload!r} failed: {err}") from err

    def query(self, command: str) -> bytes:
        """Write ``command`` and return the one reply line (terminator stripped)."""
        return self.query_lines(command, 1)[0]

    def query_lines(self, command: str, count: int) -> list[bytes]:
        """Write ``command`` and read ``count`` reply lines."""
        with self._lock:
            ser = self._require_open()
            self._write(ser, command)
            return [self._read_line(ser, command) for _ in range(count)]

    def read_line(self, command: str) -> bytes:
        """Read one more reply line to ``command`` (for replies that come after an ack)."""
        with self._lock:
            return self._read_line(self._require_open(), command)

    def clear_partial_command(self, quiet: float = 0.05) -> None:
        """Send a bare line ending, then drop every byte received until ``quiet`` s pass without
        one (at most ``timeout`` s): a half-written command left in the controller's input by a
        previous client is ended on its own, and its reply (an error, usually) answers nothing."""
        with self._lock:
            ser = self._require_open()
            try:
                self._rxbuf.clear()
                ser.reset_input_buffer()
                ser.write(self.tx_terminator)
                ser.flush()
                deadline = time.monotonic() + self.timeout
                last = time.monotonic()
                while True:
                    now = time.monotonic()
                    if now - last >= quiet or now >= deadline:
                        break
                    if ser.read(max(1, ser.in_waiting)):
                        last = time.monotonic()
            except serial.SerialTimeoutException as err:
                raise DeviceTimeoutError(self.device, f"write of a bare line ending blocked: {err}") from err
            except (serial.SerialException, OSError) as err:
                self.close()
                raise DisconnectedError(self.device, f"write of a bare line ending failed: {err}") from err
            self._rxbuf.clear()

    def _require_open(self) -> serial.SerialBase:
        if self._serial is None or not self._serial.is_open:
            raise DisconnectedError(self.device, f"port {self.port} is not open")
        return self._serial

    def _write(self, ser: serial.SerialBase, command: str) -> None:
        try:
            payload = command.encode("ascii") + self.tx_terminator
        except UnicodeEncodeError as err:
            raise ValueError(f"{self.device}: command {command!r} is not ASCII") from err
        try:
            # A late reply to an earlier request must not answer this one.
            self._rxbuf.clear()
            ser.reset_input_buffer()
            ser.write(payload)
            ser.flush()
        except serial.SerialTimeoutException as err:
            msg = f"write of {command!r} blocked (flow control?): {err}"
            raise DeviceTimeoutError(self.device, msg) from err
        except (serial.SerialException, OSError) as err:
            self.close()
            raise DisconnectedError(self.device, f"write of {command!r} failed: {err}") from err

    def _read_line(self, ser: serial.SerialBase, command: str) -> bytes:
        term = self.rx_terminator
        deadline = time.monotonic() + self.timeout
        try:
            while term not in self._rxbuf:
                if time.monotonic() >= deadline:
                    break
                # The port's own timeout is short (set at open), so this loop keeps the deadline.
                chunk = ser.read(max(1, ser.in_waiting))
                if chunk:
                    self._rxbuf += chunk
                    if len(self._rxbuf) > 4096:
                        head = bytes(self._rxbuf[:64])
                        noise = is_noise(self._rxbuf)
                        self._rxbuf.clear()
                        if noise:
                            raise self._garbled(command, head + b"...")
                        msg = f"reply to {command!r} exceeds 4096 bytes: {head!r}..."
                        raise ProtocolError(self.device, msg)
        except (serial.SerialException, OSError) as err:
            self.close()
            raise DisconnectedError(self.device, f"read of the reply to {command!r} failed: {err}") from err
        index = self._rxbuf.find(term)
        if index >= 0:
            line = bytes(self._rxbuf[:index])
            del self._rxbuf[: index + len(term)]
            if is_noise(line):
                raise self._garbled(command, line)
            return line
        if self._rxbuf:
            partial = bytes(self._rxbuf)
            self._rxbuf.clear()
            if is_noise(partial):
                raise self._garbled(command, partial)
            raise ProtocolError(
                self.device, f"truncated reply to {command!r}: {partial!r} without terminator {term!r}"
            )
        raise DeviceTimeoutError(self.device, f"no reply to {command!r} within {self.timeout:g} s")

    def _garbled(self, command: str, raw: bytes) -> GarbledReplyError:
        self._rxbuf.clear()  # the rest of a noisy burst would answer the next request
        msg = (
            f"reply to {command!r} is noise at {self.baudrate} baud"
            f" (check the baud rate and cable): {raw!r}"
        )
        return GarbledReplyError(self.device, msg)
