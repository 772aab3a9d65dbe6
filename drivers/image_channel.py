"""How camera frames are stored in MCAP (shared by the recorder and the replay camera).

Channel: topic ``/camera/<name>/image`` (:func:`topic_for`), message encoding ``json``,
schema ``foxglove.RawImage`` with schema encoding ``jsonschema`` (so Foxglove's Image panel
shows it). One message per frame::

    {
      "timestamp": {"sec": int, "nsec": int},   # wall-clock time of the frame (caller's choice)
      "frame_id": "camera/<name>",               # Foxglove *coordinate frame* name, a string
      "width": W, "height": H,                   # image size in (binned) pixels
      "encoding": "mono8" | "mono16",            # mono16 is little-endian
      "step": W * bytes_per_pixel,               # row length in bytes, no padding
      "data": "<base64 of the H*step bytes>",
      "microrig": {                              # ignored by Foxglove, read by ReplayCamera
        "frame_id": int,                         # the camera's frame counter
        "device_timestamp_ns": int,              # camera clock, ns
        "host_timestamp": float,                 # host time.monotonic() at reception, s
        "offset": [x, y],                        # ROI origin on the full sensor, unbinned px
        "binning": [h, v]
      }
    }

The MCAP ``log_time`` of a message is the recorder's choice (the reader does not use it);
replay paces frames by ``microrig.host_timestamp``.
"""

from __future__ import annotations

import base64
import json
from typing import Any

import numpy as np

from drivers.camera import Frame

SCHEMA_NAME = "foxglove.RawImage"
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}

#: The JSON schema: Foxglove's RawImage fields plus the ``microrig`` metadata object.
SCHEMA: dict[str, Any] = {
    "title": SCHEMA_NAME,
    "description": "A raw camera image (microrig: mono8/mono16, little-endian, no row padding)",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Wall-clock time of the frame"},
        "frame_id": {"type": "string", "description": "Coordinate frame of the camera"},
        "width": {"type": "integer", "minimum": 0},
        "height": {"type": "integer", "minimum": 0},
        "encoding": {"type": "string", "enum": ["mono8", "mono16"]},
        "step": {"type": "integer", "minimum": 0},
        "data": {"type": "string", "contentEncoding": "base64"},
        "microrig": {
            "type": "object",
            "properties": {
                "frame_id": {"type": "integer", "minimum": 0},
                "device_timestamp_ns": {"type": "integer", "minimum": 0},
                "host_timestamp": {"type": "number"},
                "offset": {"type": "array", "items": {"type": "integer", "minimum": 0},
                           "minItems": 2, "maxItems": 2},
                "binning": {"type": "array", "items": {"type": "integer", "minimum": 1},
                            "minItems": 2, "maxItems": 2},
            },
            "required": ["frame_id", "device_timestamp_ns", "host_timestamp", "offset", "binning"],
        },
    },
    "required": ["timestamp", "frame_id", "width", "height", "encoding", "step", "data", "microrig"],
}

_ENCODINGS = {np.dtype(np.uint8): "mono8", np.dtype(np.uint16): "mono16"}
_DTYPES = {"mono8": np.dtype("u1"), "mono16": np.dtype("<u2")}


class ImageMessageError(ValueError):
    """A stored image message that does not follow this format (the message says which field)."""


def topic_for(camera_name: str) -> str:
    """The MCAP topic of a camera's images."""
    if not camera_name or "/" in camera_name:
        raise ValueError(f"camera name: expected a non-empty name without '/', got {camera_name!r}")
    return f"/camera/{camera_name}/image"


def schema_bytes() -> bytes:
    """The schema as registered in MCAP (``Writer.register_schema(SCHEMA_NAME, SCHEMA_ENCODING,
    schema_bytes())``)."""
    return json.dumps(SCHEMA, separators=(",", ":")).encode()


def register_image_channel(writer: Any, camera_name: str) -> int:
    """Register the schema and the camera's channel on an ``mcap.writer.Writer``; returns the
    channel id to pass to ``add_message``."""
    schema_id = writer.register_schema(SCHEMA_NAME, SCHEMA_ENCODING, schema_bytes())
    return writer.register_channel(topic_for(camera_name), MESSAGE_ENCODING, schema_id)


