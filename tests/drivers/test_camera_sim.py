"""SimCamera: the simulated world through the Camera interface (injected and real renderer),
its recovery from faults, and the render worker's respawn and unnamed frame buffer."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from daemon.geometry.types import Cylinder
from daemon.vision.camera_model import orthographic_camera
from drivers.errors import DeviceError, DeviceTimeoutError, DisconnectedError, LimitError
from sim_backends.render import RenderParams
from sim_backends.render_worker import ProcessRenderer
from sim_backends.sim_camera import FunctionRenderer, SimCamera
from sim_backends.world import SimClock
from tests.drivers.camera_contract import CameraContract

CAMERA = orthographic_camera("cam0", view=(0.0, 1.0, 0.0))


class RecordingRender:
    """Returns x + y (mod 256) of the full-sensor pixel, offset by the number of cylinders, and
    records what it was asked."""

    def __init__(self, level=None):
        self.calls = []
        self.level = level

    def __call__(self, cylinders, camera_model, roi, rng):
        self.calls.append((list(cylinders), roi))
        x, y, w, h = roi
        if self.level is not None:
            return np.full((h, w), self.level, np.uint8)
        ys, xs = np.mgrid[y : y + h, x : x + w]
        return ((xs + ys + len(cylinders)) % 256).astype(np.uint8)


def world(n=1):
    return lambda: [Cylinder((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1e-3, 5e-4)] * n


def software_camera(render, clock=None, **kwargs):
    cam = SimCamera(
        "cam0", world(), CAMERA, render=FunctionRenderer(render), clock=clock or SimClock(), **kwargs
    )
    cam.set_trigger("software")
    return cam


def test_software_trigger_renders_the_world_at_that_moment_with_the_roi():
    render = RecordingRender()
    clock = SimClock(12.5)
    cam = software_camera(render, clock)
    cam.set_roi(100, 40, 64, 32)
    with cam:
        cam.activate()
        with pytest.raises(DeviceTimeoutError):
            cam.grab(0.1)
        cam.trigger()
        first = cam.grab(5.0)
        clock.advance(0.02)
        cam.trigger()
        second = cam.grab(5.0)
    assert render.calls[0][1] == (100, 40, 64, 32) and len(render.calls) == 2
    assert first.image.shape == (32, 64) and first.offset == (100, 40)
    assert first.image[0, 0] == (100 + 40 + 1) % 256
    assert (first.frame_id, second.frame_id) == (1, 2)
    assert (first.device_timestamp_ns, second.device_timestamp_ns) == (12_500_000_000, 12_520_000_000)
    assert cam.info.protocol == "sim" and cam.sensor_size == (CAMERA.width, CAMERA.height)


def test_exposure_and_gain_scale_levels_and_clip():
    cam = software_camera(RecordingRender(level=50), reference_exposure=5e-3)
    cam.set_roi(0, 0, 16, 16)
    with cam:
        cam.activate()
        cam.set_exposure(10e-3)
        cam.trigger()
        assert np.all(cam.grab(5.0).image == 100)
        cam.set_gain(20 * np.log10(2.0))
        cam.trigger()
        assert np.all(cam.grab(5.0).image == 200)
        cam.set_exposure(20e-3)
        cam.trigger()
        assert np.all(cam.grab(5.0).image == 255)  # clipped


def test_binning_averages_blocks():
    render = RecordingRender()
    cam = software_camera(render)
    cam.set_roi(0, 0, 8, 4)
    cam.set_binning(2, 2)
    with cam:
        cam.activate()
        cam.trigger()
        frame = cam.grab(5.0)
    ys, xs = np.mgrid[0:4, 0:8]
    full = ((xs + ys + 1) % 256).astype(float)
    expected = np.rint(full.reshape(2, 2, 4, 2).mean(axis=(1, 3)))
    assert frame.binning == (2, 2) and np.array_equal(frame.image, expected.astype(np.uint8))


def test_drop_next_shows_as_dropped_frames():
    cam = software_camera(RecordingRender())
    with cam:
        cam.activate()
        cam.trigger()
        cam.grab(5.0)
        cam.drop_next(2)
        for k in range(3):  # one trigger per exposure (merged triggers would skip ids instead)
            cam.trigger()
            deadline = time.monotonic() + 5.0
            while cam._exposures < 2 + k and time.monotonic() < deadline:
                time.sleep(0.001)
        frame = cam.grab(5.0)
        assert frame.frame_id == 4 and cam.dropped_frames == 2


def test_drop_every_loses_the_frames_whose_id_is_a_multiple():
    cam = SimCamera("cam0", world(), CAMERA, render=FunctionRenderer(RecordingRender()), clock=SimClock())
    cam.set_roi(0, 0, 8, 8)
    cam.configure()
    cam.drop_every = 3
    frames = [cam._expose(cam.settings) for _ in range(9)]
    cam.drop_every = 0
    after = cam._expose(cam.settings)
    cam.close()
    assert [f is None for f in frames] == [False, False, True] * 3
    assert after is not None and after.frame_id == 10


def test_random_drops_are_seeded():
    """Drive the exposure hook directly (no thread): which exposures are lost depends only on
    the seed, and a lost exposure still consumes its frame id."""
    patterns = []
    for seed in (11, 11, 12):
        cam = SimCamera(
            "cam0", world(), CAMERA, render=FunctionRenderer(RecordingRender()), clock=SimClock(), seed=seed
        )
        cam.set_roi(0, 0, 8, 8)
        cam.configure()
        cam.drop_probability = 0.3
        frames = [cam._expose(cam.settings) for _ in range(60)]
        cam.close()
        delivered = [f.frame_id for f in frames if f is not None]
        assert delivered == [k + 1 for k, f in enumerate(frames) if f is not None]
        patterns.append(tuple(delivered))
    assert patterns[0] == patterns[1] != patterns[2]
    assert 5 < 60 - len(patterns[0]) < 35


def test_stall_times_out_and_recovery_counts_the_lost_frames():
    cam = SimCamera("cam0", world(), CAMERA, render=FunctionRenderer(RecordingRender()), clock=SimClock())
    cam.set_roi(0, 0, 16, 16)
    cam.set_frame_rate(200.0)
    with cam:
        cam.activate()
        cam.grab(5.0)
        cam.stall = True
        with pytest.raises(DeviceTimeoutError):
            while True:  # frames already on their way may still arrive; then it goes quiet
                cam.grab(0.2)
        cam.stall = False
        cam.grab(5.0)
        assert cam.dropped_frames >= 1


def test_free_run_delivers_increasing_ids_without_drops():
    cam = SimCamera("cam0", world(), CAMERA, render=FunctionRenderer(RecordingRender()), clock=SimClock())
    cam.set_roi(0, 0, 16, 16)
    cam.set_frame_rate(200.0)
    with cam:
        cam.activate()
        ids = [cam.grab(5.0).frame_id for _ in range(5)]
    assert all(b > a for a, b in zip(ids, ids[1:], strict=False))
    assert cam.dropped_frames == 0


def test_frozen_sensor_repeats_the_image_with_new_ids():
    worlds = iter(range(1, 100))
    cam = SimCamera(
        "cam0",
        lambda: world(next(worlds))(),
        CAMERA,
        render=FunctionRenderer(RecordingRender()),
        clock=SimClock(),
    )
    cam.set_trigger("software")
    cam.set_roi(0, 0, 8, 8)
    with cam:
        cam.activate()
        cam.trigger()
        a = cam.grab(5.0)
        cam.frozen = True
        cam.trigger()
        b = cam.grab(5.0)
        cam.frozen = False
        cam.trigger()
        c = cam.grab(5.0)
    assert b.frame_id == a.frame_id + 1 and np.array_equal(a.image, b.image)
    assert not np.array_equal(b.image, c.image)


def wait_for(condition, timeout: float = 60.0) -> bool:
    """Poll ``condition`` until true or ``timeout`` s (generous: no test depends on speed)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.002)
    return bool(condition())


