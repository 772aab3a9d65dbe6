"""The simulated rig behind ``microrig run`` with no ``--config`` (or any config with ``[sim]``),
assembled here, in the composition root: the simulated devices of :mod:`sim_backends.sim_rig`
(which know nothing of the daemon's runtime) put together with the daemon's own assembly
(:mod:`daemon.runtime.assemble`: the REAL drivers of :mod:`drivers.registry` opened over the
emulators' URLs, so the daemon's stage path is the one it uses on the rig) and its vision.

What is simulated and what is real:

* motion and stage controllers: see :mod:`sim_backends.sim_rig`;
* geometry of the world: :func:`daemon.kinematics.default_rig` with the configured bodies
  (:func:`daemon.runtime.assemble.rig_kinematics`, as the loop's own model);
* cameras and vision, by ``[sim] cameras``:

  - ``"rendered"``: one :class:`sim_backends.sim_camera.SimCamera` per camera (free-run at the
    configured rate, ROI and binning, or software-triggered), rendering the world at exposure
    time in its own worker process (:class:`sim_backends.render_worker.ProcessRenderer`,
    natively binned), paired by exposure slot, and the daemon's
    :class:`daemon.vision.estimator.VisionPoseEstimator` through the configured calibration:
    the hardware path on simulated pixels;
  - ``"truth"``: :class:`sim_backends.sim_rig.TruthCamera` and
    :class:`sim_backends.sim_rig.TruthVision` (the world's poses plus seeded noise).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from daemon.config_schema import RigConfig, StageSettings
from daemon.geometry.types import Body, Cylinder
from daemon.kinematics import RigKinematics
from daemon.ports import Camera, PoseEstimator
from daemon.runtime.assemble import close_stages, open_stages, rig_kinematics
from daemon.runtime.hardware import camera_priority, camera_settings
from daemon.vision.calibration_file import load_calibration
from daemon.vision.camera_model import CameraModel
from drivers.stage import StageController
from sim_backends.emulators.base import EmulatorFaults, LineEmulator
from sim_backends.emulators.transport import register_url, unregister_url
from sim_backends.motion import SimAxis
from sim_backends.sim_rig import (
    TRUTH_FILE,
    FixedAxis,
    FramePairing,
    PairedCamera,
    TruthCamera,
    TruthVision,
    emulator_class,
    sim_axes,
    unique_name,
)

if TYPE_CHECKING:  # imported where used: a ground-truth rig neither renders nor runs the vision
    from daemon.vision.estimator import VisionPoseEstimator
    from sim_backends.render_worker import ProcessRenderer
    from sim_backends.sim_camera import SimCamera


def _rendered_vision(config: RigConfig, truth: Mapping[str, CameraModel]) -> VisionPoseEstimator:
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
    """The assembled simulated rig (a :class:`daemon.ports.Rig`). ``start()`` brings the drivers
    up over the emulators (and, rendered, the cameras and their render workers); ``close()``
    takes everything down. Also a context manager. ``with_cameras=False``: stages only (the
    calibration rig brings its own)."""

    def __init__(
        self, config: RigConfig, clock: Callable[[], float] = time.monotonic, *, with_cameras: bool = True
    ) -> None:
        if config.sim is None:
            raise ValueError(f"{config.source}: not a simulated rig (no [sim] table)")
        self.config = config
        self.clock = clock
        self.controlled_body = next(b.name for b in config.bodies.values() if b.arm == "upper")
        self.kinematics: RigKinematics = rig_kinematics(config)
        self.axes: dict[str, SimAxis | FixedAxis] = sim_axes(config, clock)
        self.emulators: dict[str, LineEmulator] = {}
        self.urls: dict[str, str] = {}
        # A stage's axes are configured ones, so SimAxis (FixedAxis: the rig axes nothing binds).
        bound = {name: axis for name, axis in self.axes.items() if isinstance(axis, SimAxis)}
        for name, stage in config.stages.items():
            by_channel = {config.axes[a].channel: bound[a] for a in stage.axes}
            emulator = emulator_class(stage.driver)(by_channel, EmulatorFaults(), seed=config.sim.seed)
            url_name = unique_name(f"{config.rig_name}-{name}")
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
        self.cameras: dict[str, Camera] = {}
        self.sensors: dict[str, SimCamera] = {}
        self._renderers: list[ProcessRenderer] = []
        #: The rendered cameras' shared exposure grid: (epoch, period), both ``clock()`` s.
        self._frame_grid = (0.0, 1.0)
        self.vision: PoseEstimator
        if self.rendered:
            self.vision = _rendered_vision(config, models)
        else:
            self.cameras = {
                name: TruthCamera(name, cam.frame_rate_hz, cam.roi, clock)
                for name, cam in config.cameras.items()
            }
            self.vision = TruthVision(
                self.true_poses,
                self.controlled_body,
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
        sensors: dict[str, SimCamera] = {}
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
            sensors[name] = camera
            self.cameras[name] = camera
        for camera in sensors.values():
            camera.activate()
        self.sensors = sensors
        triggered = {c.trigger for c in self.config.cameras.values()} == {"software"}
        if triggered:
            self.frame_trigger = self.trigger_cameras
            self.trigger_cameras()
        for camera in self.sensors.values():
            camera.grab(timeout=30.0)  # the worker's first render compiles the kernel
        pairing = FramePairing(self.sensors, *self._frame_grid, by_frame_id=triggered)
        self.cameras = {name: PairedCamera(cam, pairing) for name, cam in self.sensors.items()}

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
