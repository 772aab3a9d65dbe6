"""PI miCos Corvus (Venus-1/2 host mode) emulator.

Modelled from devices.md §3 (Micro-Manager adapter, pystages, comet, EPICS protocol file):
a postfix interpreter — numbers are pushed on a stack, a word consumes them; every token is
terminated by whitespace (the host sends a space), replies end with CRLF. Words: ``identify``,
``version``, ``mode``, ``getdim``/``setdim``, ``setunit``/``getunit`` (0 microsteps, 1 µm, 2 mm),
``move``/``m`` and ``rmove``/``r`` (one value per dimension), ``nmove``/``nrmove`` (value axis),
``pos``/``p``, ``st``/``status`` (bit0 busy), ``ge``/``geterror`` (pops one error code, 0 = none),
``getlimit`` (one ``lo hi`` line per axis), ``abort``, ``cal``/``ncal``, ``sv``/``gv``; byte
0x03 (Ctrl-C) is the forced abort. Errors: 1002 not enough parameters, 1004 move stopped at the
end of the working range, 2000 unknown command; ``faults.reject`` answers every command with
1001 (wrong parameter) to every
command that is not a query and ignores it. A move sent while moving blends into the running one
(a real Corvus queues it and blocks the interpreter; not modelled).
"""

from __future__ import annotations

import collections
import re
from collections.abc import Mapping

from sim_backends.emulators.base import EmulatorFaults, LineEmulator
from sim_backends.motion import SimAxis

_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_WS = re.compile(rb"[ \t\r\n]")
_ALIASES = {
    "m": "move", "r": "rmove", "p": "pos", "st": "status", "ge": "geterror", "sv": "setvel", "gv": "getvel"
}
_QUERIES = {"identify", "version", "getdim", "getunit", "pos", "status", "geterror", "getlimit", "getvel"}
_UNIT_SCALE = {1: 1e6, 2: 1e3}  # SI metre -> unit; 0 (microsteps) uses the axis step


