"""The MCAP recorder: channels and Foxglove schemas, flushing, recovery of unfinished files."""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from daemon.recording import foxglove
from daemon.recording.reader import RecordingError, is_finished, iter_messages
from daemon.recording.recorder import McapRecorder, RecorderOptions
from daemon.recording.recovery import prepare_path
from daemon.recording.schemas import SCHEMAS
from drivers.compressed_image import decode_image
from tests.recording.schema_check import check
from tests.telemetry.fakes import make_event, make_frame, make_snapshot


class StepClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def wait_for(predicate, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return False


def record(path: Path, n: int = 20, images: bool = True) -> McapRecorder:
    frames = {"n": 0}

    def source():
        frames["n"] += 1
        return make_frame(frames["n"], 60, 80)

    rec = McapRecorder(path, {"cam0": source} if images else None,
                       RecorderOptions(image_period_s=1e-6), metadata={"rig": "test"})
    rec.start()
    rec.on_event(make_event(0))
    for cycle in range(n):
        rec.publish(make_snapshot(cycle))
        time.sleep(0.002)
    rec.on_event(make_event(n, "running", "hold", "stale frame from camera cam0"))
    rec.close()
    return rec


def test_recording_opens_with_an_index_and_valid_foxglove_messages(tmp_path):
    path = tmp_path / "run.mcap"
    rec = record(path)
    assert rec.stats.snapshots == 20 and rec.stats.events == 2 and rec.stats.images >= 1
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics == {
            "/microrig/state": "microrig.CycleSnapshot", "/microrig/event": "microrig.ModeEvent",
            "/scene": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransform", "/log": "foxglove.Log",
            "/camera/cam0/image": "foxglove.CompressedImage",
            "/microrig/forces": "microrig.Forces", "/microrig/distance": "microrig.Distance",
        }
        counts: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            body = json.loads(message.data)
            errors = check(body, json.loads(schema.data))
            assert not errors, (channel.topic, errors[:3])
            if channel.topic == "/camera/cam0/image":
                assert decode_image(message.data, schema.name).image.shape == (60, 80)
        assert counts["/microrig/state"] == 20 and counts["/scene"] == 20 and counts["/tf"] == 40
        assert counts["/log"] == 2
        assert dict(next(reader.iter_metadata()).metadata) == {"rig": "test"}
    logs = [m.json() for m in iter_messages(path, {"/log"})]
    assert logs[1]["level"] == foxglove.WARNING and "stale frame" in logs[1]["message"]


def test_scene_cylinder_is_placed_along_the_body_axis():
    snap = make_snapshot(1)
    scene = foxglove.scene_update(snap)
    assert not check(scene, SCHEMAS["foxglove.SceneUpdate"])
    by_id = {e["id"]: e for e in scene["entities"]}
    cyl = by_id["body/b"]["cylinders"][0]  # base (2e-3, 0, 1e-3), axis +x, semi-infinite
    assert cyl["size"]["z"] == foxglove.INFINITE_DRAW_LENGTH_M and cyl["size"]["x"] == 0.5e-3
    q = cyl["pose"]["orientation"]
    qv = np.array([q["x"], q["y"], q["z"]])
    z = np.array([0.0, 0.0, 1.0])
    rotated = z + 2 * q["w"] * np.cross(qv, z) + 2 * np.cross(qv, np.cross(qv, z))
    assert rotated == pytest.approx([1.0, 0.0, 0.0])
    centre = cyl["pose"]["position"]
    assert (centre["x"], centre["y"], centre["z"]) == pytest.approx((2e-3 + 2.5e-3, 0.0, 1e-3))
    for axis in ([0, 0, -1], [0, 0, 1], [0.3, -0.4, 0.5]):
        q = foxglove.quaternion_z_to(axis)
        assert q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0)


