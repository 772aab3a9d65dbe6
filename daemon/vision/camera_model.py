"""Affine (orthographic, telecentric) camera model: stage-frame points to full-sensor pixels.

Per camera ``e = J q + c`` where ``q`` is a point in the rig's stage frame (metres), ``e`` =
(u, v) in full-sensor pixels (u = column, rightward; v = row, downward; the centre of pixel
(0, 0) is at (0, 0)), ``J`` is 2x3 in px/m and ``c`` (2,) in px. A telecentric lens gives exactly
this model; a stage-move calibration (``calibration``) fits ``J`` directly, so it absorbs
magnification, camera roll, stage skew and the camera-to-camera angle at once.

The viewing direction ``d`` (unit, stage frame) spans null(J); its sign is fixed as
``J[0] x J[1]`` (camera x right, y down, so d points from the camera into the scene).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Pixel pitch of both rig cameras (Sony ICX625 sensor), metres.
PIXEL_PITCH = 3.45e-6


@dataclass(frozen=True)
class SensorSpec:
    """A camera sensor: full size in pixels and pixel pitch (m)."""

    name: str
    width: int
    height: int
    pixel_pitch: float = PIXEL_PITCH


#: Allied Vision Prosilica GC2450 (camera i in the paper).
GC2450 = SensorSpec("Allied Vision GC2450", 2448, 2050)
#: Point Grey GRAS-50S5M-C (camera j in the paper).
POINT_GREY_50S5M = SensorSpec("Point Grey 50S5M-C", 2448, 2048)

#: Default magnification of the simulated optics: 1x telecentric, so one pixel sees 3.45 um in
#: the object and the 985 um parts are 285.5 px wide, leaving ~2.4 mm of field for the approach.
DEFAULT_MAGNIFICATION = 1.0


@dataclass(frozen=True, eq=False)
class CameraModel:
    """One camera's affine map ``e = J q + c`` (J (2,3) px/m, c (2,) px) and its sensor size."""

    name: str
    J: np.ndarray
    c: np.ndarray
    width: int = GC2450.width
    height: int = GC2450.height
    _view: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        J = np.array(self.J, dtype=float)
        c = np.array(self.c, dtype=float).reshape(-1)
        if J.shape != (2, 3) or not np.all(np.isfinite(J)):
            raise ValueError(f"camera {self.name!r}: J must be a finite 2x3 matrix, got {J.tolist()}")
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"camera {self.name!r}: c must be 2 finite numbers, got {c.tolist()}")
        n = np.cross(J[0], J[1])
        norm = float(np.linalg.norm(n))
        if norm < 1e-12 * float(np.linalg.norm(J)) ** 2 or norm == 0.0:
            raise ValueError(f"camera {self.name!r}: J has rank < 2 (no viewing direction)")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera {self.name!r}: sensor size must be positive")
        J.flags.writeable = False
        c.flags.writeable = False
        view = n / norm
        view.flags.writeable = False
        object.__setattr__(self, "J", J)
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "_view", view)

    @property
    def view_direction(self) -> np.ndarray:
        """Unit viewing direction in the stage frame (null(J), from camera into the scene)."""
        return self._view

    def project(self, points: np.ndarray) -> np.ndarray:
        """Stage points (3,) or (N,3) in m -> pixels (2,) or (N,2)."""
        q = np.asarray(points, dtype=float)
        return q @ self.J.T + self.c

    def project_direction(self, vector: np.ndarray) -> np.ndarray:
        """A stage-frame direction/displacement (m) -> image displacement (px); no offset."""
        return np.asarray(vector, dtype=float) @ self.J.T

    def depth(self, points: np.ndarray) -> np.ndarray:
        """Signed depth of stage points along the viewing direction (m)."""
        return np.asarray(points, dtype=float) @ self._view

    def pixels_per_metre(self) -> float:
        """Mean scale (px/m): the RMS of J's two singular values."""
        s = np.linalg.svd(self.J, compute_uv=False)
        return float(math.sqrt(0.5 * (s[0] ** 2 + s[1] ** 2)))

    def with_params(self, J: np.ndarray | None = None, c: np.ndarray | None = None) -> CameraModel:
        return CameraModel(
            self.name, self.J if J is None else J, self.c if c is None else c, self.width, self.height
        )


def orthographic_camera(
    name: str,
    view: np.ndarray,
    up: np.ndarray = (0.0, 0.0, 1.0),
    *,
    magnification: float = DEFAULT_MAGNIFICATION,
    sensor: SensorSpec = GC2450,
    roll: float = 0.0,
    centre: np.ndarray = (0.0, 0.0, 0.0),
) -> CameraModel:
    """An ideal telecentric camera looking along ``view`` (stage frame), image "up" ~ ``up``.

    ``magnification`` is the optical magnification (sensor pixel pitch / object pixel size),
    ``roll`` (rad) rotates the image about the view axis, and the stage point ``centre`` (m)
    lands on the sensor centre.
    """
    d = np.asarray(view, dtype=float)
    d = d / np.linalg.norm(d)
    up_v = np.asarray(up, dtype=float)
    down = -(up_v - (up_v @ d) * d)
    if np.linalg.norm(down) < 1e-9:
        raise ValueError(f"camera {name!r}: 'up' is parallel to the viewing direction")
    down /= np.linalg.norm(down)
    right = np.cross(down, d)  # so that right x down = d
    cr, sr = math.cos(roll), math.sin(roll)
    r1 = cr * right + sr * down
    r2 = -sr * right + cr * down
    scale = magnification / sensor.pixel_pitch
    J = scale * np.vstack([r1, r2])
    centre_px = np.array([(sensor.width - 1) / 2.0, (sensor.height - 1) / 2.0])
    c = centre_px - J @ np.asarray(centre, dtype=float)
    return CameraModel(name, J, c, sensor.width, sensor.height)


def default_rig_cameras(magnification: float = DEFAULT_MAGNIFICATION) -> tuple[CameraModel, CameraModel]:
    """The paper's two horizontal cameras, ideal and orthogonal, centred on the stage origin.

    Camera i looks along +y with u = +x; camera j looks along +x with u = -y; in both v = -z.
    """
    cam_i = orthographic_camera("i", (0.0, 1.0, 0.0), magnification=magnification, sensor=GC2450)
    cam_j = orthographic_camera("j", (1.0, 0.0, 0.0), magnification=magnification, sensor=POINT_GREY_50S5M)
    return cam_i, cam_j
