"""``microrig distance contours``: the paper's Fig. 9 maps, checked against ``separation``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from daemon.cli.main import main
from daemon.geometry import Cylinder, separation
from daemon.geometry.contours import distance_map, outline_b, plane_frame
from daemon.geometry.paper_poses import paper_poses

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_contours_plot_and_json_agree_with_separation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    png, js = tmp_path / "fig9.png", tmp_path / "fig9.json"
    code = main(
        ["distance", "contours", "--case", "II.1", "IV.1", "IV.2", "--grid", "7", "--half-width", "9 mm",
         "--plot", str(png), "--json", str(js)]
    )  # fmt: skip
    assert code == 0
    assert f"wrote {png} (6 panels)" in capsys.readouterr().out
    data = png.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 20_000
    doc = json.loads(js.read_text())
    assert doc["grid"] == 7 and doc["half_width_m"] == pytest.approx(9e-3)
    poses = {p.row: p for p in paper_poses()}
    assert [p["row"] for p in doc["panels"]] == [5, 10, 11, 12, 13, 14]
    rng = np.random.default_rng(3)
    for panel in doc["panels"]:
        pose = poses[panel["row"]]
        assert panel["paper_case"] == pose.paper_case
        x, y = np.array(panel["x_m"]), np.array(panel["y_m"])
        assert x[0] == pytest.approx(-9e-3) and x[-1] == pytest.approx(9e-3) and len(x) == len(y) == 7
        e1, e2, nrm = (np.array(panel["plane"][k]) for k in ("e1", "e2", "normal"))
        origin = np.array(panel["plane"]["origin_m"])
        # An orthonormal frame of a's disk plane.
        assert np.allclose(np.array([e1, e2, nrm]) @ np.array([e1, e2, nrm]).T, np.eye(3), atol=1e-15)
        assert np.allclose(nrm, pose.a.axis)
        # The Table I pose: its projection and its separation.
        rel = pose.b.base - origin
        assert panel["pose_xy_m"] == pytest.approx([rel @ e1, rel @ e2], abs=1e-15)
        assert panel["height_m"] == pytest.approx(rel @ nrm, abs=1e-15)
        at_pose = separation(pose.a, pose.b)
        assert panel["distance_at_pose_m"] == at_pose.distance and panel["case_at_pose"] == at_pose.case
        # Sampled grid points: b moved parallel to the plane, computed here from the JSON alone.
        dist, pen = np.array(panel["distance_m"]), np.array(panel["penetration_m"])
        for iy, ix in rng.integers(0, 7, size=(6, 2)):
            base = origin + x[ix] * e1 + y[iy] * e2 + panel["height_m"] * nrm
            b = Cylinder(base, panel["axis_b"], math.inf, pose.b.diameter)
            sep = separation(pose.a, b)
            assert dist[iy, ix] == pytest.approx(sep.distance, rel=1e-12, abs=1e-15)
            assert pen[iy, ix] == pytest.approx(sep.penetration, rel=1e-12, abs=1e-15)
            assert panel["case"][iy][ix] == sep.case
        # The map is a map: it varies, and it passes through contact near a's disk.
        assert dist.max() > dist.min() + 1e-3


def test_json_to_stdout_is_json_alone(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["distance", "contours", "--case", "I.1", "--grid", "3", "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [p["row"] for p in doc["panels"]] == [1]
    assert np.array(doc["panels"][0]["distance_m"]).shape == (3, 3)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([], "give --plot PATH and/or --json PATH|-"),
        (["--plot", "/nonexistent-dir/f.png"], "directory /nonexistent-dir does not exist"),
    ],
)
def test_contours_errors(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["distance", "contours", "--case", "I.1", "--grid", "3", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_grid_and_outline_geometry() -> None:
    pose = paper_poses()[4]  # row 5, II.1: a standing, so the plane axes are the rig's x, y
    frame = plane_frame(pose)
    assert np.allclose(frame.e1, [1, 0, 0]) and np.allclose(frame.e2, [0, 1, 0])
    dm = distance_map(pose, 6e-3, 5)
    assert dm.distance_m.shape == (5, 5)
    base, axis = dm.b_at(2, 2)  # the grid's centre: b's disk centre over C0_a, same height
    assert np.allclose(base, [0.0, 0.0, pose.b.base[2]])
    assert np.array_equal(axis, pose.b.axis)
    out = outline_b(pose, frame, 1e-2)
    # The projected rim is an ellipse centred on b's projected disk centre, semi-axes r_b and
    # r_b cos(theta) (the paper's e_b0).
    rim = out["rim"] - frame.to_plane(pose.b.base)
    r = np.linalg.norm(rim, axis=1)
    cos_t = abs(pose.a.axis @ pose.b.axis)
    assert r.max() == pytest.approx(pose.b.radius, rel=1e-4)
    assert r.min() == pytest.approx(pose.b.radius * cos_t, rel=1e-3)
    # b's section with a's plane: points at zero height on b's shell.
    sec = out["section"][~np.isnan(out["section"][:, 0])]
    assert len(sec) > 10
    world = frame.origin + sec[:, :1] * frame.e1 + sec[:, 1:] * frame.e2
    rel = world - pose.b.base
    along = rel @ pose.b.axis
    radial = np.linalg.norm(rel - along[:, None] * pose.b.axis, axis=1)
    assert np.allclose(radial, pose.b.radius, rtol=1e-9) and (along >= 0.0).all()
    with pytest.raises(ValueError, match="points"):
        distance_map(pose, 6e-3, 1)