def test_flush_makes_everything_so_far_readable_from_an_unfinished_file(tmp_path):
    path = tmp_path / "live.mcap"
    clock = StepClock()
    rec = McapRecorder(path, options=RecorderOptions(flush_interval_s=1.0, image_period_s=None), clock=clock)
    rec.start()
    try:
        for cycle in range(30):
            rec.publish(make_snapshot(cycle))
        assert wait_for(lambda: rec.stats.snapshots == 30)
        before = rec.stats.flushes
        clock.t = 1.5  # a second has passed on the recorder's clock
        rec.publish(make_snapshot(30))
        assert wait_for(lambda: rec.stats.flushes > before)
        copy = tmp_path / "as-if-killed.mcap"
        shutil.copyfile(path, copy)  # what a SIGKILL right now would leave on disk
    finally:
        rec.close()
    assert not is_finished(copy) and is_finished(path)
    cycles = [m.json()["cycle"] for m in iter_messages(copy, {"/microrig/state"})]
    assert cycles == list(range(31))


def test_start_moves_a_finished_file_aside_and_recovers_an_unfinished_one(tmp_path):
    path = tmp_path / "run.mcap"
    record(path, n=5, images=False)
    report = prepare_path(path)
    assert report.was_finished and report.moved_to == tmp_path / "run.1.mcap" and not path.exists()
    # An unfinished file: the first part of a finished one, cut inside its summary.
    full = (tmp_path / "run.1.mcap").read_bytes()
    path.write_bytes(full[: len(full) * 2 // 3])
    rec = McapRecorder(path, options=RecorderOptions(image_period_s=None))
    rec.start()
    rec.close()
    assert rec.recovery is not None and not rec.recovery.was_finished
    assert "was not finished" in rec.recovery.summary()
    recovered = rec.recovery.moved_to
    assert recovered == tmp_path / "run.2.mcap" and is_finished(recovered)
    assert [m.json()["cycle"] for m in iter_messages(recovered, {"/microrig/state"})] == list(range(5))
    logs = [m.json()["message"] for m in iter_messages(path, {"/log"})]
    assert any("was not finished" in text for text in logs)  # the new recording says so too
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        prepare_path(not_mcap)


def test_full_queue_drops_oldest_snapshots_but_keeps_events(tmp_path):
    rec = McapRecorder(tmp_path / "q.mcap", options=RecorderOptions(max_queue=3, image_period_s=None))
    # not started: nothing drains the queue
    rec.on_event(make_event(0))
    for cycle in range(10):
        rec.publish(make_snapshot(cycle))
    assert rec.stats.dropped_snapshots == 7
    kinds = [type(i).__name__ for i in rec._queue.pending()]
    assert kinds == ["ModeEvent", "CycleSnapshot", "CycleSnapshot", "CycleSnapshot"]
    assert [i.cycle for i in rec._queue.pending()[1:]] == [7, 8, 9]


def test_a_failed_write_is_counted_logged_once_and_the_recording_goes_on(tmp_path, caplog):
    path = tmp_path / "failing.mcap"
    rec = McapRecorder(path, options=RecorderOptions(image_period_s=None))
    took = threading.Event()
    threads: list[str] = []

    def failing_event(event):
        threads.append(threading.current_thread().name)
        took.set()
        raise OSError("disk full")

    rec._record_event = failing_event  # every event fails to write; snapshots still do
    for cycle in range(5):
        rec.publish(make_snapshot(cycle))
    rec.on_event(make_event(5))  # after the snapshots: the batch fails once they are written
    rec.start()
    assert took.wait(30.0)  # the writer took that batch: the next event is in a later one
    rec.on_event(make_event(6))
    rec.close()
    assert rec.stats.write_errors == 2 and rec.stats.snapshots == 5 and rec.stats.events == 0
    assert set(threads) == {"microrig-recorder"}
    logged = [r for r in caplog.records if "failed (further failures counted)" in r.getMessage()]
    assert len(logged) == 1 and logged[0].exc_info is not None
    assert is_finished(path)  # close() finished the file all the same
    assert [m.json()["cycle"] for m in iter_messages(path, {"/microrig/state"})] == list(range(5))