def test_the_fail_with_knob_cleared_the_camera_reopens_and_delivers_again():
    """One acquisition error used to stop the camera for good (the rig held until a restart)."""
    cam = SimCamera("cam0", world(), CAMERA, render=FunctionRenderer(RecordingRender()), clock=SimClock())
    cam.reopen_delay, cam.reopen_max_delay = 0.01, 0.05
    cam.set_roi(0, 0, 16, 16)
    cam.set_frame_rate(200.0)
    with cam:
        cam.activate()
        before = cam.grab(5.0).frame_id
        cam.fail_with = DisconnectedError("sim camera cam0", "cable pulled")
        # While the knob is set the reopens fail too, and the fault says so.
        assert wait_for(lambda: "reopen failed: cable pulled" in str(cam.fault))
        assert isinstance(cam.fault, DisconnectedError)
        assert "acquisition error: cable pulled" in str(cam.fault)
        cam.fail_with = None
        assert wait_for(lambda: cam.fault is None)
        after = cam.grab(5.0)
    assert after.frame_id > before


def test_a_killed_render_worker_is_respawned_by_the_reopen():
    renderer = ProcessRenderer(RenderParams(noise=False))
    cam = SimCamera("cam0", world(), CAMERA, render=renderer, clock=SimClock())
    cam.set_roi(0, 0, 64, 32)
    cam.set_frame_rate(100.0)
    faults: list[str] = []
    try:
        with cam:
            cam.activate()
            first = cam.grab(120.0)  # a fresh worker loads the kernels
            old_pid = renderer.pid
            os.kill(old_pid, signal.SIGKILL)

            def recovered() -> bool:
                fault = cam.fault
                if fault is not None:
                    faults.append(str(fault))
                    return False
                return bool(faults)

            assert wait_for(recovered, 120.0)
            frame = cam.grab(120.0)
            assert renderer.pid not in (None, old_pid) and renderer.spawned == 2
    finally:
        renderer.close()
    assert frame.frame_id > first.frame_id and frame.image.shape == (32, 64)
    # The fault named the dead worker, how it died, and what the camera did about it.
    assert all(f"render worker (pid {old_pid}) died (killed by SIGKILL)" in text for text in faults)
    assert any("reopening in" in text or "reopened (attempt 1)" in text for text in faults)


