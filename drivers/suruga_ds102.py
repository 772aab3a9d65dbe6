"""Suruga Seiki DS102 / DS112 stepping-motor controller over RS-232C / USB virtual COM.

Protocol (devices.md §1, from the vendor's Python sample and field notes on FW 4.00): ASCII,
CR both ways, 38400 8N1, no flow control. Set commands are silent; queries answer one line.
Commands chain with ``:`` after ``AXIn:``. The driver keeps ``UNIT 0`` (pulses), so native
steps are integer pulses (``PULS`` must be an integer: ``PULS 500.0000`` moves nothing).

Status: ``SB1?`` 0x40 busy, 0x02/0x04 limit; then ``SB2?`` 0x01 CW / 0x02 CCW hard limit,
0x04 / 0x08 soft limits, 0x03 = stage not connected; ``SB3?`` bit0 = axis present.
The busy bit rises ~0.1 s after GO, so polls within ``busy_grace`` of a motion command count
as moving.

Servo form (option ``servo``): ``"increment"`` (default) — **small incremental moves**: the
displacement ``v * dt`` accumulated since the last one (at most ``v * servo_lead``), as
``PULS n:GO CW|CCW``, once a poll taken after the last GO and its 0.15 s busy-bit grace found
the axis idle (so increments cannot be much shorter than ~0.2 s of travel; an idle reading
from before the GO would stack increments). That idle position is final, so each increment
has a known end: an axis found idle short of it latches a "stuck axis?" fault. A DS102 that
loses its link finishes the increment in flight and stops: at most ``max_velocity *
servo_lead`` of travel (0.3 s of full speed by default: 0.3 mm at the rig's 1 mm/s), within
``servo_lead`` plus the stage's ramps. ``"jog"`` — **jog with speed**:
``AXIn:F0 <pps>:GO CWJ|CCWJ`` on each new velocity, ``AXIn:STOP 1`` for zero (re-issuing
GO CWJ while jogging to change speed is inferred from the manual's command list, not checked
on hardware). A jog runs on at the last speed when the link is lost (the DS102 has no
command timeout), so it is not the default.

Idle check: a refusing DS102 answers ``?`` to the poll's own queries, so no extra probe is
sent (a unit that ignored only set commands would not be noticed while idle).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

from drivers.errors import (
    DeviceError,
    GarbledReplyError,
    NotConfiguredError,
    ProtocolError,
    WrongDeviceError,
)
from drivers.serial_link import SerialLink
from drivers.serial_stage import SerialStageController
from drivers.servo import JogServo
from drivers.stage import AxisConfig, AxisReading

DEVICE = "suruga-ds102"
_INT_REPLY = re.compile(rb"[+-]?\d{1,12}(\.0*)?")
IDENTITY_PREFIX = "SURUGA,DS1"

SB1_LIMIT_CW = 0x02
SB1_LIMIT_CCW = 0x04
SB1_ORIGIN = 0x10
SB1_BUSY = 0x40


# ----------------------------------------------------------------- reply parsers (pure)


def _text(command: str, raw: bytes, device: str) -> str:
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(device, f"reply to {command!r} is not ASCII: {raw!r}") from None
    if not text.isprintable():
        raise ProtocolError(device, f"reply to {command!r} has control bytes: {raw!r}")
    return text.strip()


def parse_identity(raw: bytes, device: str = DEVICE) -> str:
    """``*IDN?`` reply -> identity text (``WrongDeviceError`` unless it starts ``SURUGA,DS1``)."""
    text = _text("*IDN?", raw, device)
    if not text.startswith(IDENTITY_PREFIX):
        msg = f"*IDN? answered {raw!r}, expected a reply starting {IDENTITY_PREFIX!r}"
        raise WrongDeviceError(device, msg)
    return text


def parse_int(command: str, raw: bytes, device: str = DEVICE) -> int:
    """A decimal integer reply (``POS?``, ``SB1?``…). A lone ``?`` is the unit's error reply."""
    stripped = raw.strip()
    if stripped == b"?":
        raise ProtocolError(device, f"controller rejected {command!r} (replied '?')")
    if not _INT_REPLY.fullmatch(stripped):
        raise ProtocolError(device, f"reply to {command!r} is not an integer: {raw!r}")
    return int(stripped.split(b".")[0])


def parse_status_word(command: str, raw: bytes, device: str = DEVICE) -> int:
    """``SBn?`` reply -> status bits (0..255)."""
    value = parse_int(command, raw, device)
    if not 0 <= value <= 0xFF:
        raise ProtocolError(device, f"reply to {command!r} is not a status byte 0..255: {raw!r}")
    return value


def decode_limit(sb2: int, command: str = "SB2?", device: str = DEVICE) -> str | None:
    """``SB2?`` bits -> ``"max"`` (CW) / ``"min"`` (CCW) / None; both hard bits = no stage."""
    if sb2 & 0x03 == 0x03:
        raise DeviceError(device, f"{command} = {sb2}: stage not connected (both limit inputs active)")
    if sb2 & 0x05:
        return "max"
    if sb2 & 0x0A:
        return "min"
    return None


# ----------------------------------------------------------------- driver


