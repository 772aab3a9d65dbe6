"""Image channel encoding and the replay camera, over MCAP files written by the encoder."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from mcap.reader import make_reader
from mcap.writer import Writer

from drivers.camera import Frame
from drivers.errors import DeviceTimeoutError, DisconnectedError, LimitError
from drivers.image_channel import (
    SCHEMA,
    SCHEMA_NAME,
    ImageMessageError,
    decode_frame,
    encode_frame,
    register_image_channel,
    topic_for,
)
from drivers.replay_camera import ReplayCamera
from tests.depth import examples
from tests.drivers.camera_contract import CameraContract, grab_one

PERIOD = 0.02


def recorded_frames(n: int, *, dtype=np.uint8, offset=(16, 8), shape=(12, 20), start_id=100):
    rng = np.random.default_rng(7)
    top = np.iinfo(dtype).max
    return [
        Frame(
            rng.integers(0, top, size=shape, dtype=dtype, endpoint=True),
            start_id + k,
            1_000_000 + k * 20_000_000,
            50.0 + k * PERIOD,
            offset=offset,
        )
        for k in range(n)
    ]


def write_recording(path, frames, name="cam0", garbage=0):
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channel = register_image_channel(writer, name)
        noise = writer.register_channel("/loop/stats", "json", 0)
        for k, frame in enumerate(frames):
            stamp = 1_700_000_000_000_000_000 + k * 20_000_000
            writer.add_message(channel, stamp, encode_frame(frame, name, stamp), stamp)
            writer.add_message(noise, stamp, b"{}", stamp)
        for _ in range(garbage):
            writer.add_message(channel, 0, b"not json", 0)
        writer.finish()


@settings(max_examples=examples(40), deadline=None)
@given(
    image=st.one_of(
        arrays(np.uint8, st.tuples(st.integers(1, 9), st.integers(1, 9))),
        arrays(np.uint16, st.tuples(st.integers(1, 9), st.integers(1, 9))),
    ),
    frame_id=st.integers(0, 2**40),
    device_ns=st.integers(0, 2**62),
    host=st.floats(0, 1e6),
    offset=st.tuples(st.integers(0, 5000), st.integers(0, 5000)),
    binning=st.tuples(st.integers(1, 4), st.integers(1, 4)),
    stamp=st.integers(0, 2**62),
)
def test_encode_decode_round_trip(image, frame_id, device_ns, host, offset, binning, stamp):
    frame = Frame(image, frame_id, device_ns, host, offset, binning)
    data = encode_frame(frame, "cam1", stamp)
    message = json.loads(data)
    assert message["timestamp"]["sec"] * 1_000_000_000 + message["timestamp"]["nsec"] == stamp
    assert message["step"] == image.shape[1] * image.itemsize
    back = decode_frame(data)
    assert back.image.dtype == image.dtype and np.array_equal(back.image, image)
    assert (back.frame_id, back.device_timestamp_ns, back.host_timestamp) == (frame_id, device_ns, host)
    assert back.offset == offset and back.binning == binning


def test_mono16_is_little_endian_and_fields_follow_the_schema():
    frame = Frame(np.array([[0x0102, 0xA0B0]], np.uint16), 3, 4, 5.0)
    message = json.loads(encode_frame(frame, "cam0", 0))
    assert message["encoding"] == "mono16"
    assert base64.b64decode(message["data"]) == bytes([0x02, 0x01, 0xB0, 0xA0])
    assert set(SCHEMA["required"]) == set(message)
    assert set(SCHEMA["properties"]["microrig"]["required"]) == set(message["microrig"])
    assert SCHEMA["title"] == SCHEMA_NAME == "foxglove.RawImage"


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda m: m.pop("width"), "width"),
        (lambda m: m.update(encoding="rgb8"), "encoding"),
        (lambda m: m.update(data="!!!"), "data"),
        (lambda m: m.update(height=m["height"] + 1), "data"),
        (lambda m: m.update(step=1), "step"),
        (lambda m: m["microrig"].update(offset=[1]), "offset"),
        (lambda m: m["microrig"].pop("frame_id"), "frame_id"),
    ],
)
def test_decode_names_the_bad_field(mutate, field):
    message = json.loads(encode_frame(Frame(np.zeros((3, 4), np.uint8), 1, 2, 3.0), "c", 0))
    mutate(message)
    with pytest.raises(ImageMessageError, match=field):
        decode_frame(json.dumps(message))


def test_topic_names():
    assert topic_for("cam0") == "/camera/cam0/image"
    with pytest.raises(ValueError):
        topic_for("a/b")


def test_recording_is_readable_with_the_plain_mcap_reader(tmp_path):
    path = tmp_path / "rec.mcap"
    write_recording(path, recorded_frames(3))
    with open(path, "rb") as stream:
        items = list(make_reader(stream).iter_messages(topics=[topic_for("cam0")]))
    assert [s.name for s, _, _ in items] == [SCHEMA_NAME] * 3
    assert all(s.encoding == "jsonschema" and c.message_encoding == "json" for s, c, _ in items)


def test_lockstep_replay_serves_every_frame_once_in_order(tmp_path):
    path = tmp_path / "rec.mcap"
    frames = recorded_frames(6)
    write_recording(path, frames)
    with ReplayCamera(path, "cam0", speed=None) as cam:
        cam.activate()
        assert cam.sensor_size == (16 + 20, 8 + 12)
        got = [cam.grab(5.0) for _ in frames]
        assert [f.frame_id for f in got] == [f.frame_id for f in frames]
        assert all(np.array_equal(a.image, b.image) for a, b in zip(got, frames, strict=True))
        assert [f.device_timestamp_ns for f in got] == [f.device_timestamp_ns for f in frames]
        assert got[0].offset == (16, 8)
        with pytest.raises(DisconnectedError, match="end of recording"):
            cam.grab(5.0)
        assert cam.dropped_frames == 0


def test_loop_keeps_frame_ids_and_device_time_increasing(tmp_path):
    path = tmp_path / "rec.mcap"
    frames = recorded_frames(3)
    write_recording(path, frames)
    with ReplayCamera(path, "cam0", speed=None, loop=True) as cam:
        cam.activate()
        got = [cam.grab(5.0) for _ in range(7)]
    ids = [f.frame_id for f in got]
    assert ids == list(range(100, 107))
    stamps = [f.device_timestamp_ns for f in got]
    assert np.all(np.diff(stamps) == 20_000_000)
    assert np.array_equal(got[3].image, frames[0].image) and np.array_equal(got[6].image, frames[0].image)
    assert cam.dropped_frames == 0


def test_roi_crops_and_binning_averages(tmp_path):
    path = tmp_path / "rec.mcap"
    frames = recorded_frames(2)
    write_recording(path, frames)
    cam = ReplayCamera(path, "cam0", speed=None)
    cam.configure()
    with pytest.raises(LimitError, match="outside the recorded region"):
        cam.set_roi(0, 0, 8, 8)
    with pytest.raises(LimitError, match="leaves"):
        cam.set_roi(30, 8, 8, 8)
    cam.set_roi(20, 10, 8, 6)
    cam.set_binning(2, 2)
    cam.activate()
    got = cam.grab(5.0)
    cam.close()
    expected = frames[0].image[2:8, 4:12].astype(float).reshape(3, 2, 4, 2).mean(axis=(1, 3))
    assert got.image.shape == (3, 4) and got.binning == (2, 2) and got.offset == (20, 10)
    assert np.array_equal(got.image, np.rint(expected).astype(np.uint8))


def test_software_trigger_releases_one_frame_per_trigger(tmp_path):
    path = tmp_path / "rec.mcap"
    write_recording(path, recorded_frames(4))
    cam = ReplayCamera(path, "cam0", speed=1.0)
    cam.set_trigger("software")
    with cam:
        cam.activate()
        with pytest.raises(DeviceTimeoutError):
            cam.grab(0.2)
        cam.trigger()
        first = cam.grab(5.0)
        cam.trigger()
        second = cam.grab(5.0)
        assert (first.frame_id, second.frame_id) == (100, 101)


def test_real_time_replay_keeps_recorded_spacing(tmp_path):
    """Frames come out at the recorded 20 ms period scaled by speed: with a fake clock the
    wait before each frame is exactly the scaled period (no wall-clock assertion)."""
    path = tmp_path / "rec.mcap"
    write_recording(path, recorded_frames(4))
    now = [0.0]
    cam = ReplayCamera(path, "cam0", speed=2.0, clock=lambda: now[0])
    cam.configure()
    cam._do_activate()  # drive the hooks directly: no thread, fake clock
    assert cam._do_acquire(0.001) is not None  # frame 0 is due at t = 0
    assert cam._do_acquire(0.001) is None  # frame 1 is due at 0.01 s, later than the timeout
    now[0] = 0.0099
    assert cam._do_acquire(0.001) is not None  # due within 0.1 ms: served
    now[0] = 0.0100
    assert cam._do_acquire(0.001) is None
    cam._do_close()


def test_missing_topic_file_and_garbage(tmp_path):
    path = tmp_path / "rec.mcap"
    write_recording(path, recorded_frames(2))
    with pytest.raises(DisconnectedError, match="no messages on topic /camera/cam9/image"):
        ReplayCamera(path, "cam9").configure()
    with pytest.raises(DisconnectedError, match="not found"):
        ReplayCamera(tmp_path / "nope.mcap", "cam0").configure()
    bad = tmp_path / "bad.mcap"
    write_recording(bad, recorded_frames(1), garbage=1)
    from drivers.errors import ProtocolError

    with pytest.raises(ProtocolError, match="log time 0 ns"):
        ReplayCamera(bad, "cam0").configure()


def test_replays_what_the_daemon_recorder_wrote_from_a_sim_camera(tmp_path):
    """End to end: SimCamera -> daemon's McapRecorder (throttled frames) -> ReplayCamera."""
    import time

    from daemon.recording.recorder import McapRecorder, RecorderOptions
    from daemon.vision.camera_model import orthographic_camera
    from sim_backends.sim_camera import FunctionRenderer, SimCamera
    from sim_backends.world import SimClock

    exposures = [0]

    def numbered_render(cylinders, camera_model, roi, rng):
        exposures[0] += 1  # frame k shows the value k: content and id can be matched
        return np.full((roi[3], roi[2]), exposures[0] % 256, np.uint8)

    model = orthographic_camera("cam0", view=(0.0, 1.0, 0.0))
    cam = SimCamera("cam0", lambda: [], model, render=FunctionRenderer(numbered_render), clock=SimClock())
    cam.set_roi(40, 20, 32, 16)
    cam.set_frame_rate(100.0)
    path = tmp_path / "run.mcap"
    recorder = McapRecorder(path, {"cam0": cam.latest}, RecorderOptions(image_period_s=0.02))
    with cam:
        cam.activate()
        recorder.start()
        deadline = time.monotonic() + 20.0
        while recorder.stats.images < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        recorder.close()
    assert recorder.stats.images >= 5
    with ReplayCamera(path, "cam0", speed=None) as replay:
        replay.activate()
        frames = []
        with pytest.raises(DisconnectedError, match="end of recording"):
            while True:
                frames.append(replay.grab(5.0))
    assert len(frames) == recorder.stats.images
    for f in frames:
        assert f.offset == (40, 20) and f.image.shape == (16, 32)
        assert np.all(f.image == f.frame_id % 256)
    assert all(b.frame_id > a.frame_id for a, b in zip(frames, frames[1:], strict=False))


# ---------------------------------------------------------------------- the camera contract
class TestReplayCameraContract(CameraContract):
    """The contract, lock-step: the fault is the end of the recording, which a reopen would not
    cure (it is in the file); a rewind and a restart serve it again."""

    roi = (16, 8, 20, 12)  # the recorded region
    recovers = False

    @pytest.fixture(autouse=True)
    def _recording(self, tmp_path):
        self.path = tmp_path / "rec.mcap"
        write_recording(self.path, recorded_frames(12))

    def make_camera(self) -> ReplayCamera:
        return ReplayCamera(self.path, "cam0", speed=None)

    def inject_fault(self, cam: ReplayCamera) -> None:
        with pytest.raises(DisconnectedError, match="end of recording"):
            for _ in range(100):
                grab_one(cam, 5.0)

    def clear_fault(self, cam: ReplayCamera) -> None:
        cam.rewind()
