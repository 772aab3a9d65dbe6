"""3-D cylinder pose from two or more affine views (stage frame, m).

* Axis: the image line through the end with angle phi_k back-projects to a plane with normal
  ``N_k = J_k^T m_k``, ``m_k = (-sin phi_k, cos phi_k)``; the axis lies in every such plane, so
  with two views ``a ∝ N_i x N_j`` (more views: the null vector of the stacked unit normals). The
  sign makes ``J_k a`` point along ``phi_k``. Cameras need not be orthogonal.
* Conditioning: ``|N̂_i x N̂_j|`` (the best pair). It vanishes when the axis lies in the plane
  of the viewing directions — for two horizontal cameras, any horizontal axis — and the axis
  elevation is then unobservable: :class:`~daemon.vision.types.DegenerateAxisError` is raised.
* End-disk centre: ``J_k X = e_k - c_k`` stacked (2K equations, 3 unknowns), least squares; the
  residual (1 d.o.f. for two views) flags inconsistent views or a stale calibration.
* Cap size per view from the axis: the end disk projects to an ellipse whose semi-minor axis is
  ``sigma_min(R J_k [e1 e2])`` (``= R s_k |a . d_k|`` for a similarity camera). Re-fitting each
  view's end with it (:func:`daemon.vision.extract.refit_end`) removes the along-axis
  collinearity of the single-view fit.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from daemon.vision.camera_model import CameraModel
from daemon.vision.smallmath import cross3
from daemon.vision.types import (
    CylinderObservation,
    CylinderPose3D,
    DegenerateAxisError,
    RejectReason,
    VisionRejectedError,
)

#: Below this conditioning (~6 deg from the plane of the viewing directions) the axis is refused.
MIN_CONDITIONING = 0.1
#: Triangulation residual (px per degree of freedom) beyond which the views disagree.
MAX_RESIDUAL_PX = 1.5


def triangulate(cameras: Sequence[CameraModel], points_px: Sequence[np.ndarray]) -> tuple[np.ndarray, float]:
    """Least-squares stage point (m) seen at ``points_px`` and the residual (px per d.o.f.)."""
    if len(cameras) < 2:
        raise ValueError("triangulate: needs at least two views")
    A = np.vstack([c.J for c in cameras])
    b = np.concatenate([np.asarray(e, dtype=float) - c.c for c, e in zip(cameras, points_px, strict=True)])
    # Scale rows to unit norm so cameras of different magnification weigh per pixel alike.
    X, *_ = np.linalg.lstsq(A, b, rcond=None)
    r = A @ X - b
    dof = max(len(b) - 3, 1)
    return X, float(np.sqrt(r @ r / dof))


def plane_normals(cameras: Sequence[CameraModel], angles: Sequence[float]) -> np.ndarray:
    """Unit normals (K, 3) of the back-projected planes of the image axis lines."""
    out = []
    for cam, phi in zip(cameras, angles, strict=True):
        m = np.array([-math.sin(phi), math.cos(phi)])
        N = cam.J.T @ m
        out.append(N / np.linalg.norm(N))
    return np.array(out)


def axis_from_views(cameras: Sequence[CameraModel], angles: Sequence[float]) -> tuple[np.ndarray, float]:
    """Unit axis (from the disk into the body) and its conditioning (0..1)."""
    N = plane_normals(cameras, angles)
    cond = max(
        float(np.linalg.norm(cross3(N[i], N[j]))) for i, j in itertools.combinations(range(len(N)), 2)
    )
    if len(N) == 2:
        a = cross3(N[0], N[1])
        a = a / max(np.linalg.norm(a), 1e-300)
    else:
        _, _, vt = np.linalg.svd(N)
        a = vt[-1]
    # Sign: the projected axis points along phi in the views (weighted by how long it looks).
    score = sum(
        float((cam.J @ a) @ np.array([math.cos(phi), math.sin(phi)]))
        for cam, phi in zip(cameras, angles, strict=True)
    )
    if score < 0:
        a = -a
    return a, cond


def cap_px(camera: CameraModel, axis: np.ndarray, radius: float) -> float:
    """Semi-minor axis (px) of the end disk's image ellipse for this axis (unit, stage frame)."""
    a = np.asarray(axis, dtype=float)
    e1 = cross3(a, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.5:
        e1 = cross3(a, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = cross3(a, e1)
    M = radius * np.column_stack([camera.J @ e1, camera.J @ e2])
    return float(np.linalg.svd(M, compute_uv=False)[-1])


def expected_width_px(camera: CameraModel, axis: np.ndarray, radius: float) -> float:
    """Apparent diameter (px) across the projected axis."""
    a = np.asarray(axis, dtype=float)
    u = camera.J @ a
    un = float(np.linalg.norm(u))
    if un < 1e-12:
        return 2.0 * radius * camera.pixels_per_metre()
    n = np.array([-u[1], u[0]]) / un
    e1 = cross3(a, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.5:
        e1 = cross3(a, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = cross3(a, e1)
    M = radius * np.column_stack([camera.J @ e1, camera.J @ e2])
    return 2.0 * float(np.linalg.norm(M.T @ n))


def reconstruct(
    cameras: Sequence[CameraModel],
    observations: Sequence[CylinderObservation],
    *,
    min_conditioning: float = MIN_CONDITIONING,
    max_residual_px: float = MAX_RESIDUAL_PX,
) -> CylinderPose3D:
    """End-disk centre and axis from per-view observations (each already end-refitted if wanted).

    Raises:
        DegenerateAxisError: conditioning below ``min_conditioning`` (carries the end point).
        VisionRejectedError(INCONSISTENT_VIEWS): triangulation residual beyond ``max_residual_px``.
    """
    if len(cameras) != len(observations) or len(cameras) < 2:
        raise ValueError("reconstruct: needs matching cameras and observations, at least two")
    X, res = triangulate(cameras, [o.end_px for o in observations])
    if res > max_residual_px:
        raise VisionRejectedError(
            RejectReason.INCONSISTENT_VIEWS,
            f"end points disagree by {res:.2f} px (> {max_residual_px}); "
            "wrong part in one view or stale calibration",
        )
    angles = [o.angle for o in observations]
    a, cond = axis_from_views(cameras, angles)
    if cond < min_conditioning:
        raise DegenerateAxisError(cond, X, min_conditioning)
    axis_res = 0.0
    if len(cameras) > 2:
        errs = []
        for cam, phi in zip(cameras, angles, strict=True):
            u = cam.J @ a
            errs.append(
                math.atan2(
                    u[0] * math.sin(phi) - u[1] * math.cos(phi), u[0] * math.cos(phi) + u[1] * math.sin(phi)
                )
            )
        axis_res = float(np.sqrt(np.mean(np.square(errs))))
    return CylinderPose3D(X, a, res, cond, axis_res)
