"""The simulated rig behind ``microrig run`` with no ``--config`` (or any config with ``[sim]``).

What is simulated and what is real:

* motion: one :class:`sim_backends.motion.SimAxis` per configured rig axis (trapezoidal
  profiles, step quantisation, hard limits just beyond the soft ones); rig axes the config does
  not bind stay at 0;
* stage controllers: the wire-level emulators of :mod:`sim_backends.emulators` on those axes,
  reached through pyserial URLs (``microrig://<name>``) by the REAL drivers of
  :mod:`drivers.registry`, so the daemon's stage path is the one it uses on the rig;
* geometry of the world: :func:`daemon.kinematics.default_rig` with the configured bodies;
* cameras and vision: :class:`TruthCamera` (frames on the camera's 50 Hz clock, without pixels)
  and :class:`TruthVision` (the world's poses when the loop asks, plus seeded Gaussian noise;
  the frames' age is not modelled; a body counts as out of view when its end-disk centre
  leaves a camera's ROI under the ground-truth camera models). This is the "ground-truth"
  calibration of the default config.

Fault knobs for tests: the emulators' :class:`EmulatorFaults`, ``SimAxis.stuck``, the
cameras' ``stopped`` / ``frozen`` / ``drop_every``, the vision's ``hide`` / ``jump`` /
``reject``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np

from daemon.config_schema import RigConfig, StageSettings
from daemon.geometry.types import Body, Cylinder
from daemon.kinematics import RIG_AXES, RigKinematics
from daemon.runtime.assemble import close_stages, open_stages, rig_kinematics
from daemon.runtime.ports import Measurement
from daemon.vision.camera_model import CameraModel, default_rig_cameras
from drivers.camera import Frame
from drivers.stage import StageController
from sim_backends.emulators.base import EmulatorFaults, LineEmulator
from sim_backends.emulators.catalog import EMULATORS
from sim_backends.emulators.transport import register_url, unregister_url
from sim_backends.motion import AxisDynamics, SimAxis

#: Acceleration of every simulated linear axis (m/s^2) and rotary axis (rad/s^2): about what a
#: small stepper stage does with its controller's default ramp.
LINEAR_ACCELERATION = 20e-3
ROTARY_ACCELERATION = math.radians(20.0)
#: Hard limit switches sit this far beyond the soft limits (m, rad).
LINEAR_OVERTRAVEL = 0.5e-3
ROTARY_OVERTRAVEL = math.radians(2.0)


def _emulator_class(driver: str) -> type[LineEmulator]:
    try:
        return EMULATORS[driver]
    except KeyError:
        raise ValueError(f"no emulator for stage driver {driver!r} in the simulated rig") from None


class _FixedAxis:
    """A rig axis the config does not bind: it stays where it is."""

    def __init__(self, position: float = 0.0) -> None:
        self.position = position


_counter = 0
_counter_lock = threading.Lock()


def _unique(prefix: str) -> str:
    global _counter
    with _counter_lock:
        _counter += 1
        return f"{prefix}-{_counter}"


class TruthCamera:
    """A camera on a fixed frame clock (period = 1 / frame rate) without pixels: ``latest()``
    is the newest frame that clock has produced (a tiny placeholder image). No thread.

    Knobs: ``stopped`` (no new frames: a frame timeout), ``frozen`` (the same frame re-delivered
    with a fresh host timestamp), ``drop_every`` (every n-th frame is lost)."""

    def __init__(self, name: str, frame_rate_hz: float, roi: tuple[int, int, int, int] | None, clock) -> None:
        self.name = name
        self.period = 1.0 / frame_rate_hz
        self.offset = (0, 0) if roi is None else (roi[0], roi[1])
        self.clock = clock
        self.t0 = clock()
        self.stopped = False
        self.frozen = False
        self.drop_every = 0
        self.dropped_frames = 0
        self.fault = None
        self._image = np.zeros((1, 1), dtype=np.uint8)
        self._last: Frame | None = None

    def latest(self) -> Frame | None:
        now = self.clock()
        if self._last is not None:
            if self.stopped:
                return self._last  # nothing new arrives: the newest frame ages
            if self.frozen:
                return replace(self._last, host_timestamp=now)  # the same frame, as if just received
        index = int((now - self.t0) / self.period)
        if self.drop_every and index % self.drop_every == 0:
            index -= 1  # this frame was lost: the previous one is still the newest
        if self._last is None or index != self._last.frame_id:
            if self._last is not None and index > self._last.frame_id + 1:
                self.dropped_frames += index - self._last.frame_id - 1
            t = self.t0 + index * self.period
            self._last = Frame(self._image, index, int(t * 1e9), t, self.offset)
        return self._last


@dataclass
class _Knobs:
    hide: str | None = None
    jump: tuple[float, float, float] | None = None
    reject: str | None = None


class TruthVision:
    """Vision replaced by the simulated world: the poses of the bodies now (the axes are
    evaluated when asked; the frames only date the measurement), plus Gaussian noise of
    ``noise_m`` (1 sigma, per coordinate of each end-disk centre), seeded. A body whose
    end-disk centre leaves a camera's ROI is not measured."""

    def __init__(
        self,
        rig: SimRig,
        models: Mapping[str, CameraModel],
        rois: Mapping[str, tuple[int, int, int, int] | None],
        noise_m: float,
        seed: int,
    ) -> None:
        self.rig = rig
        self.models = dict(models)
        self.rois = dict(rois)
        self.noise_m = noise_m
        self.rng = np.random.default_rng(seed)
        self.knobs = _Knobs()

    def estimate(self, frames: Mapping[str, Frame]) -> Measurement:
        stamp = min(f.host_timestamp for f in frames.values())
        bodies: dict[str, Body] = {}
        for body in self.rig.true_poses():
            c = body.cylinders[0]
            base = c.base
            if self.noise_m > 0:
                base = base + self.rng.normal(0.0, self.noise_m, 3)
            if body.name == self.knobs.hide or not self._in_view(c.base):
                continue
            if self.knobs.jump is not None and body.name == self.rig.controlled_body:
                base = base + np.asarray(self.knobs.jump)
            first = Cylinder(base, c.axis, c.length, c.diameter)
            bodies[body.name] = Body(body.name, (first, *body.cylinders[1:]))
        self.knobs.jump = None
        rejected = () if self.knobs.reject is None else (self.knobs.reject,)
        return Measurement(bodies, stamp, rejected)

    def _in_view(self, point: np.ndarray) -> bool:
        for name, model in self.models.items():
            roi = self.rois.get(name)
            u, v = model.project(point.reshape(1, 3))[0]
            x, y, w, h = (0, 0, model.width, model.height) if roi is None else roi
            if not (x <= u < x + w and y <= v < y + h):
                return False
        return True