class CorvusEmulator(LineEmulator):
    driver_name = "micos-corvus"
    rx_terminator = b" "
    tx_terminator = b"\r\n"
    baudrate = 57600
    identity = "Corvus 1 612 1 380"

    def __init__(
        self,
        axes: Mapping[int, SimAxis],
        faults: EmulatorFaults | None = None,
        seed: int = 0,
        *,
        dim: int = 3,
    ) -> None:
        super().__init__(axes, faults, seed)
        if not 1 <= max(self.axes) <= dim <= 3:
            raise ValueError(f"CorvusEmulator: dim {dim} must be <= 3 and cover channels {list(self.axes)}")
        self.dim = dim
        self.host_mode = False
        self._stack: list[float] = []
        self._errors: collections.deque[int] = collections.deque(maxlen=16)
        self._unit: dict[int, int] = dict.fromkeys(range(1, 4), 1)
        self._velocity = 1000.0
        self._seen_limit: dict[int, str | None] = dict.fromkeys(range(1, 4))

    # ----------------------------------------------------------------- framing
    def _split(self) -> list[bytes]:
        tokens = []
        while True:
            m = _WS.search(self._inbuf)
            if m is None:
                return tokens
            tokens.append(bytes(self._inbuf[: m.start()]))
            del self._inbuf[: m.end()]

    def force_abort(self) -> None:
        """Ctrl-C: stop every axis at once and clear the interpreter."""
        with self.lock:
            for axis in self.axes.values():
                axis.emergency_stop()
            self._stack.clear()
            self._inbuf.clear()

    # ----------------------------------------------------------------- units
    def _to_unit(self, ch: int, axis: SimAxis) -> float:
        unit = self._unit[ch]
        return float(axis.position_steps) if unit == 0 else axis.position * _UNIT_SCALE[unit]

    def _from_unit(self, ch: int, axis: SimAxis, value: float) -> float:
        unit = self._unit[ch]
        return value * axis.limits.step if unit == 0 else value / _UNIT_SCALE[unit]

    def _pop(self, count: int) -> list[float] | None:
        if len(self._stack) < count:
            self._stack.clear()
            self._errors.append(1002)
            return None
        values = self._stack[-count:] if count else []
        del self._stack[len(self._stack) - count :]
        return values

    def _check_limits(self) -> None:
        for ch, axis in self.axes.items():
            side = axis.at_limit
            if side is not None and self._seen_limit[ch] != side:
                self._errors.append(1004)
            self._seen_limit[ch] = side

    # ----------------------------------------------------------------- interpreter
    def handle(self, command: str) -> list[str]:
        if _NUMBER.match(command):
            self._stack.append(float(command))
            return []
        word = command
        if self.faults.reject and _ALIASES.get(word, word) not in _QUERIES:
            self._stack.clear()
            self._errors.append(1001)
            return []
        # Venus commands dispatch by name to the _w_<command> methods; None: unknown command.
        handler = getattr(self, "_w_" + _ALIASES.get(word, word), None) if word.isalpha() else None
        if handler is None:
            self._stack.clear()
            self._errors.append(2000)
            return []
        return handler() or []

    def _w_identify(self) -> list[str]:
        return [self.faults.identity or self.identity]

    def _w_version(self) -> list[str]:
        return ["1.00"]

    def _w_mode(self) -> None:
        values = self._pop(1)
        if values is not None:
            self.host_mode = values[0] == 0

    def _w_getdim(self) -> list[str]:
        return [str(self.dim)]

    def _w_setdim(self) -> None:
        values = self._pop(1)
        if values is not None and values[0] in (1, 2, 3) and values[0] >= max(self.axes):
            self.dim = int(values[0])
        elif values is not None:
            self._errors.append(1007)

    def _w_setunit(self) -> None:
        values = self._pop(2)
        if values is None:
            return
        unit, axis = int(values[0]), int(values[1])
        if unit not in (0, 1, 2) or axis not in (-1, 1, 2, 3):
            self._errors.append(1007)
            return
        for ch in (range(1, 4) if axis == -1 else [axis]):
            self._unit[ch] = unit

    def _w_getunit(self) -> list[str]:
        values = self._pop(1)
        if values is None:
            return []
        axis = int(values[0])
        if axis == -1:
            return [" ".join(str(self._unit[ch]) for ch in range(1, self.dim + 1))]
        return [str(self._unit.get(axis, 0))]

    def _move(self, relative: bool, values: list[float]) -> None:
        for ch, value in enumerate(values, start=1):
            axis = self.axes.get(ch)
            if axis is None:
                continue
            if relative:
                if value:
                    axis.move_by(self._from_unit(ch, axis, value))
            else:
                axis.move_to(self._from_unit(ch, axis, value))

    def _w_move(self) -> None:
        values = self._pop(self.dim)
        if values is not None:
            self._move(False, values)

    def _w_rmove(self) -> None:
        values = self._pop(self.dim)
        if values is not None:
            self._move(True, values)

    def _w_nmove(self, relative: bool = False) -> None:
        values = self._pop(2)
        if values is None:
            return
        ch = int(values[1])
        if ch not in self.axes:
            self._errors.append(1001)
            return
        axis = self.axes[ch]
        if relative:
            axis.move_by(self._from_unit(ch, axis, values[0]))
        else:
            axis.move_to(self._from_unit(ch, axis, values[0]))

    def _w_nrmove(self) -> None:
        self._w_nmove(relative=True)

    def _w_pos(self) -> list[str]:
        chans = range(1, self.dim + 1)
        values = [self._to_unit(ch, self.axes[ch]) if ch in self.axes else 0.0 for ch in chans]
        return [" ".join(f"{v:.6f}" for v in values)]

    def _w_status(self) -> list[str]:
        return [str(1 if any(a.moving for a in self.axes.values()) else 0)]

    def _w_geterror(self) -> list[str]:
        self._check_limits()
        return [str(self._errors.popleft() if self._errors else 0)]

    def _w_getlimit(self) -> list[str]:
        lines = []
        for ch in range(1, self.dim + 1):
            axis = self.axes.get(ch)
            if axis is None:
                lines.append("0.000000 0.000000")
                continue
            lo = self._from_si(ch, axis, axis.limits.hard_min)
            hi = self._from_si(ch, axis, axis.limits.hard_max)
            lines.append(f"{lo:.6f} {hi:.6f}")
        return lines

    def _from_si(self, ch: int, axis: SimAxis, value: float) -> float:
        unit = self._unit[ch]
        return value / axis.limits.step if unit == 0 else value * _UNIT_SCALE[unit]

    def _w_abort(self) -> None:
        for axis in self.axes.values():
            axis.emergency_stop()

    def _w_cal(self) -> None:
        for axis in self.axes.values():
            axis.move_to(0.0)  # the cal switch defines 0 in the emulated world

    def _w_ncal(self) -> None:
        values = self._pop(1)
        if values is not None and int(values[0]) in self.axes:
            self.axes[int(values[0])].move_to(0.0)

    def _w_setvel(self) -> None:
        values = self._pop(1)
        if values is not None:
            self._velocity = values[0]

    def _w_getvel(self) -> list[str]:
        return [f"{self._velocity:.6f}"]
