"""The real rig for ``microrig run --config``: cameras from :mod:`drivers` (Aravis or replay),
vision from :mod:`daemon.vision` (one stereo tracker per body, through the calibration file),
stage controllers from :mod:`drivers.registry`, and the rig's kinematics.

Assumption where the config is silent: the mounting geometry of the two parts (a's disk
``pivot_depth`` above the lower arm's centre of rotation, b 3 mm above a at zero axis
positions) is that of :func:`daemon.kinematics.default_rig`; only the diameters and lengths
come from ``[bodies]``. The calibration must hold a model for every configured camera
(checked when the config is loaded).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from daemon.config_schema import CameraSettings as CameraConfig
from daemon.config_schema import RigConfig
from daemon.runtime.assemble import RigStartError, close_stages, open_all, open_stages, rig_kinematics
from daemon.runtime.trigger import SoftwareTrigger
from drivers.camera import Camera, CameraSettings, Roi, TriggerMode
from drivers.stage import StageController


def camera_settings(cam: CameraConfig) -> CameraSettings:
    roi = None if cam.roi is None else Roi(*cam.roi)
    return CameraSettings(
        roi=roi,
        binning=cam.binning,
        exposure=cam.exposure_s,
        gain=cam.gain_db,
        trigger=TriggerMode.parse(cam.trigger),
        frame_rate=cam.frame_rate_hz,
    )


def camera_priority(config: RigConfig) -> int | None:
    """SCHED_FIFO priority of the cameras' acquisition threads: just below the loop's (a frame
    the loop needs must not wait for the host's other work), or None when the loop asks none."""
    loop = config.loop.realtime_priority
    if loop is None or loop <= 1:
        return None
    return loop - 5 if loop > 5 else loop - 1


def make_camera(cam: CameraConfig, base_dir: Path) -> Camera:
    """The driver for one ``[cameras.<name>]`` table (not yet configured)."""
    settings = camera_settings(cam)
    if cam.driver == "aravis":
        from drivers.aravis_camera import AravisCamera

        return AravisCamera(cam.name, device_id=cam.device, settings=settings)
    if cam.driver == "replay":
        from drivers.replay_camera import ReplayCamera

        path = Path(cam.device)
        # Looped in real time: to the daemon a recording is a camera that never stops.
        return ReplayCamera(
            path if path.is_absolute() else base_dir / path, cam.name, loop=True, settings=settings
        )
    raise ValueError(f"camera {cam.name}: driver {cam.driver!r} is only for the simulated rig")


def open_cameras(config: RigConfig) -> dict[str, Camera]:
    """Create, configure and activate every camera (all or none; one error lists them all)."""
    base = Path(config.source).parent

    def label(name: str) -> str:
        cam = config.cameras[name]
        return f"camera {name} ({cam.driver} {cam.device})"

    def create(name: str) -> Camera:
        camera = make_camera(config.cameras[name], base)
        camera.acquisition_priority = camera_priority(config)
        return camera

    return open_all(list(config.cameras), create, label, close_cameras)


def close_cameras(cameras: Mapping[str, Camera]) -> None:
    for camera in cameras.values():
        try:
            camera.close()
        except Exception:  # on the way out: the other devices must still be closed
            pass


def make_vision(config: RigConfig):
    """The pose estimator: calibrated camera models in config order, one tracked body each."""
    from daemon.vision.calibration_file import load_calibration
    from daemon.vision.estimator import BodySpec, VisionPoseEstimator

    calibration = load_calibration(config.calibration)
    models = [calibration.camera(name) for name in config.cameras]
    bodies = [
        BodySpec(b.name, b.diameter_m, b.length_m, axis_up=b.arm == "upper") for b in config.bodies.values()
    ]
    return VisionPoseEstimator(models, bodies)


class HardwareRig:
    """Cameras, vision, stage controllers and kinematics of a real rig. ``start()`` opens every
    device (all or none); ``close()`` stops and closes them."""

    has_images = True
    vision_source = "daemon.vision (stereo trackers on the camera images)"

    def __init__(self, config: RigConfig) -> None:
        if isinstance(config.calibration, str):
            raise ValueError(
                f"{config.source}: rig.calibration {config.calibration!r} needs the simulated rig"
            )
        self.config = config
        self.kinematics = rig_kinematics(config)
        self.vision = make_vision(config)
        self.cameras: dict[str, Camera] = {}
        self.controllers: dict[str, StageController] = {}
        #: The loop's trigger for cameras with ``trigger = "software"`` (None: free-running).
        self.frame_trigger: SoftwareTrigger | None = None

    def start(self) -> None:
        self.cameras = open_cameras(self.config)
        try:
            self.controllers = open_stages(self.config)
        except RigStartError:
            close_cameras(self.cameras)
            self.cameras = {}
            raise
        triggered = [c for n, c in self.cameras.items() if self.config.cameras[n].trigger == "software"]
        if triggered:
            self.frame_trigger = SoftwareTrigger(triggered)

    def close(self) -> None:
        if self.frame_trigger is not None:
            self.frame_trigger.close()
            self.frame_trigger = None
        close_stages(self.controllers)
        close_cameras(self.cameras)
        self.controllers, self.cameras = {}, {}
