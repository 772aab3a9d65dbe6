"""The Aravis driver against Aravis's fake GigE Vision camera on loopback (a real GVCP/GVSP peer),
plus the pure parts (frame-rate feature plans, 16-bit block-id unwrapping).

Only one fake camera can listen on 127.0.0.1 (GVCP port 3956) per machine, and GigE control is
exclusive: two test runs at once would steal each other's camera. So the module holds a
machine-wide lock file (:func:`fake_camera_lock`) while it uses the fake; another run waits for
it. Each run also uses its own serial, and the driver's identity check guarantees we talk to ours.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import drivers.aravis_camera as aravis_camera
from drivers.aravis_camera import (
    AravisCamera,
    FrameIdUnwrapper,
    aravis,
    exposure_feature,
    frame_rate_plan,
    list_cameras,
)
from drivers.camera import Camera
from drivers.errors import (
    DeviceError,
    DeviceTimeoutError,
    DisconnectedError,
    LimitError,
    WrongDeviceError,
)
from drivers.lifecycle import Lifecycle
from tests.drivers.camera_contract import CameraContract, wait_for

pytestmark = pytest.mark.aravis

FAKE = "arv-fake-gv-camera-0.8"
ADDRESS = "127.0.0.1"
SERIAL = f"MR{os.getpid() % 1000000:06d}"


LOCK_PATH = os.path.join(tempfile.gettempdir(), "microrig-arv-fake-gv-camera.lock")


@contextlib.contextmanager
def fake_camera_lock(wait: float = 900.0) -> Iterator[None]:
    """Hold the machine-wide right to run a fake camera on 127.0.0.1 (released on exit, or by
    the kernel if the process dies)."""
    with open(LOCK_PATH, "a+") as handle:
        deadline = time.monotonic() + wait
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{LOCK_PATH} held by another run for {wait} s") from None
                time.sleep(0.2)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


GVCP_PORT_HEX = f"{3956:04X}"  # the fake's GVCP control port, as /proc/net/udp writes it


def _gvcp_port_bound() -> bool:
    """Something listens on UDP port 3956 (a cheap look before asking Aravis, whose probe of an
    address nobody answers on takes its full ~2.6 s discovery timeout)."""
    try:
        with open("/proc/net/udp") as table:
            return any(line.split()[1].endswith(":" + GVCP_PORT_HEX) for line in list(table)[1:])
    except OSError:
        return True  # no /proc: let Aravis tell


def _serial_at_address() -> str | None:
    from gi.repository import GLib

    try:
        return aravis().Camera.new(ADDRESS).get_device_serial_number()
    except GLib.Error:
        return None


class FakeCamera:
    """One ``arv-fake-gv-camera`` process, restarted on demand (a test may kill it)."""

    def __init__(self, serial: str, *extra: str) -> None:
        self.serial = serial
        self.extra = extra
        self.proc: subprocess.Popen | None = None

    def ensure(self, wait: float = 60.0) -> None:
        if self.proc is not None and self.proc.poll() is None:
            return
        path = shutil.which(FAKE)
        assert path, f"{FAKE} missing: deploy/install-system-deps.sh installs aravis-tools"
        deadline = time.monotonic() + wait
        while True:
            self.proc = subprocess.Popen(
                [path, "-i", ADDRESS, "-s", self.serial, *self.extra],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            while self.proc.poll() is None and time.monotonic() < deadline:
                if _gvcp_port_bound() and _serial_at_address() == self.serial:
                    return
                time.sleep(0.05)
            self.stop()
            if time.monotonic() >= deadline:
                raise RuntimeError(f"{FAKE} did not come up on {ADDRESS} in {wait} s (port 3956 busy?)")
            time.sleep(0.5)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


#: how long a test waits for a frame it expects: an outcome, so generous (a busy machine is only
#: slower; the fake camera's first frame took over 5 s beside two CPU hogs).
GRAB_S = 30.0


@pytest.fixture(scope="module")
def fake_process():
    with fake_camera_lock():
        fake = FakeCamera(SERIAL)
        try:
            yield fake
        finally:
            fake.stop()


@pytest.fixture
def fake(fake_process):
    fake_process.ensure()
    return fake_process


def open_camera(**kwargs) -> AravisCamera:
    kwargs.setdefault("address", ADDRESS)
    kwargs.setdefault("serial", SERIAL)
    return AravisCamera("cam0", **kwargs)


# ---------------------------------------------------------------------- against the fake camera
def test_discovery_lists_the_fake_and_it_opens_by_device_id(fake):
    found = [c for c in list_cameras() if c.serial == SERIAL]
    assert len(found) == 1
    info = found[0]
    assert (info.vendor, info.model, info.protocol, info.address) == ("Aravis", "Fake", "GigEVision", ADDRESS)
    cam = AravisCamera("cam0", device_id=info.device_id, serial=SERIAL)
    cam.configure()
    assert cam.info.serial == SERIAL and cam.info.protocol == "GigEVision"
    assert cam.sensor_size == (2048, 2048)
    cam.close()


def test_opens_by_serial_through_discovery(fake):
    cam = AravisCamera("cam0", serial=SERIAL)
    with cam:
        cam.activate()
        assert cam.info.address == f"Aravis-Fake-{SERIAL}" and cam.grab(GRAB_S).frame_id > 0
    with pytest.raises(DisconnectedError, match="no camera with serial 'NOPE'.*found: .*" + SERIAL):
        AravisCamera("cam0", serial="NOPE").configure()


def test_wrong_serial_vendor_or_model_is_refused(fake):
    for kwargs, field in (
        ({"serial": "NOT" + SERIAL}, "serial"),
        ({"vendor": "Prosilica"}, "vendor"),
        ({"model": "GC2450"}, "model"),
    ):
        cam = open_camera(**kwargs)
        with pytest.raises(WrongDeviceError, match=field):
            cam.configure()
        assert cam.lifecycle is Lifecycle.UNCONFIGURED


def test_roi_exposure_frame_rate_and_streaming(fake):
    cam = open_camera()
    cam.set_roi(64, 32, 128, 96)
    cam.set_exposure(1e-3)
    cam.set_frame_rate(50.0)
    cam.set_gain(3.0)
    with cam:
        cam.activate()
        dev = cam._dev
        assert dev.get_integer_feature_value("Width") == 128
        assert dev.get_integer_feature_value("OffsetY") == 32
        assert dev.get_float_feature_value("ExposureTimeAbs") == pytest.approx(1000.0)
        assert dev.get_float_feature_value("AcquisitionFrameRate") == pytest.approx(50.0)
        assert dev.get_integer_feature_value("GainRaw") == 3
        assert dev.get_string_feature_value("GainAuto") == "Off"
        frames = []
        while len(frames) < 8:
            frames.append(cam.grab(GRAB_S))
        assert cam.latest() is frames[-1] or cam.latest().frame_id > frames[-1].frame_id
    for f in frames:
        assert f.image.shape == (96, 128) and f.image.dtype == np.uint8
        assert f.offset == (64, 32) and f.binning == (1, 1)
    ids = [f.frame_id for f in frames]
    stamps = np.array([f.device_timestamp_ns for f in frames])
    assert all(b > a for a, b in zip(ids, ids[1:], strict=False))
    assert np.all(np.diff(stamps) > 0)
    # Device time per frame id: not faster than the 20 ms asked for (a loaded host only slows it).
    per_frame = (stamps[-1] - stamps[0]) / (ids[-1] - ids[0])
    assert per_frame > 0.5 * 20e6
    assert np.all(np.diff([f.host_timestamp for f in frames]) >= 0)


def test_changing_roi_while_streaming_restarts_with_the_new_size(fake):
    cam = open_camera()
    cam.set_roi(0, 0, 64, 64)
    cam.set_frame_rate(100.0)
    with cam:
        cam.activate()
        assert cam.grab(GRAB_S).image.shape == (64, 64)
        cam.set_roi(32, 16, 96, 48)
        f = cam.grab(GRAB_S)
        assert f.image.shape == (48, 96) and f.offset == (32, 16)
        cam.set_binning(2, 2)
        f = cam.grab(GRAB_S)
        assert f.image.shape == (24, 48) and f.binning == (2, 2) and f.offset == (32, 16)
        assert cam._dev.get_integer_feature_value("OffsetX") == 16  # binned units on the device


def test_out_of_range_settings_raise_limit_error_naming_the_bound(fake):
    cam = open_camera()
    cam.configure()
    try:
        with pytest.raises(LimitError, match="leaves the 2048x2048 sensor"):
            cam.set_roi(2000, 0, 100, 100)
        with pytest.raises(LimitError, match="exposure .* outside"):
            cam.set_exposure(20.0)
        with pytest.raises(LimitError, match="frame rate .* outside"):
            cam.set_frame_rate(5000.0)
        with pytest.raises(LimitError, match="gain"):
            cam.set_gain(50.0)
        with pytest.raises(LimitError, match="Line3 not offered"):
            cam.set_trigger("line3")
    finally:
        cam.close()


def test_software_trigger_and_grab_timeout(fake):
    cam = open_camera()
    cam.set_roi(0, 0, 64, 64)
    cam.set_trigger("software")
    with cam:
        cam.activate()
        dev = cam._dev
        assert dev.get_string_feature_value("TriggerMode") == "On"
        assert dev.get_string_feature_value("TriggerSource") == "Software"
        with pytest.raises(DeviceTimeoutError, match="no frame within"):
            cam.grab(0.3)
        cam.trigger()
        first = cam.grab(GRAB_S)
        cam.trigger()
        second = cam.grab(GRAB_S)
        assert second.frame_id == first.frame_id + 1
        assert second.device_timestamp_ns > first.device_timestamp_ns
        assert cam.dropped_frames == 0
        cam.set_trigger("free-run")
        assert dev.get_string_feature_value("TriggerMode") == "Off"
        cam.grab(GRAB_S)


def test_mono16(fake):
    cam = open_camera(pixel_format="Mono16")
    cam.set_roi(0, 0, 32, 16)
    with cam:
        cam.activate()
        f = cam.grab(GRAB_S)
    assert f.image.dtype == np.uint16 and f.image.shape == (16, 32)


def test_lost_packets_count_as_dropped_frames(fake_process):
    fake_process.stop()  # one fake per address: swap in a lossy one (3 GVSP packets per 1000 lost)
    lossy = FakeCamera(SERIAL + "L", "-r", "3")
    lossy.ensure()
    try:
        cam = open_camera(serial=lossy.serial)
        cam.set_roi(0, 0, 256, 128)  # ~25 packets per frame: some frames lose one
        cam.set_frame_rate(200.0)
        with cam:
            cam.activate()
            first = cam.grab(GRAB_S).frame_id
            counted_at_first = cam.frames_received + cam.dropped_frames  # (newer ones may be in)
            while cam.frames_received + cam.dropped_frames < 200:
                cam.grab(GRAB_S)
            cam.deactivate()  # freeze the counters
            last = cam.latest().frame_id
            stats = cam.stream_statistics()
            dropped, received = cam.dropped_frames, cam.frames_received
    finally:
        lossy.stop()
    assert stats["n_missing_packets"] > 0 and stats["n_failures"] > 0
    assert dropped >= 1
    # Every exposure from the first grabbed frame to the last one is either received or dropped,
    assert received + dropped >= last - first + 1
    # and each once: an incomplete buffer is not counted again as an id gap, so what was counted
    # after the first grabbed frame never exceeds the ids after it (plus the few failed buffers
    # newer than the last delivered frame, at most the pool). Aravis's own counters bound
    # nothing: the ids may skip (seen on a busy machine: 137 dropped, 17 failed buffers).
    assert received + dropped - counted_at_first <= last - first + cam.n_buffers


def test_stopped_and_restarted_fake_camera_is_reopened(fake):
    """Issue 19 §4: one acquisition error used to stop the camera for good. The fake camera
    stopped (its control link lost) is a DisconnectedError fault saying the camera is being
    reopened; restarted, the camera reopens by itself with every setting and streams again."""
    cam = open_camera()
    cam.reopen_max_delay = 1.0  # retried every second while the fake is down
    cam.set_roi(0, 0, 32, 32)
    cam.set_exposure(1e-3)
    with cam:
        cam.activate()
        before = cam.grab(GRAB_S)
        fake.stop()
        assert wait_for(lambda: "reopen" in str(cam.fault)), cam.fault
        assert isinstance(cam.fault, DisconnectedError)
        assert "acquisition error: control link lost" in str(cam.fault)
        with pytest.raises(DisconnectedError):  # being reopened: the fault at the timeout, not a hang
            for _ in range(5):  # (a frame the fake sent just before it stopped may still be queued)
                assert cam.grab(0.5).frame_id > before.frame_id
        assert wait_for(lambda: "reopen failed" in str(cam.fault)), cam.fault  # still down
        fake.ensure()
        assert wait_for(lambda: cam.fault is None), cam.fault
        after = cam.grab(GRAB_S)
        dev = cam._dev
        assert dev.get_integer_feature_value("Width") == 32
        assert dev.get_float_feature_value("ExposureTimeAbs") == pytest.approx(1000.0)
    assert after.image.shape == (32, 32) and after.frame_id > 0 and before.frame_id > 0


def test_no_camera_at_address_is_a_clear_error(fake):
    cam = AravisCamera("cam0", device_id="Nobody-0000")
    with pytest.raises(DisconnectedError, match="open"):
        cam.configure()


# ---------------------------------------------------------------------- no camera needed
def test_missing_aravis_says_how_to_install(monkeypatch):
    monkeypatch.setattr(aravis_camera, "_aravis_module", None)
    monkeypatch.setitem(sys.modules, "gi", None)
    with pytest.raises(DeviceError, match="deploy/install-system-deps.sh"):
        AravisCamera("cam0", address=ADDRESS).configure()


def test_frame_rate_plans_per_vendor():
    prosilica = {"AcquisitionFrameRateAbs"}
    flir = {"AcquisitionFrameRateEnable", "AcquisitionFrameRateAuto", "AcquisitionFrameRate"}
    assert frame_rate_plan("Prosilica", 50.0, prosilica.__contains__) == [("AcquisitionFrameRateAbs", 50.0)]
    assert frame_rate_plan("Point Grey Research", 50.0, flir.__contains__) == [
        ("AcquisitionFrameRateEnable", True),
        ("AcquisitionFrameRateAuto", "Off"),
        ("AcquisitionFrameRate", 50.0),
    ]
    old_pg = {"AcquisitionFrameRateEnabled", "AcquisitionFrameRateEnable", "AcquisitionFrameRate"}
    assert frame_rate_plan("FLIR", 20.0, old_pg.__contains__)[0] == ("AcquisitionFrameRateEnabled", True)
    generic = {"AcquisitionFrameRate"}
    assert frame_rate_plan("Aravis", 30.0, generic.__contains__) == [("AcquisitionFrameRate", 30.0)]
    with pytest.raises(LimitError, match="not settable"):
        frame_rate_plan("Acme", 30.0, set().__contains__)


def test_exposure_feature_choice():
    assert exposure_feature({"ExposureTime"}.__contains__) == "ExposureTime"
    assert exposure_feature(set().__contains__) == "ExposureTimeAbs"


@given(start=st.integers(1, 65535), gaps=st.lists(st.integers(1, 30000), min_size=1, max_size=50))
def test_block_id_unwrapping_recovers_true_gaps(start, gaps):
    unwrap = FrameIdUnwrapper()
    true_ids = [start]
    for gap in gaps:
        true_ids.append(true_ids[-1] + gap)
    wrapped = [(t - 1) % 65535 + 1 for t in true_ids]  # 1..65535, 0 never used
    out = [unwrap(w) for w in wrapped]
    assert np.array_equal(np.diff(out), gaps)
    assert out[0] == start


def test_extended_ids_pass_through():
    unwrap = FrameIdUnwrapper()
    assert [unwrap(i) for i in (70000, 70001, 70005)] == [70000, 70001, 70005]


# ---------------------------------------------------------------------- the camera contract
class TestAravisCameraContract(CameraContract):
    """The contract against the fake GigE camera; the fault: the fake stopped (restarted by
    ``clear_fault``), which the driver must recover from by reopening."""

    roi = (32, 16, 64, 32)

    @pytest.fixture(autouse=True)
    def _fake(self, fake):
        self.fake = fake
        yield
        fake.ensure()  # for the next test, whatever this one did

    def make_camera(self) -> Camera:
        cam = open_camera()
        cam.reopen_max_delay = 1.0
        return cam

    def inject_fault(self, cam: Camera) -> None:
        self.fake.stop()

    def clear_fault(self, cam: Camera) -> None:
        self.fake.ensure()
