"""Fitting maths of the calibration: per-camera stage Jacobians and rotation axes.

Camera k: the tracked end-disk centre at stage position q (m, the commanded/encoder position of
the linear axes) is seen at ``e = J_k q + c_k`` (px). ``J_k = A_k S`` (camera times stage axes),
so the fit absorbs magnification, camera roll, stage skew and the camera-to-camera angle; the
triangulation with the fitted ``J_k`` yields positions directly in stage coordinates.

Derived figures (for display and sanity checks, :func:`describe`): size of a pixel along every
stage axis (``1 / |J[:, m]|``), camera roll (the image of stage +z against the image's up),
viewing direction (``null(J)``), the angle between two viewing directions, and the stage skew
from a metric fit ``J_k = s_k R_k S`` with S upper-triangular with unit columns (x defines the
frame, y lies in the xy plane), valid when the cameras are orthographic similarities.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


class CalibrationFitError(ValueError):
    """The data cannot give a trustworthy fit (too few points, degenerate grid, ...)."""


@dataclass(frozen=True)
class JacobianFit:
    """``e = J q + c`` for one camera, with residuals over the kept points."""

    J: np.ndarray  #: (2, 3) px/m
    c: np.ndarray  #: (2,) px
    residual_rms_px: float
    residual_max_px: float
    inliers: np.ndarray  #: (N,) bool, points kept by the outlier rejection
    condition: float  #: condition number of the (centred) design matrix

    @property
    def points(self) -> int:
        return int(np.count_nonzero(self.inliers))


def fit_jacobian(
    q: np.ndarray, e: np.ndarray, *, reject_sigma: float = 4.0, min_points: int = 8, floor_px: float = 0.02
) -> JacobianFit:
    """Least-squares affine map from stage positions q (N, 3) m to image points e (N, 2) px.

    Outliers (a mis-tracked frame) are removed iteratively: points whose residual exceeds
    ``reject_sigma`` robust sigmas (1.4826 MAD, at least ``floor_px``) are dropped and the fit
    repeated, until nothing changes.
    """
    q = np.asarray(q, dtype=float)
    e = np.asarray(e, dtype=float)
    if q.ndim != 2 or q.shape[1] != 3 or e.shape != (len(q), 2):
        raise CalibrationFitError(f"expected q (N, 3) and e (N, 2), got {q.shape} and {e.shape}")
    keep = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(q), axis=1)
    if np.count_nonzero(keep) < min_points:
        raise CalibrationFitError(f"only {np.count_nonzero(keep)} usable points, need {min_points}")
    J = c = None
    for _ in range(10):
        qk, ek = q[keep], e[keep]
        mu = qk.mean(axis=0)
        A = np.column_stack([qk - mu, np.ones(len(qk))])
        sv = np.linalg.svd(qk - mu, compute_uv=False)
        if sv[-1] <= 1e-9 * max(sv[0], 1e-300):
            raise CalibrationFitError("the stage positions do not span 3-D (a degenerate grid)")
        sol, *_ = np.linalg.lstsq(A, ek, rcond=None)
        J = sol[:3].T
        c = sol[3] - J @ mu
        r = np.linalg.norm(q @ J.T + c - e, axis=1)
        sigma = max(1.4826 * float(np.median(r[keep])), floor_px)
        new_keep = keep & (r <= reject_sigma * sigma)
        if np.count_nonzero(new_keep) < min_points:
            raise CalibrationFitError("too many outliers: the tracked points do not follow an affine map")
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    r = np.linalg.norm(q @ J.T + c - e, axis=1)
    cond = float(sv[0] / sv[-1])
    return JacobianFit(J, c, float(np.sqrt(np.mean(r[keep] ** 2))), float(r[keep].max()), keep, cond)


def pixel_size_along_axes(J: np.ndarray) -> np.ndarray:
    """Metres of stage travel per pixel of image motion, per stage axis (x, y, z); a large
    value means the axis is nearly along the view (its image motion is small)."""
    n = np.linalg.norm(np.asarray(J, dtype=float), axis=0)
    with np.errstate(divide="ignore"):
        return np.where(n > 0, 1.0 / n, np.inf)


def camera_roll(J: np.ndarray) -> float:
    """The camera's rotation about its view axis (rad, the convention of
    :func:`daemon.vision.camera_model.orthographic_camera`): stage +z then appears turned by
    -roll from the image's up (-v), i.e. toward -u for a positive roll."""
    u, v = np.asarray(J, dtype=float)[:, 2]
    return math.atan2(-u, -v)


def view_direction(J: np.ndarray) -> np.ndarray:
    n = np.cross(J[0], J[1])
    return n / np.linalg.norm(n)


def angle_between_views(J_a: np.ndarray, J_b: np.ndarray) -> float:
    """Angle (rad, 0..pi/2) between two viewing directions (stage frame)."""
    c = abs(float(view_direction(J_a) @ view_direction(J_b)))
    return math.acos(min(1.0, c))


