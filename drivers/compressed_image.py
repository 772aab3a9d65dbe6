"""Camera frames as ``foxglove.CompressedImage`` JSON (recordings and the live view).

One message per frame (the schema ``foxglove.CompressedImage``, plus a ``microrig`` field)::

    {
      "timestamp": {"sec": int, "nsec": int},   # wall-clock time of the frame
      "frame_id": "camera/<name>",               # Foxglove coordinate frame
      "data": "<base64 of the PNG or JPEG file>",
      "format": "png" | "jpeg",
      "microrig": {"frame_id", "device_timestamp_ns", "host_timestamp", "offset", "binning",
                   "encoding": "mono8" | "mono16", "shift": int}
    }

PNG keeps the frame exactly (8 or 16 bits, lossless). JPEG is 8-bit: a mono16 frame is stored
shifted right by ``shift`` bits (its top 8 of 16, or of the bits in use) and shifted back on
decoding, so it is lossy twice over (quantisation, then JPEG's DCT); use it only where the config
asks. ``raw`` frames stay in :mod:`drivers.image_channel`'s ``foxglove.RawImage`` format;
:func:`decode_image` reads both, so a replay reads recordings of either kind.

It lives in :mod:`drivers` because the replay camera reads frames with it; the recorder and the
live view write them.
"""

from __future__ import annotations

import base64
import json
from typing import Any, Literal

import cv2
import numpy as np

from drivers.camera import Frame
from drivers.image_channel import ImageMessageError, _field, _pair  # the same message checks
from drivers.image_channel import decode_frame as decode_raw_frame

COMPRESSED_SCHEMA_NAME = "foxglove.CompressedImage"
RAW_SCHEMA_NAME = "foxglove.RawImage"

ImageFormat = Literal["png", "jpeg", "raw"]
FORMATS: tuple[str, ...] = ("png", "jpeg", "raw")

#: PNG zlib level: 1 is ~3x faster than the default 3 and only a few % larger on camera noise.
PNG_COMPRESSION = 1


def check_format(value: str, where: str = "image format") -> ImageFormat:
    if value not in FORMATS:
        raise ValueError(f"{where}: expected one of {', '.join(FORMATS)}, got {value!r}")
    return value  # type: ignore[return-value]


def _meta(frame: Frame, encoding: str, shift: int) -> dict[str, Any]:
    return {
        "frame_id": int(frame.frame_id),
        "device_timestamp_ns": int(frame.device_timestamp_ns),
        "host_timestamp": float(frame.host_timestamp),
        "offset": [int(frame.offset[0]), int(frame.offset[1])],
        "binning": [int(frame.binning[0]), int(frame.binning[1])],
        "encoding": encoding,
        "shift": shift,
    }


def encode_compressed(
    frame: Frame, camera_name: str, stamp_ns: int, fmt: ImageFormat = "png", jpeg_quality: int = 90
) -> bytes:
    """One frame as ``foxglove.CompressedImage`` JSON bytes (``fmt`` png or jpeg)."""
    image = frame.image
    if image.dtype == np.uint8:
        encoding = "mono8"
    elif image.dtype == np.uint16:
        encoding = "mono16"
    else:
        raise ValueError(f"frame image dtype {image.dtype}: expected uint8 or uint16")
    if stamp_ns < 0:
        raise ValueError(f"stamp_ns: expected >= 0, got {stamp_ns}")
    shift = 0
    if fmt == "png":
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(image),
                               [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    elif fmt == "jpeg":
        if not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg quality: expected 1..100, got {jpeg_quality}")
        if encoding == "mono16":
            # Keep the 8 highest bits in use (a 12-bit camera's top 8, not 16-bit's mostly empty top).
            shift = max(0, int(image.max()).bit_length() - 8)
            image = (image >> shift).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    else:
        raise ValueError(f"compressed image format: expected png or jpeg, got {fmt!r}")
    if not ok:
        raise ValueError(f"camera {camera_name}: OpenCV could not encode the frame as {fmt}")
    message = {
        "timestamp": {"sec": int(stamp_ns // 1_000_000_000), "nsec": int(stamp_ns % 1_000_000_000)},
        "frame_id": f"camera/{camera_name}",
        "data": base64.b64encode(buf.tobytes()).decode("ascii"),
        "format": fmt,
        "microrig": _meta(frame, encoding, shift),
    }
    return json.dumps(message, separators=(",", ":")).encode()


def decode_compressed(data: bytes | str) -> Frame:
    """The :class:`Frame` of one ``foxglove.CompressedImage`` message written by
    :func:`encode_compressed`. Raises ImageMessageError naming the bad field."""
    try:
        message = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ImageMessageError(f"compressed image message: not JSON ({err})") from err
    where = "compressed image message"
    if not isinstance(message, dict):
        raise ImageMessageError(f"{where}: expected a JSON object")
    fmt = _field(message, "format", str, where)
    if fmt not in ("png", "jpeg"):
        raise ImageMessageError(f"{where}.format: expected png or jpeg, got {fmt!r}")
    try:
        blob = base64.b64decode(_field(message, "data", str, where), validate=True)
    except ValueError as err:
        raise ImageMessageError(f"{where}.data: not base64 ({err})") from err
    meta = _field(message, "microrig", dict, where)
    mwhere = f"{where}.microrig"
    encoding = _field(meta, "encoding", str, mwhere)
    if encoding not in ("mono8", "mono16"):
        raise ImageMessageError(f"{mwhere}.encoding: expected mono8 or mono16, got {encoding!r}")
    shift = _field(meta, "shift", int, mwhere)
    if not 0 <= shift <= 8:
        raise ImageMessageError(f"{mwhere}.shift: expected 0..8, got {shift}")
    image = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim != 2:
        raise ImageMessageError(f"{where}.data: not a single-channel {fmt} image")
    dtype = np.uint8 if encoding == "mono8" else np.uint16
    if image.dtype != dtype:
        if fmt != "jpeg" or encoding != "mono16":
            raise ImageMessageError(f"{where}.data: {image.dtype} pixels, but encoding says {encoding}")
        image = image.astype(np.uint16) << shift
    return Frame(
        image=np.ascontiguousarray(image),
        frame_id=_field(meta, "frame_id", int, mwhere),
        device_timestamp_ns=_field(meta, "device_timestamp_ns", int, mwhere),
        host_timestamp=float(_field(meta, "host_timestamp", (int, float), mwhere)),
        offset=_pair(meta, "offset", mwhere),
        binning=_pair(meta, "binning", mwhere),
    )


def decode_image(data: bytes | str, schema_name: str | None = None) -> Frame:
    """A recorded frame of either kind: ``foxglove.CompressedImage`` or ``foxglove.RawImage``
    (by ``schema_name`` when given, else by the message's ``format`` field)."""
    if schema_name == COMPRESSED_SCHEMA_NAME:
        return decode_compressed(data)
    if schema_name == RAW_SCHEMA_NAME:
        return decode_raw_frame(data)
    if schema_name:
        raise ImageMessageError(f"image message: unknown schema {schema_name!r}")
    raw = data.encode() if isinstance(data, str) else data
    # Only the compressed kind has a "format" key (base64 never holds quotes or colons).
    return decode_compressed(raw) if b'"format":' in raw else decode_raw_frame(raw)
