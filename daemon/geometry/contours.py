"""Fig. 9 of the paper, per Table I pose: the projection plane and a distance map on it.

The paper's Fig. 9 shows, per Table I row, the contours of a and b projected on the
projection plane (a's disk plane) and the projections of the two closest points. We draw
that and, under it, the distance map of the case: the distance from a to b as b is
translated parallel to the plane (its height ``h`` over the plane and its axis kept), so
that its disk centre's projection runs over a square grid around ``C0_a``. The Table I pose
is one point of its map; the map shows how the distance, and the case, change around it.

Plane coordinates ``(x_p, y_p)``: origin ``C0_a``, unit vectors ``e1, e2`` with
``(e1, e2, -d_a)`` right-handed and ``e2`` the plane's "up" (world z projected) when the
plane is vertical; for a standing a (``d_a = -z``) they are the rig's x and y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.geometry.cases import CASE_LABELS
from daemon.geometry.paper_poses import PaperPose
from daemon.geometry.separation import separation, separation_batch


@dataclass(frozen=True, eq=False)
class PlaneFrame:
    """a's disk plane: origin ``C0_a``, in-plane unit axes ``e1``, ``e2``, normal ``d_a``."""

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    normal: np.ndarray

    def to_plane(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> plane coordinates (..., 2) (orthogonal projection)."""
        rel = np.asarray(points, dtype=float) - self.origin
        return np.stack([rel @ self.e1, rel @ self.e2], axis=-1)


@dataclass(frozen=True, eq=False)
class DistanceMap:
    """One pose's map: ``distance_m[iy, ix]`` with b's disk centre projected at
    ``(x_m[ix], y_m[iy])`` (plane coordinates, m)."""

    pose: PaperPose
    frame: PlaneFrame
    x_m: np.ndarray
    y_m: np.ndarray
    distance_m: np.ndarray
    penetration_m: np.ndarray
    case: np.ndarray  # labels, same shape as distance_m
    pose_xy_m: tuple[float, float]
    pose_case: str
    pose_distance_m: float
    closest_a_xy_m: tuple[float, float]
    closest_b_xy_m: tuple[float, float]

    def b_at(self, ix: int, iy: int) -> tuple[np.ndarray, np.ndarray]:
        """b's disk centre and axis at grid point ``(ix, iy)`` (world, m)."""
        return _moved_base(self.pose, self.frame, self.x_m[ix], self.y_m[iy]), self.pose.b.axis


def plane_frame(pose: PaperPose) -> PlaneFrame:
    """The plane coordinates of the module docstring for this pose's a."""
    d = pose.a.axis
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e2 = up - (up @ d) * d
    e2 /= np.linalg.norm(e2)
    e1 = np.cross(e2, -d)
    return PlaneFrame(pose.a.base.copy(), e1, e2, d.copy())


def _moved_base(pose: PaperPose, frame: PlaneFrame, x: float, y: float) -> np.ndarray:
    h = (pose.b.base - frame.origin) @ frame.normal
    return frame.origin + x * frame.e1 + y * frame.e2 + h * frame.normal


def distance_map(pose: PaperPose, half_width_m: float, points: int) -> DistanceMap:
    """The distance map of ``pose`` on a ``points`` x ``points`` grid spanning
    ``[-half_width_m, half_width_m]`` on both plane axes.

    Raises:
        ValueError: ``points < 2`` or a non-positive/non-finite half width.
    """
    if points < 2:
        raise ValueError(f"points: need at least 2 grid points per side, got {points}")
    if not (math.isfinite(half_width_m) and half_width_m > 0.0):
        raise ValueError(f"half_width_m: must be finite and > 0, got {half_width_m!r}")
    frame = plane_frame(pose)
    xs = np.linspace(-half_width_m, half_width_m, points)
    gx, gy = np.meshgrid(xs, xs)  # [iy, ix]
    h = (pose.b.base - frame.origin) @ frame.normal
    bases = frame.origin + gx.reshape(-1, 1) * frame.e1 + gy.reshape(-1, 1) * frame.e2 + h * frame.normal
    m = bases.shape[0]
    batch = separation_batch(
        np.tile(pose.a.base, (m, 1)),
        np.tile(pose.a.axis, (m, 1)),
        pose.a.length,
        pose.a.diameter,
        bases,
        np.tile(pose.b.axis, (m, 1)),
        pose.b.length,
        pose.b.diameter,
    )
    labels = np.array(CASE_LABELS, dtype=object)[batch.case_id].reshape(gx.shape)
    at_pose = separation(pose.a, pose.b)
    pose_xy = frame.to_plane(pose.b.base)
    pa, pb = frame.to_plane(at_pose.point_a), frame.to_plane(at_pose.point_b)
    return DistanceMap(
        pose=pose,
        frame=frame,
        x_m=xs,
        y_m=xs.copy(),
        distance_m=batch.distance.reshape(gx.shape),
        penetration_m=batch.penetration.reshape(gx.shape),
        case=labels,
        pose_xy_m=(float(pose_xy[0]), float(pose_xy[1])),
        pose_case=at_pose.case,
        pose_distance_m=at_pose.distance,
        closest_a_xy_m=(float(pa[0]), float(pa[1])),
        closest_b_xy_m=(float(pb[0]), float(pb[1])),
    )


def outline_b(pose: PaperPose, frame: PlaneFrame, reach_m: float, n: int = 181) -> dict[str, np.ndarray]:
    """b's contours on the plane (as the paper draws them): its disk's rim projected
    (``"rim"``, (n, 2)), the two silhouette lines of its shell running from the rim along the
    projected axis for ``reach_m`` (``"side1"``, ``"side2"``, (2, 2) each; absent when the
    axis is normal to the plane), and its cross-section with the plane when the body meets it
    (``"section"``, (n, 2), the ellipse where its shell crosses the plane)."""
    b = pose.b
    d = b.axis
    u = np.cross(d, frame.normal)
    if np.linalg.norm(u) < 1e-12:
        u = frame.e1 - (frame.e1 @ d) * d
    u /= np.linalg.norm(u)
    w = np.cross(d, u)
    t = np.linspace(0.0, 2.0 * math.pi, n)
    rim = b.base + b.radius * (np.outer(np.cos(t), u) + np.outer(np.sin(t), w))
    out: dict[str, np.ndarray] = {"rim": frame.to_plane(rim)}
    pd = d - (d @ frame.normal) * frame.normal
    if np.linalg.norm(pd) > 1e-12:
        pd2 = frame.to_plane(frame.origin + pd / np.linalg.norm(pd))
        # Silhouette generators: rim points whose tangent is along the projected axis, i.e.
        # the rim points extreme across it (u is in the plane and perpendicular to pd).
        for key, sign in (("side1", 1.0), ("side2", -1.0)):
            p0 = frame.to_plane(b.base + sign * b.radius * u)
            out[key] = np.array([p0, p0 + reach_m * pd2])
    c = d @ frame.normal
    h = (b.base - frame.origin) @ frame.normal
    if abs(c) > 1e-12:
        # Shell points base + s d + r (cos t u + sin t w) at zero height, on the body (s >= 0).
        heights = b.radius * (np.cos(t) * (u @ frame.normal) + np.sin(t) * (w @ frame.normal))
        s_t = -(h + heights) / c
        if (s_t >= 0.0).any():
            pts = b.base + s_t[:, None] * d + b.radius * (np.outer(np.cos(t), u) + np.outer(np.sin(t), w))
            sec = frame.to_plane(pts)
            sec[s_t < 0.0] = np.nan  # there the section's border is the disk's chord
            out["section"] = sec
    return out


def map_record(dm: DistanceMap) -> dict[str, object]:
    """JSON-ready figures of one map (SI units; grids as nested lists ``[iy][ix]``)."""
    return {
        "row": dm.pose.row,
        "paper_case": dm.pose.paper_case,
        "case_at_pose": dm.pose_case,
        "distance_at_pose_m": dm.pose_distance_m,
        "pose_xy_m": list(dm.pose_xy_m),
        "closest_a_xy_m": list(dm.closest_a_xy_m),
        "closest_b_xy_m": list(dm.closest_b_xy_m),
        "height_m": float((dm.pose.b.base - dm.frame.origin) @ dm.frame.normal),
        "plane": {
            "origin_m": dm.frame.origin.tolist(),
            "e1": dm.frame.e1.tolist(),
            "e2": dm.frame.e2.tolist(),
            "normal": dm.frame.normal.tolist(),
        },
        "axis_a": dm.pose.a.axis.tolist(),
        "axis_b": dm.pose.b.axis.tolist(),
        "x_m": dm.x_m.tolist(),
        "y_m": dm.y_m.tolist(),
        "distance_m": dm.distance_m.tolist(),
        "penetration_m": dm.penetration_m.tolist(),
        "case": dm.case.tolist(),
    }
