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


# The 50 Hz path works on 2x3 matrices and 3-vectors: plain float arithmetic (the same formulas
# as numpy's, ~10x less dispatch) where numpy's general routines cost 10-40 us a call.


def _solve3(A: list[list[float]], b: list[float]) -> list[float] | None:
    """Gaussian elimination with partial pivoting on a 3x3 system (None if singular)."""
    A = [row[:] for row in A]
    b = b[:]
    for i in range(3):
        p = max(range(i, 3), key=lambda r: abs(A[r][i]))
        if abs(A[p][i]) < 1e-300:
            return None
        A[i], A[p] = A[p], A[i]
        b[i], b[p] = b[p], b[i]
        for r in range(i + 1, 3):
            f = A[r][i] / A[i][i]
            for c in range(i, 3):
                A[r][c] -= f * A[i][c]
            b[r] -= f * b[i]
    x = [0.0, 0.0, 0.0]
    for i in (2, 1, 0):
        acc = b[i]
        for c in range(i + 1, 3):
            acc -= A[i][c] * x[c]
        x[i] = acc / A[i][i]
    return x


def triangulate(cameras: Sequence[CameraModel], points_px: Sequence[np.ndarray]) -> tuple[np.ndarray, float]:
    """Least-squares stage point (m) seen at ``points_px`` and the residual (px per d.o.f.)."""
    if len(cameras) < 2:
        raise ValueError("triangulate: needs at least two views")
    rows: list[list[float]] = []
    rhs: list[float] = []
    for c, e in zip(cameras, points_px, strict=True):
        J, cc = c.J.tolist(), c.c.tolist()
        rows += J
        rhs += [float(e[0]) - cc[0], float(e[1]) - cc[1]]
    # Normal equations (the stacked J of two or more views is well conditioned, ~1.4 for two
    # orthogonal cameras); numpy's SVD least squares if they are singular.
    AtA = [[0.0] * 3 for _ in range(3)]
    Atb = [0.0] * 3
    for r, v in zip(rows, rhs, strict=True):
        for i in range(3):
            Atb[i] += r[i] * v
            for k in range(3):
                AtA[i][k] += r[i] * r[k]
    X = _solve3(AtA, Atb)
    if X is None or not all(math.isfinite(v) for v in X):
        A = np.array(rows)
        X = np.linalg.lstsq(A, np.array(rhs), rcond=None)[0].tolist()
    sq = 0.0
    for r, v in zip(rows, rhs, strict=True):
        d = r[0] * X[0] + r[1] * X[1] + r[2] * X[2] - v
        sq += d * d
    dof = max(len(rhs) - 3, 1)
    return np.array(X), math.sqrt(sq / dof)


def _plane_normal(cam: CameraModel, phi: float) -> tuple[float, float, float]:
    """Unit normal J^T m of the back-projected plane of the image line at angle phi."""
    (j00, j01, j02), (j10, j11, j12) = cam.J.tolist()
    m0, m1 = -math.sin(phi), math.cos(phi)
    n = (j00 * m0 + j10 * m1, j01 * m0 + j11 * m1, j02 * m0 + j12 * m1)
    s = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    return (n[0] / s, n[1] / s, n[2] / s)


def _cross(a, b) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _norm3(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def plane_normals(cameras: Sequence[CameraModel], angles: Sequence[float]) -> np.ndarray:
    """Unit normals (K, 3) of the back-projected planes of the image axis lines."""
    return np.array([_plane_normal(cam, phi) for cam, phi in zip(cameras, angles, strict=True)])


def axis_from_views(cameras: Sequence[CameraModel], angles: Sequence[float]) -> tuple[np.ndarray, float]:
    """Unit axis (from the disk into the body) and its conditioning (0..1)."""
    N = [_plane_normal(cam, phi) for cam, phi in zip(cameras, angles, strict=True)]
    cond = max(_norm3(_cross(N[i], N[j])) for i, j in itertools.combinations(range(len(N)), 2))
    if len(N) == 2:
        c = _cross(N[0], N[1])
        s = max(_norm3(c), 1e-300)
        a = [c[0] / s, c[1] / s, c[2] / s]
    else:
        _, _, vt = np.linalg.svd(np.array(N))
        a = vt[-1].tolist()
    # Sign: the projected axis points along phi in the views (weighted by how long it looks).
    score = 0.0
    for cam, phi in zip(cameras, angles, strict=True):
        (j00, j01, j02), (j10, j11, j12) = cam.J.tolist()
        u0 = j00 * a[0] + j01 * a[1] + j02 * a[2]
        u1 = j10 * a[0] + j11 * a[1] + j12 * a[2]
        score += u0 * math.cos(phi) + u1 * math.sin(phi)
    if score < 0:
        a = [-a[0], -a[1], -a[2]]
    return np.array(a), cond


def _disk_image(camera: CameraModel, axis, radius: float) -> tuple[tuple[float, float], ...]:
    """The end disk's image: M = radius [J e1, J e2] (2x2, px) for an orthonormal (e1, e2)
    spanning the disk plane, as columns ((M00, M10), (M01, M11)); and J a."""
    a = (float(axis[0]), float(axis[1]), float(axis[2]))
    e1 = _cross(a, (1.0, 0.0, 0.0))
    if _norm3(e1) < 0.5:
        e1 = _cross(a, (0.0, 1.0, 0.0))
    s = _norm3(e1)
    e1 = (e1[0] / s, e1[1] / s, e1[2] / s)
    e2 = _cross(a, e1)
    (j00, j01, j02), (j10, j11, j12) = camera.J.tolist()
    cols = []
    for e in (e1, e2):
        cols.append(
            (radius * (j00 * e[0] + j01 * e[1] + j02 * e[2]), radius * (j10 * e[0] + j11 * e[1] + j12 * e[2]))
        )
    u = (j00 * a[0] + j01 * a[1] + j02 * a[2], j10 * a[0] + j11 * a[1] + j12 * a[2])
    return cols[0], cols[1], u


def cap_px(camera: CameraModel, axis: np.ndarray, radius: float) -> float:
    """Semi-minor axis (px) of the end disk's image ellipse for this axis (unit, stage frame)."""
    (m00, m10), (m01, m11), _ = _disk_image(camera, axis, radius)
    # Singular values of a 2x2 matrix: s_max from the trace of M^T M, s_min = |det| / s_max
    # (no cancellation when the disk is seen nearly edge-on, s_min << s_max).
    t = m00 * m00 + m10 * m10 + m01 * m01 + m11 * m11
    det = m00 * m11 - m01 * m10
    s_max = math.sqrt(0.5 * (t + math.sqrt(max(t * t - 4.0 * det * det, 0.0))))
    return abs(det) / s_max if s_max > 0 else 0.0


def expected_width_px(camera: CameraModel, axis: np.ndarray, radius: float) -> float:
    """Apparent diameter (px) across the projected axis."""
    (m00, m10), (m01, m11), u = _disk_image(camera, axis, radius)
    un = math.hypot(u[0], u[1])
    if un < 1e-12:
        return 2.0 * radius * camera.pixels_per_metre()
    n0, n1 = -u[1] / un, u[0] / un
    return 2.0 * math.hypot(m00 * n0 + m10 * n1, m01 * n0 + m11 * n1)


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
