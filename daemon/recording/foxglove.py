"""Foxglove messages (as JSON dicts) from the loop's snapshots and events, for the 3-D, Log and
Image panels. Frames: ``rig`` is the stage frame (m, z up); ``body/<name>`` sits at a body's
base with its z axis along the body's axis."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from daemon.runtime.snapshot import CycleSnapshot, ModeEvent

RIG_FRAME = "rig"
#: Semi-infinite cylinders are drawn this long (m): long enough to read as "goes on".
INFINITE_DRAW_LENGTH_M = 5e-3
#: Length of the axis mark drawn from a detected end into the body on camera images (m).
AXIS_MARK_LENGTH_M = 0.5e-3

_COLORS = [
    {"r": 0.20, "g": 0.55, "b": 0.95, "a": 0.8},
    {"r": 0.95, "g": 0.55, "b": 0.15, "a": 0.8},
    {"r": 0.30, "g": 0.80, "b": 0.35, "a": 0.8},
    {"r": 0.75, "g": 0.35, "b": 0.85, "a": 0.8},
]
#: Opacity of a carried body (hidden in some view, pose from its stages' travel): drawn faint.
CARRIED_ALPHA = 0.3

# foxglove.PointsAnnotation types.
POINTS, LINE_LIST = 1, 4
# Foxglove Log levels.
INFO, WARNING, ERROR = 2, 3, 4


def stamp(ns: int) -> dict[str, int]:
    ns = max(0, int(ns))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def quaternion_z_to(axis: Sequence[float]) -> dict[str, float]:
    """The rotation taking +z onto the unit vector ``axis`` (x, y, z, w)."""
    x, y, z = (float(v) for v in axis)
    n = math.sqrt(x * x + y * y + z * z)
    if n == 0.0:
        raise ValueError("axis: zero vector")
    x, y, z = x / n, y / n, z / n
    if z < -1.0 + 1e-12:  # antiparallel: half turn about x
        return {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}
    # q = (z_hat x axis, 1 + z_hat . axis), normalised
    qx, qy, qz, qw = -y, x, 0.0, 1.0 + z
    m = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    return {"x": qx / m, "y": qy / m, "z": qz / m, "w": qw / m}


def _vec(v: Sequence[float]) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _entity(ts: dict[str, int], frame: str, ident: str, cylinders: list[dict[str, Any]],
            metadata: list[dict[str, str]]) -> dict[str, Any]:
    return {
        "timestamp": ts, "frame_id": frame, "id": ident, "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False, "metadata": metadata, "arrows": [], "cubes": [], "spheres": [],
        "cylinders": cylinders, "lines": [], "triangles": [], "texts": [], "models": [],
    }


def scene_update(snapshot: CycleSnapshot) -> dict[str, Any]:
    """One entity per body (id ``body/<name>``) with its enveloping cylinders, in ``rig``."""
    ts = stamp(snapshot.wall_time_ns)
    entities = []
    for index, (name, body) in enumerate(sorted(snapshot.bodies.items())):
        color = _COLORS[index % len(_COLORS)]
        if body.carried:
            color = {**color, "a": CARRIED_ALPHA}
        cylinders = []
        for cyl in body.cylinders:
            length = cyl.length_m if math.isfinite(cyl.length_m) else INFINITE_DRAW_LENGTH_M
            centre = [b + a * length / 2.0 for b, a in zip(cyl.base_m, cyl.axis, strict=True)]
            cylinders.append({
                "pose": {"position": _vec(centre), "orientation": quaternion_z_to(cyl.axis)},
                "size": {"x": cyl.diameter_m, "y": cyl.diameter_m, "z": length},
                "bottom_scale": 1.0, "top_scale": 1.0, "color": color,
            })
        meta = [
            {"key": "mode", "value": snapshot.mode},
            {"key": "carried", "value": "true" if body.carried else "false"},
        ]
        entities.append(_entity(ts, RIG_FRAME, f"body/{name}", cylinders, meta))
    # Bodies that left the view are deleted by replacing the whole scene each cycle.
    return {"deletions": [{"timestamp": ts, "type": 1, "id": ""}], "entities": entities}


def frame_transforms(snapshot: CycleSnapshot) -> list[dict[str, Any]]:
    """``rig`` -> ``body/<name>`` for each measured body."""
    ts = stamp(snapshot.wall_time_ns)
    return [
        {"timestamp": ts, "parent_frame_id": RIG_FRAME, "child_frame_id": f"body/{name}",
         "translation": _vec(body.base_m), "rotation": quaternion_z_to(body.axis)}
        for name, body in sorted(snapshot.bodies.items())
    ]


def log_for_event(event: ModeEvent) -> dict[str, Any]:
    if event.new_mode in ("fault", "estop"):
        level = ERROR
    elif event.new_mode == "hold" or event.old_mode == event.new_mode:
        level = WARNING
    else:
        level = INFO
    text = (f"{event.old_mode} -> {event.new_mode}: {event.reason}" if event.old_mode != event.new_mode
            else f"{event.new_mode}: {event.reason}")
    return {"timestamp": stamp(event.wall_time_ns), "level": level, "message": text,
            "name": "microrig.loop", "file": "", "line": 0}


def log_message(
    wall_time_ns: int, level: int, message: str, name: str = "microrig.recorder"
) -> dict[str, Any]:
    return {"timestamp": stamp(wall_time_ns), "level": level, "message": message, "name": name,
            "file": "", "line": 0}


def _xyzn(v: Sequence[float]) -> dict[str, float]:
    x, y, z = (float(v[i]) if i < len(v) else 0.0 for i in range(3))
    return {"x": x, "y": y, "z": z, "norm": math.sqrt(x * x + y * y + z * z)}


def forces_message(snapshot: CycleSnapshot) -> dict[str, Any]:
    """``microrig.Forces``: each force's translation part as x/y/z/norm (m/s), for Plot panels."""
    return {
        "timestamp": stamp(snapshot.wall_time_ns), "mode": snapshot.mode,
        "u_a": _xyzn(snapshot.u_a), "u_r": _xyzn(snapshot.u_r), "u_s": _xyzn(snapshot.u_s),
        "u_d": _xyzn(snapshot.u_d), "u": _xyzn(snapshot.u), "rates": [float(v) for v in snapshot.u[3:]],
    }


