"""CiA 402 drives over CAN (CANopen), as a :class:`~drivers.stage.StageController`.

One CANopen node per axis: ``AxisConfig.channel`` is the node id (1..127); ``port`` is the
python-can channel (``can0`` for SocketCAN, any name with ``interface="virtual"`` in tests).
``steps_per_unit`` is the drive's position counts per metre (or radian).

Transport decision: ``canopen.RemoteNode`` for NMT and the SDO client, every object accessed by
expedited SDO with our own object table (:data:`OBJECTS`), no EDS file and no PDO mapping.
Why not ``canopen.profiles.p402.BaseNode402``: it reads the drive's PDO configuration at set-up
and mixes PDO and SDO paths with fixed internal timeouts (0.4 s per state step), which hides
the handshake we need to see and test; our SDO-only form is a few round trips per poll
(statusword, position, inputs; ~1 ms each at 1 Mbit/s), affordable at 50 Hz for the one or two
drives a rig bus carries. PDO mapping (RPDO 0x6040/0x607A/0x60FF, TPDO 0x6041/0x6064) is the
next step if a bus ever carries more axes.

Sequence (per node):

* configure: identity ``0x1000`` device type (low 16 bits must be 402) and ``0x1018``
  vendor id / product code / revision / serial (checked against the expected ones when given:
  ``WrongDeviceError``), then NMT start (OPERATIONAL).
* activate: fault reset (``0x6040 = 0x0000`` then ``0x0080``, a rising edge of bit 7) if the
  drive is in FAULT, modes of operation ``0x6060 = 1`` (profile position) confirmed in
  ``0x6061`` (written before enabling: some drives refuse the walk otherwise, canopen issue
  178), then 0x0006 shutdown → 0x0007 switch on → 0x000F enable operation, each step waiting
  for the statusword state (``(sw & mask) == value``, :data:`STATES`).
* move_to / move_by: ``0x6081`` profile velocity (from ``AxisConfig.max_velocity``),
  ``0x607A`` target (absolute; ``move_by`` targets are computed here from the last target, so
  the drive's relative-positioning option code 0x60F2 does not matter), controlword
  ``0x003F`` (bit 4 new set-point, bit 5 change immediately), wait statusword bit 12
  (set-point acknowledge), controlword ``0x000F`` (bit 4 back to 0). Statusword bit 10 = target
  reached (= idle), bit 13 = following error (a fault).
* command_velocity (the 50 Hz servo form): profile velocity mode ``0x6060 = 3`` and target
  velocity ``0x60FF``; moving while ``0x606C`` velocity actual is non-zero. A velocity runs
  until the next command, so a lost bus is bounded by the drive itself: at activate each
  drive gets ``0x6007 = 3`` (abort connection: quick stop) and ``0x1016:1`` consumer
  heartbeat time = ``heartbeat_timeout`` (0.1 s) for the host's node ``host_node_id``, whose
  heartbeat (``0x700 + id``, state 0x05) the driver sends every quarter of it. A drive that
  hears no heartbeat for 0.1 s quick-stops: at most ``v * heartbeat_timeout`` of travel plus
  its quick-stop ramp (CiA 301 heartbeat consumer, CiA 402 0x6007; from the standards, not
  checked on a vendor's drive).
* stop (enabled drives only): profile position → controlword halt (bit 8, ``0x010F``,
  decelerates with the profile deceleration); profile velocity → ``0x60FF = 0``.
* deactivate: ``0x0006`` shutdown (power stage off), or ``0x0000`` disable voltage from QUICK
  STOP ACTIVE, which has no shutdown transition.
* emergency_stop: controlword ``0x0002`` (quick stop) on every node → QUICK STOP ACTIVE. The
  next motion command re-enables the drive (disable voltage, then the walk above).
* home (only when asked): ``0x6098`` homing method (option ``homing_method``), ``0x6060 = 6``,
  controlword ``0x001F`` (bit 4 starts homing); done when statusword bit 12 (homing attained)
  and bit 10 are set, bit 13 = homing error.
* EMCY (0x80 + node id) messages latch the axis's fault as soon as they arrive.
* poll: ``0x6041`` statusword, ``0x6064`` position actual, ``0x60FD`` digital inputs (bit 0
  negative limit switch, bit 1 positive); in FAULT the error code ``0x603F`` is read and
  reported as the axis's error. A drive in FAULT stays refused until ``deactivate()`` +
  ``activate()`` resets it: faults are never reset behind the operator's back.
"""

