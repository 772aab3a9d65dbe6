"""The simulated rig with rendered cameras: binned frames in the camera model, the render worker
process, daemon.vision on the rendered frames, and the default calibration being the output of
``microrig calibrate`` on that rig."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from daemon.vision.binning import binned_camera, binned_offset
from daemon.vision.calibration_file import load_calibration
from daemon.vision.estimator import BodySpec, VisionPoseEstimator
from drivers.camera import Frame
from sim_backends.render import RenderParams, render
from sim_backends.render_worker import ProcessRenderer
from sim_backends.sim_rig import TRUTH_FILE
from tests.daemon.test_run import free_port
from tests.depth import examples

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "daemon" / "default_config.toml"
COMMITTED_CALIBRATION = DEFAULT_CONFIG.with_name("sim_calibration.toml")


def _config_text(cameras: str, binning: str = "[2, 2]") -> str:
    text = DEFAULT_CONFIG.read_text(encoding="utf-8")
    text = re.sub(r'(?m)^cameras = "\w+".*$', f'cameras = "{cameras}"', text)
    text = re.sub(r"(?m)^binning = \[\d, \d\]$", f"binning = {binning}", text)
    text = text.replace('calibration = "sim_calibration.toml"', f'calibration = "{COMMITTED_CALIBRATION}"')
    return text


@pytest.fixture
def rendered_config(tmp_path: Path) -> Path:
    path = tmp_path / "rendered.toml"
    path.write_text(_config_text("rendered"), encoding="utf-8")
    return path


@settings(max_examples=examples(50), deadline=None)
@given(
    st.lists(st.floats(-3e-3, 3e-3), min_size=3, max_size=3),
    st.integers(1, 4),
    st.integers(1, 4),
)
def test_binned_model_maps_a_point_to_the_centre_of_its_binned_pixel(q, bh, bv) -> None:
    truth = load_calibration(TRUTH_FILE).camera("i")
    full = truth.project(np.array(q))
    binned = binned_camera(truth, (bh, bv)).project(np.array(q))
    # Binned pixel k covers full pixels b*k .. b*k + b-1, so its centre is b*k + (b-1)/2.
    np.testing.assert_allclose(binned * [bh, bv] + 0.5 * (np.array([bh, bv]) - 1), full, atol=1e-9)
    assert binned_offset((424, 100), (bh, bv)) == (424 / bh, 100 / bv)


def test_vision_on_a_binned_frame_measures_what_it_measures_unbinned() -> None:
    """A full-resolution rendering averaged 2x2 (as the camera bins) measured through the
    binned models gives the same poses as the full frame, to a fraction of a pixel."""
    config = load_config(None)
    rig = SimRig(config, with_cameras=False)
    a, b = rig.true_poses()
    cylinders = [*a.cylinders, *b.cylinders]
    roi = (424, 100, 1600, 1400)
    rng = np.random.default_rng(3)
    full, binned = {}, {}
    for name, model in rig.camera_models.items():
        image = render(
            cylinders, model, roi, rng, RenderParams(focus_depth=float(model.depth(a.cylinders[0].base)))
        )
        full[name] = Frame(image, 1, 0, 0.0, roi[:2])
        means = image.astype(float).reshape(700, 2, 800, 2).mean(axis=(1, 3))
        binned[name] = Frame(np.rint(means).astype(np.uint8), 1, 0, 0.0, roi[:2], binning=(2, 2))
    bodies = [BodySpec("a", 985e-6, 10e-3, axis_up=False), BodySpec("b", 985e-6, 10e-3, axis_up=True)]
    models = list(rig.camera_models.values())
    m_full = VisionPoseEstimator(models, bodies).estimate(full)
    m_binned = VisionPoseEstimator(models, bodies).estimate(binned)
    assert m_full.rejected == () and m_binned.rejected == ()
    for body, true in (("a", a), ("b", b)):
        end_full = m_full.bodies[body].cylinders[0].base
        end_binned = m_binned.bodies[body].cylinders[0].base
        # A half-pixel error in the binned map would be 1.7 um; an unscaled offset, millimetres.
        assert np.linalg.norm(end_binned - end_full) < 0.6e-6
        assert np.linalg.norm(end_binned - true.cylinders[0].base) < 1.0e-6


def test_render_worker_is_another_process_and_renders_binned_natively() -> None:
    truth = load_calibration(TRUTH_FILE).camera("j")
    rig = SimRig(load_config(None), with_cameras=False)
    a, b = rig.true_poses()
    renderer = ProcessRenderer(RenderParams(noise=False))
    try:
        image = renderer([*a.cylinders, *b.cylinders], truth, (424, 100, 1600, 1400), None, binning=(2, 2))
        assert renderer._process is not None and renderer._process.pid != os.getpid()
        # Frames come in pooled buffers: a held frame keeps its pixels, released ones are reused.
        for _ in range(10):
            renderer([*a.cylinders, *b.cylinders], truth, (424, 100, 1600, 1400), None, binning=(2, 2))
        assert renderer._pool.allocated == 2
    finally:
        renderer.close()
    assert image.shape == (700, 800) and image.dtype == np.uint8
    # The same scene rendered at full resolution and averaged 2x2 (no noise): the same image
    # to within the edge anti-aliasing of the coarser pixels.
    direct = render(
        [*a.cylinders, *b.cylinders], truth, (424, 100, 1600, 1400), None, RenderParams(noise=False)
    )
    means = direct.astype(float).reshape(700, 2, 800, 2).mean(axis=(1, 3))
    diff = np.abs(image.astype(float) - means)
    assert np.median(diff) < 1.0 and np.percentile(diff, 99.9) < 12.0
    assert (image < 100).mean() > 0.1  # the parts are there (dark), not a blank field


def test_rendered_rig_feeds_daemon_vision_with_real_frames(rendered_config: Path) -> None:
    config = load_config(str(rendered_config))
    assert config.sim is not None and config.sim.cameras == "rendered"
    with SimRig(config) as rig:
        assert rig.has_images and "rendered" in rig.vision_source
        assert rig.frame_trigger is not None  # the default cameras are software-triggered
        rig.frame_trigger()
        frames = {name: cam.grab(timeout=5.0) for name, cam in rig.sensors.items()}
        measurement = rig.vision.estimate(frames)
        a, b = rig.true_poses()  # the axes are at rest: the poses of the exposures
    for frame in frames.values():
        assert frame.binning == (2, 2) and frame.image.shape == (620, 760) and frame.offset == (480, 160)
    assert measurement.rejected == ()
    # Through the committed calibration (made by the wizard on this rig), not the truth.
    for name, true in (("a", a), ("b", b)):
        assert np.linalg.norm(measurement.bodies[name].cylinders[0].base - true.cylinders[0].base) < 3e-6


def test_run_on_rendered_cameras_measures_through_daemon_vision(rendered_config: Path) -> None:
    goal = "-1319 -1314 1400 um"  # 300 um along x, 169 um down from b's start: a few seconds
    res = subprocess.run(
        [
            sys.executable, "-m", "daemon", "run", "--config", str(rendered_config),
            "--listen", f"tcp/127.0.0.1:{free_port()}",
            "--duration", "6", "--goal", goal, "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert "rendered" in summary["vision"]
    assert summary["goal_reply"]["ok"] is True
    # Daemon.vision measured b to the end and the rig never came near a collision. Reaching the
    # goal is not asserted: on a loaded CI machine stale-frame holds may stall it (README).
    assert summary["cycles"] > 100
    assert summary["final_goal_error_m"] is not None
    assert summary["min_distance_m"] > 200e-6


def test_committed_calibration_is_what_calibrate_makes_of_the_default_rig(tmp_path: Path) -> None:
    committed = load_calibration(COMMITTED_CALIBRATION)
    assert committed.rig == "sim"
    out = tmp_path / "again.toml"
    res = subprocess.run(
        [sys.executable, "-m", "daemon", "calibrate", "--yes", "--grid", "3", "--output", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    again = load_calibration(out)
    truth = load_calibration(TRUTH_FILE)
    # The wizard's drift tolerance (Wizard.check: 0.3 px rms per camera over a +-100 um grid
    # round the part), here model against model: against a fresh run and against the truth.
    rig = SimRig(load_config(None), with_cameras=False)
    centre = rig.true_poses()[1].cylinders[0].base
    grid = centre + 100e-6 * np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)])
    for name in ("i", "j"):
        for other in (again, truth):
            d = committed.camera(name).project(grid) - other.camera(name).project(grid)
            assert np.sqrt(np.mean(np.sum(d**2, axis=1))) < 0.3
        assert committed.cameras[name].residual_rms_px < 0.15
