"""The Camera base class: lifecycle, settings validation, grab/latest, drop counting, and the
recovery from acquisition errors (close, reopen with backoff, the fault saying so)."""

from __future__ import annotations

import queue
import re
import threading
import time

import numpy as np
import pytest

from drivers.camera import Camera, CameraInfo, CameraSettings, Frame, Roi, TriggerMode
from drivers.errors import (
    DeviceError,
    DeviceTimeoutError,
    DisconnectedError,
    LifecycleError,
    LimitError,
    NotConfiguredError,
)
from drivers.lifecycle import Lifecycle


class ScriptedCamera(Camera):
    """A camera whose frames are pushed by the test (no timing involved)."""

    def __init__(self, settings: CameraSettings | None = None) -> None:
        super().__init__("scripted", settings)
        self.feed: queue.Queue[Frame | DeviceError] = queue.Queue()
        self.applied: list[tuple[CameraSettings, frozenset[str], bool]] = []
        self.streaming = False
        self.stream_starts = 0
        self.triggers = 0
        self.closed = 0
        self.opens = 0
        #: Exceptions the next opens raise, in order (an unplugged camera does not open).
        self.open_errors: queue.Queue[Exception] = queue.Queue()
        #: What ``fault`` said when each open began (the reopen the base class announced).
        self.fault_at_open: list[str | None] = []
        self.serial = "S1"
        self.open_gate: threading.Event | None = None  # set: opens wait for it

    def _do_open(self):
        self.fault_at_open.append(None if self.fault is None else str(self.fault))
        self.opens += 1
        if self.open_gate is not None:
            self.open_gate.wait(30.0)
        try:
            raise self.open_errors.get_nowait()
        except queue.Empty:
            pass
        return CameraInfo("Test", "Scripted", self.serial, "test", "memory"), (640, 480)

    def _do_close(self) -> None:
        self.closed += 1

    def _do_apply(self, settings, changed) -> None:
        self.applied.append((settings, changed, self.streaming))

    def _do_activate(self) -> None:
        self.streaming = True
        self.stream_starts += 1

    def _do_deactivate(self) -> None:
        self.streaming = False

    def _do_trigger(self) -> None:
        self.triggers += 1

    def _do_acquire(self, timeout: float):
        try:
            item = self.feed.get(timeout=timeout)
        except queue.Empty:
            return None
        if isinstance(item, DeviceError):
            raise item
        return item


LABEL = "camera scripted"  # the ScriptedCamera's device_label


def frame(frame_id: int, value: int = 0) -> Frame:
    return Frame(np.full((4, 6), value, np.uint8), frame_id, frame_id * 1000, 0.0)


def test_lifecycle_and_context_manager():
    cam = ScriptedCamera()
    assert cam.lifecycle is Lifecycle.UNCONFIGURED
    with pytest.raises(
        LifecycleError, match=r"camera scripted: activate\(\) needs state inactive, not unconfigured"
    ):
        cam.activate()
    with pytest.raises(NotConfiguredError):
        _ = cam.info
    with cam:
        assert cam.lifecycle is Lifecycle.INACTIVE and not cam.acquiring and not cam.streaming
        cam.activate()
        assert cam.lifecycle is Lifecycle.ACTIVE and cam.acquiring and cam.streaming
        assert cam.info.serial == "S1" and cam.sensor_size == (640, 480)
        cam.deactivate()
        assert cam.lifecycle is Lifecycle.INACTIVE and not cam.streaming
        cam.activate()
    assert cam.lifecycle is Lifecycle.FINALIZED and cam.closed == 1 and not cam.streaming
    with pytest.raises(NotConfiguredError):
        cam.grab(0.01)


def test_no_public_start_or_stop_beside_the_transitions():
    """Acquisition starts and stops with activate() and deactivate() only."""
    assert not hasattr(Camera, "start") and not hasattr(Camera, "stop")


