"""The camera contract (issue 16): what every :class:`drivers.camera.Camera` driver must do,
run against the simulated, replay and Aravis (fake GigE) cameras.

Use it as a mixin: ``class TestSimCameraContract(CameraContract)`` defines

* ``make_camera()``: a new, unconfigured camera with :attr:`roi` and :attr:`binning` set;
* ``inject_fault(cam)`` / ``clear_fault(cam)``: make acquisition fail (an unplugged camera, a
  killed render worker, the end of a recording) and undo it;
* :attr:`recovers`: whether the camera recovers by itself (a reopen, issue 19 §4) or, like a
  replay whose errors are in the file, keeps its fault until acquisition restarts
  (``deactivate()``, ``activate()``; then ``clear_fault`` must make a restart serve frames
  again, e.g. by rewinding).

It includes the lifecycle contract every device passes (:mod:`tests.drivers.lifecycle_contract`).

Nothing here depends on wall-clock speed: waits are generous and end as soon as the outcome
is seen.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

from drivers.camera import Camera, Frame
from drivers.errors import DeviceError, LifecycleError, NotConfiguredError
from drivers.lifecycle import Lifecycle
from tests.drivers.lifecycle_contract import LifecycleContract

WAIT = 60.0  # s; any outcome comes much sooner on a healthy machine


def wait_for(condition: Callable[[], bool], timeout: float = WAIT) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return bool(condition())


def grab_one(cam: Camera, timeout: float = WAIT) -> Frame:
    """The next frame, triggering the camera first if it is software-triggered."""
    if cam.settings.trigger.value == "software":
        cam.trigger()
    return cam.grab(timeout)


class CameraContract(LifecycleContract):
    roi: tuple[int, int, int, int] = (0, 0, 32, 16)  # x, y, width, height (full-sensor pixels)
    binning: tuple[int, int] = (1, 1)
    recovers = True
    #: The camera has a software trigger (every driver here has).
    software_trigger = True

    # -- to be given by the concrete test class ---------------------------------------------
    def make_camera(self) -> Camera:
        raise NotImplementedError

    def inject_fault(self, cam: Camera) -> None:
        raise NotImplementedError

    def clear_fault(self, cam: Camera) -> None:
        raise NotImplementedError

    def lifecycle_device(self) -> tuple[Camera, Callable[[], None]]:
        return self.camera(), lambda: None

    # -- helpers -----------------------------------------------------------------------------
    def camera(self) -> Camera:
        cam = self.make_camera()
        cam.set_roi(*self.roi)
        if self.binning != (1, 1):
            cam.set_binning(*self.binning)
        return cam

    @property
    def shape(self) -> tuple[int, int]:
        return self.roi[3] // self.binning[1], self.roi[2] // self.binning[0]

    # -- the contract ------------------------------------------------------------------------
    def test_contract_lifecycle(self):
        """What each state means for a camera (the transitions themselves: the lifecycle
        contract)."""
        cam = self.camera()
        assert cam.lifecycle is Lifecycle.UNCONFIGURED and not cam.acquiring
        with pytest.raises(NotConfiguredError):
            cam.info  # noqa: B018 - unknown before configure
        cam.configure()
        try:
            assert cam.lifecycle is Lifecycle.INACTIVE and not cam.acquiring
            with pytest.raises(LifecycleError):
                cam.configure()  # no silent re-configure
            width, height = cam.sensor_size
            assert cam.info.serial
            assert width >= self.roi[0] + self.roi[2] and height >= self.roi[1] + self.roi[3]
            with pytest.raises(NotConfiguredError):
                cam.grab(0.1)  # not acquiring
            cam.activate()
            assert cam.lifecycle is Lifecycle.ACTIVE and cam.acquiring
            grab_one(cam)
            cam.deactivate()
            assert cam.lifecycle is Lifecycle.INACTIVE and not cam.acquiring
            cam.activate()  # and again: settings kept
            assert grab_one(cam).image.shape == self.shape
        finally:
            cam.close()
        assert cam.lifecycle is Lifecycle.FINALIZED and not cam.acquiring
        with pytest.raises(NotConfiguredError):
            cam.grab(0.1)

    def test_contract_frames_shape_dtype_and_increasing_ids(self):
        cam = self.camera()
        with cam:
            cam.activate()
            frames = [grab_one(cam) for _ in range(5)]
            newest = cam.latest()
        for frame in frames:
            assert frame.image.shape == self.shape and frame.image.dtype in (np.uint8, np.uint16)
            assert frame.offset == self.roi[:2] and frame.binning == self.binning
            assert frame.image.flags.owndata or frame.image.base is not None  # an array it may keep
        ids = [f.frame_id for f in frames]
        assert all(b > a for a, b in zip(ids, ids[1:], strict=False)), ids
        assert newest is not None and newest.frame_id >= ids[-1]
        assert cam.frames_received >= len(frames)

    def test_contract_trigger_does_not_wait_for_the_frame(self):
        """trigger() returns while the camera cannot deliver any frame (its acquisition thread
        held at delivery): it fires the exposure and never waits for it (the loop calls it)."""
        if not self.software_trigger:
            pytest.skip("no software trigger")
        cam = self.camera()
        cam.set_trigger("software")
        with cam:
            cam.activate()
            gate = threading.Event()
            real_deliver = cam._deliver

            def gated_deliver(frame, recovered=False):
                gate.wait(WAIT)
                return real_deliver(frame, recovered)

            cam._deliver = gated_deliver  # type: ignore[method-assign]
            try:
                received = cam.frames_received
                done = threading.Event()
                outcome: list[BaseException | None] = []

                def fire() -> None:
                    try:
                        for _ in range(3):
                            cam.trigger()
                        outcome.append(None)
                    except BaseException as err:  # noqa: BLE001 - the test inspects it
                        outcome.append(err)
                    done.set()

                threading.Thread(target=fire, daemon=True).start()
                returned = done.wait(WAIT)
                still_none = cam.frames_received == received
            finally:
                gate.set()
            assert returned, "trigger() waited for a frame"
            assert outcome == [None] and still_none
            assert cam.grab(WAIT).image.shape == self.shape  # the exposures were fired

    def test_contract_fault_then_recovery(self):
        cam = self.camera()
        with cam:
            cam.activate()
            grab_one(cam)
            received = cam.frames_received
            self.inject_fault(cam)
            try:
                assert wait_for(lambda: cam.fault is not None), "no fault after the injected error"
                fault = cam.fault
                assert isinstance(fault, DeviceError) and str(fault)
                with pytest.raises(DeviceError):
                    while True:  # frames already in flight may still come first
                        grab_one(cam, 1.0)
                if not self.recovers:
                    time.sleep(0.2)
                    assert cam.fault is not None  # kept: a reopen would not cure it
            finally:
                self.clear_fault(cam)
            if self.recovers:
                assert wait_for(lambda: cam.fault is None), f"no recovery: {cam.fault}"
                after = grab_one(cam)  # (a restarted device may count its frames from 1 again)
                assert cam.frames_received > received
            else:
                cam.deactivate()
                cam.activate()  # the operator's restart
                assert cam.fault is None
                after = grab_one(cam)
            assert after.image.shape == self.shape
        assert cam.lifecycle is Lifecycle.FINALIZED

    def test_contract_close_while_acquiring_and_after_a_fault(self):
        cam = self.camera()
        cam.configure()
        cam.activate()
        grab_one(cam)
        self.inject_fault(cam)
        try:
            wait_for(lambda: cam.fault is not None)
            closer = threading.Thread(target=cam.close, daemon=True)
            closer.start()
            closer.join(WAIT)
            assert not closer.is_alive(), "close() hung on a faulted camera"
        finally:
            self.clear_fault(cam)
        assert cam.lifecycle is Lifecycle.FINALIZED and not cam.acquiring
        cam.close()