class SimRig:
    """The assembled simulated rig. ``start()`` brings the drivers up over the emulators;
    ``close()`` takes everything down. Also a context manager."""

    def __init__(self, config: RigConfig, clock: Callable[[], float] = time.monotonic) -> None:
        if config.sim is None:
            raise ValueError(f"{config.source}: not a simulated rig (no [sim] table)")
        self.config = config
        self.clock = clock
        self.controlled_body = next(b.name for b in config.bodies.values() if b.arm == "upper")
        self.kinematics: RigKinematics = rig_kinematics(config)
        self.axes: dict[str, SimAxis | _FixedAxis] = {name: _FixedAxis() for name in RIG_AXES}
        for name, a in config.axes.items():
            rotary = a.kind == "rotary"
            over = ROTARY_OVERTRAVEL if rotary else LINEAR_OVERTRAVEL
            dynamics = AxisDynamics(
                max_velocity=1.25 * a.max_velocity,
                max_acceleration=ROTARY_ACCELERATION if rotary else LINEAR_ACCELERATION,
                step=a.step,
                hard_min=a.soft_min - over,
                hard_max=a.soft_max + over,
            )
            start = config.sim.start_axes.get(name, 0.0)
            self.axes[name] = SimAxis(name, dynamics, position=start, clock=clock)
        self.emulators: dict[str, LineEmulator] = {}
        self.urls: dict[str, str] = {}
        for name, stage in config.stages.items():
            by_channel = {config.axes[a].channel: self.axes[a] for a in stage.axes}
            emulator = _emulator_class(stage.driver)(by_channel, EmulatorFaults(), seed=config.sim.seed)
            url_name = _unique(f"{config.rig_name}-{name}")
            self.emulators[name] = emulator
            self.urls[name] = register_url(url_name, emulator)
        models = dict(zip(config.cameras, default_rig_cameras(), strict=False))
        self.camera_models = models
        self.cameras = {
            name: TruthCamera(name, cam.frame_rate_hz, cam.roi, clock) for name, cam in config.cameras.items()
        }
        self.vision = TruthVision(
            self,
            models,
            {n: c.roi for n, c in config.cameras.items()},
            config.sim.pose_noise_m,
            config.sim.seed,
        )
        self.controllers: dict[str, StageController] = {}

    #: The ground-truth cameras carry no pixels: nothing to publish or record as images.
    has_images = False

    @property
    def vision_source(self) -> str:
        return "simulated ground truth (no rendering): the world's poses plus noise"

    def axis_positions(self) -> dict[str, float]:
        return {name: float(axis.position) for name, axis in self.axes.items()}

    def true_poses(self) -> tuple[Body, Body]:
        return self.kinematics.poses(self.axis_positions())

    def port_for(self, stage: StageSettings) -> str:
        return self.urls[stage.name]

    def start(self) -> None:
        self.controllers = open_stages(self.config, self.port_for)

    def close(self) -> None:
        close_stages(self.controllers)
        self.controllers = {}
        for url in self.urls.values():
            unregister_url(url.split("://", 1)[1])

    def __enter__(self) -> SimRig:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
