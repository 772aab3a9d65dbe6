"""A virtual CiA 402 drive on a python-can bus (``interface="virtual"`` in tests), for CI.

``Cia402Drive(channel, node_id, axis, counts_per_unit)`` joins the bus as a ``canopen.LocalNode``
whose object dictionary is built from :data:`drivers.cia402.OBJECTS`; its SDO server answers
the driver, NMT commands are handled by canopen's NMT slave. Motion is the handed-in
:class:`sim_backends.motion.SimAxis` (SI units; ``counts_per_unit`` counts per m or rad), so
the simulated world sees the same axis. Reads of statusword, position, velocity and inputs
are computed lazily from the axis at the axis clock's current time.

Behaviour (CiA 402 as the driver expects it, see :mod:`drivers.cia402`):

* power state machine on 0x6040 (shutdown / switch on / enable operation / disable voltage /
  quick stop / fault reset on a rising bit 7); the motor holds only in OPERATION ENABLED;
  quick stop stops the axis at once and stays in QUICK STOP ACTIVE;
* profile position (mode 1): a rising bit 4 takes 0x607A (relative with bit 6) and
  acknowledges with statusword bit 12 until bit 4 falls; bit 10 while the axis is at rest;
  halt (bit 8) decelerates. 0x6081 profile velocity is stored but the axis always moves with
  its own ``AxisDynamics`` (SimAxis has one speed);
* profile velocity (mode 3): 0x60FF jogs the axis; statusword bit 12 = speed zero;
* homing (mode 6, 0x6098): 35/37 take the current position as zero at once; 17/18 run to the
  negative / positive end switch and take that as zero;
* 0x60FD digital inputs: bit 0 / bit 1 while the axis sits on its min / max end switch;
* heartbeat consumer (CiA 301): ``0x1016:1`` = producer node id << 16 | time (ms). From the
  producer's first heartbeat on, a gap longer than that time applies ``0x6007`` abort
  connection option code: 1 FAULT (code 0x8130), 2 disable voltage, 3 quick stop (the axis
  stops at once), 0 nothing; the next heartbeat re-arms it. Checked every 5 ms on ``clock``.

Fault knobs: :meth:`inject_fault` (drive FAULT with an error code, e.g. 0x2310 over-current),
:meth:`inject_following_error` (FAULT with statusword bit 13 and code 0x8611),
``responding = False`` (the node stops answering SDO: the host times out), ``bus_cut = True``
(the cable is pulled: no SDO answers and no heartbeat reaches the drive).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any

import canopen
from canopen import objectdictionary as od
from canopen.objectdictionary import datatypes

from drivers.cia402 import (
    CW_HALT,
    CW_NEW_SET_POINT,
    CW_RELATIVE,
    DEVICE_PROFILE_402,
    FOLLOWING_ERROR_CODE,
    INPUT_NEGATIVE_LIMIT,
    INPUT_POSITIVE_LIMIT,
    MODE_HOMING,
    MODE_PROFILE_POSITION,
    MODE_PROFILE_VELOCITY,
    OBJECTS,
    STATE_BITS,
    SW_OP_BIT12,
    SW_OP_BIT13,
    SW_REMOTE,
    SW_TARGET_REACHED,
    DriveIdentity,
    DriveState,
    unpack,
)
from sim_backends.motion import SimAxis

_TYPES = {
    "<I": datatypes.UNSIGNED32,
    "<H": datatypes.UNSIGNED16,
    "<h": datatypes.INTEGER16,
    "<i": datatypes.INTEGER32,
    "<b": datatypes.INTEGER8,
}
#: SDO downloads kept in ``Cia402Drive.writes`` (the latest ones).
WRITES_LOG_SIZE = 1000
_READ_ONLY = {0x1000, 0x1018, 0x603F, 0x6041, 0x6061, 0x6064, 0x606C, 0x60FD, 0x6502}


def build_object_dictionary() -> od.ObjectDictionary:
    """The drive's object dictionary, from the driver's object table."""
    dictionary = od.ObjectDictionary()
    records: dict[int, od.ODRecord] = {}
    for (index, subindex), (name, fmt) in OBJECTS.items():
        var = od.ODVariable(name, index, subindex)
        var.data_type = _TYPES[fmt]
        var.access_type = "ro" if index in _READ_ONLY else "rw"
        if subindex > 0:  # a record (0x1018 identity, 0x1016 consumer heartbeat times)
            if index not in records:
                records[index] = od.ODRecord(f"record 0x{index:04X}", index)
                count = od.ODVariable("number of entries", index, 0)
                count.data_type = datatypes.UNSIGNED8
                count.access_type = "ro"
                count.default = sum(1 for i, sub in OBJECTS if i == index)
                records[index].add_member(count)
                dictionary.add_object(records[index])
            records[index].add_member(var)
        else:
            dictionary.add_object(var)
    return dictionary


class Cia402Drive:
    """One emulated drive (see module docstring). Use as a context manager or call close()."""

    def __init__(
        self,
        channel: str,
        node_id: int,
        axis: SimAxis,
        counts_per_unit: float,
        *,
        identity: DriveIdentity | None = None,
        interface: str = "virtual",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if counts_per_unit <= 0:
            raise ValueError(f"counts_per_unit must be > 0, got {counts_per_unit!r}")
        self.node_id = node_id
        self.axis = axis
        self.counts_per_unit = float(counts_per_unit)
        # Default identity: device type 402 with "servo drive" type bits, an arbitrary vendor.
        self.identity = identity or DriveIdentity(
            0x00020000 | DEVICE_PROFILE_402, 0x000004D2, 0x402, 1, 1000 + node_id
        )
        self._lock = threading.RLock()
        self._values: dict[tuple[int, int], int] = {key: 0 for key in OBJECTS}
        self._values[(0x6502, 0)] = (1 << 0) | (1 << 2) | (1 << 5)  # PP, PV, homing
        self._values[(0x605A, 0)] = 6
        self.state = DriveState.SWITCH_ON_DISABLED
        self.mode = 0
        self._controlword = 0
        self._ack = False
        self._halted = False
        self._following_error = False
        self._error_code = 0
        self._homing: int | None = None  # method while homing runs
        self._homing_attained = False
        self._homing_error = False
        self._offset = 0  # counts subtracted from the axis's counts (set by homing)
        #: the last ``WRITES_LOG_SIZE`` SDO downloads (index, subindex, value), for tests
        self.writes: collections.deque[tuple[int, int, int]] = collections.deque(maxlen=WRITES_LOG_SIZE)
        self.node = canopen.LocalNode(node_id, build_object_dictionary())
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.1  # quick close() (canopen's default is 1 s)
        self.network.connect(interface=interface, channel=channel, receive_own_messages=False)
        self.network.add_node(self.node)
        self._responding = True
        self._bus_cut = False
        self._clock = clock
        self._hb_producer: int | None = None  # node id whose heartbeat is watched
        self._hb_last: float | None = None  # clock time of its last heartbeat (None: not armed)
        #: (last heartbeat, time the gap was found) clock times of each missed heartbeat that
        #: applied 0x6007 (for tests)
        self.heartbeat_losses: list[tuple[float, float]] = []
        self._closed = threading.Event()
        self._watch = threading.Thread(target=self._watch_heartbeat, name=f"hb-{node_id}", daemon=True)
        self._watch.start()

    def close(self) -> None:
        self._closed.set()
        self._watch.join(timeout=1.0)
        self.network.disconnect()

    def __enter__(self) -> Cia402Drive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ fault knobs
    @property
    def responding(self) -> bool:
        return self._responding

    @responding.setter
    def responding(self, value: bool) -> None:
        value = bool(value)
        if value == self._responding:
            return
        if value:
            self.network.subscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        else:
            self.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        self._responding = value

    @property
    def bus_cut(self) -> bool:
        return self._bus_cut

    @bus_cut.setter
    def bus_cut(self, value: bool) -> None:
        self.responding = not value
        self._bus_cut = bool(value)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._bus_cut:
            return
        with self._lock:
            self._hb_last = self._clock()

    def _watch_heartbeat(self) -> None:
        while not self._closed.wait(0.005):
            with self._lock:
                ms = self._values[(0x1016, 1)] & 0xFFFF
                last = self._hb_last
                if not ms or last is None or self._clock() - last <= ms / 1000:
                    continue
                self._hb_last = None  # the next heartbeat re-arms the watch
                self.heartbeat_losses.append((last, self._clock()))
                self._abort_connection(self._values[(0x6007, 0)])

    def _abort_connection(self, option: int) -> None:
        if option == 1:
            self._trip(0x8130)  # life guard / heartbeat error
        elif option == 2:
            self._power_off(DriveState.SWITCH_ON_DISABLED)
        elif option == 3 and self.state is DriveState.OPERATION_ENABLED:
            self.axis.emergency_stop()
            self.state = DriveState.QUICK_STOP_ACTIVE

    def _watch_producer(self, value: int) -> None:
        producer = (value >> 16) & 0x7F
        if self._hb_producer is not None:
            self.network.unsubscribe(0x700 + self._hb_producer, self._on_heartbeat)
        self._hb_producer, self._hb_last = (producer or None), None
        if producer and value & 0xFFFF:
            self.network.subscribe(0x700 + producer, self._on_heartbeat)

    def inject_fault(self, code: int = 0x2310) -> None:
        """The drive trips: FAULT with ``code`` in 0x603F, motor off."""
        with self._lock:
            self._trip(code)

    def inject_following_error(self) -> None:
        """Position deviation beyond the window: statusword bit 13, then FAULT (code 0x8611)."""
        with self._lock:
            self._following_error = True
            self._trip(FOLLOWING_ERROR_CODE)

    def _trip(self, code: int) -> None:
        self.axis.emergency_stop()
        self._error_code = code
        self.state = DriveState.FAULT
        self.node.emcy.send(code)

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    # ------------------------------------------------------------------ object access
    def _counts(self) -> int:
        return round(self.axis.position * self.counts_per_unit) - self._offset

    def _statusword(self) -> int:
        self._update_homing()
        sw = STATE_BITS[self.state] | SW_REMOTE
        moving = self.axis.moving
        if self.state is DriveState.OPERATION_ENABLED:
            if self.mode == MODE_PROFILE_POSITION:
                if not moving:
                    sw |= SW_TARGET_REACHED
                if self._ack:
                    sw |= SW_OP_BIT12
            elif self.mode == MODE_PROFILE_VELOCITY:
                if abs(self.axis.velocity) == 0.0:
                    sw |= SW_OP_BIT12
                if not moving:
                    sw |= SW_TARGET_REACHED
            elif self.mode == MODE_HOMING:
                if self._homing_attained:
                    sw |= SW_OP_BIT12
                if self._homing_error:
                    sw |= SW_OP_BIT13
                if not moving:
                    sw |= SW_TARGET_REACHED
        elif not moving:
            sw |= SW_TARGET_REACHED
        if self._following_error:
            sw |= SW_OP_BIT13
        return sw

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        with self._lock:
            if index == 0x1000:
                return self.identity.device_type
            if index == 0x1018:
                if subindex == 0:
                    return 4
                return (
                    self.identity.vendor_id,
                    self.identity.product_code,
                    self.identity.revision,
                    self.identity.serial,
                )[subindex - 1]
            if index == 0x6041:
                return self._statusword()
            if index == 0x6061:
                return self.mode
            if index == 0x6064:
                return self._counts()
            if index == 0x606C:
                return round(self.axis.velocity * self.counts_per_unit)
            if index == 0x603F:
                return self._error_code
            if index == 0x60FD:
                side = self.axis.at_limit
                return {"max": INPUT_POSITIVE_LIMIT, "min": INPUT_NEGATIVE_LIMIT}.get(side or "", 0)
            return self._values.get((index, subindex))

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        value = unpack(index, subindex, data)
        with self._lock:
            self.writes.append((index, subindex, value))
            self._values[(index, subindex)] = value
            if index == 0x1016:
                self._watch_producer(value)
            elif index == 0x6040:
                self._on_controlword(value)
            elif index == 0x6060:
                self._on_mode(value)
            elif index == 0x60FF and self._motion_allowed() and self.mode == MODE_PROFILE_VELOCITY:
                if not self._halted:
                    self.axis.jog(value / self.counts_per_unit)

    # ------------------------------------------------------------------ behaviour
    def _motion_allowed(self) -> bool:
        return self.state is DriveState.OPERATION_ENABLED

    def _on_mode(self, mode: int) -> None:
        if mode not in (MODE_PROFILE_POSITION, MODE_PROFILE_VELOCITY, MODE_HOMING):
            return  # unsupported: the display keeps the old mode (the host sees no confirmation)
        if mode != self.mode and self.axis.moving:
            self.axis.stop()
        self.mode = mode
        self._homing = None

    def _on_controlword(self, cw: int) -> None:
        previous, self._controlword = self._controlword, cw
        state = self.state
        command = cw & 0x8F
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            if cw & 0x80 and not previous & 0x80:
                self.state = DriveState.SWITCH_ON_DISABLED
                self._error_code = 0
                self._following_error = False
            return
        if not cw & 0x02:  # disable voltage
            self._power_off(DriveState.SWITCH_ON_DISABLED)
        elif cw & 0x06 == 0x02:  # quick stop
            if state is DriveState.OPERATION_ENABLED:
                self.axis.emergency_stop()
                self.state = DriveState.QUICK_STOP_ACTIVE
            elif state is not DriveState.QUICK_STOP_ACTIVE:
                self._power_off(DriveState.SWITCH_ON_DISABLED)
        elif command & 0x07 == 0x06:  # shutdown
            if state in (DriveState.SWITCH_ON_DISABLED, DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED):
                self._power_off(DriveState.READY_TO_SWITCH_ON)
        elif command & 0x0F == 0x07:  # switch on (or disable operation)
            if state in (DriveState.READY_TO_SWITCH_ON, DriveState.OPERATION_ENABLED):
                self._power_off(DriveState.SWITCHED_ON)
        elif command & 0x0F == 0x0F:  # enable operation
            if state in (DriveState.SWITCHED_ON, DriveState.QUICK_STOP_ACTIVE):
                self.state = DriveState.OPERATION_ENABLED
            elif state is DriveState.OPERATION_ENABLED:
                self._operation_bits(cw, previous)

    def _power_off(self, state: DriveState) -> None:
        if self.state is DriveState.OPERATION_ENABLED:
            self.axis.emergency_stop()
        self.state = state
        self._ack = False

    def _operation_bits(self, cw: int, previous: int) -> None:
        rising4 = bool(cw & CW_NEW_SET_POINT and not previous & CW_NEW_SET_POINT)
        halt = bool(cw & CW_HALT)
        if halt and not self._halted:
            self.axis.stop()
        self._halted = halt
        if self.mode == MODE_PROFILE_POSITION:
            if rising4 and not halt:
                target = self._values[(0x607A, 0)]
                if cw & CW_RELATIVE:
                    target += self._counts()
                self.axis.move_to((target + self._offset) / self.counts_per_unit)
                self._ack = True
            elif not cw & CW_NEW_SET_POINT:
                self._ack = False
        elif self.mode == MODE_HOMING and rising4:
            self._start_homing(self._values[(0x6098, 0)])

    def _start_homing(self, method: int) -> None:
        self._homing_attained = False
        self._homing_error = False
        if method in (35, 37):
            self._offset = round(self.axis.position * self.counts_per_unit)
            self._homing_attained = True
        elif method in (17, 18):
            self._homing = method
            speed = self.axis.limits.max_velocity * (-1 if method == 17 else 1)
            self.axis.jog(speed)
        else:
            self._homing_error = True

    def _update_homing(self) -> None:
        if self._homing is None:
            return
        wanted = "min" if self._homing == 17 else "max"
        if self.axis.at_limit == wanted:
            self.axis.emergency_stop()
            self._offset = round(self.axis.position * self.counts_per_unit)
            self._homing_attained = True
            self._homing = None
        elif not self.axis.moving:
            self._homing_error = True  # stopped before the switch (stuck axis, halt)
            self._homing = None