def test_settings_before_configure_are_applied_on_configure():
    cam = ScriptedCamera()
    cam.set_roi(10, 20, 100, 50)
    cam.set_exposure(2e-3)
    cam.set_trigger("software")
    assert cam.applied == []
    cam.configure()
    settings, changed, _ = cam.applied[-1]
    assert settings.roi == Roi(10, 20, 100, 50) and settings.exposure == 2e-3
    assert settings.trigger is TriggerMode.SOFTWARE and "roi" in changed
    cam.close()


def test_roi_change_while_acquiring_restarts_the_stream_and_other_settings_do_not():
    cam = ScriptedCamera()
    with cam:
        cam.activate()
        cam.set_exposure(1e-3)
        assert cam.applied[-1][1] == frozenset({"exposure"}) and cam.applied[-1][2] is True
        cam.set_roi(0, 0, 320, 240)
        assert cam.applied[-1][1] == frozenset({"roi"}) and cam.applied[-1][2] is False
        assert cam.stream_starts == 2 and cam.acquiring
        n = len(cam.applied)
        cam.set_roi(0, 0, 320, 240)  # unchanged: nothing sent
        assert len(cam.applied) == n


@pytest.mark.parametrize(
    "call, error",
    [
        (lambda c: c.set_roi(600, 0, 100, 10), LimitError),
        (lambda c: c.set_roi(0, 0, 0, 10), ValueError),
        (lambda c: c.set_roi(-1, 0, 10, 10), ValueError),
        (lambda c: c.set_roi(0, 0, 10.5, 10), TypeError),
        (lambda c: c.set_binning(0, 1), ValueError),
        (lambda c: c.set_exposure(0.0), ValueError),
        (lambda c: c.set_exposure(float("nan")), ValueError),
        (lambda c: c.set_frame_rate(-5), ValueError),
        (lambda c: c.set_gain(float("inf")), ValueError),
        (lambda c: c.set_trigger("sometimes"), ValueError),
    ],
)
def test_bad_settings_are_refused_and_not_applied(call, error):
    cam = ScriptedCamera()
    cam.configure()
    n = len(cam.applied)
    with pytest.raises(error):
        call(cam)
    assert len(cam.applied) == n
    cam.close()


def test_a_refused_change_is_rolled_back_on_the_device():
    cam = ScriptedCamera()
    cam.configure()
    cam.set_exposure(1e-3)

    def refuse_big_exposures(settings, changed):
        cam.applied.append((settings, changed, cam.streaming))
        if settings.exposure > 5e-3:
            raise LimitError("scripted", "exposure too long for this frame rate")

    cam._do_apply = refuse_big_exposures
    with pytest.raises(LimitError):
        cam.set_exposure(10e-3)
    assert cam.settings.exposure == 1e-3
    assert cam.applied[-1][0].exposure == 1e-3  # the old value was sent again
    cam.close()


def test_roi_must_be_a_multiple_of_binning():
    cam = ScriptedCamera()
    cam.configure()
    cam.set_binning(2, 2)
    with pytest.raises(LimitError, match="multiple of binning"):
        cam.set_roi(0, 0, 101, 100)
    cam.close()


def test_grab_returns_each_frame_once_and_counts_id_gaps():
    cam = ScriptedCamera()
    with cam:
        cam.activate()
        assert cam.latest() is None
        cam.feed.put(frame(5, 1))
        assert cam.grab(2.0).frame_id == 5
        with pytest.raises(DeviceTimeoutError):
            cam.grab(0.05)  # frame 5 was already taken
        cam.feed.put(frame(9, 2))  # 6, 7, 8 lost
        got = cam.grab(2.0)
        assert got.frame_id == 9 and cam.latest() is got
        assert cam.dropped_frames == 3
        cam.feed.put(frame(9, 3))  # a repeated id is not a new frame
        cam.feed.put(frame(10, 4))
        assert cam.grab(2.0).frame_id == 10
        assert cam.dropped_frames == 3 and cam.frames_received == 3


def test_reported_losses_are_not_counted_twice():
    cam = ScriptedCamera()
    with cam:
        cam.activate()
        cam.feed.put(frame(1))
        cam.grab(2.0)
        cam._report_lost(1, frame_id=2)  # driver saw frame 2 arrive incomplete
        cam.feed.put(frame(3))
        cam.grab(2.0)
        assert cam.dropped_frames == 1