class SurugaDs102(SerialStageController):
    """DS102 / DS112. Options: ``baudrate`` (38400), ``timeout`` (s, 0.5), ``origin_type``
    (``MEMSW0`` value written before ``GO ORG``; None keeps the controller's stored one),
    ``servo`` (``"increment"`` / ``"jog"``), ``servo_lead`` (s of travel an increment may
    carry, 0.3)."""

    driver_name = DEVICE
    DEFAULT_CHANNELS = (1, 2)
    busy_grace = 0.15

    def __init__(
        self,
        port: str,
        axes: Mapping[str, AxisConfig] | Iterable[AxisConfig],
        *,
        baudrate: int = 38400,
        timeout: float = 0.5,
        origin_type: int | None = None,
        servo: str = "increment",
        servo_lead: float = 0.3,
        **options: float,
    ) -> None:
        super().__init__(port, axes, **options)
        self._set_servo_form(
            servo,
            servo_lead,
            free=self._settled_axes,
            send=self._send_increment,
            jog=JogServo(start=self._start_jog, halt=self._stop_axis),
            extra_lag=self.busy_grace,  # the next increment also waits for its late busy bit
        )
        for cfg in self.axes.values():
            if not 1 <= cfg.channel <= 6:
                raise ValueError(f"{self.device}: axis {cfg.name} channel {cfg.channel} not in 1..6")
        if origin_type is not None and not 1 <= origin_type <= 12:
            raise ValueError(f"{self.device}: origin_type must be 1..12 (0 means 'do not execute')")
        self.origin_type = origin_type
        self.link = SerialLink(
            self.device, port, baudrate=baudrate, tx_terminator=b"\r", rx_terminator=b"\r", timeout=timeout
        )

    def _ch(self, axis: str) -> int:
        return self.axes[axis].channel

    def _query_int(self, command: str) -> int:
        return parse_int(command, self.link.query(command), self.device)

    # hooks ----------------------------------------------------------------
    def _do_identify(self) -> str:
        try:
            identity = parse_identity(self.link.query("*IDN?"), self.device)
        except GarbledReplyError:
            raise  # noise: the baud rate or the cable, not another device
        except ProtocolError as err:  # wrongly framed text: another device
            raise WrongDeviceError(self.device, f"no DS1xx identity: {err.cause}") from err
        for name, cfg in self.axes.items():
            ch = cfg.channel
            sb3 = parse_status_word(f"AXI{ch}:SB3?", self.link.query(f"AXI{ch}:SB3?"), self.device)
            if not sb3 & 0x01:
                raise NotConfiguredError(self.device, f"axis {name} (AXI{ch}) is not present (SB3? = {sb3})")
            if self._query_int(f"AXI{ch}:UNIT?") != 0:
                self.link.send(f"AXI{ch}:UNIT 0")  # pulses: the driver converts units itself
                if self._query_int(f"AXI{ch}:UNIT?") != 0:
                    raise ProtocolError(self.device, f"AXI{ch}:UNIT 0 did not take effect")
        return identity

    def _do_poll(self, axis: str) -> AxisReading:
        ch = self._ch(axis)
        with self.link.transaction():
            # Status before position: "idle" then guarantees the position read after it is final.
            sb1 = parse_status_word(f"AXI{ch}:SB1?", self.link.query(f"AXI{ch}:SB1?"), self.device)
            self._checkpoint()
            pos = self._query_int(f"AXI{ch}:POS?")
            limit = None
            if sb1 & (SB1_LIMIT_CW | SB1_LIMIT_CCW):
                self._checkpoint()
                sb2 = parse_status_word(f"AXI{ch}:SB2?", self.link.query(f"AXI{ch}:SB2?"), self.device)
                limit = decode_limit(sb2, f"AXI{ch}:SB2?", self.device)
        return AxisReading(pos, bool(sb1 & SB1_BUSY), limit)

    def _do_move_to(self, targets: Mapping[str, int]) -> None:
        for axis, steps in targets.items():
            self.link.send(f"AXI{self._ch(axis)}:GOABS {int(steps)}")

    def _do_move_by(self, deltas: Mapping[str, int]) -> None:
        for axis, steps in deltas.items():
            if steps:
                direction = "CW" if steps > 0 else "CCW"
                self.link.send(f"AXI{self._ch(axis)}:PULS {abs(int(steps))}:GO {direction}")

    # the servo form's DS102 part (drivers.servo) ----------------------------
    def _settled_axes(self, axes: list[str]) -> list[str]:
        # Only after a reading that is idle and later than the last GO plus its busy-bit
        # grace: an older idle reading (round-robin polls) would stack increments.
        return [a for a in axes if self._settled(a)]

    def _send_increment(self, steps: Mapping[str, int]) -> None:
        state = self.state().axes
        self._do_move_by(steps)
        # Its busy bit, too, rises late. That idle reading is final, so the increment's end
        # is known: an axis found idle elsewhere after the grace latches a stuck-axis fault.
        self._mark_commanded(steps, {a: state[a].position_steps + n for a, n in steps.items()})

    def _start_jog(self, axis: str, pps: int, forward: bool) -> None:
        self.link.send(f"AXI{self._ch(axis)}:F0 {pps}:GO {'CWJ' if forward else 'CCWJ'}")

    def _stop_axis(self, axis: str) -> None:
        self.link.send(f"AXI{self._ch(axis)}:STOP 1")

    def _do_stop(self, axes: list[str]) -> None:
        self._servo_form.reset()
        for axis in axes:
            self._stop_axis(axis)

    def _do_emergency_stop(self) -> None:
        self.link.send("STOP 0")
        self._servo_form.reset()

    def _do_home(self, axes: list[str]) -> None:
        for axis in axes:
            ch = self._ch(axis)
            if self.origin_type is not None:
                self.link.send(f"AXI{ch}:MEMSW0 {self.origin_type}")
            self.link.send(f"AXI{ch}:GO ORG")
