"""The simulated rig for ``microrig calibrate`` with no ``--config``, assembled in the composition
root: the stage emulators and real drivers of :class:`daemon.cli.sim_rig_assembly.SimRig`, plus
rendering :class:`SimCamera` s whose camera models are a randomly perturbed version of the rig's
true cameras (:func:`sim_backends.calibration_rig.perturbed_models`) that the wizard must
recover; with ``seed=None`` they are the rig's true cameras themselves (``sim_truth.toml``).

The world runs on a scaled clock (:class:`sim_backends.calibration_rig.ScaledClock`, default 50x
real time) so that the grid moves of a calibration take seconds, not minutes; the drivers and the
wizard see ordinary behaviour. The cameras are software-triggered (one render per request), with
an ROI around the calibrated part and focused on its start position.
"""

from __future__ import annotations

import numpy as np

from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from daemon.config_schema import RigConfig
from daemon.geometry.types import Cylinder
from daemon.kinematics import RIG_AXES
from drivers.camera import CameraSettings, TriggerMode
from drivers.stage import StageController
from sim_backends.calibration_rig import Perturbation, ScaledClock, perturbed_models, roi_around
from sim_backends.render import RenderParams
from sim_backends.sim_camera import SimCamera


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
                settings=CameraSettings(roi=roi_around(model, start_b), trigger=TriggerMode.SOFTWARE),
            )
        self.controllers: dict[str, StageController] = {}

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
