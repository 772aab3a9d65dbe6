"""Sigma Koki SHOT-302GS / 304GS / 702 emulator (SHOT command set, CRLF, OK/NG acks).

Modelled from devices.md §2: every non-query command answers ``OK`` or ``NG``; ``M:``/``A:``
(relative/absolute, ``1``..``4`` or ``W`` for all) and ``J:`` (jog) only take effect on the
following ``G:``; ``H:`` origin, ``L:n`` decelerate, ``L:E`` emergency stop, ``R:`` logical
origin, ``D:nS..F..R..`` speed, ``C:`` excitation; ``Q:`` answers the fixed-width status
``±%9d`` per axis then ACK1 (K/X), ACK2 (K, or L/M/W for axis-1/axis-2/both limits on 2-axis
units, a hex digit bitmask on 4-axis units) and ACK3 (B busy / R ready); ``!:`` answers B/R;
``?:V`` the version. Commands arriving while busy are accepted (blending), which a real unit
may refuse (not checked on hardware).
"""

from __future__ import annotations

import re
from collections.abc import Mapping

from sim_backends.emulators.base import EmulatorFaults, LineEmulator
from sim_backends.motion import SimAxis

_MOVE = re.compile(r"([MA]):([1-4W])((?:[+-]P\d+)+)$")
_PART = re.compile(r"([+-])P(\d+)")
_JOG = re.compile(r"J:([1-4W])([+-]+)$")
_SPEED = re.compile(r"D:([1-4W])S(\d+)F(\d+)R(\d+)$")


class ShotEmulator(LineEmulator):
    driver_name = "sigma-shot"
    rx_terminator = b"\r\n"
    tx_terminator = b"\r\n"
    baudrate = 9600
    version = "V1.10"

    def __init__(
        self,
        axes: Mapping[int, SimAxis],
        faults: EmulatorFaults | None = None,
        seed: int = 0,
        *,
        axis_count: int = 2,
    ) -> None:
        super().__init__(axes, faults, seed)
        if axis_count not in (2, 4) or max(self.axes) > axis_count:
            raise ValueError(
                f"ShotEmulator: axis_count {axis_count} must be 2 or 4 and cover channels {list(self.axes)}"
            )
        self.axis_count = axis_count
        self._pending: list[tuple[str, int, int]] = []  # (kind, channel, value) until G:
        self._speed: dict[int, float] = dict.fromkeys(range(1, 5), 2000.0)
        self._last_error = False
        self._offset: dict[int, int] = dict.fromkeys(range(1, 5), 0)  # world steps - controller

    def _channels(self, sel: str) -> list[int]:
        return list(range(1, self.axis_count + 1)) if sel == "W" else [int(sel)]

    def handle(self, command: str) -> list[str]:
        if command == "Q:":
            return [self.status_line()]
        if command == "!:":
            return ["B" if self._busy() else "R"]
        if command.startswith("?:"):
            if command == "?:V":
                return [self.faults.identity or self.version]
            return ["NG"]
        if self.faults.reject:
            return ["NG"]
        ok = self._command(command)
        self._last_error = not ok
        return ["OK" if ok else "NG"]

    def _command(self, command: str) -> bool:
        m = _MOVE.match(command)
        if m:
            kind, sel, rest = m.groups()
            values = [int(s + "1") * int(n) for s, n in _PART.findall(rest)]
            chans = self._channels(sel)
            if len(values) != len(chans):
                return False
            self._pending = [(kind, c, v) for c, v in zip(chans, values, strict=True)]
            return True
        m = _JOG.match(command)
        if m:
            sel, signs = m.groups()
            chans = self._channels(sel)
            if len(signs) != len(chans):
                return False
            self._pending = [("J", c, 1 if s == "+" else -1) for c, s in zip(chans, signs, strict=True)]
            return True
        if command == "G:":
            if not self._pending:
                return False
            for kind, ch, value in self._pending:
                axis = self.axes.get(ch)
                if axis is None:
                    continue
                step = axis.limits.step
                if kind == "M":
                    axis.move_by(value * step)
                elif kind == "A":
                    axis.move_to((value + self._offset[ch]) * step)
                else:
                    axis.jog(value * self._speed[ch] * step)
            self._pending = []
            return True
        m = _SPEED.match(command)
        if m:
            sel, lo, hi, _ms = m.groups()
            if not 0 < int(lo) <= int(hi):
                return False
            for ch in self._channels(sel):
                self._speed[ch] = float(hi)
            return True
        if command == "L:E":
            for axis in self.axes.values():
                axis.emergency_stop()
            return True
        if command.startswith(("L:", "H:", "R:")) and len(command) == 3 and command[2] in "1234W":
            for ch in self._channels(command[2]):
                axis = self.axes.get(ch)
                if axis is None:
                    continue
                if command[0] == "L":
                    axis.stop()
                elif command[0] == "H":
                    self._offset[ch] = 0
                    axis.move_to(0.0)  # mechanical origin at 0 in the emulated world
                else:
                    self._offset[ch] = axis.position_steps  # logical origin: here becomes 0
            return True
        return command in ("C:11", "C:10", "C:21", "C:20", "C:W1", "C:W0")

    def _busy(self) -> bool:
        return any(a.moving for a in self.axes.values())

    def status_line(self) -> str:
        fields = []
        limit_mask = 0
        for ch in range(1, self.axis_count + 1):
            axis = self.axes.get(ch)
            pos = axis.position_steps - self._offset[ch] if axis is not None else 0
            fields.append(f"{'-' if pos < 0 else '+'}{abs(pos):>9d}")
            if axis is not None and axis.at_limit is not None:
                limit_mask |= 1 << (ch - 1)
        if self.axis_count == 2:
            ack2 = {0: "K", 1: "L", 2: "M", 3: "W"}[limit_mask]
        else:
            ack2 = "K" if limit_mask == 0 else f"{limit_mask:X}"
        ack1 = "X" if self._last_error else "K"
        return ",".join([*fields, ack1, ack2, "B" if self._busy() else "R"])
