"""Recordings ten times smaller (issue 18): frames as foxglove.CompressedImage (PNG lossless and
16-bit, JPEG lossy), raw frames on request, one time base, each schema stored once, and replay's
tolerance per encoding."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from daemon.geometry import body_separations
from daemon.recording.reader import Message
from daemon.recording.recorder import McapRecorder, RecorderOptions
from daemon.recording.replay import Replayer, body_from_json
from drivers.camera import Frame
from drivers.compressed_image import decode_compressed, decode_image, encode_compressed
from drivers.image_channel import ImageMessageError, encode_frame
from tests.recording.schema_check import check
from tests.telemetry.fakes import make_event, make_snapshot


def frame(image: np.ndarray, frame_id: int = 7) -> Frame:
    return Frame(image=image, frame_id=frame_id, device_timestamp_ns=123_456_789,
                 host_timestamp=time.monotonic(), offset=(16, 8), binning=(2, 2))


def blob_image(dtype: type, peak: int, seed: int = 0, shape: tuple[int, int] = (120, 160)) -> np.ndarray:
    """A bright disk on a dark, noisy background (what the cameras see, roughly)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    disk = ((yy - shape[0] / 2) ** 2 + (xx - shape[1] / 2.3) ** 2 < (shape[0] / 4) ** 2) * peak * 0.8
    noisy = disk + peak * 0.1 + rng.normal(0, peak * 0.01, disk.shape)
    return np.clip(noisy, 0, peak).astype(dtype)


@pytest.mark.parametrize(("dtype", "peak"), [(np.uint8, 255), (np.uint16, 4095), (np.uint16, 65535)])
def test_png_is_lossless_at_8_and_16_bits(dtype, peak):
    f = frame(blob_image(dtype, peak))
    back = decode_compressed(encode_compressed(f, "i", 1_700_000_000_000_000_000, "png"))
    assert back.image.dtype == f.image.dtype and np.array_equal(back.image, f.image)
    assert (back.frame_id, back.device_timestamp_ns) == (7, 123_456_789)
    assert (back.offset, back.binning) == ((16, 8), (2, 2))
    assert back.host_timestamp == f.host_timestamp


@pytest.mark.parametrize(("dtype", "peak", "shift"), [(np.uint8, 255, 0), (np.uint16, 4095, 4)])
def test_jpeg_keeps_the_dtype_and_is_close(dtype, peak, shift):
    f = frame(blob_image(dtype, peak))
    data = encode_compressed(f, "j", 1, "jpeg", jpeg_quality=75)
    message = json.loads(data)
    assert message["format"] == "jpeg" and message["microrig"]["shift"] == shift
    back = decode_compressed(data)
    assert back.image.dtype == f.image.dtype
    err = np.abs(back.image.astype(float) - f.image.astype(float))
    assert err.mean() < 0.02 * peak and err.max() < 0.25 * peak


def test_jpeg_is_far_smaller_than_png_on_noisy_frames():
    """Sensor noise (1 % of full scale here) is what PNG cannot squeeze: the reason for JPEG."""
    f = frame(blob_image(np.uint8, 255, shape=(480, 640)))
    png = len(encode_compressed(f, "i", 1, "png"))
    jpeg = len(encode_compressed(f, "i", 1, "jpeg", 75))
    raw = len(encode_frame(f, "i", 1))
    assert png < raw and jpeg < png / 2


def test_bad_messages_name_the_field():
    good = json.loads(encode_compressed(frame(blob_image(np.uint8, 255)), "i", 1, "png"))
    cases = {
        "format": {**good, "format": "webp"},
        "data": {**good, "data": "not base64!"},
        "microrig": {k: v for k, v in good.items() if k != "microrig"},
        "encoding": {**good, "microrig": {**good["microrig"], "encoding": "rgb8"}},
        "offset": {**good, "microrig": {**good["microrig"], "offset": [1]}},
    }
    for field, message in cases.items():
        with pytest.raises(ImageMessageError, match=field):
            decode_compressed(json.dumps(message).encode())
    with pytest.raises(ImageMessageError, match="not JSON"):
        decode_compressed(b"\x00garbage")


def test_decode_image_reads_both_kinds():
    f = frame(blob_image(np.uint16, 4095))
    for data in (encode_compressed(f, "i", 5, "png"), encode_frame(f, "i", 5)):
        assert np.array_equal(decode_image(data).image, f.image)
    assert np.array_equal(decode_image(encode_frame(f, "i", 5), "foxglove.RawImage").image, f.image)


def record(path: Path, options: RecorderOptions, cameras=("i", "j"), n: int = 10) -> McapRecorder:
    counters = dict.fromkeys(cameras, 0)

    def source(name):
        def latest():
            counters[name] += 1
            return frame(blob_image(np.uint16, 4095, counters[name]), counters[name])
        return latest

    rec = McapRecorder(path, {c: source(c) for c in cameras}, options)
    rec.start()
    rec.on_event(make_event(0))
    for cycle in range(n):
        snap = make_snapshot(cycle)
        if cycle == 0:  # the loop's first cycle: t = 0 (publish_time was 0 from t before)
            snap = dataclasses.replace(snap, t=0.0)
        rec.publish(snap)
        time.sleep(0.003)
    rec.close()
    return rec