def test_a_worker_killed_between_renders_is_reported_not_silently_replaced():
    """Before: the next render respawned it without a word, so the camera never faulted and
    the rig's event said only "stale frame"."""
    renderer = ProcessRenderer(RenderParams(noise=False))
    model = CAMERA
    try:
        renderer.start()
        old_pid = renderer.pid
        os.kill(old_pid, signal.SIGKILL)
        assert wait_for(lambda: _exited(old_pid))
        died = rf"render worker \(pid {old_pid}\) died \(killed by SIGKILL\)"
        with pytest.raises(RuntimeError, match=died):
            renderer(world()(), model, (0, 0, 16, 8), np.random.default_rng(0))
        assert renderer.pid is None and renderer.spawned == 1  # not replaced behind the camera's back
        renderer.start()  # what the camera's reopen does
        image = renderer(world()(), model, (0, 0, 16, 8), np.random.default_rng(0))
        assert image.shape == (8, 16) and renderer.spawned == 2 and renderer.pid != old_pid
    finally:
        renderer.close()


def _maps(pid: int) -> str:
    return Path(f"/proc/{pid}/maps").read_text()


def _exited(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")  # a zombie no longer holds memory


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs Linux /proc")
def test_the_render_frame_buffer_has_no_name_and_dies_with_a_killed_daemon():
    """A SIGKILLed daemon used to leave each render worker's 10 MB buffer in /dev/shm."""
    script = (
        "import sys\n"
        "from sim_backends.render_worker import ProcessRenderer\n"
        "r = ProcessRenderer()\n"
        "r.start()\n"
        "print(r.pid, flush=True)\n"
        "sys.stdin.read()\n"
    )
    root = Path(__file__).resolve().parents[2]
    daemon = subprocess.Popen(
        [sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=root, text=True
    )
    try:
        assert daemon.stdout is not None
        worker = int(daemon.stdout.readline())
        for pid in (daemon.pid, worker):
            # The buffer: shared, anonymous (the worker maps it once it has read its setup).
            assert wait_for(lambda pid=pid: "/memfd:microrig-render" in _maps(pid), 60.0), _maps(pid)
            maps = _maps(pid)
            assert "/dev/shm/" not in maps and "microrig-render-" not in maps
        daemon.kill()  # SIGKILL: no cleanup code runs
        daemon.wait()
        assert wait_for(lambda: _exited(worker), 60.0)  # EOF on its stdin: nothing holds the buffer
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()


def test_a_render_worker_failure_is_a_device_fault_naming_it():
    class Dying:
        renders_binned = False

        def start(self) -> None:
            raise OSError(24, "Too many open files")

        def __call__(self, *args):  # pragma: no cover - never reached: the open fails
            raise AssertionError

    cam = SimCamera("cam0", world(), CAMERA, render=Dying(), clock=SimClock())
    with pytest.raises(DeviceError, match="render worker did not start: OSError"):
        cam.configure()


def test_broken_world_or_renderer_is_a_device_fault():
    def bad_world():
        raise ValueError("no such body")

    cam = SimCamera("cam0", bad_world, CAMERA, render=FunctionRenderer(RecordingRender()), clock=SimClock())
    cam.set_trigger("software")
    with cam:
        cam.activate()
        cam.trigger()
        with pytest.raises(Exception, match="rendering failed: ValueError"):
            cam.grab(5.0)


def test_trigger_lines_are_refused():
    cam = software_camera(RecordingRender())
    cam.configure()
    with pytest.raises(LimitError, match="no trigger line"):
        cam.set_trigger("line1")
    cam.close()


def test_real_renderer_shows_the_cylinder_dark_on_bright():
    cyl = Cylinder((-0.5e-3, 0.0, 0.0), (1.0, 0.0, 0.0), 1e-3, 0.4e-3)
    cam = SimCamera("cam0", lambda: [cyl], CAMERA, clock=SimClock(), seed=3)
    cam.set_trigger("software")
    u, v = CAMERA.project(np.zeros(3))
    cam.set_roi(int(u) - 200, int(v) - 100, 400, 200)
    with cam:
        cam.activate()
        cam.trigger()
        frame = cam.grab(30.0)  # first call compiles the numba kernel
    image = frame.image.astype(float)
    centre = image[100, 200]
    corner = image[5, 5]
    assert corner > 150 and centre < 60  # RenderParams defaults: background 200, foreground 30


def test_triggered_exposure_is_of_the_trigger_instant_and_late_triggers_skip_ids():
    """The world is taken at the trigger's instant (``poses_at``), not when the acquisition
    thread gets round to it; triggers that pile up during a readout become one exposure at the
    newest of them, and the skipped ones consume frame ids (dropped frames)."""
    render = RecordingRender()
    clock = SimClock(3.0)
    asked: list[float] = []

    def poses_at(t: float):
        asked.append(t)
        return [Cylinder((t, 0.0, 0.0), (1.0, 0.0, 0.0), 1e-3, 5e-4)]

    cam = SimCamera("cam0", world(), CAMERA, render=FunctionRenderer(render), clock=clock, poses_at=poses_at)
    cam.set_trigger("software")
    with cam:
        cam.activate()
        cam.trigger()
        clock.advance(0.5)  # the thread may render later: the exposure stays at t = 3.0
        first = cam.grab(5.0)
    assert asked[0] == pytest.approx(3.0)
    assert first.device_timestamp_ns == 3_000_000_000 and first.frame_id == 1


def test_triggers_during_a_readout_are_merged_into_one_exposure():
    gate = threading.Event()
    calls: list[float] = []

    class SlowRender(RecordingRender):
        def __call__(self, cylinders, camera_model, roi, rng):
            gate.wait(5.0)
            return super().__call__(cylinders, camera_model, roi, rng)

    clock = SimClock(1.0)

    def poses_at(t: float):
        calls.append(t)
        return [Cylinder((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1e-3, 5e-4)]

    cam = SimCamera(
        "cam0", world(), CAMERA, render=FunctionRenderer(SlowRender()), clock=clock, poses_at=poses_at
    )
    cam.set_trigger("software")
    with cam:
        cam.activate()
        cam.trigger()  # exposure 1 at t = 1.00, its render blocks on the gate
        deadline = time.monotonic() + 5.0
        while not calls and time.monotonic() < deadline:
            time.sleep(0.001)
        for _ in range(3):  # three triggers while exposure 1 is read out
            clock.advance(0.02)
            cam.trigger()
        gate.set()
        first = cam.grab(5.0)
        second = cam.grab(5.0)
    assert first.frame_id == 1 and first.device_timestamp_ns == 1_000_000_000
    # One exposure at the newest trigger (t = 1.06); ids 2 and 3 were skipped.
    assert second.frame_id == 4 and second.device_timestamp_ns == 1_060_000_000
    assert calls == pytest.approx([1.0, 1.06])


# ---------------------------------------------------------------------- the camera contract
class TestSimCameraContract(CameraContract):
    """The contract with the injected renderer; ``fail_with`` is an unplugged camera (it does
    not reopen either until the knob is cleared)."""

    roi = (8, 4, 32, 16)

    def make_camera(self) -> SimCamera:
        cam = SimCamera("cam0", world(), CAMERA, render=FunctionRenderer(RecordingRender()), clock=SimClock())
        cam.reopen_delay, cam.reopen_max_delay = 0.01, 0.05
        cam.set_frame_rate(200.0)
        return cam

    def inject_fault(self, cam: SimCamera) -> None:
        cam.fail_with = DisconnectedError("sim camera cam0", "cable pulled")

    def clear_fault(self, cam: SimCamera) -> None:
        cam.fail_with = None
