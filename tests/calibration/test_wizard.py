"""The calibration wizard on the simulated rig: recovery of a perturbed ground truth through
the CLI driven by its prompts, drift checks, refusals, limits and Ctrl-C.

The interactive run (:func:`calibrated`) is ``microrig calibrate`` in a process of its own,
answering its prompts through a pipe; the other CLI tests call the same ``main()`` in this
process (:func:`_cli`), which spares each an interpreter start and the import of every command."""

from __future__ import annotations

import contextlib
import io
import math
import subprocess
import sys

import numpy as np
import pytest

from calibration.fit import angle_between_views, camera_roll
from calibration.wizard import CalibrationRefusedError, SilentUi, Wizard, WizardSettings
from daemon.cli.calibration_sim_rig import CalibrationSimRig
from daemon.vision.calibration_file import load_calibration
from tests.depth import full

UP = -math.pi / 2
MAIN = [sys.executable, "-c", "import sys; from daemon.cli.main import main; sys.exit(main())"]


def _cli_process(*args: str, stdin: str = "") -> subprocess.CompletedProcess:
    return subprocess.run(
        [*MAIN, "calibrate", *args], input=stdin, capture_output=True, text=True, timeout=240
    )


def _cli(*args: str, stdin: str = "") -> subprocess.CompletedProcess:
    """``microrig calibrate ARGS`` through ``daemon.cli.main.main`` in this process: its exit
    code, stdout and stderr, stdin read from ``stdin``."""
    from daemon.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    saved_stdin = sys.stdin
    sys.stdin = io.StringIO(stdin)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["calibrate", *args])
    finally:
        sys.stdin = saved_stdin
    return subprocess.CompletedProcess(["calibrate", *args], code, out.getvalue(), err.getvalue())


#: Grid points per axis of the interactive run: 3 (27 points) at full depth, 2 (8) under ci.
#: The seeded 8-point fit is still well inside every bound below (seed 7: J 1.0e-3 of its
#: size, 0.03 px at the part, roll 0.010 deg, 0.02 px rms, angle 0.005 deg).
CAL_GRID = "3" if full() else "2"


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """One interactive run, a process of its own: answers 'y' to "move?" and "save?" on stdin."""
    out = tmp_path_factory.mktemp("cal") / "cal.toml"
    res = _cli_process("--grid", CAL_GRID, "--seed", "7", "--output", str(out), stdin="y\ny\n")
    return res, out


def test_interactive_run_saves_after_both_prompts(calibrated) -> None:
    res, out = calibrated
    assert res.returncode == 0, res.stderr
    assert res.stdout.count("[y/N]") == 2
    assert "fit residual" in res.stdout and "angle between the views" in res.stdout
    assert f"saved {out}" in res.stdout
    assert out.is_file()


def test_recovers_the_perturbed_ground_truth(calibrated) -> None:
    _, out = calibrated
    cal = load_calibration(out)
    truth = CalibrationSimRig(seed=7).true_models  # the same seed: the same hidden calibration
    centre_q = CalibrationSimRig(seed=7).rig.true_poses()[1].cylinders[0].base
    for name, model in truth.items():
        fit = cal.camera(name)
        # Scale, roll and skew are all in J: 0.2 % of its size, element by element.
        assert np.abs(fit.J - model.J).max() / np.abs(model.J).max() < 2e-3
        assert np.linalg.norm(fit.project(centre_q) - model.project(centre_q)) < 0.1  # px at the part
        assert abs(math.degrees(camera_roll(fit.J) - camera_roll(model.J))) < 0.02
        assert cal.cameras[name].residual_rms_px < 0.1
    true_angle = math.degrees(angle_between_views(truth["i"].J, truth["j"].J))
    assert abs(true_angle - 90.0) > 0.05  # the true pair is not orthogonal ...
    assert abs(math.degrees(angle_between_views(cal.camera("i").J, cal.camera("j").J)) - true_angle) < 0.05


def test_check_passes_on_the_same_rig_and_reports_drift_on_another(calibrated) -> None:
    _, out = calibrated
    same = _cli("--grid", "2", "--seed", "7", "--check", str(out), "--yes")
    assert same.returncode == 0, same.stdout + same.stderr
    assert "calibration OK" in same.stdout
    other = _cli("--grid", "2", "--seed", "8", "--check", str(out), "--yes")
    assert other.returncode == 4
    assert "DRIFTED" in other.stdout


def test_answering_no_moves_nothing_and_saves_nothing(tmp_path) -> None:
    out = tmp_path / "cal.toml"
    res = _cli("--grid", "3", "--output", str(out), stdin="n\n")
    assert res.returncode == 3
    assert "cancelled before moving" in res.stderr
    assert not out.exists()


def _settings(rig: CalibrationSimRig, **kw) -> WizardSettings:
    return WizardSettings(
        point_at_zero=tuple(rig.point_at_zero), expected_angles={n: UP for n in rig.cameras}, **kw
    )


def test_grid_beyond_soft_limits_is_refused_before_any_motion() -> None:
    with CalibrationSimRig(seed=3) as rig:
        wz = Wizard(rig.controllers, rig.cameras, _settings(rig, half_span=5e-3, points_per_axis=2))
        before = wz._positions(("bx", "by", "bz"))
        with pytest.raises(CalibrationRefusedError, match="soft limits"):
            wz.run_grid()
        assert np.array_equal(wz._positions(("bx", "by", "bz")), before)


def test_poor_fit_is_refused_naming_the_camera() -> None:
    with CalibrationSimRig(seed=4) as rig:
        wz = Wizard(rig.controllers, rig.cameras, _settings(rig, points_per_axis=2, max_residual_px=1e-4))
        with pytest.raises(CalibrationRefusedError, match=r"camera i: fit residual .* px rms > 0.0001"):
            wz.run()


