"""Calibration TOML: round trip and errors that name the file and the key."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from daemon.vision.calibration_file import (
    Calibration,
    CalibrationFileError,
    CameraCalibration,
    RotationAxisCalibration,
    load_calibration,
    save_calibration,
)
from daemon.vision.camera_model import default_rig_cameras


def _cal() -> Calibration:
    cams = {c.name: CameraCalibration(c, 0.014, 0.05, 125) for c in default_rig_cameras()}
    axis = RotationAxisCalibration("arz", np.array([1e-4, -2e-4, 0.0]), np.array([0.0, 0.0, 1.0]), 3e-7)
    return Calibration("microrig-sim", dt.datetime(2026, 12, 13, 15, 0, tzinfo=dt.UTC), cams, {"arz": axis})


def test_round_trip(tmp_path) -> None:
    path = save_calibration(_cal(), tmp_path / "cal.toml")
    back = load_calibration(path)
    assert back.rig == "microrig-sim"
    assert back.date == dt.datetime(2026, 12, 13, 15, 0, tzinfo=dt.UTC)
    for name, cc in _cal().cameras.items():
        np.testing.assert_array_equal(back.cameras[name].model.J, cc.model.J)
        np.testing.assert_array_equal(back.cameras[name].model.c, cc.model.c)
        assert back.cameras[name].points == 125
    np.testing.assert_array_equal(back.rotation_axes["arz"].point, [1e-4, -2e-4, 0.0])


@pytest.mark.parametrize(
    "old, new, key",
    [
        ("schema_version = 1", "schema_version = 2", "schema_version"),
        ('rig = "microrig-sim"', "rig = 3", "rig"),
        ("residual_rms_px = 0.014", 'residual_rms_px = "small"', "residual_rms_px"),
        ("width = 2448", "width = -1", "width"),
        ("points = 125", "points = 1.5", "points"),
    ],
)
def test_bad_values_name_file_and_key(tmp_path, old, new, key) -> None:
    path = save_calibration(_cal(), tmp_path / "cal.toml")
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(CalibrationFileError) as info:
        load_calibration(path)
    assert str(path) in str(info.value) and key in str(info.value)


def test_wrong_shape_and_missing_keys(tmp_path) -> None:
    path = save_calibration(_cal(), tmp_path / "cal.toml")
    text = path.read_text()
    start = text.index("J = [")
    end = text.index("\n", start)
    path.write_text(text[:start] + "J = [[1.0, 2.0], [3.0, 4.0]]" + text[end:])
    with pytest.raises(CalibrationFileError, match=r"cameras\.i\.J: expected shape \(2, 3\)"):
        load_calibration(path)
    path.write_text(text.replace("residual_max_px", "residual_maximum", 1))
    with pytest.raises(CalibrationFileError, match=r"cameras\.i\.residual_max_px: missing"):
        load_calibration(path)
    path.write_text("this is = = not toml")
    with pytest.raises(CalibrationFileError, match="not valid TOML"):
        load_calibration(path)
    with pytest.raises(CalibrationFileError, match="cannot read"):
        load_calibration(tmp_path / "nope.toml")
