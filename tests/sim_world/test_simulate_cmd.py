"""``microrig simulate``: exit codes, JSON fields, the figure, and the Monte Carlo goals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from daemon.cli.main import main

PAPER_FIELDS = {
    "straight_line_collides": bool,
    "collided": bool,
    "min_clearance_m": float,
    "final_position_error_m": float,
    "final_posture_error_rad": float,
    "repulsion_active_steps": int,
    "steps": int,
    "compute_s": float,
}


def test_simulate_paper_writes_json_and_plot(tmp_path: Path) -> None:
    out, png = tmp_path / "paper.json", tmp_path / "paper.png"
    assert main(["simulate", "paper", "--json", str(out), "--plot", str(png)]) == 0
    data = json.loads(out.read_text())
    for key, kind in PAPER_FIELDS.items():
        assert isinstance(data[key], kind), key
    assert data["steps"] == 500
    assert data["straight_line_collides"] and not data["collided"]
    assert 0.0 < data["min_clearance_m"] < 0.5e-3  # b came inside the margin, never touched
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_paper_disturbed_noisy(tmp_path: Path) -> None:
    out = tmp_path / "d.json"
    assert main(["simulate", "paper", "--disturbed", "--noise", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["disturbed"] and data["noise"] and not data["collided"]
    assert data["noise_position_sigma_m"] == pytest.approx(10e-6)


def test_simulate_experiment_json(tmp_path: Path) -> None:
    out = tmp_path / "e.json"
    assert main(["simulate", "experiment", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["steps"] == 1000 and data["dt_s"] == pytest.approx(0.02)
    assert data["margin_m"] == pytest.approx(700e-6)
    assert data["straight_line_collides"] and not data["collided"]


@pytest.mark.parametrize("bodies", [2, 4])
def test_monte_carlo_short_campaign_meets_the_goals(tmp_path: Path, bodies: int) -> None:
    out = tmp_path / "mc.json"
    assert (
        main(
            [
                "simulate",
                "monte-carlo",
                "--runs",
                "200",
                "--bodies",
                str(bodies),
                "--seed",
                "11",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["runs"] == 200
    assert data["collisions"] == 0
    assert data["reached"] >= 198
    assert data["min_clearance_m"] > 0.0
    assert 0.0 < data["median_time_to_goal_s"] < 60.0


def test_unwritable_json_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "missing-dir" / "x.json"
    assert main(["simulate", "monte-carlo", "--runs", "5", "--json", str(target)]) == 1
    err = capsys.readouterr().err
    assert "cannot write" in err and err.count("\n") == 1


def test_bad_runs_argument_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "monte-carlo", "--runs", "0"])
    assert exc.value.code == 2
    assert "expected a number > 0" in capsys.readouterr().err


def test_json_dash_is_stdout_alone_and_the_human_form_has_units(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "paper", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)  # nothing but the JSON on stdout
    assert data["collided"] is False and data["scenario"] == "paper"
    assert main(["simulate", "paper"]) == 0
    out = capsys.readouterr().out
    assert "min_clearance_m" in out and " um\n" in out and "{" not in out, out
