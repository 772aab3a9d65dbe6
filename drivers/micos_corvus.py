"""PI miCos Corvus (Venus-1/2) multi-axis controller in host mode.

Protocol (devices.md §3, from the Micro-Manager adapter, pystages, comet and the EPICS
protocol file): postfix language, parameters before the word (``1.5 0 0 rmove``); in host
mode (``0 mode``) every command is terminated by a space, replies end with CRLF; 57600 8N1.
``st`` bit0 = busy (controller-wide); ``ge`` pops one error code (table below).

Units: the driver sets ``1 <axis> setunit`` (µm) and fixes the native step at **1 nm**, so
``AxisConfig.steps_per_unit`` of a Corvus axis is 1e9 steps/m. Soft limits come from the
rig config; the controller's working range (``getlimit``) is read at configure and used to
tell which limit an axis stopped at.

Servo form: **small incremental moves**. A Corvus queues a move sent while one is running and
blocks its interpreter until then (so polling would stall); the driver therefore sends the
displacement ``v * dt`` accumulated since the last increment, as one ``rmove``, only when the
last poll showed the controller idle. The mean speed equals the commanded velocity as long as
the stage's own speed exceeds it. Per-axis stop does not exist: ``abort`` stops all axes;
the emergency stop is the Ctrl-C byte 0x03. Safety bound: an increment carries at most
``v * servo_lead`` and goes out only when the controller is idle, so a Corvus that loses its
link finishes that one move and stops: at most ``max_velocity * servo_lead`` of travel (0.5 s
of full speed by default: 0.5 mm at the rig's 1 mm/s), within ``servo_lead`` plus the ramps.

Idle check: ``ge`` reports refused commands only when commands are sent, so every
``command_probe_interval`` (0.25 s) while nothing moves the driver re-sends ``1 <ch> setunit``
(the unit it already set: no change) and the next poll's ``ge`` latches its error code.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping

from drivers.errors import DeviceError, GarbledReplyError, LimitError, ProtocolError, WrongDeviceError
from drivers.serial_link import SerialLink
from drivers.serial_stage import SerialStageController
from drivers.stage import AxisConfig, AxisReading

DEVICE = "micos-corvus"
NM_PER_UM = 1000.0

#: Corvus error codes (comet's Corvus TT driver).
CORVUS_ERRORS: dict[int, str] = {
    1001: "wrong parameter",
    1002: "not enough parameters on the stack",
    1003: "not enough parameters on the stack",
    1004: "move stopped at a working-range limit",
    1007: "parameter range exceeded",
    1008: "not enough parameters on the stack",
    1009: "stack full",
    1010: "parameter memory full",
    1015: "target outside the working range (limit)",
    2000: "unknown command",
}
_LIMIT_CODES = (1004, 1015)
_INT = re.compile(rb"[+-]?\d{1,10}")
_FLOAT = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d{1,3})?")


# ----------------------------------------------------------------- reply parsers (pure)


def _ascii(command: str, raw: bytes, device: str) -> str:
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(device, f"reply to {command!r} is not ASCII: {raw!r}") from None
    if not text.isprintable():
        raise ProtocolError(device, f"reply to {command!r} has control bytes: {raw!r}")
    return text.strip()


def parse_int(command: str, raw: bytes, device: str = DEVICE) -> int:
    """An integer reply (``st``, ``ge``, ``getdim``)."""
    stripped = raw.strip()
    if not _INT.fullmatch(stripped):
        raise ProtocolError(device, f"reply to {command!r} is not an integer: {raw!r}")
    return int(stripped)


def parse_floats(command: str, raw: bytes, count: int, device: str = DEVICE) -> tuple[float, ...]:
    """``count`` blank-separated decimal numbers (``pos``, ``getlimit`` lines)."""
    fields = _ascii(command, raw, device).split()
    if len(fields) != count or not all(_FLOAT.fullmatch(f) for f in fields):
        raise ProtocolError(device, f"reply to {command!r} is not {count} numbers: {raw!r}")
    values = tuple(float(f) for f in fields)
    if not all(math.isfinite(v) for v in values):
        raise ProtocolError(device, f"reply to {command!r} has a non-finite number: {raw!r}")
    return values


def parse_identity(raw: bytes, device: str = DEVICE) -> str:
    """``identify`` reply -> text (``WrongDeviceError`` unless it names a Corvus)."""
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        text = ""
    if not text.isprintable() or not text.lower().startswith("corvus"):
        msg = f"'identify' answered {raw!r}, expected a reply starting 'Corvus'"
        raise WrongDeviceError(device, msg)
    return text


def error_for_code(code: int, device: str = DEVICE) -> DeviceError | None:
    """``ge`` code -> the typed error (``LimitError`` for working-range codes), None for 0."""
    if code == 0:
        return None
    meaning = CORVUS_ERRORS.get(code, "undocumented error code")
    cls = LimitError if code in _LIMIT_CODES else ProtocolError
    return cls(device, f"controller error {code}: {meaning}")


# ----------------------------------------------------------------- driver


class MicosCorvus(SerialStageController):
    """Corvus / Corvus eco. Options: ``baudrate`` (57600), ``timeout`` (s, 0.5),
    ``servo_lead`` (s, 0.5: the most displacement ``v * servo_lead`` an increment may carry)."""

    driver_name = DEVICE
    DEFAULT_CHANNELS = (1, 2, 3)
    arrival_tolerance_steps = 10  # nm: the controller's float positions are rounded
    command_probe_interval = 0.25

    def __init__(
        self,
        port: str,
        axes: Mapping[str, AxisConfig] | Iterable[AxisConfig],
        *,
        baudrate: int = 57600,
        timeout: float = 0.5,
        servo_lead: float = 0.5,
        **options: float,
    ) -> None:
        super().__init__(port, axes, **options)
        for cfg in self.axes.values():
            if not 1 <= cfg.channel <= 3:
                raise ValueError(f"{self.device}: axis {cfg.name} channel {cfg.channel} not in 1..3")
        self.servo_lead = servo_lead
        # A Corvus has no jog. An increment is the bare relative move, left unmarked:
        # ``_do_move_by`` raises the busy flag that holds back the next one.
        self._set_servo_form("increment", servo_lead, free=self._free_axes, send=self._do_move_by)
        self.dim = 3
        self._range_nm: dict[int, tuple[float, float]] = {}
        self._controller_busy = False
        self._last_nm: tuple[float, ...] = ()  # every channel's position at the last poll (nm)
        self.link = SerialLink(
            self.device, port, baudrate=baudrate, tx_terminator=b" ", rx_terminator=b"\r\n", timeout=timeout
        )

    def _query_int(self, command: str) -> int:
        return parse_int(command, self.link.query(command), self.device)

    def _vector_um(self, values_nm: Mapping[int, float]) -> str:
        return " ".join(f"{values_nm.get(ch, 0.0) / NM_PER_UM:.4f}" for ch in range(1, self.dim + 1))

    # hooks ----------------------------------------------------------------
    def _do_identify(self) -> str:
        self.link.send("0 mode")  # host mode: space-terminated commands, no prompt
        try:
            identity = parse_identity(self.link.query("identify"), self.device)
        except GarbledReplyError:
            raise  # noise: the baud rate or the cable, not another device
        except ProtocolError as err:  # wrongly framed text: another device
            raise WrongDeviceError(self.device, f"no Corvus identity: {err.cause}") from err
        self.dim = self._query_int("getdim")
        if not 1 <= self.dim <= 3:
            raise ProtocolError(self.device, f"getdim answered {self.dim}, expected 1..3")
        for cfg in self.axes.values():
            if cfg.channel > self.dim:
                msg = f"axis {cfg.name} channel {cfg.channel} > controller dim {self.dim}"
                raise WrongDeviceError(self.device, msg)
        for ch in range(1, self.dim + 1):
            self.link.send(f"1 {ch} setunit")
        units = parse_floats("-1 getunit", self.link.query("-1 getunit"), self.dim, self.device)
        if any(u != 1 for u in units):
            raise ProtocolError(self.device, f"setunit to µm did not take effect: -1 getunit = {units}")
        for _ in range(20):  # drain stale error codes from before we connected
            if self._query_int("ge") == 0:
                break
        lines = self.link.query_lines("getlimit", self.dim)
        for ch, line in enumerate(lines, start=1):
            lo, hi = parse_floats("getlimit", line, 2, self.device)
            if lo < hi:  # an empty range (absent axis, unmeasured) tells nothing about limits
                self._range_nm[ch] = (lo * NM_PER_UM, hi * NM_PER_UM)
        return identity

    def _do_poll_all(self) -> dict[str, AxisReading]:
        # ``pos`` answers every axis and ``st`` / ``ge`` are controller-wide: one poll for all.
        with self.link.transaction():
            # Status before position: "idle" then guarantees the position read after it is final.
            status = self._query_int("st")
            self._checkpoint()
            positions = parse_floats("pos", self.link.query("pos"), self.dim, self.device)
            self._last_nm = tuple(p * NM_PER_UM for p in positions)
            self._checkpoint()
            error = error_for_code(self._query_int("ge"), self.device)
        self._controller_busy = bool(status & 0x01)
        readings = {}
        for n, axis in enumerate(self.axes):
            readings[axis] = self._reading(axis, positions, error if n == 0 else None)
        return readings

    def _do_poll(self, axis: str) -> AxisReading:
        return self._do_poll_all()[axis]

    def _reading(self, axis: str, positions: tuple[float, ...], error: DeviceError | None) -> AxisReading:
        ch = self.axes[axis].channel
        pos_nm = positions[ch - 1] * NM_PER_UM
        limit = None
        lo, hi = self._range_nm.get(ch, (-math.inf, math.inf))
        if pos_nm >= hi - self.arrival_tolerance_steps:
            limit = "max"
        elif pos_nm <= lo + self.arrival_tolerance_steps:
            limit = "min"
        return AxisReading(round(pos_nm), self._controller_busy, limit, error)

    def _do_move_to(self, targets: Mapping[str, int]) -> None:
        # ``move`` takes every dimension: channels we do not manage (and configured axes not
        # commanded) are sent where the last poll saw them, so they stay put.
        by_ch = dict(enumerate(self._last_nm, start=1))
        for name, cfg in self.axes.items():
            if name in targets:
                by_ch[cfg.channel] = float(targets[name])
        self.link.send(f"{self._vector_um(by_ch)} move")
        self._controller_busy = True

    def _do_move_by(self, deltas: Mapping[str, int]) -> None:
        if not any(deltas.values()):
            return
        vector = {self.axes[name].channel: float(d) for name, d in deltas.items()}
        self.link.send(f"{self._vector_um(vector)} rmove")
        self._controller_busy = True

    def _free_axes(self, axes: list[str]) -> list[str]:
        # The servo form's Corvus part (drivers.servo): busy is controller-wide, and a move
        # sent now would block the interpreter until the running one ends.
        return [] if self._controller_busy else axes

    def _do_stop(self, axes: list[str]) -> None:
        self.link.send("abort")
        self._servo_form.reset()

    def _do_emergency_stop(self) -> None:
        self.link.send_raw(b"\x03")
        self._servo_form.reset()

    def _do_probe(self) -> None:
        self.link.send(f"1 {next(iter(self.axes.values())).channel} setunit")

    def _do_home(self, axes: list[str]) -> None:
        for axis in axes:
            self.link.send(f"{self.axes[axis].channel} ncal")