def read_all(path: Path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages(log_time_order=False))
    return summary, messages


@pytest.mark.parametrize("fmt", ["png", "jpeg", "raw"])
def test_recording_stores_each_schema_once_with_one_time_base(tmp_path, fmt):
    path = tmp_path / f"{fmt}.mcap"
    rec = record(path, RecorderOptions(image_period_s=1e-6, image_format=fmt, margin_m=5e-5))
    assert rec.stats.images >= 2 and rec.stats.write_errors == 0
    summary, messages = read_all(path)
    names = [s.name for s in summary.schemas.values()]
    assert len(names) == len(set(names)), f"a schema stored twice: {sorted(names)}"
    image_schema = "foxglove.RawImage" if fmt == "raw" else "foxglove.CompressedImage"
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert topics["/camera/i/image"] == topics["/camera/j/image"] == image_schema
    assert topics["/microrig/forces"] == "microrig.Forces"
    assert topics["/microrig/distance"] == "microrig.Distance"
    seen = set()
    for schema, channel, message in messages:
        seen.add(channel.topic)
        assert message.publish_time == message.log_time > 0, channel.topic
        body = json.loads(message.data)
        assert not check(body, json.loads(schema.data)), channel.topic
        if channel.topic in ("/microrig/state", "/scene", "/microrig/forces"):
            stamp = body.get("wall_time_ns") or body.get("timestamp") or body["deletions"][0]["timestamp"]
            ns = stamp if isinstance(stamp, int) else stamp["sec"] * 1_000_000_000 + stamp["nsec"]
            assert message.log_time == ns  # the cycle's wall time
        if channel.topic.startswith("/camera/"):
            decoded = decode_image(message.data, schema.name)
            assert decoded.image.dtype == np.uint16 and decoded.image.shape == (120, 160)
            if fmt != "jpeg":
                assert np.array_equal(decoded.image, blob_image(np.uint16, 4095, decoded.frame_id))
    assert {"/microrig/state", "/scene", "/tf", "/log", "/microrig/distance", "/camera/i/image"} <= seen
    distance = next(json.loads(m.data) for _, c, m in messages if c.topic == "/microrig/distance")
    assert distance["margin_m"] == 5e-5 and distance["min_distance_m"] == pytest.approx(1.2e-4)


def test_options_refuse_unknown_formats():
    with pytest.raises(ValueError, match="recording image format.*png, jpeg, raw"):
        RecorderOptions(image_format="webp")
    with pytest.raises(ValueError, match="jpeg_quality"):
        RecorderOptions(jpeg_quality=0)


class ShiftedEstimator:
    """Measures every body ``shift_m`` off its recorded base (x), as a lossy frame would."""

    def __init__(self, bodies, shift_m: float) -> None:
        self.bodies, self.shift_m = bodies, shift_m

    def estimate(self, frames):
        out = {}
        for name, body in self.bodies.items():
            shift = np.array([self.shift_m, 0.0, 0.0])
            moved = [dataclasses.replace(c, base=c.base + shift) for c in body.cylinders]
            out[name] = dataclasses.replace(body, cylinders=tuple(moved))
        return type("Measurement", (), {"bodies": out})()

    def reset(self) -> None:
        """Nothing to forget: every estimate stands alone."""


@pytest.mark.parametrize(("fmt", "differs"), [("png", True), ("raw", True), ("jpeg", False)])
def test_replay_tolerance_follows_the_encoding(fmt, differs):
    """A 1.2 um difference is a vision difference for exact frames, within JPEG's tolerance."""
    snap = dataclasses.replace(make_snapshot(3), frames={"i": 7})
    state = snap.to_json_dict()
    bodies = {n: body_from_json(n, p) for n, p in state["bodies"].items()}
    f = frame(blob_image(np.uint8, 255))
    if fmt == "raw":
        image = Message("/camera/i/image", "foxglove.RawImage", 1, 1, encode_frame(f, "i", 1))
    else:
        data = encode_compressed(f, "i", 1, fmt)
        image = Message("/camera/i/image", "foxglove.CompressedImage", 1, 1, data)
    from drivers.image_channel import decode_frame

    estimator = ShiftedEstimator(bodies, 1.2e-6)
    replayer = Replayer(body_separations, estimator=estimator, decode_frame=decode_frame)
    state_msg = Message("/microrig/state", "microrig.CycleSnapshot", 1, 1, json.dumps(state).encode())
    report = replayer.run([image, state_msg])
    assert report.vision_sets == 1
    base = {name: report.checks[f"vision {name} base"] for name in bodies}
    assert all(s.compared == 1 and s.max_error == pytest.approx(1.2e-6) for s in base.values())
    assert all(bool(s.differing) is differs for s in base.values()), fmt
