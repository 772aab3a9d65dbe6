"""The simulated rig behind ``microrig run`` with no ``--config`` (or any config with ``[sim]``).

What is simulated and what is real:

* motion: one :class:`sim_backends.motion.SimAxis` per configured rig axis (trapezoidal
  profiles, step quantisation, hard limits just beyond the soft ones); rig axes the config does
  not bind stay at 0;
* stage controllers: the wire-level emulators of :mod:`sim_backends.emulators` on those axes,
  reached through pyserial URLs (``microrig://<name>``) by the REAL drivers of
  :mod:`drivers.registry`, so the daemon's stage path is the one it uses on the rig;
* geometry of the world: :func:`daemon.kinematics.default_rig` with the configured bodies;
* the true cameras: the affine models of ``sim_truth.toml`` (next to this module: the nominal
  orthogonal pair perturbed by scale, roll, non-orthogonal yaw, stage skew and offsets), in
  config order; what ``rig.calibration = "ground-truth"`` means, and what ``microrig
  calibrate`` (no ``--seed``) recovers;
* cameras and vision, by ``[sim] cameras``:

  - ``"rendered"``: one :class:`sim_backends.sim_camera.SimCamera` per camera (free-run at the
    configured rate, ROI and binning), rendering the world at exposure time in its own worker
    process (:class:`sim_backends.render_worker.ProcessRenderer`, natively binned), and the
    daemon's :class:`daemon.vision.estimator.VisionPoseEstimator` through the configured
    calibration: the hardware path on simulated pixels;
  - ``"truth"``: :class:`TruthCamera` (frames on the camera's clock, without pixels) and
    :class:`TruthVision` (the world's poses when the loop asks, plus seeded Gaussian noise;
    the frames' age is not modelled; a body counts as out of view when its end-disk centre
    leaves a camera's ROI under the true camera models).

Fault knobs for tests: the emulators' :class:`EmulatorFaults`, ``SimAxis.stuck``; truth mode:
the cameras' ``stopped`` / ``frozen`` / ``drop_every``, the vision's ``hide`` / ``jump`` /
``reject``; rendered mode: the SimCameras' ``stall`` / ``frozen`` / ``drop_next`` / ``fail_with``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from daemon.config_schema import RigConfig, StageSettings
from daemon.geometry.types import Body, Cylinder
from daemon.kinematics import RIG_AXES, RigKinematics
from daemon.runtime.assemble import close_stages, open_stages, rig_kinematics
from daemon.runtime.ports import Measurement
from daemon.vision.calibration_file import load_calibration
from daemon.vision.camera_model import CameraModel
from drivers.camera import Camera, Frame
from drivers.stage import StageController
from sim_backends.emulators.base import EmulatorFaults, LineEmulator
from sim_backends.emulators.catalog import EMULATORS
from sim_backends.emulators.transport import register_url, unregister_url
from sim_backends.motion import AxisDynamics, SimAxis

#: Acceleration of every simulated linear axis (m/s^2) and rotary axis (rad/s^2): about what a
#: small stepper stage does with its controller's default ramp.
LINEAR_ACCELERATION = 20e-3
ROTARY_ACCELERATION = math.radians(20.0)
#: The simulated rig's true camera models (calibration-file format; see the module docstring).
TRUTH_FILE = Path(__file__).with_name("sim_truth.toml")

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
        cameras: Mapping[str, Camera],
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


class _PairedCamera:
    """A rendered camera as the loop sees it: ``latest()`` through the :class:`FramePairing`;
    everything else (``fault``, fault knobs, ``grab``) is the camera's own."""

    def __init__(self, camera: Camera, pairing: FramePairing) -> None:
        self._camera = camera
        self._pairing = pairing

    def latest(self) -> Frame | None:
        return self._pairing.latest(self._camera.name)

    def __getattr__(self, attr: str) -> object:
        return getattr(self._camera, attr)

    def __setattr__(self, attr: str, value: object) -> None:
        if attr.startswith("_"):
            object.__setattr__(self, attr, value)
        else:
            setattr(self._camera, attr, value)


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


def _rendered_vision(config: RigConfig, truth: Mapping[str, CameraModel]):  # noqa: ANN202
    """daemon.vision through the configured calibration (or the true models for "ground-truth")."""
    from daemon.vision.estimator import BodySpec, VisionPoseEstimator

    if isinstance(config.calibration, Path):
        calibration = load_calibration(config.calibration)
        models = [calibration.camera(name) for name in config.cameras]
    else:
        models = [truth[name] for name in config.cameras]
    bodies = [
        BodySpec(b.name, b.diameter_m, b.length_m, axis_up=b.arm == "upper") for b in config.bodies.values()
    ]
    return VisionPoseEstimator(models, bodies)


