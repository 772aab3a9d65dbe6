"""The calibration file: per camera the affine map ``e = J q + c`` and its fit quality, and the
located rotation axes. TOML, versioned.

Schema version 1 (all numbers SI; J in px/m, c in px, points in m)::

    schema_version = 1
    rig = "microrig-sim"
    date = 2026-12-13T15:00:00Z
    [cameras.i]
    J = [[289855.07, 0.0, 0.0], [0.0, 0.0, -289855.07]]   # px/m, stage frame -> full sensor
    c = [1223.5, 1024.5]                                    # px
    width = 2448                                            # sensor size, px
    height = 2050
    residual_rms_px = 0.014
    residual_max_px = 0.041
    points = 125
    [rotation_axes.arz]
    point = [0.0, 0.0, 0.0]        # a point on the axis, m
    direction = [0.0, 0.0, 1.0]    # unit, positive rotation by the right-hand rule
    residual_m = 2.1e-7

``load_calibration(path)`` raises :class:`CalibrationFileError` naming the file and key for
anything missing, of the wrong type or shape, non-finite, or of another schema version.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from daemon.vision.camera_model import CameraModel

SCHEMA_VERSION = 1


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class CameraCalibration:
    model: CameraModel
    residual_rms_px: float
    residual_max_px: float
    points: int


@dataclass(frozen=True)
class RotationAxisCalibration:
    """A rotation stage's axis in the stage frame: a point on it (m) and its unit direction."""

    name: str
    point: np.ndarray
    direction: np.ndarray
    residual_m: float


@dataclass(frozen=True)
class Calibration:
    rig: str
    date: dt.datetime
    cameras: dict[str, CameraCalibration]
    rotation_axes: dict[str, RotationAxisCalibration] = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION

    def camera_models(self) -> list[CameraModel]:
        return [c.model for c in self.cameras.values()]

    def camera(self, name: str) -> CameraModel:
        return self.cameras[name].model


def _err(path: Path | str, key: str, msg: str) -> CalibrationFileError:
    return CalibrationFileError(f"{path}: {key}: {msg}")


