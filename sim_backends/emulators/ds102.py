"""Suruga Seiki DS102 / DS112 emulator (ASCII, CR both ways, silent set commands).

Modelled from devices.md §1: ``AXIn:`` selects the axis for the rest of the line (and stays
selected), commands chain with ``:``, queries reply one CR-terminated value, set commands
reply nothing, unknown commands reply ``?``. Quirks kept: ``PULS`` with a non-integer moves 0
and reports nothing; the busy bit of ``SB1?`` (0x40) rises only ``busy_delay`` (0.1 s) after
``GO``. ``SB1?`` 0x02 / 0x04 flag a CW / CCW limit, ``SB2?`` says which (0x01 CW, 0x02 CCW);
``SB3?`` bit0 = axis present. One pulse = one ``SimAxis`` step; CW = positive pulses.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Mapping

from sim_backends.emulators.base import EmulatorFaults, LineEmulator
from sim_backends.motion import SimAxis

_AXI = re.compile(r"AXI([1-6])$")
_INT = re.compile(r"[+-]?\d+$")
_NUM = re.compile(r"[+-]?\d+(\.\d*)?$")


class Ds102Emulator(LineEmulator):
    driver_name = "suruga-ds102"
    rx_terminator = b"\r"
    tx_terminator = b"\r"
    baudrate = 38400
    identity = "SURUGA,DS102,0,VER4.00"

    def __init__(
        self,
        axes: Mapping[int, SimAxis],
        faults: EmulatorFaults | None = None,
        seed: int = 0,
        *,
        busy_delay: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(axes, faults, seed)
        self.busy_delay = busy_delay
        self._clock = clock
        self._selected = 1
        self._puls: dict[int, int] = dict.fromkeys(range(1, 7), 0)
        self._speed: dict[int, float] = dict.fromkeys(range(1, 7), 1000.0)  # F0, pulses/s
        self._unit: dict[int, int] = dict.fromkeys(range(1, 7), 0)
        self._go_time: dict[int, float] = dict.fromkeys(range(1, 7), -1e9)
        # Controller coordinate = world step count - offset (``POS x`` presets the register
        # without moving the world's axis, which the cameras also see).
        self._offset: dict[int, int] = dict.fromkeys(range(1, 7), 0)

    # ----------------------------------------------------------------- protocol
    def handle(self, command: str) -> list[str]:
        replies: list[str] = []
        axis_in_line = False
        for part in (p.strip() for p in command.split(":")):
            m = _AXI.match(part)
            if m:
                self._selected = int(m.group(1))
                axis_in_line = True
                continue
            reply = self._one(part, axis_in_line)
            if reply is not None:
                replies.append(reply)
        return replies

    def _one(self, part: str, axis_in_line: bool) -> str | None:
        ch = self._selected
        axis = self.axes.get(ch)
        word, _, arg = part.partition(" ")
        arg = arg.strip()
        if self.faults.reject and part.endswith("?"):
            return "?"
        if part == "*IDN?":
            return self.faults.identity or self.identity
        if part == "DS102VER?":
            return "DS102 4.00"
        if part == "CONTA?":
            return str(2 if max(self.axes) <= 2 else 4 if max(self.axes) <= 4 else 6)
        if part == "MOTIONALL?":
            return str(sum(1 << (c - 1) for c, a in self.axes.items() if self._busy(c)))
        if part.endswith("?"):
            if axis is None:
                return "0" if part == "SB3?" else "?"
            return self._query(part, ch, axis)
        if axis is None and word not in ("STOP",):
            return None  # a real unit ignores commands to an absent axis
        if word == "PULS":
            # Quirk: a non-integer pulse count is accepted and moves nothing.
            self._puls[ch] = int(arg) if _INT.match(arg) else 0
        elif word == "F0" and _NUM.match(arg):
            self._speed[ch] = max(1.0, float(arg))
        elif word in ("L0", "R0", "S0", "SELSP", "MEMSW0", "MEMSW1", "MEMSW5", "CWSLE", "CCWSLE"):
            pass  # accepted; not modelled
        elif word == "UNIT" and arg.isdigit():
            self._unit[ch] = int(arg)
        elif word == "POS" and _INT.match(arg):
            self._offset[ch] = axis.position_steps - int(arg)
        elif word == "GOABS" and _INT.match(arg):
            self._go(ch)
            axis.move_to((int(arg) + self._offset[ch]) * axis.limits.step)
        elif word == "GO":
            self._go_cmd(ch, axis, arg)
        elif word == "STOP":
            targets = [self.axes[ch]] if axis_in_line and axis is not None else list(self.axes.values())
            for a in targets:
                if arg == "0":
                    a.emergency_stop()
                else:
                    a.stop()
        else:
            return None  # silently ignored, as the unit does for unknown set commands
        return None

    def _go_cmd(self, ch: int, axis: SimAxis, arg: str) -> None:
        step = axis.limits.step
        if arg in ("CW", "0", "CCW", "1"):
            sign = 1 if arg in ("CW", "0") else -1
            if self._puls[ch]:
                self._go(ch)
                axis.move_by(sign * self._puls[ch] * step)
        elif arg in ("CWJ", "5", "CCWJ", "6"):
            sign = 1 if arg in ("CWJ", "5") else -1
            self._go(ch)
            axis.jog(sign * self._speed[ch] * step)
        elif arg in ("ORG", "2"):
            self._go(ch)
            self._offset[ch] = 0
            axis.move_to(0.0)  # the origin sensor sits at 0 in the emulated world

    def _go(self, ch: int) -> None:
        self._go_time[ch] = self._clock()

    def _busy(self, ch: int) -> bool:
        axis = self.axes[ch]
        return axis.moving and self._clock() >= self._go_time[ch] + self.busy_delay

    def _query(self, part: str, ch: int, axis: SimAxis) -> str:
        if part in ("POS?", "POSITION?"):
            return str(axis.position_steps - self._offset[ch])
        if part == "SB1?":
            bits = 0x40 if self._busy(ch) else 0
            if axis.position_steps == 0 and not axis.moving:
                bits |= 0x10
            limit = axis.at_limit
            if limit == "max":
                bits |= 0x02
            elif limit == "min":
                bits |= 0x04
            return str(bits)
        if part == "SB2?":
            return str({"max": 0x01, "min": 0x02, None: 0}[axis.at_limit])
        if part == "SB3?":
            return "1"
        if part == "UNIT?":
            return str(self._unit[ch])
        if part == "F0?":
            return str(int(self._speed[ch]))
        return "?"
