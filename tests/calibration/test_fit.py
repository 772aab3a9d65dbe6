"""Calibration maths on synthetic data (no rendering)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.fit import (
    CalibrationFitError,
    angle_between_views,
    camera_roll,
    fit_jacobian,
    fit_rotation_axis,
    pixel_size_along_axes,
    stage_skew,
)
from daemon.vision.camera_model import default_rig_cameras, orthographic_camera
from tests.depth import examples


def _grid(n: int = 5, span: float = 100e-6) -> np.ndarray:
    g = np.linspace(-span, span, n)
    return np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T


def test_jacobian_fit_recovers_map_and_rejects_outliers() -> None:
    rng = np.random.default_rng(1)
    cam, _ = default_rig_cameras()
    J = cam.J @ np.array([[1, 0, 0.002], [0, 1, 0], [0, 0, 1.0]]) * 1.003
    q = _grid() + [1e-3, -2e-3, 0.5e-3]
    e = q @ J.T + cam.c + rng.normal(0, 0.02, (len(q), 2))
    e[[3, 50, 77]] += [[4.0, 0.0], [0.0, -6.0], [2.0, 2.0]]  # mis-tracked frames
    fit = fit_jacobian(q, e)
    assert fit.points == len(q) - 3
    assert not fit.inliers[[3, 50, 77]].any()
    assert np.abs(fit.J - J).max() / np.abs(J).max() < 5e-4  # 0.02 px noise over a 58 px span
    centre = q.mean(axis=0)
    assert np.abs(fit.J @ centre + fit.c - (J @ centre + cam.c)).max() < 0.01
    assert 0.01 < fit.residual_rms_px < 0.03


def test_degenerate_grid_is_refused() -> None:
    q = _grid()
    q[:, 2] = 0.0  # a plane
    cam, _ = default_rig_cameras()
    with pytest.raises(CalibrationFitError, match="3-D"):
        fit_jacobian(q, cam.project(q))


def test_pixel_size_roll_and_view_angle() -> None:
    cam = orthographic_camera("t", (0.0, 1.0, 0.0), roll=math.radians(0.4), magnification=2.0)
    size = pixel_size_along_axes(cam.J)
    assert size[0] == pytest.approx(3.45e-6 / 2, rel=1e-9)  # a roll keeps the image length
    assert size[1] > 1.0  # along the view
    assert camera_roll(cam.J) == pytest.approx(math.radians(0.4), abs=1e-12)
    other = orthographic_camera("u", (math.cos(math.radians(1.2)), math.sin(math.radians(1.2)), 0.0))
    assert math.degrees(angle_between_views(cam.J, other.J)) == pytest.approx(88.8, abs=1e-9)


@settings(max_examples=examples(15), deadline=None)
@given(xz=st.floats(-0.5, 0.5), yz=st.floats(-0.5, 0.5), yaw=st.floats(-3.0, 3.0))
def test_stage_skew_recovers_observable_angles(xz, yz, yaw) -> None:
    S = np.eye(3)
    S[0, 2] = math.sin(math.radians(xz))
    S[1, 2] = math.sin(math.radians(yz))
    S[:, 2] /= np.linalg.norm(S[:, 2])
    Js = []
    for view, sc in (((0.0, 1.0, 0.0), 1.002), ((1.0, 0.0, 0.0), 0.997)):
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        v = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array(view)
        Js.append(sc * orthographic_camera("k", v).J @ S)
    skew = stage_skew(Js)
    assert list(skew.observable) == [False, True, True]  # x-y is confounded with the yaws
    # Angle between x and z is 90 deg - xz (to first order in the other skew).
    assert math.degrees(skew.angles[1]) == pytest.approx(xz, abs=2e-3)
    assert skew.residual < 1e-9


def _rot(axis: np.ndarray, th: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def test_rotation_axis_located_from_tracked_poses() -> None:
    rng = np.random.default_rng(4)
    w = np.array([0.01, -0.02, 1.0])
    w /= np.linalg.norm(w)
    p = np.array([150e-6, -80e-6, -2e-3])
    C0 = np.array([0.0, 0.0, 0.0])
    A0 = np.array([0.05, 0.02, -1.0])
    A0 /= np.linalg.norm(A0)
    angles = np.radians(np.linspace(-10, 10, 7))
    ends = np.array([p + _rot(w, t) @ (C0 - p) for t in angles]) + rng.normal(0, 0.2e-6, (7, 3))
    axes = np.array([_rot(w, t) @ A0 for t in angles]) + rng.normal(0, 2e-5, (7, 3))
    fit = fit_rotation_axis(angles, ends, axes)
    assert math.degrees(math.acos(min(1.0, float(fit.direction @ w)))) < 0.2
    # The fitted point lies on the true axis.
    off = fit.point - p
    assert np.linalg.norm(off - (off @ w) * w) < 3e-6
    assert fit.residual_m < 1e-6


def test_rotation_axis_needs_a_real_sweep() -> None:
    with pytest.raises(CalibrationFitError, match="2 deg"):
        fit_rotation_axis([0.0, 0.001, 0.002], np.zeros((3, 3)), np.tile([0, 0, 1.0], (3, 1)))