def _number(path, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(path, key, f"expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise _err(path, key, f"must be finite, got {value!r}")
    return v


def _array(path, key: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise _err(path, key, f"expected numbers of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise _err(path, key, f"expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise _err(path, key, "must be finite")
    return arr


def _get(path, table: dict, prefix: str, key: str) -> object:
    if key not in table:
        raise _err(path, f"{prefix}{key}", "missing")
    return table[key]


def _parse(data: dict, path: Path | str) -> Calibration:
    version = _get(path, data, "", "schema_version")
    if version != SCHEMA_VERSION:
        raise _err(path, "schema_version", f"expected {SCHEMA_VERSION}, got {version!r}")
    rig = _get(path, data, "", "rig")
    if not isinstance(rig, str) or not rig:
        raise _err(path, "rig", f"expected a non-empty string, got {rig!r}")
    date = _get(path, data, "", "date")
    if isinstance(date, dt.date) and not isinstance(date, dt.datetime):
        date = dt.datetime(date.year, date.month, date.day, tzinfo=dt.UTC)
    if not isinstance(date, dt.datetime):
        raise _err(path, "date", f"expected a TOML date-time, got {date!r}")
    cams_t = _get(path, data, "", "cameras")
    if not isinstance(cams_t, dict) or len(cams_t) < 2:
        raise _err(path, "cameras", "expected a table of at least two cameras")
    cameras: dict[str, CameraCalibration] = {}
    for name, t in cams_t.items():
        pre = f"cameras.{name}."
        if not isinstance(t, dict):
            raise _err(path, f"cameras.{name}", "expected a table")
        J = _array(path, pre + "J", _get(path, t, pre, "J"), (2, 3))
        c = _array(path, pre + "c", _get(path, t, pre, "c"), (2,))
        width, height = (_get(path, t, pre, k) for k in ("width", "height"))
        for key, v in (("width", width), ("height", height)):
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise _err(path, pre + key, f"expected a positive integer (px), got {v!r}")
        try:
            model = CameraModel(name, J, c, width, height)
        except ValueError as e:
            raise _err(path, pre + "J", str(e)) from None
        points = t.get("points", 0)
        if isinstance(points, bool) or not isinstance(points, int) or points < 0:
            raise _err(path, pre + "points", f"expected a count, got {points!r}")
        cameras[name] = CameraCalibration(
            model,
            _number(path, pre + "residual_rms_px", _get(path, t, pre, "residual_rms_px")),
            _number(path, pre + "residual_max_px", _get(path, t, pre, "residual_max_px")),
            points,
        )
    axes: dict[str, RotationAxisCalibration] = {}
    for name, t in (data.get("rotation_axes") or {}).items():
        pre = f"rotation_axes.{name}."
        if not isinstance(t, dict):
            raise _err(path, f"rotation_axes.{name}", "expected a table")
        point = _array(path, pre + "point", _get(path, t, pre, "point"), (3,))
        direction = _array(path, pre + "direction", _get(path, t, pre, "direction"), (3,))
        norm = float(np.linalg.norm(direction))
        if abs(norm - 1.0) > 1e-6:
            raise _err(path, pre + "direction", f"expected a unit vector, |d| = {norm:.6f}")
        axes[name] = RotationAxisCalibration(
            name, point, direction, _number(path, pre + "residual_m", _get(path, t, pre, "residual_m"))
        )
    unknown = set(data) - {"schema_version", "rig", "date", "cameras", "rotation_axes"}
    if unknown:
        raise _err(path, sorted(unknown)[0], "unknown key")
    return Calibration(rig, date, cameras, axes, SCHEMA_VERSION)


def load_calibration(path: Path | str) -> Calibration:
    """Read and validate a calibration TOML (see the module docstring for the schema)."""
    p = Path(path)
    try:
        text = p.read_bytes()
    except OSError as e:
        raise CalibrationFileError(f"{p}: cannot read: {e.strerror or e}") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise CalibrationFileError(f"{p}: not valid TOML: {e}") from None
    return _parse(data, p)


def to_toml_dict(cal: Calibration) -> dict:
    cams = {
        name: {
            "J": cc.model.J.tolist(),
            "c": cc.model.c.tolist(),
            "width": int(cc.model.width),
            "height": int(cc.model.height),
            "residual_rms_px": float(cc.residual_rms_px),
            "residual_max_px": float(cc.residual_max_px),
            "points": int(cc.points),
        }
        for name, cc in cal.cameras.items()
    }
    out: dict = {"schema_version": SCHEMA_VERSION, "rig": cal.rig, "date": cal.date, "cameras": cams}
    if cal.rotation_axes:
        out["rotation_axes"] = {
            name: {
                "point": ax.point.tolist(),
                "direction": ax.direction.tolist(),
                "residual_m": float(ax.residual_m),
            }
            for name, ax in cal.rotation_axes.items()
        }
    return out


def _fmt(value: object) -> str:
    """One TOML value on one line (numbers with full precision, arrays inline)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else "inf")
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: JSON escapes are valid TOML escapes
    if isinstance(value, dt.datetime):
        v = value.astimezone(dt.UTC) if value.tzinfo else value
        return v.strftime("%Y-%m-%dT%H:%M:%S") + ("Z" if value.tzinfo else "")
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to the calibration file")


def dumps_calibration(cal: Calibration) -> str:
    """The calibration as TOML text (inline arrays, one key per line; read back by tomllib)."""
    d = to_toml_dict(cal)
    lines = [
        "# microrig calibration (schema 1): per camera e = J q + c, J in px/m (stage frame, m ->",
        "# full-sensor px, u right, v down), c in px; rotation axes in the stage frame (m).",
    ]
    lines += [f"{k} = {_fmt(d[k])}" for k in ("schema_version", "rig", "date")]
    for section in ("cameras", "rotation_axes"):
        for name, table in d.get(section, {}).items():
            lines += ["", f"[{section}.{name}]"]
            lines += [f"{k} = {_fmt(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def save_calibration(cal: Calibration, path: Path | str) -> Path:
    """Write ``cal`` as TOML (atomically: a temporary file renamed over ``path``)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(dumps_calibration(cal), encoding="utf-8")
    tmp.replace(p)
    return p