from __future__ import annotations

import enum
import logging
import math
import struct
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from drivers.errors import (
    DeviceError,
    DeviceTimeoutError,
    DisconnectedError,
    NotConfiguredError,
    ProtocolError,
    WrongDeviceError,
)
from drivers.stage import AxisConfig, AxisReading, LimitSide, StageController

log = logging.getLogger(__name__)

# ---------------------------------------------------------------------- the object table
#: (index, subindex) -> (name, struct format, little-endian). Shared with the emulator.
OBJECTS: dict[tuple[int, int], tuple[str, str]] = {
    (0x1000, 0): ("device type", "<I"),
    (0x1018, 1): ("vendor id", "<I"),
    (0x1018, 2): ("product code", "<I"),
    (0x1018, 3): ("revision number", "<I"),
    (0x1018, 4): ("serial number", "<I"),
    (0x1016, 1): ("consumer heartbeat time", "<I"),
    (0x6007, 0): ("abort connection option code", "<h"),
    (0x603F, 0): ("error code", "<H"),
    (0x6040, 0): ("controlword", "<H"),
    (0x6041, 0): ("statusword", "<H"),
    (0x605A, 0): ("quick stop option code", "<h"),
    (0x6060, 0): ("modes of operation", "<b"),
    (0x6061, 0): ("modes of operation display", "<b"),
    (0x6064, 0): ("position actual value", "<i"),
    (0x6065, 0): ("following error window", "<I"),
    (0x606C, 0): ("velocity actual value", "<i"),
    (0x607A, 0): ("target position", "<i"),
    (0x6081, 0): ("profile velocity", "<I"),
    (0x6083, 0): ("profile acceleration", "<I"),
    (0x6084, 0): ("profile deceleration", "<I"),
    (0x6098, 0): ("homing method", "<b"),
    (0x60FD, 0): ("digital inputs", "<I"),
    (0x60FF, 0): ("target velocity", "<i"),
    (0x6502, 0): ("supported drive modes", "<I"),
}

DEVICE_PROFILE_402 = 402
#: CiA 402 error code of a following error (0x603F / EMCY).
FOLLOWING_ERROR_CODE = 0x8611

#: 0x6007 abort connection option code: quick stop when the host's heartbeat is lost.
ABORT_CONNECTION_QUICK_STOP = 3

# Controlword commands (bits 0..3 and 7).
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080
# Controlword operation-mode bits.
CW_NEW_SET_POINT = 1 << 4  # profile position: new set-point; homing: start
CW_CHANGE_IMMEDIATELY = 1 << 5
CW_RELATIVE = 1 << 6
CW_HALT = 1 << 8

# Statusword bits.
SW_FAULT = 1 << 3
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_OP_BIT12 = 1 << 12  # PP: set-point acknowledge; homing: homing attained; PV: speed = 0
SW_OP_BIT13 = 1 << 13  # PP: following error; homing: homing error; PV: max slippage

# Modes of operation.
MODE_PROFILE_POSITION = 1
MODE_PROFILE_VELOCITY = 3
MODE_HOMING = 6

INPUT_NEGATIVE_LIMIT = 1 << 0
INPUT_POSITIVE_LIMIT = 1 << 1


