"""Measurement faults on real vision, for the soak on rendered cameras: the same knobs as the
ground-truth vision of :mod:`sim_backends.sim_rig` (``hide``, ``jump``, ``reject``), applied
to what ``daemon.vision`` measured, so the fault catalog is one for both camera modes."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from daemon.geometry.types import Body, Cylinder
from daemon.ports import Measurement, PoseEstimator


@dataclass
class VisionKnobs:
    hide: str | None = None  #: this body is not found (out of view, occluded)
    jump: tuple[float, float, float] | None = None  #: added to b's end once (m), then reset
    reject: str | None = None  #: this rejection is reported while set


class KnobbedVision:
    """Wraps a pose estimator; ``controlled`` is the body a ``jump`` moves (b)."""

    def __init__(self, inner: PoseEstimator, controlled: str) -> None:
        self.inner = inner
        self.controlled = controlled
        self.knobs = VisionKnobs()
        self.occluded_now: frozenset[str] = frozenset()  #: hidden in some views, last estimate

    def __getattr__(self, name: str) -> Any:  # warm_up and the like go to the real vision
        return getattr(self.inner, name)

    def estimate(self, frames: Mapping[str, Any]) -> Measurement:
        m = self.inner.estimate(frames)
        k = self.knobs
        bodies = {n: b for n, b in m.bodies.items() if n != k.hide}
        if k.jump is not None and self.controlled in bodies:
            body = bodies[self.controlled]
            first = body.cylinders[0]
            moved = Cylinder(first.base + np.asarray(k.jump), first.axis, first.length, first.diameter)
            bodies[self.controlled] = Body(body.name, (moved, *body.cylinders[1:]))
            k.jump = None
        rejected = m.rejected if k.reject is None else (*m.rejected, k.reject)
        occluded = {n: o for n, o in m.occluded.items() if n != k.hide}
        self.occluded_now = frozenset(occluded)
        return replace(m, bodies=bodies, rejected=rejected, occluded=occluded)