def test_a_late_loss_report_of_a_gap_is_not_counted_twice():
    cam = ScriptedCamera()
    with cam:
        cam.activate()
        cam.feed.put(frame(1))
        cam.grab(2.0)
        cam.feed.put(frame(3))  # 2 is missing: counted as a gap
        cam.grab(2.0)
        cam._report_lost(1, frame_id=2)  # the driver gives up on 2 only now
        assert cam.dropped_frames == 1
        cam._report_lost(1, frame_id=4)
        cam.feed.put(frame(5))
        cam.grab(2.0)
        assert cam.dropped_frames == 2


def test_ids_skipped_before_a_reported_loss_count_as_dropped():
    # An underrun (no buffer to fill) loses frames silently; the next buffer may then arrive
    # incomplete. Its loss report must count the silent ids too, as a delivered frame's gap
    # would (the lossy fake GigE camera showed 126 of 327 ids counted nowhere).
    cam = ScriptedCamera()
    with cam:
        cam.activate()
        cam.feed.put(frame(1))
        cam.grab(2.0)
        cam._report_lost(1, frame_id=5)  # 2, 3, 4 never came; 5 came incomplete
        cam.feed.put(frame(6))
        assert cam.grab(2.0).frame_id == 6
        assert cam.dropped_frames == 4 and cam.frames_received == 2


def test_acquisition_fault_is_raised_by_grab_after_pending_frames():
    cam = ScriptedCamera()
    with cam:
        cam.activate()
        cam.feed.put(frame(1))
        cam.feed.put(DeviceError("scripted", "cable pulled"))
        assert cam.grab(2.0).frame_id == 1
        assert wait_for(lambda: cam.fault is not None)
        with pytest.raises(DeviceError, match="cable pulled"):
            cam.grab(0.2)  # being reopened: the fault, not a timeout, once the wait is over


def test_grab_waits_for_a_frame_from_another_thread():
    cam = ScriptedCamera()
    with cam:
        cam.activate()
        timer = threading.Timer(0.05, lambda: cam.feed.put(frame(1)))
        timer.start()
        assert cam.grab(5.0).frame_id == 1
        timer.join()


def test_software_trigger_needs_software_mode():
    cam = ScriptedCamera()
    with cam:
        cam.activate()
        with pytest.raises(NotConfiguredError, match="software"):
            cam.trigger()
        cam.set_trigger("software")
        cam.trigger()
        assert cam.triggers == 1


def test_frame_roi_accounts_for_binning_and_rejects_bad_images():
    f = Frame(np.zeros((10, 20), np.uint16), 1, 0, 0.0, offset=(8, 4), binning=(2, 3))
    assert f.roi == Roi(8, 4, 40, 30)
    with pytest.raises(ValueError, match="2-D uint8 or uint16"):
        Frame(np.zeros((2, 2, 3), np.uint8), 1, 0, 0.0)
    with pytest.raises(ValueError, match="2-D uint8 or uint16"):
        Frame(np.zeros((2, 2), np.float32), 1, 0, 0.0)


def test_create_camera_builds_the_configured_driver(tmp_path):
    from drivers.aravis_camera import AravisCamera
    from drivers.camera import create_camera
    from drivers.replay_camera import ReplayCamera

    settings = CameraSettings(roi=Roi(0, 0, 64, 32), exposure=2e-3)
    cam = create_camera("aravis", "cam0", "12345678", settings, address="10.0.0.5")
    assert isinstance(cam, AravisCamera) and cam.serial == "12345678" and cam.address == "10.0.0.5"
    assert cam.settings is settings
    replay = create_camera("replay", "cam1", str(tmp_path / "r.mcap"), speed=None, loop=True)
    assert isinstance(replay, ReplayCamera) and replay.loop and replay.topic == "/camera/cam1/image"
    with pytest.raises(KeyError, match="unknown camera driver 'sim'"):
        create_camera("sim", "cam0", "x")