def _rot(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def _skew_matrix(p: np.ndarray) -> np.ndarray:
    """Unit-column upper-triangular S from the three skew angles (xy, xz, yz), rad."""
    a_xy, a_xz, a_yz = p
    ey = np.array([math.sin(a_xy), math.cos(a_xy), 0.0])
    ez = np.array([math.sin(a_xz), math.sin(a_yz), 0.0])
    ez[2] = math.sqrt(max(1.0 - ez[0] ** 2 - ez[1] ** 2, 0.0))
    return np.column_stack([[1.0, 0.0, 0.0], ey, ez])


@dataclass(frozen=True)
class StageSkew:
    """Deviations from 90 deg between stage axes (rad) for the pairs (x, y), (x, z), (y, z).

    ``observable`` flags the angles the cameras can see: with two horizontal cameras the x-y
    angle is confounded with the cameras' yaw (each axis lies along one view), so it is reported
    as unobservable and left at 0."""

    angles: np.ndarray
    observable: np.ndarray
    residual: float  #: RMS relative misfit of the metric model J_k = s_k R_k S


def stage_skew(Js: Sequence[np.ndarray], iterations: int = 60) -> StageSkew:
    """Fit ``J_k = s_k R_k S`` (S: unit columns, x along x, y in the xy plane) by
    Levenberg-Marquardt; needs two or more cameras. A skew angle whose effect on the J_k other
    parameters can mimic (1-sigma error > 0.02 deg for a 1e-4 relative error in J) is fixed at
    0 and the rest refitted, the least observable first."""
    if len(Js) < 2:
        raise CalibrationFitError("stage skew needs two or more cameras")
    Js = [np.asarray(J, dtype=float) for J in Js]
    fixed = np.zeros(3, dtype=bool)
    while True:
        x, jd, misfit = _skew_fit(Js, fixed, iterations)
        sigma = np.full(3, np.inf)
        free = [i for i in range(3) if not fixed[i]]
        cols = [i for i in range(jd.shape[1]) if i >= 3 or not fixed[i]]
        for i in free:
            others = jd[:, [c for c in cols if c != i]]
            coef, *_ = np.linalg.lstsq(others, jd[:, i], rcond=None)
            unique = float(np.linalg.norm(jd[:, i] - others @ coef))
            sigma[i] = 1e-4 / max(unique, 1e-300)
        bad = [i for i in free if sigma[i] >= math.radians(0.02)]
        if not bad:
            return StageSkew(np.where(fixed, 0.0, x[:3]), ~fixed, misfit)
        fixed[max(bad, key=lambda i: sigma[i])] = True


def _skew_fit(
    Js: Sequence[np.ndarray], fixed: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray, float]:
    params = [np.zeros(3)]
    for J in Js:
        U, sv, Vt = np.linalg.svd(J)
        R2 = U @ Vt[:2]
        R3 = np.vstack([R2, np.cross(R2[0], R2[1])])
        params.append(np.concatenate([[math.log(float(sv.mean()))], _rotvec(R3)]))
    x = np.concatenate(params)
    data = np.concatenate([J.ravel() for J in Js])
    norm = float(np.linalg.norm(data)) / math.sqrt(len(data))
    # A tiny prior keeps free skews defined; a stiff one holds fixed skews at 0.
    prior = np.where(fixed, 1e3, 1e-6)

    def resid(x: np.ndarray) -> np.ndarray:
        S = _skew_matrix(x[:3])
        out = [
            (math.exp(x[3 + 4 * k]) * _rot(x[4 + 4 * k : 7 + 4 * k])[:2] @ S).ravel() for k in range(len(Js))
        ]
        return np.concatenate([(np.concatenate(out) - data) / norm, prior * x[:3]])

    def jacobian(x: np.ndarray, r: np.ndarray) -> np.ndarray:
        jac = np.empty((len(r), len(x)))
        for i in range(len(x)):
            dx = np.zeros_like(x)
            dx[i] = 1e-7
            jac[:, i] = (resid(x + dx) - r) / 1e-7
        return jac

    lam = 1e-3
    r = resid(x)
    cost = float(r @ r)
    for _ in range(iterations):
        jac = jacobian(x, r)
        H = jac.T @ jac
        g = jac.T @ r
        step = np.zeros_like(x)
        while True:  # Levenberg-Marquardt: damp until the step lowers the cost
            try:
                step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -g)
            except np.linalg.LinAlgError:
                step = np.zeros_like(x)
            try:
                r_new = resid(x + step)
            except OverflowError:
                r_new = None
            if r_new is not None and float(r_new @ r_new) <= cost:
                x, r, cost = x + step, r_new, float(r_new @ r_new)
                lam = max(lam / 3.0, 1e-12)
                break
            lam *= 5.0
            if lam > 1e12:
                break
        if lam > 1e12 or np.linalg.norm(step) < 1e-13:
            break
    jac = jacobian(x, r)
    return x, jac[:-3], float(np.sqrt(np.mean(r[:-3] ** 2)))


