"""The checks on each cycle's measured poses before the controller may use them.

In the loop's order of hold reasons:

* a stale pose: the measurement's frames are older than ``stale_after_s`` (``stale_pose``);
* a body lost: measured in an earlier cycle, missing from this one (``body_lost``);
* a pose jump: a body's end-disk centre moved more than ``max_jump_m`` since the last cycle
  that measured it (``pose_jump``).

Bodies carried through an occlusion (:mod:`daemon.runtime.occlusion`) are checked as measured
ones. Pure: no threads, no I/O, no clock; the loop passes the bodies (stage frame, m) with the
measurement's time and the cycle's (s, on the loop's ``time.monotonic()`` clock). The messages
are the loop's hold reasons word for word.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from daemon.geometry.types import Body
from daemon.ports import FloatArray
from daemon.runtime.modes import Hazard


@dataclass(frozen=True)
class PoseVerdict:
    """One cycle's poses, judged.

    Attributes:
        stale: the measurement is too old (``stale_pose``), or ``None``.
        lost: one ``body_lost`` per body seen before and missing now (in the order first seen).
        jumps: one ``pose_jump`` per body that moved too far (in the measurement's order).
    """

    stale: Hazard | None = None
    lost: tuple[Hazard, ...] = ()
    jumps: tuple[Hazard, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.hazards

    @property
    def hazards(self) -> tuple[Hazard, ...]:
        """Stale, lost, jumps: the loop's order of hold reasons."""
        return (*(() if self.stale is None else (self.stale,)), *self.lost, *self.jumps)


class PoseChecks:
    """Judges each cycle's measured bodies against the last ones it saw.

    Args:
        stale_after_s: a measurement older than this (s) is stale.
        max_jump_m: a body's end-disk centre moving more than this (m) between two
            measurements is a pose jump.
    """

    def __init__(self, stale_after_s: float, max_jump_m: float) -> None:
        self.stale_after_s = stale_after_s
        self.max_jump_m = max_jump_m
        #: each body's end-disk centre when last measured (stage frame, m); a body once seen
        #: stays expected, so its absence holds until it is measured again
        self._last_bases: dict[str, FloatArray] = {}

    def check(self, bodies: Mapping[str, Body], measured_at: float, now: float) -> PoseVerdict:
        """The verdict on ``bodies``, measured at ``measured_at`` (the oldest frame's time, s),
        at loop time ``now`` (s). Remembers them for the next cycle's jumps."""
        age = now - measured_at
        stale: Hazard | None = None
        if age > self.stale_after_s:
            stale = Hazard("stale_pose", f"stale pose ({age * 1e3:.0f} ms old)")
        lost = tuple(
            Hazard("body_lost", f"body {name} not measured (out of view or occluded)")
            for name in self._last_bases
            if name not in bodies
        )
        jumps: list[Hazard] = []
        for name, body in bodies.items():
            base = body.cylinders[0].base
            last = self._last_bases.get(name)
            if last is not None:
                jump = float(np.linalg.norm(base - last))
                if jump > self.max_jump_m:
                    jumps.append(
                        Hazard("pose_jump", f"pose jump of body {name}: {jump * 1e6:.0f} um in one cycle")
                    )
            self._last_bases[name] = base
        return PoseVerdict(stale, lost, tuple(jumps))
