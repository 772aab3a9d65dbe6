"""``microrig distance paper|between``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from daemon.cli.main import main
from daemon.geometry import CASE_LABELS, Cylinder, separation
from daemon.geometry.paper_poses import TABLE_I, axis_from_views, paper_poses


def test_paper_json_lists_every_table_row(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["distance", "paper", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == len(TABLE_I) == 14
    for rec, pose in zip(rows, paper_poses(), strict=True):
        sep = separation(pose.a, pose.b)
        assert rec["case"] == sep.case and rec["case"] in CASE_LABELS
        assert rec["distance_m"] == sep.distance
        assert np.allclose(rec["vector_m"], sep.vector)
    assert sum(r["case"] == r["paper_case"] for r in rows) >= 10


def test_paper_table_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["distance", "paper"]) == 0
    out = capsys.readouterr().out
    assert "labels agree with the paper" in out
    assert out.count("\n") >= 16


def test_views_reconstruct_a_line_seen_in_both_cameras() -> None:
    # A line at 30 deg from the vertical in camera i and 0 in camera j lies in the x-z plane.
    d = axis_from_views(30.0, 0.0)
    assert abs(d[1]) < 1e-15
    assert np.degrees(np.arctan2(abs(d[0]), abs(d[2]))) == pytest.approx(30.0)


def test_between_parses_units(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        [
            "distance",
            "between",
            "--a",
            "0 0 0 mm; 0 0 -1; inf; 985 um",
            "--b",
            "[0, 0, 0.3] mm; 0 0 1; 2 mm; 985 um",
            "--json",
        ]
    )
    assert code == 0
    rec = json.loads(capsys.readouterr().out)
    expected = separation(
        Cylinder([0, 0, 0], [0, 0, -1], float("inf"), 985e-6),
        Cylinder([0, 0, 0.3e-3], [0, 0, 1], 2e-3, 985e-6),
    )
    assert rec["distance_m"] == pytest.approx(0.3e-3, rel=1e-12)
    assert rec["case"] == expected.case


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("0 0 0 mm; 0 0 1; inf", "expected 'base; axis; length; diameter'"),
        ("0 0 mm; 0 0 1; inf; 1 mm", "--a.base"),
        ("0 0 0 mm; 0 0 0; inf; 1 mm", "--a.axis"),
        ("0 0 0 mm; 0 0 1; 2 parsecs; 1 mm", "--a.length"),
        ("0 0 0 mm; 0 0 1; inf; -1 mm", "--a.diameter"),
    ],
)
def test_between_errors_name_the_field(spec: str, message: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["distance", "between", "--a", spec, "--b", "1 0 0 mm; 0 0 1; inf; 1 mm"])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
