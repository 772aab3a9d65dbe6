"""``microrig run --config`` on the hardware path, without hardware: the real drivers on
emulator ptys (as a serial adapter would appear), replay cameras serving rendered frames of the
two parts, the calibration file and daemon.vision's stereo trackers."""

from __future__ import annotations

import copy
import datetime as dt
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from mcap.writer import Writer

from daemon.config import default_config_path, load_config
from daemon.geometry import body_separations
from daemon.runtime.assemble import rig_kinematics
from daemon.vision.calibration_file import Calibration, CameraCalibration, save_calibration
from daemon.vision.camera_model import CameraModel, default_rig_cameras
from drivers.camera import Frame
from drivers.image_channel import encode_frame, register_image_channel
from sim_backends.emulators.ds102 import Ds102Emulator
from sim_backends.emulators.transport import PtyServer
from sim_backends.motion import AxisDynamics, SimAxis
from sim_backends.render import render

START = {"bx": -1619e-6, "by": -1314e-6, "bz": -1431e-6}
ROIS = {"i": (500, 100, 1200, 1400), "j": (900, 100, 1200, 1400)}  # both parts, 470+ px of each


def models() -> dict[str, CameraModel]:
    return {
        name: CameraModel(name, m.J, m.c, m.width, m.height)
        for name, m in zip(("i", "j"), default_rig_cameras(), strict=True)
    }


def write_recording(path: Path, cylinders, frames: int = 10) -> None:
    """``frames`` exposures per camera, each rendered with its own sensor noise: the loop takes
    bit-identical pixels for longer than the stale limit as a frozen sensor (a stuck readout),
    so one image repeated would leave the daemon only the cycles before that to measure in."""
    rng = np.random.default_rng(3)
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        channels = {name: register_image_channel(writer, name) for name in ROIS}
        for k in range(frames):
            t_ns = 1_000_000_000 + k * 20_000_000
            for name, model in models().items():
                image = render(cylinders, model, ROIS[name], rng)
                frame = Frame(image, k, t_ns, t_ns / 1e9, ROIS[name][:2])
                writer.add_message(channels[name], t_ns, encode_frame(frame, name, t_ns), t_ns)
        writer.finish()


@pytest.fixture
def stage_pty():
    dynamics = AxisDynamics(1.25e-3, 20e-3, 0.5e-6, -6.5e-3, 6.5e-3)
    axes = {ch: SimAxis(name, dynamics, START[name]) for ch, name in ((1, "bx"), (2, "by"), (3, "bz"))}
    with PtyServer(Ds102Emulator(axes)) as server:
        yield server.path


def test_hardware_path_measures_the_parts_with_daemon_vision(tmp_path: Path, stage_pty: str) -> None:
    kinematics = rig_kinematics(load_config())
    a, b = kinematics.poses({**dict.fromkeys(("az", "arx", "ary", "arz"), 0.0), **START})
    write_recording(tmp_path / "frames.mcap", [*a.cylinders, *b.cylinders])
    cams = {n: CameraCalibration(m, 0.01, 0.02, 27) for n, m in models().items()}
    save_calibration(
        Calibration("bench", dt.datetime(2026, 1, 1, tzinfo=dt.UTC), cams), tmp_path / "calib.toml"
    )

    data = copy.deepcopy(tomllib.loads(default_config_path().read_text()))
    data["rig"] = {"name": "bench", "calibration": "calib.toml"}
    del data["sim"]
    data["stages"] = {"upper": data["stages"]["upper"]}  # the arm of b only
    data["stages"]["upper"]["port"] = stage_pty
    for name, cam in data["cameras"].items():
        cam.update(driver="replay", device="frames.mcap", roi=list(ROIS[name]))
    (tmp_path / "rig.toml").write_text(tomli_w.dumps(data))

    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "daemon",
            "run",
            "--config",
            str(tmp_path / "rig.toml"),
            "--duration",
            "3",
            "--no-telemetry",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["vision"].startswith("daemon.vision")
    assert summary["final_mode"] == "idle" and summary["cycles"] > 50
    # Vision on two 1200x1400 ROIs plus decoding the replayed JSON images costs more than a
    # period on this machine, so frames may turn stale now and then (reported, never moving);
    # but no measurement is rejected and no device faults.
    bad = [e for e in summary["recent_events"] if "rejected" in e or "device fault" in e or "failed" in e]
    assert not bad, bad
    # Each replayed exposure has its own noise: nothing is a frozen sensor, so the daemon measures
    # all run long (a repeated image used to leave it the first ~2 cycles: the ~5 % flake).
    frozen = [e for e in summary["recent_events"] if "frozen frame" in e]
    assert not frozen, frozen
    truth = body_separations([a, b])[0].separation.distance
    assert summary["min_distance_m"] == pytest.approx(truth, abs=5e-6)


def test_hardware_start_failure_is_one_line_naming_every_device(tmp_path: Path) -> None:
    cams = {n: CameraCalibration(m, 0.01, 0.02, 27) for n, m in models().items()}
    save_calibration(
        Calibration("bench", dt.datetime(2026, 1, 1, tzinfo=dt.UTC), cams), tmp_path / "calib.toml"
    )
    data = copy.deepcopy(tomllib.loads(default_config_path().read_text()))
    data["rig"] = {"name": "bench", "calibration": "calib.toml"}
    del data["sim"]
    data["stages"] = {"upper": data["stages"]["upper"]}  # the arm of b only
    data["stages"]["upper"]["port"] = str(tmp_path / "ttyUSB9")
    for cam in data["cameras"].values():
        cam.update(driver="replay", device="missing.mcap")
    (tmp_path / "rig.toml").write_text(tomli_w.dumps(data))
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "daemon",
            "run",
            "--config",
            str(tmp_path / "rig.toml"),
            "--duration",
            "1",
            "--no-telemetry",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "microrig run: rig did not start: camera i (replay missing.mcap)"
    )
    assert "camera j (replay missing.mcap)" in lines[0]
