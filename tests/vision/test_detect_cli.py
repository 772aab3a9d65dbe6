"""``microrig vision detect`` contract: exact JSON shape and values on rendered images."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from daemon.geometry.types import Cylinder
from daemon.vision.camera_model import default_rig_cameras
from sim_backends.render import RenderParams, render

D = 985e-6


def _run(*args: str) -> subprocess.CompletedProcess:
    # Through main() as the console script calls it (``-m daemon.cli.main`` would load a second
    # copy of the module whose CliError is not the one the commands raise).
    cmd = [sys.executable, "-c", "import sys; from daemon.cli.main import main; sys.exit(main())"]
    return subprocess.run(
        [*cmd, "vision", "detect", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def _scene():
    cam, _ = default_rig_cameras()
    a = Cylinder((0.0, 0.0, -0.15e-3), (0.04, 0.03, -1.0), math.inf, D)  # from below
    b = Cylinder((60e-6, 0.0, 0.1e-3), (-0.08, 0.02, 1.0), math.inf, D)  # from above
    return cam, a, b


def _truth(cam, cyl):
    u = cam.project_direction(cyl.axis)
    return cam.project(cyl.base), math.degrees(math.atan2(u[1], u[0]))


@pytest.mark.parametrize("bit_depth, suffix", [(8, ".png"), (16, ".tiff")])
def test_json_contract_on_rendered_image(tmp_path, bit_depth, suffix) -> None:
    cam, a, b = _scene()
    roi = (700, 500, 1100, 1000)
    img = render([a, b], cam, roi, np.random.default_rng(1), RenderParams(bit_depth=bit_depth))
    assert img.dtype == (np.uint8 if bit_depth == 8 else np.uint16)
    path = tmp_path / f"frame{suffix}"
    assert cv2.imwrite(str(path), img)
    res = _run(str(path), "--json")
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    assert list(data) == ["cylinders"]
    assert len(data["cylinders"]) == 2
    for c in data["cylinders"]:
        assert list(c) == ["end_px", "angle_deg", "width_px", "quality"]
        assert -180.0 < c["angle_deg"] <= 180.0
        assert 0.0 <= c["quality"] <= 1.0
    # Sorted top to bottom: b's end (above) first. Coordinates are ROI pixels.
    for c, cyl in zip(data["cylinders"], (b, a), strict=True):
        e, ang = _truth(cam, cyl)
        e = e - np.array(roi[:2])
        assert np.hypot(*(np.array(c["end_px"]) - e)) < 0.3  # single view, cap fitted freely
        assert abs(c["angle_deg"] - ang) < 0.01
        assert abs(c["width_px"] - D * cam.pixels_per_metre()) < 0.3


def test_colour_image_is_one_clear_line(tmp_path) -> None:
    path = tmp_path / "colour.png"
    cv2.imwrite(str(path), np.full((64, 64, 3), 128, np.uint8))
    res = _run(str(path), "--json")
    assert res.returncode == 2
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "colour image" in lines[0] and "mono" in lines[0]


def test_unreadable_file_is_one_clear_line(tmp_path) -> None:
    path = tmp_path / "broken.png"
    path.write_bytes(b"not an image at all")
    res = _run(str(path))
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "not a readable" in res.stderr


def test_empty_field_reports_no_cylinders(tmp_path) -> None:
    cam, _ = default_rig_cameras()
    path = tmp_path / "empty.png"
    cv2.imwrite(str(path), render([], cam, (0, 0, 400, 300), np.random.default_rng(2)))
    res = _run(str(path), "--json")
    assert res.returncode == 0
    assert json.loads(res.stdout) == {"cylinders": []}
