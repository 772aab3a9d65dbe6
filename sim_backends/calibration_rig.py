"""The simulated rig for ``microrig calibrate`` with no ``--config``: the stage emulators and
real drivers of :class:`sim_backends.sim_rig.SimRig`, plus rendering :class:`SimCamera` s whose
camera models are a randomly perturbed version of the rig's true cameras (scale, roll, yaw so
the views are not orthogonal, a stage skew folded into J, offsets) that the wizard must
recover; with ``seed=None`` they are the rig's true cameras themselves (``sim_truth.toml``).

The world runs on a scaled clock (default 50x real time) so that the grid moves of a
calibration take seconds, not minutes; the drivers and the wizard see ordinary behaviour.
The cameras are software-triggered (one render per request), with an ROI around the calibrated
part and focused on its start position.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from daemon.config import load_config
from daemon.config_schema import RigConfig
from daemon.geometry.types import Cylinder
from daemon.kinematics import RIG_AXES
from daemon.vision.camera_model import CameraModel
from drivers.camera import CameraSettings, Roi, TriggerMode
from sim_backends.render import RenderParams
from sim_backends.sim_camera import SimCamera
from sim_backends.sim_rig import SimRig


class ScaledClock:
    """Monotonic seconds running ``scale`` times faster than real time."""

    def __init__(self, scale: float) -> None:
        self.scale = float(scale)
        self._t0 = time.monotonic()
        self._lock = threading.Lock()

    def __call__(self) -> float:
        return self.scale * (time.monotonic() - self._t0)


@dataclass(frozen=True)
class Perturbation:
    """1-sigma sizes of the random departures of the true cameras from the nominal ones."""

    scale: float = 0.003  #: relative magnification
    roll: float = math.radians(0.5)
    yaw: float = math.radians(0.8)  #: per camera about z: the views are not orthogonal
    skew_xz: float = math.radians(0.1)  #: stage skew folded into J (J = A S)
    skew_yz: float = math.radians(0.1)
    offset_px: float = 20.0


def perturbed_models(
    nominal: dict[str, CameraModel], rng: np.random.Generator, p: Perturbation | None = None
) -> dict[str, CameraModel]:
    p = p or Perturbation()
    S = np.eye(3)
    S[0, 2] = rng.normal(0.0, p.skew_xz)
    S[1, 2] = rng.normal(0.0, p.skew_yz)
    out = {}
    for name, cam in nominal.items():
        yaw = rng.normal(0.0, p.yaw)
        roll = rng.normal(0.0, p.roll)
        cz, sz = math.cos(yaw), math.sin(yaw)
        Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
        cr, sr = math.cos(roll), math.sin(roll)
        R2 = np.array([[cr, -sr], [sr, cr]])
        J = (1.0 + rng.normal(0.0, p.scale)) * R2 @ cam.J @ Rz @ S
        c = cam.c + rng.normal(0.0, p.offset_px, 2)
        out[name] = CameraModel(name, J, c, cam.width, cam.height)
    return out


def _roi_around(model: CameraModel, end: np.ndarray) -> Roi:
    """1024 px wide around the part's end, the full sensor height: the end, the grid's travel,
    several half-widths of the body (the side calipers) and the mating part below."""
    u, _ = model.project(end)
    x = int(min(max(u - 512, 0), model.width - 1024)) // 8 * 8
    return Roi(x, 0, 1024, int(model.height))


class CalibrationSimRig:
    """Stages (emulated, real drivers) and rendering cameras with a hidden true calibration.

    ``controllers`` (after :meth:`start`), ``cameras``, ``true_models`` (the ground truth the
    wizard should find), ``point_at_zero`` (b's end-disk centre at zero axis positions)."""

    def __init__(
        self,
        config: RigConfig | None = None,
        *,
        seed: int | None = 0,
        time_scale: float = 50.0,
        perturbation: Perturbation | None = None,
        render_params: RenderParams | None = None,
    ) -> None:
        self.config = config or load_config(None)
        self.clock = ScaledClock(time_scale)
        self.rig = SimRig(self.config, clock=self.clock, with_cameras=False)
        if seed is None:
            # The simulated rig's own true cameras (sim_backends/sim_truth.toml): what the
            # daemon's simulated rig renders, so the result is its calibration.
            self.true_models = dict(self.rig.camera_models)
            seed = 0
        else:
            rng = np.random.default_rng(seed)
            self.true_models = perturbed_models(self.rig.camera_models, rng, perturbation)
        zero = {name: 0.0 for name in RIG_AXES}
        self.point_at_zero = np.array(self.rig.kinematics.poses(zero)[1].cylinders[0].base)
        start_b = self.rig.true_poses()[1].cylinders[0].base
        base = render_params or RenderParams()
        self.cameras: dict[str, SimCamera] = {}
        for k, (name, model) in enumerate(self.true_models.items()):
            params = RenderParams(**{**base.__dict__, "focus_depth": float(model.depth(start_b))})
            self.cameras[name] = SimCamera(
                name,
                self._cylinders,
                model,
                params=params,
                seed=seed * 10 + k,
                clock=self.clock,
                settings=CameraSettings(roi=_roi_around(model, start_b), trigger=TriggerMode.SOFTWARE),
            )
        self.controllers = {}

    def _cylinders(self) -> list[Cylinder]:
        a, b = self.rig.true_poses()
        return [*a.cylinders, *b.cylinders]

    def start(self) -> None:
        self.rig.start()
        self.controllers = self.rig.controllers
        try:
            for cam in self.cameras.values():
                cam.configure()
                cam.activate()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for cam in self.cameras.values():
            try:
                cam.close()
            except Exception:  # noqa: BLE001 - close the rest
                pass
        self.rig.close()
        self.controllers = {}

    def __enter__(self) -> CalibrationSimRig:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
