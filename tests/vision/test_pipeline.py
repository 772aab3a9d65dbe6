"""Vision on rendered frames: per-view and 3-D accuracy on seeded poses, degenerate axes, typed
rejections, tracking. Ground truth is the renderer's scene; the cameras are perturbed and
non-orthogonal (the reconstruction uses the true camera models here; calibration is tested in
tests/calibration)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.geometry.types import Cylinder
from daemon.vision.camera_model import CameraModel, orthographic_camera
from daemon.vision.extract import Prior, refine
from daemon.vision.reconstruct import axis_from_views, reconstruct
from daemon.vision.tracker import StereoTracker, ViewTracker
from daemon.vision.types import DegenerateAxisError, RejectReason, VisionRejectedError
from sim_backends.render import RenderParams, render
from tests.vision.scenes import D, angle_between, perturbed_cameras, random_scene, render_views

UP, DOWN = -math.pi / 2, math.pi / 2  # image direction free end -> body: b runs up, a runs down


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.fixture(scope="module")
def twenty_poses():
    """20 seeded scenes (near contact: 6-80 px between the facing outlines, tilt 0-10 deg,
    depth +-200 um, jaws on b) measured by fresh stereo trackers (coarse search + refinement)."""
    rng = np.random.default_rng(20261213)
    cams = perturbed_cameras(rng)
    out = []
    for _ in range(20):
        scene = random_scene(rng, cams=cams)
        imgs = render_views(scene, cams, rng)
        for cyl, direction in ((scene.a, DOWN), (scene.b, UP)):
            tr = StereoTracker("part", cams, D, expected_angles=[direction, direction])
            pose = tr.update(imgs)
            out.append((cams, cyl, pose, tr.last_observations))
    return out


def test_per_view_accuracy_meets_goals(twenty_poses) -> None:
    lat, along, ang = [], [], []
    for cams, cyl, _pose, observations in twenty_poses:
        for cam, obs in zip(cams, observations, strict=True):
            u = cam.project_direction(cyl.axis)
            u /= np.linalg.norm(u)
            d = obs.end_px - cam.project(cyl.base)
            lat.append(d @ [-u[1], u[0]])
            along.append(d @ u)
            ang.append(math.degrees(_wrap(obs.angle - math.atan2(u[1], u[0]))))
    rms = [float(np.sqrt(np.mean(np.square(v)))) for v in (lat, along, ang)]
    assert rms[0] <= 0.05, f"lateral rms {rms[0]:.4f} px"
    assert rms[1] <= 0.05, f"along-axis rms {rms[1]:.4f} px"
    assert rms[2] <= 0.005, f"angle rms {rms[2]:.5f} deg"
    assert max(abs(v) for v in ang) <= 0.015


def test_3d_accuracy_meets_goals(twenty_poses) -> None:
    pos = [float(np.linalg.norm(pose.end - cyl.base)) for _, cyl, pose, _ in twenty_poses]
    ang = [math.degrees(angle_between(pose.axis, cyl.axis)) for _, cyl, pose, _ in twenty_poses]
    assert float(np.sqrt(np.mean(np.square(pos)))) <= 0.5e-6
    assert max(pos) <= 1.0e-6
    assert max(ang) <= 0.01
    assert all(pose.residual_px < 0.2 for _, _, pose, _ in twenty_poses)


def test_near_horizontal_axis_reports_low_conditioning_not_a_wrong_angle() -> None:
    rng = np.random.default_rng(5)
    cams = perturbed_cameras(rng)
    # 2 deg above horizontal, running off to +x and +y (seen obliquely in both cameras).
    axis = np.array(
        [math.cos(math.radians(2)) * 0.6, math.cos(math.radians(2)) * 0.8, math.sin(math.radians(2))]
    )
    cyl = Cylinder((0.0, 0.0, 0.0), axis, math.inf, D)
    imgs = [render([cyl], cam, None, rng) for cam in cams]
    # Found by the coarse search (no prior): the end caps are large ellipses in both views.
    observations = [
        ViewTracker(0.5 * D * cam.pixels_per_metre()).update(img) for cam, img in zip(cams, imgs, strict=True)
    ]
    with pytest.raises(DegenerateAxisError) as info:
        reconstruct(cams, observations)
    assert info.value.reason is RejectReason.DEGENERATE
    assert info.value.conditioning < 0.1
    # The end point does not depend on the axis and is still good.
    assert np.linalg.norm(info.value.end - cyl.base) < 1e-6
    _, cond = axis_from_views(cams, [o.angle for o in observations])
    assert cond == pytest.approx(info.value.conditioning)


def test_a_third_top_camera_resolves_the_horizontal_axis() -> None:
    rng = np.random.default_rng(6)
    cams = list(perturbed_cameras(rng))
    top = orthographic_camera("top", (0.0, 0.0, -1.0), up=(0.0, 1.0, 0.0), roll=0.01)
    cams.append(CameraModel("top", top.J, top.c + [3.0, -2.0], top.width, top.height))
    axis = np.array([0.6, 0.8, math.tan(math.radians(2))])
    cyl = Cylinder((10e-6, -20e-6, 5e-6), axis, math.inf, D)
    observations = [
        ViewTracker(0.5 * D * cam.pixels_per_metre()).update(render([cyl], cam, None, rng)) for cam in cams
    ]
    pose = reconstruct(cams, observations)
    assert pose.conditioning > 0.5
    assert math.degrees(angle_between(pose.axis, cyl.axis)) < 0.02
    assert np.linalg.norm(pose.end - cyl.base) < 1.5e-6


def _scene_images(seed: int, params: RenderParams | None = None):
    rng = np.random.default_rng(seed)
    cams = perturbed_cameras(rng)
    scene = random_scene(rng, cams=cams, clearance_range=(40.0, 60.0))
    return cams, scene, render_views(scene, cams, rng, params)


@pytest.mark.parametrize("blur", [11.0, 14.0])
def test_out_of_focus_is_rejected_with_its_reason(blur) -> None:
    cams, scene, imgs = _scene_images(11, RenderParams(blur_sigma=blur))
    tr = ViewTracker(0.5 * D * cams[0].pixels_per_metre(), UP)
    with pytest.raises(VisionRejectedError) as info:
        tr.update(imgs[0])
    assert info.value.reason is RejectReason.OUT_OF_FOCUS
    assert tr.last is None


def test_end_out_of_view_is_rejected() -> None:
    cams, scene, imgs = _scene_images(12)
    cam = cams[0]
    e = cam.project(scene.b.base)
    # An ROI that cuts through b's end: the end calipers leave the image.
    roi = imgs[0][int(e[1]) - 600 : int(e[1]) + 3, :]
    with pytest.raises(VisionRejectedError) as info:
        refine(roi, Prior((e[0], e[1]), UP, 0.5 * D * cam.pixels_per_metre()), offset=(0, int(e[1]) - 600))
    assert info.value.reason is RejectReason.OUT_OF_VIEW


def test_occluded_end_is_rejected() -> None:
    rng = np.random.default_rng(13)
    cams = perturbed_cameras(rng)
    cam = cams[0]
    part = Cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), math.inf, D)
    blob = Cylinder((-0.8e-3, -0.3e-3, 0.0), (1.0, 0.0, 0.0), 1.6e-3, 0.3e-3)  # a bar across the end
    img = render([part, blob], cam, None, rng)
    e = cam.project(part.base)
    with pytest.raises(VisionRejectedError) as info:
        refine(img, Prior((e[0], e[1]), UP, 0.5 * D * cam.pixels_per_metre()))
    assert info.value.reason in (RejectReason.OCCLUDED, RejectReason.BAD_FIT)


def test_pose_jump_against_the_prediction_is_rejected() -> None:
    cams, scene, imgs = _scene_images(14)
    cam = cams[0]
    e = cam.project(scene.b.base)
    u = cam.project_direction(scene.b.axis)
    tr = ViewTracker(0.5 * D * cam.pixels_per_metre(), UP)
    predicted = Prior((e[0] + 70.0, e[1]), math.atan2(u[1], u[0]), 0.5 * D * cam.pixels_per_metre())
    with pytest.raises(VisionRejectedError) as info:
        tr.update(imgs[0], predicted=predicted)
    assert info.value.reason is RejectReason.POSE_JUMP


def test_wrong_diameter_part_is_not_taken_for_the_tracked_one() -> None:
    rng = np.random.default_rng(15)
    cams = perturbed_cameras(rng)
    thin = Cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), math.inf, 0.6e-3)
    img = render([thin], cams[0], None, rng)
    tr = ViewTracker(0.5 * D * cams[0].pixels_per_metre(), UP)
    with pytest.raises(VisionRejectedError) as info:
        tr.update(img)
    assert info.value.reason in (RejectReason.NOT_FOUND, RejectReason.WIDTH_MISMATCH)


def test_tracking_follows_a_moving_part_with_one_coarse_search_in_an_roi() -> None:
    rng = np.random.default_rng(16)
    cams = perturbed_cameras(rng)
    tr = StereoTracker("b", cams, D, expected_angles=[UP, UP])
    a = Cylinder((0.0, 0.0, -0.3e-3), (0.02, 0.0, -1.0), math.inf, D)
    errs = []
    for k in range(12):
        b = Cylinder((20e-6 * k, -10e-6 * k, 5e-6 * k), (0.05, 0.03, 1.0), math.inf, D)
        imgs, offs = [], []
        for cam in cams:
            e = cam.project(b.base)
            x0, y0 = int(e[0]) - 320, int(e[1]) - 400
            imgs.append(render([a, b], cam, (x0, y0, 640, 480), rng))
            offs.append((x0, y0))
        pose = tr.update(imgs, offs)
        errs.append(float(np.linalg.norm(pose.end - b.base)))
    assert [v.coarse_searches for v in tr.views] == [1, 1]
    assert max(errs) < 1e-6


def _observation(cam: CameraModel, cyl: Cylinder):
    from daemon.vision.types import CylinderObservation, Quality

    u = cam.project_direction(cyl.axis)
    return CylinderObservation(
        cam.project(cyl.base), math.atan2(u[1], u[0]), 285.5, 0.0, Quality(0.01, 0.01, 170.0, 1.0, 1.0)
    )


def test_views_of_different_parts_are_flagged_inconsistent() -> None:
    cams = perturbed_cameras(np.random.default_rng(30))
    a = Cylinder((0.0, 0.0, 0.0), (0.02, 0.01, -1.0), math.inf, D)
    b = Cylinder((30e-6, -20e-6, 120e-6), (0.0, 0.03, 1.0), math.inf, D)
    good = reconstruct(cams, [_observation(c, b) for c in cams])
    assert good.residual_px < 1e-6 and np.linalg.norm(good.end - b.base) < 1e-12
    with pytest.raises(VisionRejectedError) as info:
        reconstruct(cams, [_observation(cams[0], a), _observation(cams[1], b)])  # b mistaken for a in j
    assert info.value.reason is RejectReason.INCONSISTENT_VIEWS


def test_low_contrast_is_rejected() -> None:
    rng = np.random.default_rng(31)
    cam = perturbed_cameras(rng)[0]
    part = Cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), math.inf, D)
    img = render([part], cam, None, rng, RenderParams(foreground=185.0))  # 15 DN step
    e = cam.project(part.base)
    with pytest.raises(VisionRejectedError) as info:
        refine(img, Prior((e[0], e[1]), UP, 0.5 * D * cam.pixels_per_metre(), uncertainty_px=2.0))
    assert info.value.reason is RejectReason.LOW_CONTRAST