def distance_message(snapshot: CycleSnapshot, margin_m: float | None) -> dict[str, Any]:
    """``microrig.Distance``: the closest distance and the repulsion margin r on one plot (m)."""
    d = snapshot.min_distance_m
    return {
        "timestamp": stamp(snapshot.wall_time_ns),
        "min_distance_m": float(d) if d is not None and math.isfinite(d) else None,
        "margin_m": margin_m,
        "pairs": [{"a": s.body_a, "b": s.body_b, "distance_m": s.distance_m, "penetration_m": s.penetration_m}
                  for s in snapshot.separations],
    }


#: Projects rig-frame points (N, 3) in m to full-sensor pixels (N, 2) (``CameraModel.project``).
Projector = Callable[[np.ndarray], np.ndarray]


def image_annotations(
    snapshot: CycleSnapshot, project: Projector, offset: Sequence[int], binning: Sequence[int]
) -> dict[str, Any]:
    """``foxglove.ImageAnnotations``: each body's end-disk centre (a point) and its axis (a line
    from the end into the body) in the pixels of an image at ``offset`` (unbinned px) with
    ``binning`` (as :class:`drivers.camera.Frame` gives them)."""
    ts = stamp(snapshot.wall_time_ns)
    points = []
    for index, (_, body) in enumerate(sorted(snapshot.bodies.items())):
        color = _COLORS[index % len(_COLORS)]
        base = np.asarray(body.base_m, float)
        ends = np.stack([base, base + np.asarray(body.axis, float) * AXIS_MARK_LENGTH_M])
        # Full-sensor pixel centres -> image coordinates (Foxglove: pixel (0, 0) spans 0..1).
        uv = (project(ends) - np.asarray(offset, float) + 0.5) / np.asarray(binning, float)
        pts = [{"x": float(u), "y": float(v)} for u, v in uv]
        common = {"timestamp": ts, "outline_colors": [], "fill_color": {**color, "a": 0.0}}
        points.append({**common, "type": POINTS, "points": pts[:1], "outline_color": color, "thickness": 8.0})
        points.append({**common, "type": LINE_LIST, "points": pts, "outline_color": color, "thickness": 2.0})
    return {"circles": [], "points": points, "texts": []}