class _InterruptAt(SilentUi):
    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def progress(self, done: int, total: int, message: str) -> None:
        if done == self.at:
            raise KeyboardInterrupt


def test_ctrl_c_stops_every_axis_where_it_is() -> None:
    with CalibrationSimRig(seed=5) as rig:
        s = _settings(rig, points_per_axis=3)
        wz = Wizard(rig.controllers, rig.cameras, s, _InterruptAt(2))
        start = wz._positions(s.linear_axes)
        with pytest.raises(KeyboardInterrupt):
            wz.run()
        second = wz.grid_targets(start)[1]
        for ctrl in rig.controllers.values():
            ctrl.wait_until_idle(5.0)
        # Stopped at the second grid point: no further grid move and no return to the start.
        assert np.allclose(wz._positions(s.linear_axes), second, atol=1e-6)
        assert not np.allclose(second, start)


def _config_with_goniometer():
    """The default simulated rig with b started 0.5 mm above a and a goniometer (arx) under a."""
    from daemon.config import default_config_path, parse_config_text

    text = default_config_path().read_text()
    text = text[: text.index("[sim.start]")] + '[sim.start]\nbx = "0 um"\nby = "0 um"\nbz = "-2.5 mm"\n\n'
    if "[stages.tilt]" not in text:  # the default rig may already carry the goniometers
        text += (
            '[stages.tilt]\ndriver = "suruga-ds102"\nport = "sim"\n'
            '[stages.tilt.axes.arx]\nchannel = 1\nstep = "0.002 deg"\nsoft_min = "-10 deg"\n'
            'soft_max = "10 deg"\nmax_velocity = "2 deg/s"\n'
        )
    return parse_config_text(text, "goniometer-test", default_config_path().parent)


def test_rotation_axis_is_located_from_poses_as_it_turns() -> None:
    with CalibrationSimRig(_config_with_goniometer(), seed=2) as rig:
        s = _settings(
            rig,
            points_per_axis=2,
            rotary={"arx": list(np.radians([-4.0, -2.0, 0.0, 2.0, 4.0]))},
            rotation_part_angles={n: math.pi / 2 for n in rig.cameras},
        )
        result = Wizard(rig.controllers, rig.cameras, s).run()
        pivot = rig.rig.kinematics.pivot  # the true axis: +x through the lower arm's pivot
        arx = rig.controllers["tilt"].state().axes["arx"].position
    fit = result.rotation_fits["arx"]
    assert math.degrees(math.acos(min(1.0, abs(float(fit.direction[0]))))) < 0.3
    off = fit.point - pivot
    assert np.hypot(off[1], off[2]) < 3e-6  # the axis passes through the pivot
    assert fit.residual_m < 0.2e-6
    assert abs(arx) < 1e-4  # turned back to where it started
    ax = result.calibration.rotation_axes["arx"]
    np.testing.assert_allclose(ax.direction, fit.direction)


def test_config_naming_a_calibration_not_yet_written_is_calibrated_into_it(tmp_path) -> None:
    from daemon.config import default_config_path, load_config

    text = (
        default_config_path()
        .read_text()
        .replace('calibration = "sim_calibration.toml"', 'calibration = "cal.toml"', 1)
    )
    cfg = tmp_path / "rig.toml"
    cfg.write_text(text)
    res = _cli("--config", str(cfg), "--grid", "2", "--yes")
    assert res.returncode == 0, res.stdout + res.stderr
    assert (tmp_path / "cal.toml").is_file()  # the default output is the config's rig.calibration
    assert load_config(cfg).calibration == tmp_path / "cal.toml"  # and the config now loads


def test_an_unwritable_output_is_refused_before_anything_moves(tmp_path) -> None:
    res = _cli("--yes", "--grid", "2", "--output", "/nonexistent/c.toml")
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    expected = "microrig calibrate: --output /nonexistent/c.toml: no such directory /nonexistent"
    assert lines == [expected], lines
    assert "grid point" not in res.stdout  # refused before the grid (nothing moved)


class _FailAt(SilentUi):
    """A stage controller that drops off the bus after ``at`` grid points."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def progress(self, done: int, total: int, message: str) -> None:
        if done == self.at:
            from drivers.errors import DisconnectedError

            raise DisconnectedError("upper", "cable pulled")


def test_a_device_error_mid_grid_stops_the_axes_and_keeps_the_points(tmp_path) -> None:
    import json

    from calibration.wizard import GridInterruptedError
    from daemon.cli.calibrate_cmd import save_partial

    with CalibrationSimRig(seed=6) as rig:
        s = _settings(rig, points_per_axis=3)
        wz = Wizard(rig.controllers, rig.cameras, s, _FailAt(3))
        start = wz._positions(s.linear_axes)
        stopped = "grid stopped at point 4 of 27: .*cable pulled"
        with pytest.raises(GridInterruptedError, match=stopped) as info:
            wz.run_grid()
        for ctrl in rig.controllers.values():
            ctrl.wait_until_idle(5.0)
        third = wz.grid_targets(start)[2]
        assert np.allclose(wz._positions(s.linear_axes), third, atol=1e-6)  # stopped there
    err = info.value
    assert len(err.samples) == 3 and err.planned == 27
    partial = save_partial(tmp_path / "cal.toml", err)
    assert partial == tmp_path / "cal.toml.partial.json"
    body = json.loads(partial.read_text())
    assert body["measured_points"] == 3 and body["planned_points"] == 27
    assert "cable pulled" in body["stopped_by"]
    assert np.allclose(body["points"][2]["q_m"], err.samples[2].q)
