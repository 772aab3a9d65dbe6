"""The simulated rig's devices and world pieces, which :class:`daemon.cli.sim_rig_assembly.SimRig`
(the composition root's simulated rig, behind ``microrig run`` with no ``--config`` or any
config with ``[sim]``) assembles with the real drivers and the daemon's vision:

* motion: :func:`sim_axes`, one :class:`sim_backends.motion.SimAxis` per configured rig axis
  (trapezoidal profiles, step quantisation, hard limits just beyond the soft ones); rig axes the
  config does not bind stay at 0 (:class:`FixedAxis`);
* stage controllers: the wire-level emulators of :mod:`sim_backends.emulators` on those axes
  (:func:`emulator_class`), reached through pyserial URLs (``microrig://<name>``) by the REAL
  drivers of :mod:`drivers.registry`;
* the true cameras: the affine models of ``sim_truth.toml`` (:data:`TRUTH_FILE`, next to this
  module: the nominal orthogonal pair perturbed by scale, roll, non-orthogonal yaw, stage skew
  and offsets), in config order; what ``rig.calibration = "ground-truth"`` means, and what
  ``microrig calibrate`` (no ``--seed``) recovers;
* ``[sim] cameras = "rendered"``: :class:`FramePairing` pairs the rendering cameras' frames by
  exposure slot, and :class:`PairedCamera` is one camera as the loop sees it through it;
* ``[sim] cameras = "truth"``: :class:`TruthCamera` (frames on the camera's clock, without
  pixels) and :class:`TruthVision` (the world's poses when the loop asks, plus seeded Gaussian
  noise; the frames' age is not modelled; a body counts as out of view when its end-disk centre
  leaves a camera's ROI under the true camera models).

Fault knobs for tests: the emulators' :class:`EmulatorFaults`, ``SimAxis.stuck``; truth mode:
the cameras' ``stopped`` / ``frozen`` / ``drop_every``, the vision's ``hide`` / ``jump`` /
``reject``; rendered mode: the SimCameras' ``stall`` / ``frozen`` / ``drop_every`` (also set
through a :class:`PairedCamera`) and ``drop_next`` / ``fail_with``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from daemon.config_schema import RigConfig
from daemon.geometry.types import Body, Cylinder
from daemon.kinematics import RIG_AXES
from daemon.ports import FloatArray, FrameLike, Measurement, Projection
from daemon.vision.camera_model import CameraModel
from drivers.camera import Frame
from sim_backends.emulators.base import LineEmulator
from sim_backends.emulators.catalog import EMULATORS
from sim_backends.motion import AxisDynamics, SimAxis

if TYPE_CHECKING:  # the rendering camera is imported only by a rendered rig (its kernels compile)
    from sim_backends.sim_camera import SimCamera

#: Acceleration of every simulated linear axis (m/s^2) and rotary axis (rad/s^2): about what a
#: small stepper stage does with its controller's default ramp.
LINEAR_ACCELERATION = 20e-3
ROTARY_ACCELERATION = math.radians(20.0)
#: The simulated rig's true camera models (calibration-file format; see the module docstring).
TRUTH_FILE = Path(__file__).with_name("sim_truth.toml")

#: Hard limit switches sit this far beyond the soft limits (m, rad).
LINEAR_OVERTRAVEL = 0.5e-3
ROTARY_OVERTRAVEL = math.radians(2.0)


def emulator_class(driver: str) -> type[LineEmulator]:
    """The emulator class of a stage driver (``ValueError`` for a driver without one)."""
    try:
        return EMULATORS[driver]
    except KeyError:
        raise ValueError(f"no emulator for stage driver {driver!r} in the simulated rig") from None


class FixedAxis:
    """A rig axis the config does not bind: it stays where it is."""

    def __init__(self, position: float = 0.0) -> None:
        self.position = position


def sim_axes(config: RigConfig, clock: Callable[[], float]) -> dict[str, SimAxis | FixedAxis]:
    """Every rig axis of :data:`daemon.kinematics.RIG_AXES`: a :class:`SimAxis` for each one the
    config binds (its dynamics from the axis's limits; starting at ``[sim] start_axes``), a
    :class:`FixedAxis` at 0 for the rest."""
    assert config.sim is not None  # a simulated rig's config
    axes: dict[str, SimAxis | FixedAxis] = {name: FixedAxis() for name in RIG_AXES}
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
        axes[name] = SimAxis(name, dynamics, position=start, clock=clock)
    return axes


_counter = 0
_counter_lock = threading.Lock()


def unique_name(prefix: str) -> str:
    """``prefix-<n>``, a name no other simulated device of this process has."""
    global _counter
    with _counter_lock:
        _counter += 1
        return f"{prefix}-{_counter}"


class TruthCamera:
    """A camera on a fixed frame clock (period = 1 / frame rate) without pixels: ``latest()``
    is the newest frame that clock has produced (a tiny placeholder image). No thread.

    Knobs: ``stopped`` (no new frames: a frame timeout), ``frozen`` (the same frame re-delivered
    with a fresh host timestamp), ``drop_every`` (every n-th frame is lost)."""

    def __init__(
        self,
        name: str,
        frame_rate_hz: float,
        roi: tuple[int, int, int, int] | None,
        clock: Callable[[], float],
    ) -> None:
        self.name = name
        self.period = 1.0 / frame_rate_hz
        self.offset = (0, 0) if roi is None else (roi[0], roi[1])
        self.clock = clock
        self.t0 = clock()
        self.stopped = False
        self.frozen = False
        self.drop_every = 0
        self.dropped_frames = 0
        #: never set: a truth camera does not fail (``stopped`` models a frame timeout)
        self.fault: Exception | None = None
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


class FramePairing:
    """Pairs the rendered cameras' frames by exposure slot, as a frame grabber pairs triggered
    frames by trigger time: :meth:`latest` of camera ``name`` is its frame of the newest slot
    (``floor((t - epoch) / period)``, t the exposure's world time) every camera has delivered,
    so the loop never measures one view a period later than the other (a moving part would
    disagree between the views by its motion over that period). The slot chosen by the first
    camera asked is kept for the cameras asked within ``hold_s`` (the loop asks them one after
    another), so a frame arriving in between cannot split the pair."""

    def __init__(
        self,
        cameras: Mapping[str, SimCamera],
        epoch: float,
        period: float,
        hold_s: float = 2e-3,
        *,
        by_frame_id: bool = False,
    ) -> None:
        self.cameras = dict(cameras)
        self.epoch, self.period, self.hold_s = epoch, period, hold_s
        #: Software-triggered cameras: every trigger is one exposure (or a skipped id) in every
        #: camera, so the frame id is the trigger's number and pairs exactly.
        self.by_frame_id = by_frame_id
        self._history: dict[str, dict[int, Frame]] = {name: {} for name in self.cameras}
        self._chosen: tuple[float, int | None] = (-math.inf, None)
        self._lock = threading.Lock()

    def _slot(self, frame: Frame) -> int:
        if self.by_frame_id:
            return int(frame.frame_id)
        return math.floor((frame.device_timestamp_ns * 1e-9 - self.epoch) / self.period + 1e-6)

    def latest(self, name: str) -> Frame | None:
        with self._lock:
            for cam_name, camera in self.cameras.items():
                frame = camera.latest()
                if frame is not None:
                    history = self._history[cam_name]
                    history[self._slot(frame)] = frame
                    for old in sorted(history)[:-4]:  # a few periods are enough to pair
                        del history[old]
            now = time.monotonic()
            asked_at, slot = self._chosen
            if slot is None or now - asked_at > self.hold_s or slot not in self._history[name]:
                common = set.intersection(*(set(h) for h in self._history.values()))
                slot = max(common) if common else None
                self._chosen = (now, slot)
            history = self._history[name]
            if slot is not None:
                return history[slot]
            return history[max(history)] if history else None  # nothing paired yet


class PairedCamera:
    """A rendered camera as the loop sees it (a :class:`daemon.ports.Camera`): ``latest()``
    through the :class:`FramePairing`; ``name`` and ``fault`` are the camera's own, and so are
    the fault knobs ``stall``, ``frozen`` and ``drop_every`` set through it (the rest of the
    :class:`SimCamera` is ``camera``)."""

    def __init__(self, camera: SimCamera, pairing: FramePairing) -> None:
        self.camera = camera
        self._pairing = pairing

    @property
    def name(self) -> str:
        return self.camera.name

    def latest(self) -> Frame | None:
        return self._pairing.latest(self.camera.name)

    @property
    def fault(self) -> Exception | None:
        return self.camera.fault

    @property
    def stall(self) -> bool:
        return self.camera.stall

    @stall.setter
    def stall(self, value: bool) -> None:
        self.camera.stall = value

    @property
    def frozen(self) -> bool:
        return self.camera.frozen

    @frozen.setter
    def frozen(self, value: bool) -> None:
        self.camera.frozen = value

    @property
    def drop_every(self) -> int:
        return self.camera.drop_every

    @drop_every.setter
    def drop_every(self, value: int) -> None:
        self.camera.drop_every = value


@dataclass
class _Knobs:
    hide: str | None = None
    jump: tuple[float, float, float] | None = None
    reject: str | None = None


class TruthVision:
    """Vision replaced by the simulated world: the poses of the bodies now (the axes are
    evaluated when asked; the frames only date the measurement), plus Gaussian noise of
    ``noise_m`` (1 sigma, per coordinate of each end-disk centre), seeded. A body whose
    end-disk centre leaves a camera's ROI is not measured. ``true_poses()`` is the world now
    (bodies a and b, stage frame); ``controlled_body`` names b (the ``jump`` knob moves it).
    It knows no image fields: a goal is never refused as out of view, and the live view draws
    no overlay."""

    def __init__(
        self,
        true_poses: Callable[[], tuple[Body, Body]],
        controlled_body: str,
        models: Mapping[str, CameraModel],
        rois: Mapping[str, tuple[int, int, int, int] | None],
        noise_m: float,
        seed: int,
    ) -> None:
        self.true_poses = true_poses
        self.controlled_body = controlled_body
        self.models = dict(models)
        self.rois = dict(rois)
        self.noise_m = noise_m
        self.rng = np.random.default_rng(seed)
        self.knobs = _Knobs()

    def estimate(self, frames: Mapping[str, FrameLike]) -> Measurement:
        stamp = min(f.host_timestamp for f in frames.values())
        bodies: dict[str, Body] = {}
        for body in self.true_poses():
            c = body.cylinders[0]
            base = c.base
            if self.noise_m > 0:
                base = base + self.rng.normal(0.0, self.noise_m, 3)
            if body.name == self.knobs.hide or not self._in_view(c.base):
                continue
            if self.knobs.jump is not None and body.name == self.controlled_body:
                base = base + np.asarray(self.knobs.jump)
            first = Cylinder(base, c.axis, c.length, c.diameter)
            bodies[body.name] = Body(body.name, (first, *body.cylinders[1:]))
        self.knobs.jump = None
        rejected = () if self.knobs.reject is None else (self.knobs.reject,)
        return Measurement(bodies, stamp, rejected)

    def cannot_measure(self, body: str, end: FloatArray, axis: FloatArray) -> str | None:
        return None

    def field_margin_px(self, body: str, end: FloatArray, axis: FloatArray) -> float | None:
        return None

    def projections(self) -> tuple[Projection, ...]:
        return ()

    def reset(self) -> None:
        """Nothing is tracked: every estimate is the world's."""

    def _in_view(self, point: FloatArray) -> bool:
        for name, model in self.models.items():
            roi = self.rois.get(name)
            u, v = model.project(point.reshape(1, 3))[0]
            x, y, w, h = (0, 0, model.width, model.height) if roi is None else roi
            if not (x <= u < x + w and y <= v < y + h):
                return False
        return True
