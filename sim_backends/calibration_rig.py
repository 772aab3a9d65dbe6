"""The pieces of the simulated rig for ``microrig calibrate`` with no ``--config``
(:class:`daemon.cli.calibration_sim_rig.CalibrationSimRig` assembles them): a scaled clock
(the world runs 50x real time by default, so that the grid moves of a calibration take seconds,
not minutes), the random perturbation of the rig's true cameras (scale, roll, yaw so the views
are not orthogonal, a stage skew folded into J, offsets) that the wizard must recover, and the
ROI of a calibration camera around the calibrated part.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from daemon.vision.camera_model import CameraModel
from drivers.camera import Roi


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


def roi_around(model: CameraModel, end: np.ndarray) -> Roi:
    """1024 px wide around the part's end, the full sensor height: the end, the grid's travel,
    several half-widths of the body (the side calipers) and the mating part below."""
    u, _ = model.project(end)
    x = int(min(max(u - 512, 0), model.width - 1024)) // 8 * 8
    return Roi(x, 0, 1024, int(model.height))