def encode_frame(frame: Frame, camera_name: str, stamp_ns: int) -> bytes:
    """One frame as the JSON message bytes; ``stamp_ns`` is the wall-clock time (ns since the
    Unix epoch) written to ``timestamp``."""
    encoding = _ENCODINGS.get(frame.image.dtype)
    if encoding is None:
        raise ValueError(f"frame image dtype {frame.image.dtype}: expected uint8 or uint16")
    if stamp_ns < 0:
        raise ValueError(f"stamp_ns: expected >= 0, got {stamp_ns}")
    pixels = np.ascontiguousarray(frame.image, dtype=_DTYPES[encoding])
    height, width = pixels.shape
    message = {
        "timestamp": {"sec": int(stamp_ns // 1_000_000_000), "nsec": int(stamp_ns % 1_000_000_000)},
        "frame_id": f"camera/{camera_name}",
        "width": int(width),
        "height": int(height),
        "encoding": encoding,
        "step": int(width * pixels.itemsize),
        "data": base64.b64encode(pixels.tobytes()).decode("ascii"),
        "microrig": {
            "frame_id": int(frame.frame_id),
            "device_timestamp_ns": int(frame.device_timestamp_ns),
            "host_timestamp": float(frame.host_timestamp),
            "offset": [int(frame.offset[0]), int(frame.offset[1])],
            "binning": [int(frame.binning[0]), int(frame.binning[1])],
        },
    }
    return json.dumps(message, separators=(",", ":")).encode()


def _field(obj: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in obj:
        raise ImageMessageError(f"{where}: missing field {key!r}")
    value = obj[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        expected = getattr(kind, "__name__", kind)  # a type, or a tuple of types
        raise ImageMessageError(f"{where}.{key}: expected {expected}, got {value!r:.40}")
    return value


def _pair(obj: dict[str, Any], key: str, where: str) -> tuple[int, int]:
    value = _field(obj, key, list, where)
    if len(value) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        raise ImageMessageError(f"{where}.{key}: expected [int, int], got {value!r}")
    return int(value[0]), int(value[1])


def decode_frame(data: bytes | str) -> Frame:
    """Rebuild the :class:`Frame` from one message (the image is a fresh array). Raises
    ImageMessageError naming the bad field."""
    try:
        message = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ImageMessageError(f"image message: not JSON ({err})") from err
    if not isinstance(message, dict):
        raise ImageMessageError("image message: expected a JSON object")
    encoding = _field(message, "encoding", str, "image message")
    if encoding not in _DTYPES:
        raise ImageMessageError(f"image message.encoding: expected mono8 or mono16, got {encoding!r}")
    dtype = _DTYPES[encoding]
    width = _field(message, "width", int, "image message")
    height = _field(message, "height", int, "image message")
    step = _field(message, "step", int, "image message")
    if step < width * dtype.itemsize:
        raise ImageMessageError(
            f"image message.step: {step} is shorter than width {width} x {dtype.itemsize} B"
        )
    try:
        raw = base64.b64decode(_field(message, "data", str, "image message"), validate=True)
    except ValueError as err:
        raise ImageMessageError(f"image message.data: not base64 ({err})") from err
    if len(raw) != step * height:
        raise ImageMessageError(
            f"image message.data: {len(raw)} bytes, expected step {step} x height {height} = {step * height}"
        )
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(height, step)[:, : width * dtype.itemsize]
    image = np.ascontiguousarray(rows).view(dtype).reshape(height, width).astype(dtype.newbyteorder("="))
    meta = _field(message, "microrig", dict, "image message")
    where = "image message.microrig"
    return Frame(
        image=image,
        frame_id=_field(meta, "frame_id", int, where),
        device_timestamp_ns=_field(meta, "device_timestamp_ns", int, where),
        host_timestamp=float(_field(meta, "host_timestamp", (int, float), where)),
        offset=_pair(meta, "offset", where),
        binning=_pair(meta, "binning", where),
    )