def _rotvec(R: np.ndarray) -> np.ndarray:
    ang = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))
    if ang < 1e-12:
        return np.zeros(3)
    return ang / (2 * math.sin(ang)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


@dataclass(frozen=True)
class RotationAxisFit:
    point: np.ndarray  #: a point on the axis (the one nearest the tracked points' centroid), m
    direction: np.ndarray  #: unit, right-handed with increasing angle
    residual_m: float  #: RMS of tracked end points against the fitted rotation


def fit_rotation_axis(angles: Sequence[float], ends: np.ndarray, axes: np.ndarray) -> RotationAxisFit:
    """Locate a rotation stage's axis from poses tracked while it turns.

    Args:
        angles: the stage angle of each pose (rad, from its encoder).
        ends: (N, 3) tracked end-disk centres, m.
        axes: (N, 3) tracked unit cylinder axes.

    The direction w is the unit vector that best satisfies ``R(w, theta_k - theta_0)`` mapping
    the first pose's axis and end-point offsets onto the later ones (Gauss-Newton from the
    least-squares normal of the axis and end-point differences); the point p solves
    ``(I - R_k) p = C_k - R_k C_0`` in least squares (plus ``w . p = w . centroid``).
    """
    th = np.asarray(angles, dtype=float)
    C = np.asarray(ends, dtype=float)
    A = np.asarray(axes, dtype=float)
    if len(th) < 3 or C.shape != (len(th), 3) or A.shape != (len(th), 3):
        raise CalibrationFitError("a rotation axis needs three or more poses with ends and axes")
    if float(np.ptp(th)) < math.radians(2.0):
        raise CalibrationFitError("the rotation swept less than 2 deg: the axis is not observable")
    # Initial direction: orthogonal to every change of the axis vector and of the end point
    # (each block scaled to unit size, so neither swamps the other's weak direction).
    dA = A[1:] - A[0]
    dC = C[1:] - C[0]
    D = np.vstack([dA / max(float(np.abs(dA).max()), 1e-15), dC / max(float(np.abs(dC).max()), 1e-15)])
    w = np.linalg.svd(D)[2][-1]
    centroid = C.mean(axis=0)

    def solve_point(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows, rhs = [], []
        for k in range(len(th)):
            R = _rot(w * (th[k] - th[0]))
            rows.append(np.eye(3) - R)
            rhs.append(C[k] - R @ C[0])
        rows.append(w[None, :])
        rhs.append(np.array([w @ centroid]))
        M = np.vstack(rows)
        b = np.concatenate(rhs)
        p, *_ = np.linalg.lstsq(M, b, rcond=None)
        res = (M @ p - b)[:-1]
        return p, res

    def residuals(w: np.ndarray) -> np.ndarray:
        p, res = solve_point(w)
        ra = [A[k] - _rot(w * (th[k] - th[0])) @ A[0] for k in range(len(th))]
        return np.concatenate([res / 1e-3, np.concatenate(ra)])  # end points per mm, axes per rad

    # Sign: the sense of rotation that explains the poses better.
    if float(residuals(-w) @ residuals(-w)) < float(residuals(w) @ residuals(w)):
        w = -w
    for _ in range(30):
        r = residuals(w)
        jac = np.empty((len(r), 2))
        # Perturb w in its tangent plane.
        t1 = np.cross(w, [1.0, 0.0, 0.0])
        if np.linalg.norm(t1) < 0.5:
            t1 = np.cross(w, [0.0, 1.0, 0.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(w, t1)
        for i, t in enumerate((t1, t2)):
            wp = w + 1e-7 * t
            jac[:, i] = (residuals(wp / np.linalg.norm(wp)) - r) / 1e-7
        step, *_ = np.linalg.lstsq(jac, -r, rcond=None)
        cost = float(r @ r)
        for _ in range(30):  # backtrack until the cost falls
            cand = w + step[0] * t1 + step[1] * t2
            cand /= np.linalg.norm(cand)
            rc = residuals(cand)
            if float(rc @ rc) <= cost:
                break
            step = 0.5 * step
        else:
            break
        w = cand
        if np.linalg.norm(step) < 1e-12:
            break
    p, res = solve_point(w)
    per_point = res.reshape(-1, 3)
    return RotationAxisFit(p, w, float(np.sqrt(np.mean(np.sum(per_point**2, axis=1)))))


@dataclass(frozen=True)
class CameraSummary:
    name: str
    pixel_size_m: np.ndarray  #: per stage axis, m/px
    roll: float  #: rad
    view: np.ndarray  #: unit, stage frame


def describe(names: Sequence[str], Js: Sequence[np.ndarray]) -> tuple[list[CameraSummary], float, StageSkew]:
    """Per-camera figures, the angle between the first two views (rad) and the stage skew."""
    cams = [
        CameraSummary(n, pixel_size_along_axes(J), camera_roll(J), view_direction(J))
        for n, J in zip(names, Js, strict=True)
    ]
    angle = angle_between_views(Js[0], Js[1])
    return cams, angle, stage_skew(Js)