@pytest.mark.parametrize("priority", [None, 7])
def test_acquisition_thread_runs_at_the_priority_it_reports(priority):
    """The acquisition thread asks for SCHED_FIFO when told to and says what it got; the
    report matches the thread's real policy (asked for or refused without CAP_SYS_NICE)."""
    import os

    cam = ScriptedCamera()
    cam.acquisition_priority = priority
    with cam:
        cam.activate()
        cam.feed.put(frame(1))
        cam.grab(timeout=5.0)
        policy = os.sched_getscheduler(cam._thread.native_id)
        param = os.sched_getparam(cam._thread.native_id)
    if priority is None:
        assert cam.acquisition_scheduling == "normal priority (not requested)"
        assert policy == os.SCHED_OTHER
    elif cam.acquisition_scheduling == f"SCHED_FIFO {priority}":
        assert policy == os.SCHED_FIFO and param.sched_priority == priority
    else:
        assert cam.acquisition_scheduling.startswith(f"normal priority (SCHED_FIFO {priority} not permitted")
        assert policy == os.SCHED_OTHER


# ---------------------------------------------------------------------- recovery
def wait_for(condition, timeout: float = 30.0) -> bool:
    """Poll ``condition`` until true or ``timeout`` s (generous: no test depends on speed)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return bool(condition())


def fast_camera(**kw) -> ScriptedCamera:
    cam = ScriptedCamera(**kw)
    cam.reopen_delay, cam.reopen_max_delay = 0.01, 0.04
    return cam


def test_an_acquisition_error_closes_and_reopens_the_camera_and_frames_flow_again():
    cam = fast_camera()
    cam.set_exposure(2e-3)
    with cam:
        cam.activate()
        cam.feed.put(frame(7))
        assert cam.grab(5.0).frame_id == 7
        cam.feed.put(DisconnectedError(LABEL, "cable pulled"))
        assert wait_for(lambda: cam.opens == 2 and "waiting for a frame" in str(cam.fault))
        fault = cam.fault
        # Still a DisconnectedError, and it says what happened and what the camera did.
        assert isinstance(fault, DisconnectedError)
        assert "acquisition error: cable pulled; reopened (attempt 1), waiting for a frame" in str(fault)
        assert cam.closed == 1 and cam.stream_starts == 2 and cam.streaming
        # Every setting was sent to the reopened device.
        reopened_settings, changed, _ = cam.applied[-1]
        assert reopened_settings.exposure == 2e-3 and "exposure" in changed and "roi" in changed
        cam.feed.put(frame(1))  # the device counts from 1 again: not a stale buffer
        assert cam.grab(5.0).frame_id == 1
        assert cam.fault is None and cam.dropped_frames == 0
    assert cam.fault_at_open[1].endswith("acquisition error: cable pulled; reopening in 0.01 s (attempt 1)")


def test_failed_reopens_back_off_exponentially_up_to_the_cap_and_say_why():
    cam = fast_camera()
    with cam:
        cam.activate()
        for _ in range(4):
            cam.open_errors.put(DisconnectedError(LABEL, "no camera at 10.0.0.5"))
        cam.feed.put(DeviceTimeoutError(LABEL, "no frame in 1 s"))
        assert wait_for(lambda: cam.opens == 6)
        assert wait_for(lambda: "waiting for a frame" in str(cam.fault))
        fault = cam.fault
        cam.feed.put(frame(1))
        cam.grab(5.0)
        assert cam.fault is None
    assert isinstance(fault, DeviceTimeoutError)  # the acquisition error's type
    announced = cam.fault_at_open[1:]
    delays = [float(re.search(r"reopening in ([\d.]+) s", text).group(1)) for text in announced]
    attempts = [int(re.search(r"\(attempt (\d+)\)", text).group(1)) for text in announced]
    assert delays == [0.01, 0.02, 0.04, 0.04, 0.04] and attempts == [1, 2, 3, 4, 5]
    assert "reopen failed" not in announced[0]
    failed = "acquisition error: no frame in 1 s; reopen failed: no camera at 10.0.0.5; reopening"
    assert all(failed in text for text in announced[1:])


def test_an_error_right_after_a_reopen_backs_off_further():
    cam = fast_camera()
    with cam:
        cam.activate()
        cam.feed.put(DeviceError(LABEL, "buffer underrun storm"))
        assert wait_for(lambda: cam.opens == 2 and "waiting for a frame" in str(cam.fault))
        cam.feed.put(DeviceError(LABEL, "buffer underrun storm"))  # before any frame
        assert wait_for(lambda: cam.opens == 3)
        cam.feed.put(frame(1))
        cam.grab(5.0)
    assert "reopening in 0.02 s (attempt 2)" in cam.fault_at_open[2]


def test_a_bug_in_a_driver_hook_is_a_device_fault_and_recovered():
    cam = fast_camera()
    with cam:
        cam.activate()
        cam.feed.put(frame(1))
        cam.grab(5.0)
        real_acquire = cam._do_acquire
        calls = []

        def broken(timeout):
            if not calls:
                calls.append(1)
                raise KeyError("frame_id")
            return real_acquire(timeout)

        cam._do_acquire = broken
        assert wait_for(lambda: cam.opens == 2)
        assert "acquisition failed: KeyError: 'frame_id'" in cam.fault_at_open[1]
        cam.feed.put(frame(2))
        assert cam.grab(5.0).frame_id == 2 and cam.fault is None


def test_a_different_camera_at_the_reopen_is_refused_and_retried():
    cam = fast_camera()
    with cam:
        cam.activate()
        cam.feed.put(DisconnectedError(LABEL, "link down"))
        cam.serial = "S2"  # someone plugged another camera in
        assert wait_for(lambda: cam.opens >= 3)
        refused = "reopened Test Scripted serial S2 (640x480), expected Test Scripted serial S1"
        assert f"reopen failed: {refused}" in str(cam.fault)
        assert not cam.streaming
        cam.serial = "S1"
        assert wait_for(lambda: "waiting for a frame" in str(cam.fault))
        cam.feed.put(frame(1))
        assert cam.grab(5.0).frame_id == 1 and cam.info.serial == "S1"


def test_deactivate_ends_the_backoff_at_once_and_activate_reopens():
    cam = ScriptedCamera()
    cam.reopen_delay = cam.reopen_max_delay = 600.0
    with cam:
        cam.activate()
        cam.feed.put(DisconnectedError(LABEL, "cable pulled"))
        assert wait_for(lambda: "reopening in 6e+02 s" in str(cam.fault))
        assert cam.closed == 1 and cam.opens == 1
        stopper = threading.Thread(target=cam.deactivate)
        stopper.start()
        stopper.join(60.0)  # a tenth of the backoff: deactivate() did not sit it out
        assert not stopper.is_alive() and not cam.acquiring
        cam.set_exposure(3e-3)  # stored while the device is closed
        cam.activate()  # the device was closed by the recovery: opened again first
        assert cam.opens == 2 and cam.streaming and cam.fault is None
        assert cam.applied[-1][0].exposure == 3e-3
        cam.feed.put(frame(1))
        assert cam.grab(5.0).frame_id == 1
    assert cam.closed == 2  # the reopened device, once


def test_trigger_during_a_reopen_raises_the_fault_instead_of_waiting():
    cam = fast_camera()
    cam.set_trigger("software")
    with cam:
        cam.activate()
        gate = threading.Event()
        cam.open_gate = gate  # the reopen hangs in _do_open, holding the camera's lock
        cam.feed.put(DisconnectedError(LABEL, "cable pulled"))
        assert wait_for(lambda: cam.opens == 2)
        outcome: list[BaseException | None] = []

        def fire():
            try:
                cam.trigger()
                outcome.append(None)
            except BaseException as err:  # noqa: BLE001 - the test inspects it
                outcome.append(err)

        thread = threading.Thread(target=fire)
        thread.start()
        thread.join(20.0)
        blocked = thread.is_alive()
        gate.set()
        thread.join()
        assert not blocked, "trigger() waited for the reopen"
        assert isinstance(outcome[0], DisconnectedError) and "reopening" in str(outcome[0])
        cam.open_gate = None
        assert wait_for(lambda: "waiting for a frame" in str(cam.fault))
        cam.trigger()  # reopened: triggers reach the device again (the first frame needs one)
        assert cam.triggers == 1
