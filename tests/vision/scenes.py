"""Seeded synthetic scenes for the vision tests and the bench: a perturbed, non-orthogonal pair
of telecentric cameras and two 985 um parts (a from below, b from above), optionally with
gripper jaws on b."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.geometry.types import Cylinder
from daemon.vision.camera_model import CameraModel, default_rig_cameras
from sim_backends.render import RenderParams, render

D = 985e-6


def perturbed_cameras(rng: np.random.Generator) -> tuple[CameraModel, CameraModel]:
    """The rig's two cameras with +-0.3 % scale, +-0.5 deg roll, ~1.2 deg non-orthogonality,
    0.1 deg stage skew and a few px of offset."""
    out = []
    skew = np.eye(3)
    skew[0, 1] = math.radians(0.1)  # x-y (unobservable with two horizontal views)
    skew[0, 2] = math.radians(0.1)  # x-z
    for k, cam in enumerate(default_rig_cameras()):
        yaw = math.radians(1.2) * (1 if k == 0 else 0) + rng.normal(0, math.radians(0.2))
        roll = rng.normal(0, math.radians(0.5))
        scale = 1.0 + rng.normal(0, 0.003)
        cz, sz = math.cos(yaw), math.sin(yaw)
        Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        cr, sr = math.cos(roll), math.sin(roll)
        R2 = np.array([[cr, -sr], [sr, cr]])
        J = scale * R2 @ cam.J @ Rz @ skew
        c = cam.c + rng.normal(0, 5.0, 2)
        out.append(CameraModel(cam.name, J, c, cam.width, cam.height))
    return out[0], out[1]


def tilted(rng: np.random.Generator, up: float, max_tilt_deg: float) -> np.ndarray:
    tilt = math.radians(rng.uniform(0, max_tilt_deg))
    az = rng.uniform(0, 2 * math.pi)
    return np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), up * math.cos(tilt)])


@dataclass
class Scene:
    a: Cylinder
    b: Cylinder
    clutter: list[Cylinder]

    @property
    def objects(self) -> list[Cylinder]:
        return [self.a, self.b, *self.clutter]


def clearance_px(a: Cylinder, b: Cylinder, cam: CameraModel) -> float:
    """Image gap between the two facing end outlines along the image vertical (px), from the
    end-centre offset minus both end-ellipse caps (approximate: ignores the lateral offset)."""
    from daemon.vision.reconstruct import cap_px

    dv = float(cam.project(a.base)[1] - cam.project(b.base)[1])
    return dv - cap_px(cam, a.axis, a.radius) - cap_px(cam, b.axis, b.radius)


def random_scene(
    rng: np.random.Generator,
    *,
    clearance_range=(6.0, 80.0),
    max_tilt_deg: float = 10.0,
    depth: float = 200e-6,
    jaws: bool = True,
    cams=None,
) -> Scene:
    """a's end (top face) below b's end (bottom face); axes from the disks into the bodies.

    Near contact means: the facing end outlines are ``clearance_range`` px apart in the image
    (closer, the silhouettes merge and no silhouette method can separate the parts)."""
    cams = cams if cams is not None else default_rig_cameras()
    a_end = np.array([rng.uniform(-depth, depth), rng.uniform(-depth, depth), rng.uniform(-300e-6, 0.0)])
    a_axis = tilted(rng, -1.0, max_tilt_deg)
    b_axis = tilted(rng, 1.0, max_tilt_deg)
    lateral = np.array([rng.uniform(-60e-6, 60e-6), rng.uniform(-60e-6, 60e-6), 0.0])
    target = rng.uniform(*clearance_range)
    a = Cylinder(a_end, a_axis, math.inf, D)
    # Clearance grows linearly with the vertical gap: solve for the gap giving the target in the
    # tighter view.
    probe = [Cylinder(a_end + lateral + [0, 0, g], b_axis, math.inf, D) for g in (0.0, 1e-4)]
    worst = [min(clearance_px(a, pb, cam) for cam in cams) for pb in probe]
    gap = 1e-4 * (target - worst[0]) / (worst[1] - worst[0])
    b_end = a_end + lateral + np.array([0.0, 0.0, gap])
    b = Cylinder(b_end, b_axis, math.inf, D)
    clutter = []
    if jaws:
        # Two jaw fingers (0.5 mm round) pressing b from both sides, 5 half-widths (2.5 mm)
        # above its end.
        centre = b_end + 2.5e-3 * b_axis
        side = np.cross(b_axis, [0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        for sgn in (1.0, -1.0):
            start = centre + sgn * side * (0.5 * D + 0.25e-3)
            clutter.append(Cylinder(start + np.array([0, -0.3e-3, 0]), [0.0, 1.0, 0.0], 0.6e-3, 0.5e-3))
    return Scene(a, b, clutter)


#: The test optics: defocus of an NA 0.05 lens, harder than the renderer's default (NA 0.02).
HARD = RenderParams(defocus_sigma_per_m=7.0e3)


def render_views(
    scene: Scene, cams, rng: np.random.Generator, params: RenderParams | None = None, roi=None
) -> list[np.ndarray]:
    return [render(scene.objects, cam, roi, rng, params or HARD) for cam in cams]


def angle_between(u: np.ndarray, v: np.ndarray) -> float:
    c = float(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))
    return math.acos(max(-1.0, min(1.0, c)))