class SimRig:
    """The assembled simulated rig. ``start()`` brings the drivers up over the emulators (and,
    rendered, the cameras and their render workers); ``close()`` takes everything down. Also a
    context manager. ``with_cameras=False``: stages only (the calibration rig brings its own)."""

    def __init__(
        self, config: RigConfig, clock: Callable[[], float] = time.monotonic, *, with_cameras: bool = True
    ) -> None:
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
        truth = load_calibration(TRUTH_FILE).camera_models()
        models = {
            name: CameraModel(name, m.J, m.c, m.width, m.height)
            for name, m in zip(config.cameras, truth, strict=False)
        }
        self.camera_models = models
        self.rendered = with_cameras and config.sim.cameras == "rendered"
        #: What the loop reads (rendered: paired views of ``sensors``, the SimCameras).
        self.cameras: dict[str, Camera | TruthCamera | _PairedCamera] = {}
        self.sensors: dict[str, Camera] = {}
        self._renderers: list = []
        if self.rendered:
            self.vision = _rendered_vision(config, models)
        else:
            self.cameras = {
                name: TruthCamera(name, cam.frame_rate_hz, cam.roi, clock)
                for name, cam in config.cameras.items()
            }
            self.vision = TruthVision(
                self,
                models,
                {n: c.roi for n, c in config.cameras.items()},
                config.sim.pose_noise_m,
                config.sim.seed,
            )
        self.controllers: dict[str, StageController] = {}
        #: Called by the loop once per cycle when the cameras are software-triggered (rendered
        #: cameras with ``trigger = "software"``): the exposures then follow the loop's clock.
        self.frame_trigger: Callable[[], None] | None = None

    @property
    def has_images(self) -> bool:
        """Only rendered cameras carry pixels to publish or record."""
        return self.rendered

    @property
    def vision_source(self) -> str:
        if self.rendered:
            return "daemon.vision on rendered frames (sim cameras, worker processes)"
        return "simulated ground truth (no rendering): the world's poses plus noise"

    def _cylinders(self) -> list[Cylinder]:
        """The world at the current exposure slot of the shared camera grid: a camera thread
        that wakes late (GIL, a loaded machine) still renders the instant both cameras share,
        back-extrapolated from now with the axes' velocities (ms, so the ramps' curvature is
        negligible: 20 mm/s^2 over 10 ms is 1 um)."""
        now = self.clock()
        epoch, period = self._frame_grid
        return self._world_at(epoch + math.floor((now - epoch) / period) * period, now)

    def _cylinders_at(self, t: float) -> list[Cylinder]:
        """The world at ``t`` (``clock()`` s, a trigger's instant, shortly before now),
        back-extrapolated from now as in :meth:`_cylinders`."""
        return self._world_at(t, self.clock())

    def _world_at(self, t: float, now: float) -> list[Cylinder]:
        """The cylinders at ``t``: each axis taken back from ``now`` at its current velocity."""
        back = max(0.0, now - t)
        positions = {
            name: float(axis.position) - (axis.velocity * back if isinstance(axis, SimAxis) else 0.0)
            for name, axis in self.axes.items()
        }
        a, b = self.kinematics.poses(positions)
        return [*a.cylinders, *b.cylinders]

    def trigger_cameras(self) -> None:
        """Fire the shared trigger of the software-triggered cameras (never blocks: each
        camera notes the instant and its acquisition thread renders the exposure)."""
        for camera in self.sensors.values():
            camera.trigger()

    def _start_cameras(self) -> None:
        from daemon.runtime.hardware import camera_priority, camera_settings
        from sim_backends.render import RenderParams
        from sim_backends.render_worker import ProcessRenderer
        from sim_backends.sim_camera import SimCamera

        a, _ = self.true_poses()
        # One exposure grid for all cameras (a shared trigger): both views see the same instant,
        # so a moving part is where both say it is.
        epoch = time.monotonic()
        rate = {c.frame_rate_hz for c in self.config.cameras.values()}
        # The world's clock is time.monotonic() when rendering in real time: one epoch for both.
        self._frame_grid = (epoch, 1.0 / max(rate))
        seed = self.config.sim.seed if self.config.sim is not None else 0
        for k, (name, cam) in enumerate(self.config.cameras.items()):
            model = self.camera_models[name]
            # Focused on the fixed part's end disk: b approaches it (b starts ~1.3 mm off).
            params = RenderParams(focus_depth=float(model.depth(a.cylinders[0].base)))
            renderer = ProcessRenderer(params, seed=seed * 10 + k)
            self._renderers.append(renderer)
            renderer.start()
            camera = SimCamera(
                name,
                self._cylinders,
                model,
                render=renderer,
                reference_exposure=cam.exposure_s,
                seed=seed * 10 + k,
                clock=self.clock,
                settings=camera_settings(cam),
                frame_epoch=epoch,
                poses_at=self._cylinders_at,
            )
            camera.acquisition_priority = camera_priority(self.config)
            camera.configure()
            self.cameras[name] = camera
        for camera in self.cameras.values():
            camera.activate()
        self.sensors = dict(self.cameras)
        triggered = {c.trigger for c in self.config.cameras.values()} == {"software"}
        if triggered:
            self.frame_trigger = self.trigger_cameras
            self.trigger_cameras()
        for camera in self.sensors.values():
            camera.grab(timeout=30.0)  # the worker's first render compiles the kernel
        pairing = FramePairing(self.sensors, *self._frame_grid, by_frame_id=triggered)
        self.cameras = {name: _PairedCamera(cam, pairing) for name, cam in self.sensors.items()}

    def axis_positions(self) -> dict[str, float]:
        return {name: float(axis.position) for name, axis in self.axes.items()}

    def true_poses(self) -> tuple[Body, Body]:
        return self.kinematics.poses(self.axis_positions())

    def port_for(self, stage: StageSettings) -> str:
        return self.urls[stage.name]

    def start(self) -> None:
        self.controllers = open_stages(self.config, self.port_for)
        if self.rendered:
            try:
                self._start_cameras()
            except BaseException:
                self.close()
                raise

    def close(self) -> None:
        close_stages(self.controllers)
        self.controllers = {}
        if self.rendered:
            for camera in self.sensors.values():
                try:
                    camera.close()
                except Exception:  # noqa: BLE001 - on the way out: close the rest
                    pass
            self.cameras, self.sensors = {}, {}
        for renderer in self._renderers:
            renderer.close()
        self._renderers = []
        for url in self.urls.values():
            unregister_url(url.split("://", 1)[1])

    def __enter__(self) -> SimRig:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