class DriveState(enum.Enum):
    """The CiA 402 power state machine states."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


#: Statusword decoding: state -> (mask, value). Order matters only for readability; the masks
#: make the states mutually exclusive.
STATES: dict[DriveState, tuple[int, int]] = {
    DriveState.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    DriveState.SWITCH_ON_DISABLED: (0x4F, 0x40),
    DriveState.READY_TO_SWITCH_ON: (0x6F, 0x21),
    DriveState.SWITCHED_ON: (0x6F, 0x23),
    DriveState.OPERATION_ENABLED: (0x6F, 0x27),
    DriveState.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    DriveState.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    DriveState.FAULT: (0x4F, 0x08),
}

#: The statusword value each state shows (voltage-enabled bit 4 left to the drive), for the
#: emulator and tests: the inverse of :data:`STATES`.
STATE_BITS: dict[DriveState, int] = {state: value for state, (_mask, value) in STATES.items()}
STATE_BITS[DriveState.READY_TO_SWITCH_ON] |= 0x10 | 0x20
STATE_BITS[DriveState.SWITCHED_ON] |= 0x10
STATE_BITS[DriveState.OPERATION_ENABLED] |= 0x10


@dataclass(frozen=True)
class Statusword:
    """A decoded 0x6041 statusword."""

    raw: int
    state: DriveState | None
    target_reached: bool
    bit12: bool  # set-point acknowledge (PP) / homing attained (homing) / speed zero (PV)
    bit13: bool  # following error (PP) / homing error (homing)
    warning: bool
    remote: bool
    internal_limit: bool

    @property
    def fault(self) -> bool:
        return self.state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)


def decode_statusword(raw: int) -> Statusword:
    state = next((s for s, (mask, value) in STATES.items() if raw & mask == value), None)
    return Statusword(
        raw=raw,
        state=state,
        target_reached=bool(raw & SW_TARGET_REACHED),
        bit12=bool(raw & SW_OP_BIT12),
        bit13=bool(raw & SW_OP_BIT13),
        warning=bool(raw & SW_WARNING),
        remote=bool(raw & SW_REMOTE),
        internal_limit=bool(raw & SW_INTERNAL_LIMIT),
    )


def pack(index: int, subindex: int, value: int) -> bytes:
    name, fmt = OBJECTS[(index, subindex)]
    try:
        return struct.pack(fmt, value)
    except struct.error as err:
        raise ValueError(f"0x{index:04X}:{subindex} {name}: {value!r} does not fit {fmt}") from err


def unpack(index: int, subindex: int, data: bytes) -> int:
    name, fmt = OBJECTS[(index, subindex)]
    size = struct.calcsize(fmt)
    if len(data) < size:
        raise ValueError(f"0x{index:04X}:{subindex} {name}: {len(data)} bytes, expected {size}")
    return struct.unpack(fmt, bytes(data[:size]))[0]


@dataclass(frozen=True)
class DriveIdentity:
    device_type: int
    vendor_id: int
    product_code: int
    revision: int
    serial: int

    def __str__(self) -> str:
        return (
            f"CiA {self.device_type & 0xFFFF} vendor 0x{self.vendor_id:08X} "
            f"product 0x{self.product_code:08X} rev 0x{self.revision:08X} serial {self.serial}"
        )


# ---------------------------------------------------------------------- the driver
class Cia402(StageController):
    """CiA 402 profile-position drives on one CAN bus (see module docstring).

    Options:
        interface: python-can interface (``"socketcan"``; ``"virtual"`` for tests).
        bitrate: bus bitrate (bit/s) for interfaces that set it.
        vendor_id, product_code: expected 0x1018 values (checked when given), for every node.
        serials: expected 0x1018:4 serial number per axis name.
        homing_method: 0x6098 value used by ``home()`` (e.g. 17/18 limit switch, 35/37 current
            position); ``home()`` refuses without it.
        sdo_timeout: SDO response timeout (s); handshake_timeout: per state/ack step (s).
        heartbeat_timeout: the drives' consumer heartbeat time (s, 0.1; None: no heartbeat):
            the host sends a heartbeat as node ``host_node_id`` (127) every quarter of it, and
            a drive that misses it that long quick-stops by itself (0x6007 = 3).
    """

    driver_name = "cia402"
    DEFAULT_CHANNELS = (1,)

    def __init__(
        self,
        port: str,
        axes: Mapping[str, AxisConfig] | Iterable[AxisConfig],
        *,
        interface: str = "socketcan",
        bitrate: int | None = None,
        vendor_id: int | None = None,
        product_code: int | None = None,
        serials: Mapping[str, int] | None = None,
        homing_method: int | None = None,
        sdo_timeout: float = 0.1,
        handshake_timeout: float = 0.5,
        heartbeat_timeout: float | None = 0.1,
        host_node_id: int = 127,
        **options: Any,
    ) -> None:
        super().__init__(port, axes, **options)
        if heartbeat_timeout is not None and not 0.001 <= heartbeat_timeout <= 65.535:
            raise ValueError(f"heartbeat_timeout must be 0.001..65.535 s or None, got {heartbeat_timeout!r}")
        if not 1 <= host_node_id <= 127 or host_node_id in {c.channel for c in self.axes.values()}:
            raise ValueError(f"host_node_id must be 1..127 and not a drive's node id, got {host_node_id!r}")
        self.heartbeat_timeout = heartbeat_timeout
        self.host_node_id = host_node_id
        self._heartbeat: Any = None
        for cfg in self.axes.values():
            if not 1 <= cfg.channel <= 127:
                raise ValueError(
                    f"axis {cfg.name!r}: CANopen node id (channel) must be 1..127, got {cfg.channel}"
                )
        self.interface = interface
        self.bitrate = bitrate
        self.vendor_id = vendor_id
        self.product_code = product_code
        self.serials = dict(serials or {})
        unknown = set(self.serials) - set(self.axes)
        if unknown:
            raise ValueError(f"serials given for unknown axes {sorted(unknown)}")
        self.homing_method = homing_method
        self.sdo_timeout = sdo_timeout
        self.handshake_timeout = handshake_timeout
        self.device = f"cia402 {interface}:{port}"
        self._network: Any = None
        self._nodes: dict[str, Any] = {}
        self._mode: dict[str, int | None] = dict.fromkeys(self.axes)
        self._identities: dict[str, DriveIdentity] = {}

    # ------------------------------------------------------------------ SDO primitives
    def _label(self, axis: str) -> str:
        return f"axis {axis} (node {self.axes[axis].channel})"

    def read(self, axis: str, index: int, subindex: int = 0) -> int:
        """SDO upload of one object of the table (worker thread / configure only)."""
        import canopen

        try:
            data = self._nodes[axis].sdo.upload(index, subindex)
        except canopen.SdoCommunicationError as err:
            raise DeviceTimeoutError(
                self.device, f"{self._label(axis)}: no SDO reply reading 0x{index:04X}:{subindex} ({err})"
            ) from err
        except canopen.SdoAbortedError as err:
            raise ProtocolError(
                self.device, f"{self._label(axis)}: SDO abort reading 0x{index:04X}:{subindex}: {err}"
            ) from err
        except KeyError as err:
            raise NotConfiguredError(self.device, f"{self._label(axis)}: bus not open") from err
        try:
            return unpack(index, subindex, data)
        except ValueError as err:
            raise ProtocolError(self.device, f"{self._label(axis)}: {err}") from err

    def write(self, axis: str, index: int, subindex: int, value: int) -> None:
        """SDO download of one object of the table."""
        import canopen

        data = pack(index, subindex, value)
        try:
            self._nodes[axis].sdo.download(index, subindex, data)
        except canopen.SdoCommunicationError as err:
            raise DeviceTimeoutError(
                self.device, f"{self._label(axis)}: no SDO reply writing 0x{index:04X}:{subindex} ({err})"
            ) from err
        except canopen.SdoAbortedError as err:
            raise ProtocolError(
                self.device, f"{self._label(axis)}: SDO abort writing 0x{index:04X}:{subindex}: {err}"
            ) from err
        except KeyError as err:
            raise NotConfiguredError(self.device, f"{self._label(axis)}: bus not open") from err

    def statusword(self, axis: str) -> Statusword:
        return decode_statusword(self.read(axis, 0x6041))

    def _wait(self, axis: str, what: str, ok: Callable[[Statusword], bool]) -> Statusword:
        deadline = time.monotonic() + self.handshake_timeout
        while True:
            sw = self.statusword(axis)
            if ok(sw):
                return sw
            if time.monotonic() > deadline:
                state = sw.state.value if sw.state else f"unknown (0x{sw.raw:04X})"
                raise DeviceTimeoutError(
                    self.device,
                    f"{self._label(axis)}: waited {self.handshake_timeout:g} s for {what}; "
                    f"statusword 0x{sw.raw:04X} = {state}",
                )
            time.sleep(0.001)

    def _wait_state(self, axis: str, state: DriveState) -> Statusword:
        return self._wait(axis, state.value, lambda sw: sw.state is state)

    # ------------------------------------------------------------------ state machine
    def _fault_text(self, axis: str, sw: Statusword) -> str:
        try:
            code = self.read(axis, 0x603F)
        except DeviceError:
            code = None
        extra = " (following error)" if sw.bit13 else ""
        where = f"error code 0x{code:04X}" if code is not None else "error code unreadable"
        return f"{self._label(axis)}: drive FAULT, {where}{extra}"

    def _set_mode(self, axis: str, mode: int) -> None:
        if self._mode[axis] == mode:
            return
        self.write(axis, 0x6060, 0, mode)
        deadline = time.monotonic() + self.handshake_timeout
        while self.read(axis, 0x6061) != mode:
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(
                    self.device, f"{self._label(axis)}: mode {mode} not confirmed in 0x6061"
                )
            time.sleep(0.001)
        self._mode[axis] = mode

    def enable(self, axis: str, *, reset_fault: bool) -> None:
        """Walk the state machine to OPERATION ENABLED (worker thread / activate only)."""
        sw = self.statusword(axis)
        if sw.fault:
            if not reset_fault:
                raise DeviceError(
                    self.device, self._fault_text(axis, sw) + "; deactivate() and activate() to reset it"
                )
            log.warning("%s: resetting %s", self.device, self._fault_text(axis, sw))
            self.write(axis, 0x6040, 0, CW_DISABLE_VOLTAGE)
            self.write(axis, 0x6040, 0, CW_FAULT_RESET)
            sw = self._wait(axis, "fault reset", lambda s: not s.fault)
        if sw.state is DriveState.OPERATION_ENABLED:
            return
        if sw.state is DriveState.QUICK_STOP_ACTIVE:
            self.write(axis, 0x6040, 0, CW_DISABLE_VOLTAGE)
            sw = self._wait_state(axis, DriveState.SWITCH_ON_DISABLED)
        if sw.state is DriveState.NOT_READY_TO_SWITCH_ON:
            sw = self._wait_state(axis, DriveState.SWITCH_ON_DISABLED)
        steps = [
            (DriveState.SWITCH_ON_DISABLED, CW_SHUTDOWN, DriveState.READY_TO_SWITCH_ON),
            (DriveState.READY_TO_SWITCH_ON, CW_SWITCH_ON, DriveState.SWITCHED_ON),
            (DriveState.SWITCHED_ON, CW_ENABLE_OPERATION, DriveState.OPERATION_ENABLED),
        ]
        for from_state, command, to_state in steps:
            if sw.state is from_state:
                self.write(axis, 0x6040, 0, command)
                sw = self._wait_state(axis, to_state)
        if sw.state is not DriveState.OPERATION_ENABLED:
            raise ProtocolError(
                self.device, f"{self._label(axis)}: could not enable from statusword 0x{sw.raw:04X}"
            )

    def _ready(self, axis: str, mode: int) -> None:
        """Before a motion command: enabled (after a quick stop too) and in ``mode``."""
        self._set_mode(axis, mode)
        self.enable(axis, reset_fault=False)

    # ------------------------------------------------------------------ StageController hooks
    def _do_open(self) -> None:
        import can
        import canopen

        network = canopen.Network()
        network.NOTIFIER_CYCLE = 0.1  # bounds close() latency (canopen's default is 1 s)
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.port}
        if self.bitrate is not None:
            kwargs["bitrate"] = self.bitrate
        try:
            network.connect(**kwargs)
        except (can.CanError, OSError, ValueError) as err:
            raise DisconnectedError(self.device, f"cannot open CAN bus: {err}") from err
        self._network = network
        if self.heartbeat_timeout is not None:
            # NMT heartbeat of the host, state 0x05 (operational); the drives watch it.
            self._heartbeat = network.send_periodic(
                0x700 + self.host_node_id, bytes([0x05]), self.heartbeat_timeout / 4
            )
        self._nodes = {}
        for name, cfg in self.axes.items():
            node = canopen.RemoteNode(cfg.channel, canopen.ObjectDictionary())
            node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
            node.emcy.add_callback(self._emcy_handler(name))
            network.add_node(node)
            self._nodes[name] = node
        self._mode = dict.fromkeys(self.axes)

    def _emcy_handler(self, axis: str) -> Callable[[Any], None]:
        """A drive's EMCY message latches its fault at once (from canopen's receive thread),
        before the next poll reads the statusword. Error code 0 means "error reset"."""

        def on_emcy(entry: Any) -> None:
            if not entry.code:
                return
            extra = " (following error)" if entry.code == FOLLOWING_ERROR_CODE else ""
            err = DeviceError(self.device, f"{self._label(axis)}: EMCY error code 0x{entry.code:04X}{extra}")
            with self._state_lock:
                self._latch(err)
                self._publish_locked()

        return on_emcy

    def _do_close(self) -> None:
        network, self._network = self._network, None
        heartbeat, self._heartbeat = self._heartbeat, None
        if heartbeat is not None:
            heartbeat.stop()
        self._nodes = {}
        if network is not None:
            network.disconnect()

    def _do_identify(self) -> str:
        parts = []
        for name in self.axes:
            device_type = self.read(name, 0x1000)
            identity = DriveIdentity(device_type, *(self.read(name, 0x1018, sub) for sub in (1, 2, 3, 4)))
            if device_type & 0xFFFF != DEVICE_PROFILE_402:
                raise WrongDeviceError(
                    self.device,
                    f"{self._label(name)}: device type 0x{device_type:08X} is not a CiA 402 drive",
                )
            for what, expected, actual in (
                ("vendor id", self.vendor_id, identity.vendor_id),
                ("product code", self.product_code, identity.product_code),
                ("serial number", self.serials.get(name), identity.serial),
            ):
                if expected is not None and expected != actual:
                    raise WrongDeviceError(
                        self.device, f"{self._label(name)}: {what} is {actual:#x}, expected {expected:#x}"
                    )
            self._identities[name] = identity
            parts.append(f"{name}: {identity}")
        for name in self.axes:
            self._nodes[name].nmt.state = "OPERATIONAL"  # NMT start (no PDOs used, SDO still works)
        return "; ".join(parts)

    @property
    def identities(self) -> Mapping[str, DriveIdentity]:
        return dict(self._identities)

    def _do_activate(self) -> None:
        for name in self.axes:
            if self.heartbeat_timeout is not None:
                self.write(name, 0x6007, 0, ABORT_CONNECTION_QUICK_STOP)
                ms = round(self.heartbeat_timeout * 1000)
                self.write(name, 0x1016, 1, (self.host_node_id << 16) | ms)
            self._mode[name] = None
            self._set_mode(name, MODE_PROFILE_POSITION)
            self.enable(name, reset_fault=True)

    def _do_deactivate(self) -> None:
        for name in self.axes:
            # Shutdown (power stage off, READY TO SWITCH ON); QUICK STOP ACTIVE has no shutdown
            # transition, only disable voltage (-> SWITCH ON DISABLED).
            quick_stopped = self.statusword(name).state is DriveState.QUICK_STOP_ACTIVE
            self.write(name, 0x6040, 0, CW_DISABLE_VOLTAGE if quick_stopped else CW_SHUTDOWN)

    def _do_poll(self, axis: str) -> AxisReading:
        sw = self.statusword(axis)
        position = self.read(axis, 0x6064)
        inputs = self.read(axis, 0x60FD)
        at_limit: LimitSide | None = None
        if inputs & INPUT_POSITIVE_LIMIT:
            at_limit = "max"
        elif inputs & INPUT_NEGATIVE_LIMIT:
            at_limit = "min"
        error: DeviceError | None = None
        mode = self._mode[axis]
        if sw.fault:
            error = DeviceError(self.device, self._fault_text(axis, sw))
            moving = False
        elif sw.state is not DriveState.OPERATION_ENABLED:
            moving = False
        elif mode == MODE_PROFILE_VELOCITY:
            moving = self.read(axis, 0x606C) != 0
        elif mode == MODE_HOMING:
            moving = not (sw.bit12 and sw.target_reached)
            if sw.bit13:
                error = DeviceError(self.device, f"{self._label(axis)}: homing error")
                moving = False
            if not moving:
                # Done (or failed): end the homing operation and return to profile position.
                self.write(axis, 0x6040, 0, CW_ENABLE_OPERATION)
                self._set_mode(axis, MODE_PROFILE_POSITION)
        else:
            moving = not sw.target_reached
            if sw.bit13:
                error = DeviceError(self.device, f"{self._label(axis)}: following error")
        return AxisReading(position_steps=position, moving=moving, at_limit=at_limit, error=error)

    def _profile_velocity(self, axis: str) -> None:
        cfg = self.axes[axis]
        if math.isfinite(cfg.max_velocity):
            self.write(axis, 0x6081, 0, max(1, round(cfg.max_velocity * cfg.steps_per_unit)))

    def _set_point(self, axis: str, target: int) -> None:
        self._ready(axis, MODE_PROFILE_POSITION)
        self._profile_velocity(axis)
        self.write(axis, 0x607A, 0, target)
        self.write(axis, 0x6040, 0, CW_ENABLE_OPERATION | CW_NEW_SET_POINT | CW_CHANGE_IMMEDIATELY)
        try:
            self._wait(axis, "set-point acknowledge (statusword bit 12)", lambda sw: sw.bit12 or sw.fault)
        finally:
            self.write(axis, 0x6040, 0, CW_ENABLE_OPERATION)

    def _send_targets(self, targets: Mapping[str, int]) -> None:
        try:
            for name, target in targets.items():
                self._set_point(name, int(target))
        except DeviceError:
            # Nothing will arrive: forget the targets so that the refusal stays the reported
            # fault (not a later "stopped short of the target").
            with self._state_lock:
                for name in targets:
                    self._target_steps[name] = None
            raise

    def _do_move_to(self, targets: Mapping[str, int]) -> None:
        self._send_targets(targets)

    def _do_move_by(self, deltas: Mapping[str, int]) -> None:
        # The base class already turned the deltas into absolute targets (from the last
        # target, or the polled position): send those, independent of the drive's 0x60F2.
        with self._state_lock:
            targets = {name: self._target_steps[name] for name in deltas}
        for name, target in targets.items():
            if target is None:
                raise ProtocolError(
                    self.device, f"{self._label(name)}: relative move without a base position"
                )
        self._send_targets(targets)  # type: ignore[arg-type]

    def _do_velocity(self, velocities: Mapping[str, float], changed: bool, elapsed: float) -> None:
        if not changed:
            return  # the drive holds the target velocity by itself
        for name, counts_per_s in velocities.items():
            self._ready(name, MODE_PROFILE_VELOCITY)
            self.write(name, 0x60FF, 0, round(counts_per_s))

    def _do_stop(self, axes: list[str]) -> None:
        for name in axes:
            # Only an enabled drive is moving; any controlword with the enable-operation bits
            # would re-enable one that is quick-stopped (transition 16), so leave those alone.
            if self.statusword(name).state is not DriveState.OPERATION_ENABLED:
                continue
            if self._mode[name] == MODE_PROFILE_VELOCITY:
                self.write(name, 0x60FF, 0, 0)
            else:
                self.write(name, 0x6040, 0, CW_ENABLE_OPERATION | CW_HALT)

    def _do_emergency_stop(self) -> None:
        first: DeviceError | None = None
        for name in self.axes:  # every node, even if one does not answer
            try:
                self.write(name, 0x6040, 0, CW_QUICK_STOP)
            except DeviceError as err:
                first = first or err
        if first is not None:
            raise first

    def _do_home(self, axes: list[str]) -> None:
        if self.homing_method is None:
            raise NotConfiguredError(self.device, "home(): no homing_method configured (0x6098)")
        for name in axes:
            self._ready(name, MODE_HOMING)
            self.write(name, 0x6098, 0, self.homing_method)
            self.write(name, 0x6040, 0, CW_ENABLE_OPERATION | CW_NEW_SET_POINT)
