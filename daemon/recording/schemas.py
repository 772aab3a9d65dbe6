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

MODE_EVENT = _obj("microrig.ModeEvent", t=NUMBER, wall_time_ns=INTEGER, cycle=INTEGER,
                  old_mode=STRING, new_mode=STRING, reason=STRING)

#: schema name -> schema, for every channel the recorder writes besides camera images.
SCHEMAS: dict[str, dict[str, Any]] = {
    s["title"]: s for s in (CYCLE_SNAPSHOT, MODE_EVENT, SCENE_UPDATE, FRAME_TRANSFORM, LOG)
}


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()
