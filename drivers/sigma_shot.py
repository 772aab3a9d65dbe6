"""Sigma Koki (OptoSigma) SHOT-302GS / SHOT-304GS / SHOT-702 controllers ("SHOT" command set).

Protocol (devices.md §2, from Sigma Koki's own Python samples, pysigmakoki, nplab and the
Micro-Manager adapter): ASCII, CRLF both ways, 8N1 with RTS/CTS, 9600 baud on 302GS/304GS
(38400 on the 702). Every command answers ``OK``/``NG``; ``M:``/``A:``/``J:`` are armed and
run by ``G:``; ``Q:`` answers the fixed-width status (parsed by offsets, per axis 10
characters ``±%9d`` then ACK1 K/X, ACK2 limits, ACK3 B/R); ``L:E`` is the emergency stop.
Busy (ACK3) is controller-wide, so every axis reports it.

Identity: the SHOT set has no model query, so ``configure`` checks that ``?:V`` answers a
version (``V…``) and ``Q:`` parses for the configured ``axis_count``; anything else (a DS102
on the port, wrongly framed text) is refused as a wrong device; noise, which a wrong baud rate
gives, is a ``GarbledReplyError`` (raised by the link). (Inferred from the sources, not
checked on hardware.)

Limit switches: ACK2 names the axis but not the side; the side is taken from the axis's
last commanded direction (else the sign of its position).

Servo form (option ``servo``): ``"increment"`` (default) — **small incremental moves**: the
displacement ``v * dt`` accumulated since the last one (at most ``v * servo_lead``), as
``M:n±P<k>`` + ``G:`` (``M:W`` for several axes), whenever the controller is not busy (its
busy flag is controller-wide). An unplugged SHOT therefore finishes at most the increment in
flight and stops: at most ``max_velocity * servo_lead`` of travel (0.3 s of full speed by
default: 1.5 deg at the rig's 5 deg/s), within ``servo_lead`` plus the ramps. ``activate``
sets each axis's drive speed (``D:``) to its ``max_velocity`` so an increment runs at least as
fast as commanded. ``"jog"`` — **jog with speed**: on each new velocity
``D:nS<lo>F<pps>R<ms>``, ``J:n±``, ``G:``; zero velocity ``L:n``. A jog runs on after the link
is lost (nothing the host sends can stop it), so it is not the default. Whether a real unit
accepts ``D:`` while jogging is not known.

Idle check: a SHOT answers ``Q:`` even while it refuses commands, so every
``command_probe_interval`` (0.25 s) while nothing moves the driver sends ``L:n`` (a stop of an
axis at rest: no motion) and an ``NG`` latches a fault.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from drivers.errors import GarbledReplyError, ProtocolError, WrongDeviceError
from drivers.serial_link import SerialLink
from drivers.serial_stage import SerialStageController
from drivers.servo import JogServo
from drivers.stage import AxisConfig, AxisReading

DEVICE = "sigma-shot"
_POS_FIELD = re.compile(r"[-+ ] *\d+")
_VERSION = re.compile(r"V\d[\x20-\x7e]{0,40}")


@dataclass(frozen=True)
class ShotStatus:
    """Decoded ``Q:`` line: positions (pulses, per axis), ACK1 command error, per-axis limit
    flags from ACK2, ACK3 busy."""

    positions: tuple[int, ...]
    command_error: bool
    limits: tuple[bool, ...]
    busy: bool


# ----------------------------------------------------------------- reply parsers (pure)


def _ascii(command: str, raw: bytes, device: str) -> str:
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(device, f"reply to {command!r} is not ASCII: {raw!r}") from None
    if not text.isprintable():
        raise ProtocolError(device, f"reply to {command!r} has control bytes: {raw!r}")
    return text


def parse_ack(command: str, raw: bytes, device: str = DEVICE) -> None:
    """``OK`` -> None; ``NG`` or anything else -> ``ProtocolError`` naming the command."""
    if raw == b"OK":
        return
    if raw == b"NG":
        raise ProtocolError(device, f"controller refused {command!r} (NG)")
    raise ProtocolError(device, f"reply to {command!r} is neither OK nor NG: {raw!r}")


def parse_status(raw: bytes, axis_count: int, device: str = DEVICE) -> ShotStatus:
    """Fixed-width ``Q:`` reply for ``axis_count`` (2 or 4) axes -> ``ShotStatus``."""
    text = _ascii("Q:", raw, device)
    width = 11 * axis_count + 5
    if len(text) != width:
        msg = f"Q: reply is {len(text)} characters, expected {width} for {axis_count} axes: {raw!r}"
        raise ProtocolError(device, msg)
    positions = []
    for i in range(axis_count):
        field = text[11 * i : 11 * i + 10]
        sep = text[11 * i + 10]
        if not _POS_FIELD.fullmatch(field) or sep != ",":
            raise ProtocolError(device, f"Q: position field {i + 1} {field!r} is malformed in {raw!r}")
        value = int(field[1:].strip())
        positions.append(-value if field[0] == "-" else value)
    base = 11 * axis_count
    ack1, c1, ack2, c2, ack3 = text[base : base + 5]
    if c1 != "," or c2 != ",":
        raise ProtocolError(device, f"Q: acknowledge fields are not comma separated: {raw!r}")
    if ack1 not in "KX":
        raise ProtocolError(device, f"Q: ACK1 {ack1!r} is not K or X in {raw!r}")
    if ack3 not in "BR":
        raise ProtocolError(device, f"Q: ACK3 {ack3!r} is not B or R in {raw!r}")
    if ack2 == "K":
        mask = 0
    elif axis_count == 2 and ack2 in "LMW":
        mask = {"L": 1, "M": 2, "W": 3}[ack2]
    elif axis_count == 4 and ack2 in "123456789ABCDEF":
        mask = int(ack2, 16)
    else:
        msg = f"Q: ACK2 {ack2!r} is not a limit code for {axis_count} axes in {raw!r}"
        raise ProtocolError(device, msg)
    limits = tuple(bool(mask & (1 << i)) for i in range(axis_count))
    return ShotStatus(tuple(positions), ack1 == "X", limits, ack3 == "B")


def parse_busy(raw: bytes, device: str = DEVICE) -> bool:
    """``!:`` reply: ``B`` -> True, ``R`` -> False."""
    if raw == b"B":
        return True
    if raw == b"R":
        return False
    raise ProtocolError(device, f"reply to '!:' is neither B nor R: {raw!r}")


def parse_version(raw: bytes, device: str = DEVICE) -> str:
    """``?:V`` reply -> version text (``WrongDeviceError`` if it is not ``V<digit>…``)."""
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        text = ""
    if not _VERSION.fullmatch(text):
        raise WrongDeviceError(device, f"'?:V' answered {raw!r}, not a SHOT version string 'V<n>...'")
    return text


def signed_pulses(value: int) -> str:
    """``+P100`` / ``-P100`` as the SHOT move commands write them."""
    return f"{'-' if value < 0 else '+'}P{abs(int(value))}"


# ----------------------------------------------------------------- driver


class SigmaShot(SerialStageController):
    """SHOT-302GS/304GS/702. Options: ``baudrate`` (9600), ``timeout`` (s, 0.5),
    ``axis_count`` (2 or 4), ``accel_ms`` (ramp of jog/speed commands, 100),
    ``min_speed`` (start speed S of ``D:``, pps, 100), ``servo`` (``"increment"`` /
    ``"jog"``), ``servo_lead`` (s of travel an increment may carry, 0.3)."""

    driver_name = DEVICE
    DEFAULT_CHANNELS = (1, 2)
    command_probe_interval = 0.25
    #: the SHOT's largest speed setting (pps), for ``D:``.
    MAX_SPEED_PPS = 500_000

    def __init__(
        self,
        port: str,
        axes: Mapping[str, AxisConfig] | Iterable[AxisConfig],
        *,
        baudrate: int = 9600,
        timeout: float = 0.5,
        axis_count: int = 2,
        accel_ms: int = 100,
        min_speed: int = 100,
        servo: str = "increment",
        servo_lead: float = 0.3,
        **options: float,
    ) -> None:
        super().__init__(port, axes, **options)
        self._set_servo_form(
            servo,
            servo_lead,
            free=self._free_axes,
            send=self._send_increment,
            jog=JogServo(start=self._start_jog, halt=self._stop_axis),
        )
        if axis_count not in (2, 4):
            raise ValueError(f"{self.device}: axis_count must be 2 or 4, got {axis_count!r}")
        for cfg in self.axes.values():
            if cfg.channel > axis_count:
                msg = f"{self.device}: axis {cfg.name} channel {cfg.channel} > axis_count {axis_count}"
                raise ValueError(msg)
        self.axis_count = axis_count
        self.accel_ms = accel_ms
        self.min_speed = min_speed
        self._last_dir: dict[str, int] = dict.fromkeys(self.axes, 0)
        # ACK1 flags the last command's error; until this link sent one, that command was
        # someone else's (a previous client's, or the half-written one the link's bare line
        # ending closed), not a fault of ours.
        self._commanded = False
        self.link = SerialLink(
            self.device,
            port,
            baudrate=baudrate,
            tx_terminator=b"\r\n",
            rx_terminator=b"\r\n",
            timeout=timeout,
            rtscts=True,
        )

    def _cmd(self, command: str) -> None:
        self._commanded = True
        parse_ack(command, self.link.query(command), self.device)

    def _status(self) -> ShotStatus:
        return parse_status(self.link.query("Q:"), self.axis_count, self.device)

    # hooks ----------------------------------------------------------------
    def _do_identify(self) -> str:
        # A text reply that is not SHOT's (wrongly framed, unparsable) means another device;
        # noise (a wrong baud rate) stays a GarbledReplyError, a timeout a timeout.
        self._commanded = False
        try:
            version = parse_version(self.link.query("?:V"), self.device)
            parse_status(self.link.query("Q:"), self.axis_count, self.device)
        except GarbledReplyError:
            raise
        except ProtocolError as err:
            msg = f"not a SHOT controller with {self.axis_count} axes: {err.cause}"
            raise WrongDeviceError(self.device, msg) from err
        return f"SIGMA SHOT {version} ({self.axis_count} axes)"

    def _do_poll_all(self) -> dict[str, AxisReading]:
        status = self._status()  # one Q: line holds every axis
        return {axis: self._reading(axis, status) for axis in self.axes}

    def _do_poll(self, axis: str) -> AxisReading:
        return self._reading(axis, self._status())

    def _reading(self, axis: str, status: ShotStatus) -> AxisReading:
        cfg = self.axes[axis]
        limit = None
        if status.limits[cfg.channel - 1]:
            pos = status.positions[cfg.channel - 1]
            side = self._last_dir[axis] or (1 if pos >= 0 else -1)
            limit = "max" if side > 0 else "min"
        error = None
        if status.command_error and self._commanded:
            error = ProtocolError(self.device, "Q: ACK1 = X: the controller flagged a command error")
        return AxisReading(status.positions[cfg.channel - 1], status.busy, limit, error)

    def _do_move_to(self, targets: Mapping[str, int]) -> None:
        all_configured = {cfg.channel for cfg in self.axes.values()} == set(range(1, self.axis_count + 1))
        if len(targets) == 1 or not all_configured:
            # One axis at a time (an A:W would also drive channels we do not manage).
            for axis, steps in targets.items():
                ch = self.axes[axis].channel
                current = self.state().axes[axis].position_steps
                self._last_dir[axis] = 1 if steps > current else -1
                self._cmd(f"A:{ch}{signed_pulses(steps)}")
                self._cmd("G:")
            return
        # Every channel is ours: all at once with W; axes not commanded are sent their last
        # polled position (so one still moving would stop there).
        state = self.state().axes
        by_ch = {cfg.channel: name for name, cfg in self.axes.items()}
        parts = []
        for ch in range(1, self.axis_count + 1):
            name = by_ch[ch]
            current = state[name].position_steps
            value = targets.get(name, current)
            if name in targets:
                self._last_dir[name] = 1 if value > current else -1
            parts.append(signed_pulses(value))
        self._cmd("A:W" + "".join(parts))
        self._cmd("G:")

    def _do_move_by(self, deltas: Mapping[str, int]) -> None:
        deltas = {a: d for a, d in deltas.items() if d}
        if not deltas:
            return
        for axis, d in deltas.items():
            self._last_dir[axis] = 1 if d > 0 else -1
        if len(deltas) == 1:
            ((axis, steps),) = deltas.items()
            self._cmd(f"M:{self.axes[axis].channel}{signed_pulses(steps)}")
        else:
            by_ch = {cfg.channel: name for name, cfg in self.axes.items()}
            channels = range(1, self.axis_count + 1)
            parts = [signed_pulses(deltas.get(by_ch.get(ch, ""), 0)) for ch in channels]
            self._cmd("M:W" + "".join(parts))
        self._cmd("G:")

    def _do_activate(self) -> None:
        if self.servo != "increment":
            return
        for cfg in self.axes.values():
            pps = cfg.steps_per_unit * cfg.max_velocity
            if math.isfinite(pps):  # increments run at the drive speed: at least max_velocity
                top = max(1, min(self.MAX_SPEED_PPS, math.ceil(pps)))
                self._cmd(f"D:{cfg.channel}S{min(self.min_speed, top)}F{top}R{self.accel_ms}")

    def _do_probe(self) -> None:
        self._cmd(f"L:{next(iter(self.axes.values())).channel}")

    # the servo form's SHOT part (drivers.servo) -----------------------------
    def _free_axes(self, axes: list[str]) -> list[str]:
        # Busy is controller-wide: the next increment waits for this one.
        return [] if any(s.moving for s in self.state().axes.values()) else axes

    def _send_increment(self, steps: Mapping[str, int]) -> None:
        self._do_move_by(steps)
        self._mark_commanded(steps)

    def _start_jog(self, axis: str, pps: int, forward: bool) -> None:
        ch = self.axes[axis].channel
        self._last_dir[axis] = 1 if forward else -1
        self._cmd(f"D:{ch}S{min(self.min_speed, pps)}F{pps}R{self.accel_ms}")
        self._cmd(f"J:{ch}{'+' if forward else '-'}")
        self._cmd("G:")

    def _stop_axis(self, axis: str) -> None:
        self._cmd(f"L:{self.axes[axis].channel}")

    def _do_stop(self, axes: list[str]) -> None:
        self._servo_form.reset()
        for axis in axes:
            self._stop_axis(axis)

    def _do_emergency_stop(self) -> None:
        self._servo_form.reset()
        self._cmd("L:E")

    def _do_home(self, axes: list[str]) -> None:
        for axis in axes:
            self._last_dir[axis] = -1
            self._cmd(f"H:{self.axes[axis].channel}")
