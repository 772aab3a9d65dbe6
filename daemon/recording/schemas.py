"""JSON schemas of the recorded channels, built here (not fetched): the field names and
types of Foxglove's well-known ``foxglove.SceneUpdate``, ``foxglove.FrameTransform`` and
``foxglove.Log`` (Foxglove recognises a channel by the schema *name*, and reads the JSON
fields), and microrig's own state and event messages."""

from __future__ import annotations

import json
from typing import Any

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"


def _obj(title: str | None, **props: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": props, "required": list(props)}
    if title:
        out["title"] = title
    return out


NUMBER = {"type": "number"}
STRING = {"type": "string"}
BOOLEAN = {"type": "boolean"}
INTEGER = {"type": "integer"}
TIME = _obj("time", sec={"type": "integer", "minimum": 0},
            nsec={"type": "integer", "minimum": 0, "maximum": 999_999_999})
DURATION = _obj("duration", sec=INTEGER, nsec={"type": "integer", "minimum": 0, "maximum": 999_999_999})
VECTOR3 = _obj("foxglove.Vector3", x=NUMBER, y=NUMBER, z=NUMBER)
QUATERNION = _obj("foxglove.Quaternion", x=NUMBER, y=NUMBER, z=NUMBER, w=NUMBER)
POSE = _obj("foxglove.Pose", position=VECTOR3, orientation=QUATERNION)
COLOR = _obj("foxglove.Color", r=NUMBER, g=NUMBER, b=NUMBER, a=NUMBER)
CYLINDER = _obj("foxglove.CylinderPrimitive", pose=POSE, size=VECTOR3, bottom_scale=NUMBER,
                top_scale=NUMBER, color=COLOR)
_UNUSED = {"type": "array", "items": {"type": "object"}}  # primitives we never draw (left empty)

SCENE_ENTITY = _obj(
    "foxglove.SceneEntity",
    timestamp=TIME, frame_id=STRING, id=STRING, lifetime=DURATION, frame_locked=BOOLEAN,
    metadata={"type": "array", "items": _obj("foxglove.KeyValuePair", key=STRING, value=STRING)},
    arrows=_UNUSED, cubes=_UNUSED, spheres=_UNUSED,
    cylinders={"type": "array", "items": CYLINDER},
    lines=_UNUSED, triangles=_UNUSED, texts=_UNUSED, models=_UNUSED,
)

SCENE_UPDATE = _obj(
    "foxglove.SceneUpdate",
    deletions={"type": "array", "items": _obj("foxglove.SceneEntityDeletion", timestamp=TIME,
                                              type={"type": "integer", "enum": [0, 1]}, id=STRING)},
    entities={"type": "array", "items": SCENE_ENTITY},
)

FRAME_TRANSFORM = _obj("foxglove.FrameTransform", timestamp=TIME, parent_frame_id=STRING,
                       child_frame_id=STRING, translation=VECTOR3, rotation=QUATERNION)

LOG = _obj("foxglove.Log", timestamp=TIME,
           level={"type": "integer", "enum": [0, 1, 2, 3, 4, 5],
                  "description": "0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
           message=STRING, name=STRING, file=STRING, line={"type": "integer", "minimum": 0})

_VEC = {"type": "array", "items": NUMBER}
CYCLE_SNAPSHOT: dict[str, Any] = {
    "title": "microrig.CycleSnapshot",
    "description": "One cycle of the 50 Hz loop (daemon.runtime.snapshot); SI units, rig frame",
    "type": "object",
    "properties": {
        "t": NUMBER, "wall_time_ns": INTEGER, "cycle": INTEGER, "mode": STRING,
        "goal": {"type": ["object", "null"]},
        "bodies": {"type": "object"},
        "min_distance_m": {"type": ["number", "null"]},
        "separations": {"type": "array", "items": {"type": "object"}},
        "forces": _obj(None, u_a=_VEC, u_r=_VEC, u_s=_VEC, u_d=_VEC, u=_VEC),
        "loop": _obj(None, period_s=NUMBER, compute_s=NUMBER, overruns=INTEGER),
        "faults": {"type": "array", "items": STRING},
        "axes": {"type": "object"},
        "frames": {"type": "object", "description": "camera -> frame_id measured this cycle"},
    },
    "required": ["t", "wall_time_ns", "cycle", "mode", "goal", "bodies", "min_distance_m",
                 "separations", "forces", "loop"],
}

#: A camera frame compressed (PNG keeps 16 bits and is lossless; JPEG is 8-bit and lossy), plus the
#: frame's ``microrig`` metadata that replay needs (see :mod:`drivers.compressed_image`).
COMPRESSED_IMAGE = _obj(
    "foxglove.CompressedImage",
    timestamp=TIME, frame_id=STRING, data={"type": "string", "contentEncoding": "base64"},
    format={"type": "string", "enum": ["png", "jpeg"]},
    microrig=_obj(None, frame_id={"type": "integer", "minimum": 0}, device_timestamp_ns=INTEGER,
                  host_timestamp=NUMBER, offset={"type": "array", "items": INTEGER},
                  binning={"type": "array", "items": INTEGER},
                  encoding={"type": "string", "enum": ["mono8", "mono16"]},
                  shift={"type": "integer", "minimum": 0, "maximum": 8}),
)

POINT2 = _obj("foxglove.Point2", x=NUMBER, y=NUMBER)
POINTS_ANNOTATION = _obj(
    "foxglove.PointsAnnotation", timestamp=TIME, type={"type": "integer", "enum": [0, 1, 2, 3, 4]},
    points={"type": "array", "items": POINT2}, outline_color=COLOR,
    outline_colors={"type": "array", "items": COLOR}, fill_color=COLOR, thickness=NUMBER,
)
IMAGE_ANNOTATIONS = _obj(
    "foxglove.ImageAnnotations",
    circles=_UNUSED, points={"type": "array", "items": POINTS_ANNOTATION}, texts=_UNUSED,
)

_XYZN = _obj(None, x=NUMBER, y=NUMBER, z=NUMBER, norm=NUMBER)
#: The control forces of one cycle, one plot-friendly object per force (m/s; ``rates`` the two
#: axis-angle rates in rad/s when posture is controlled, else empty).
FORCES = _obj(
    "microrig.Forces", timestamp=TIME, mode=STRING,
    u_a=_XYZN, u_r=_XYZN, u_s=_XYZN, u_d=_XYZN, u=_XYZN,
    rates={"type": "array", "items": NUMBER},
)
#: The closest distance of the cycle with the repulsion margin r (both m) and each pair's.
DISTANCE = _obj(
    "microrig.Distance", timestamp=TIME,
    min_distance_m={"type": ["number", "null"]}, margin_m={"type": ["number", "null"]},
    pairs={"type": "array", "items": _obj(None, a=STRING, b=STRING, distance_m=NUMBER,
                                          penetration_m=NUMBER)},
)

MODE_EVENT = _obj("microrig.ModeEvent", t=NUMBER, wall_time_ns=INTEGER, cycle=INTEGER,
                  old_mode=STRING, new_mode=STRING, reason=STRING)

#: schema name -> schema, for every channel the recorder writes besides camera images.
SCHEMAS: dict[str, dict[str, Any]] = {
    s["title"]: s for s in (CYCLE_SNAPSHOT, MODE_EVENT, SCENE_UPDATE, FRAME_TRANSFORM, LOG, FORCES, DISTANCE,
                            COMPRESSED_IMAGE, IMAGE_ANNOTATIONS)
}


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()
