"""The MCAP recorder: a :class:`daemon.runtime.snapshot.Sink` that writes every snapshot and
event it is given, plus throttled camera frames, from a thread of its own.

``publish`` / ``on_event`` only append to a bounded queue (the hand-off of
:class:`~daemon.runtime.threaded_sink.ThreadedSink`: a full queue drops the oldest snapshot and
counts it; events are never dropped), so the loop and the other sinks never wait for the disk.
The writer thread closes the current chunk and flushes the file (``Writer.flush`` + ``fsync``)
at least every ``flush_interval_s``: a daemon killed with SIGKILL loses at most that much, and
the next start recovers the file (:mod:`.recovery`). ``close()`` writes what is queued and
finishes the file (summary and footer).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from daemon.recording import foxglove
from daemon.recording.images import FrameSources, FrameThrottle
from daemon.recording.recovery import RecoveryReport, prepare_path
from daemon.recording.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_bytes
from daemon.runtime.sink_queue import Batch
from daemon.runtime.snapshot import CycleSnapshot, ModeEvent
from daemon.runtime.threaded_sink import ThreadedSink
from drivers.compressed_image import ImageFormat, check_format, encode_compressed

_logger = logging.getLogger(__name__)

STATE_TOPIC = "/microrig/state"
EVENT_TOPIC = "/microrig/event"
SCENE_TOPIC = "/scene"
TF_TOPIC = "/tf"
LOG_TOPIC = "/log"
FORCES_TOPIC = "/microrig/forces"
DISTANCE_TOPIC = "/microrig/distance"

#: topic -> schema name of every channel besides camera images (the live view has the same).
TOPIC_SCHEMAS: dict[str, str] = {
    STATE_TOPIC: "microrig.CycleSnapshot", EVENT_TOPIC: "microrig.ModeEvent",
    SCENE_TOPIC: "foxglove.SceneUpdate", TF_TOPIC: "foxglove.FrameTransform", LOG_TOPIC: "foxglove.Log",
    FORCES_TOPIC: "microrig.Forces", DISTANCE_TOPIC: "microrig.Distance",
}
#: Frames older than this when the writer gets them are stamped with the writer's time instead.
_MAX_FRAME_AGE_NS = 5_000_000_000


def frame_wall_time_ns(host_timestamp: float) -> int:
    """A frame's reception time (``time.monotonic()`` s) on the wall clock (ns), the time base
    of every other message."""
    now_ns, age_ns = time.time_ns(), int((time.monotonic() - host_timestamp) * 1e9)
    return now_ns - age_ns if 0 <= age_ns <= _MAX_FRAME_AGE_NS else now_ns


@dataclass(frozen=True)
class RecorderOptions:
    """``flush_interval_s``: most data a kill can lose (s); ``image_period_s``: seconds between
    recorded frames of a camera (``None``: no images); ``max_queue``: snapshots waiting for the
    disk before the oldest are dropped; ``image_format``: ``png`` (lossless, keeps 16 bits; the
    default), ``jpeg`` (8-bit, lossy, ``jpeg_quality``) or ``raw`` (``foxglove.RawImage``, the
    frame's bytes); ``margin_m``: the repulsion margin r drawn with the closest distance."""

    flush_interval_s: float = 1.0
    image_period_s: float | None = 0.2
    max_queue: int = 2000
    compression: str = "zstd"
    image_format: ImageFormat = "png"
    jpeg_quality: int = 75
    margin_m: float | None = None

    def __post_init__(self) -> None:
        if not 0 < self.flush_interval_s <= 10:
            raise ValueError(f"flush_interval_s: expected 0 < s <= 10, got {self.flush_interval_s}")
        if self.compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression: expected zstd, lz4 or none, got {self.compression!r}")
        check_format(self.image_format, "recording image format")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality: expected 1..100, got {self.jpeg_quality}")


@dataclass
class RecorderStats:
    snapshots: int = 0
    events: int = 0
    images: int = 0
    dropped_snapshots: int = 0
    flushes: int = 0
    write_errors: int = 0
    last_flushed_cycle: int = -1  # the newest snapshot cycle on disk (for crash tests and status)


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class McapRecorder(ThreadedSink[CycleSnapshot, ModeEvent]):
    """Records to ``path``. An existing file there is moved aside first (recovered if its
    writer was killed); :attr:`recovery` says what was found. ``metadata`` is written as the
    MCAP metadata record ``microrig``, each of ``metadata_records`` as a record of its name."""

    def __init__(
        self,
        path: Path,
        frame_sources: FrameSources | None = None,
        options: RecorderOptions | None = None,
        metadata: dict[str, str] | None = None,
        clock: Callable[[], float] = time.monotonic,
        metadata_records: Mapping[str, Mapping[str, str]] | None = None,
    ) -> None:
        self.path = Path(path)
        self.options = options or RecorderOptions()
        self.stats = RecorderStats()
        self._sources = dict(frame_sources or {})
        self._metadata = dict(metadata or {})
        self._records = {name: dict(values) for name, values in (metadata_records or {}).items()}
        self._clock = clock
        self._throttle = (FrameThrottle(self.options.image_period_s)
                          if self.options.image_period_s is not None and self._sources else None)
        period = self.options.flush_interval_s
        # The writer wakes for the next flush and, with images on, the next frame.
        super().__init__("microrig-recorder", max_snapshots=self.options.max_queue, max_events=None,
                         wake_s=period if self._throttle is None else min(period, self._throttle.period_s),
                         join_timeout_s=30.0)
        self._last_flush = 0.0  # the clock's time of the last periodic flush (set by start)
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._last_cycle = -1
        self.recovery: RecoveryReport | None = None

    # --- lifecycle ---------------------------------------------------------------------

    def start(self) -> None:
        if self._worker_started:  # before prepare_path, which would move this recording aside
            raise RuntimeError("recorder already started")
        self.recovery = prepare_path(self.path)
        if self.recovery is not None:
            _logger.warning("%s", self.recovery.summary())
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "xb")  # noqa: SIM115  (closed in close())
        self._writer = Writer(self._file, compression=_COMPRESSION[self.options.compression])
        self._writer.start(profile="", library="microrig")
        for topic, schema in TOPIC_SCHEMAS.items():
            sid = self._schema(schema)
            self._channels[topic] = self._writer.register_channel(topic, MESSAGE_ENCODING, sid)
        if self._sources:
            from drivers import image_channel

            if self.options.image_format == "raw":
                sid = self._schema(image_channel.SCHEMA_NAME, image_channel.schema_bytes())
            else:
                sid = self._schema("foxglove.CompressedImage")
            for name in self._sources:  # one schema for every camera
                self._channels[f"camera:{name}"] = self._writer.register_channel(
                    image_channel.topic_for(name), MESSAGE_ENCODING, sid)
        if self._metadata:
            self._writer.add_metadata("microrig", self._metadata)
        for name, values in self._records.items():  # e.g. the config's text (daemon.cli.provenance)
            self._writer.add_metadata(name, values)
        if self.recovery is not None:
            ns = time.time_ns()
            self._write(LOG_TOPIC, ns, foxglove.log_message(ns, foxglove.WARNING, self.recovery.summary()))
        self._flush()
        self._last_flush = self._clock()
        super().start()

    def close(self) -> None:
        """Write what is queued, finish the file (index + footer) and close it."""
        super().close()  # the writer thread wrote and flushed its last batch (or 30 s passed)
        if self._writer is not None:
            try:
                self._writer.finish()
            finally:
                assert self._file is not None
                self._file.close()
                self._writer = None
                self._file = None

    # --- Sink (publish / on_event: ThreadedSink's) -------------------------------------

    def _snapshot_dropped(self) -> None:  # the oldest snapshot went, events stay
        self.stats.dropped_snapshots += 1

    # --- writer thread -----------------------------------------------------------------

    def _drain(self, batch: Batch[CycleSnapshot, ModeEvent]) -> None:
        for item in batch.items:  # in arrival order: an event before the cycle that follows it
            if isinstance(item, CycleSnapshot):
                self._record_snapshot(item)
            else:
                self._record_event(item)
        self._record_images()
        if self._clock() - self._last_flush >= self.options.flush_interval_s or batch.stopping:
            self._flush()
            self._last_flush = self._clock()

    def _drain_failed(self, err: Exception) -> None:
        # A failing disk fails every batch: one traceback says why, the count says how often.
        self.stats.write_errors += 1
        if self.stats.write_errors == 1:
            _logger.error("recording to %s failed (further failures counted)", self.path, exc_info=err)

    def _schema(self, name: str, data: bytes | None = None) -> int:
        """The id of schema ``name``, registered on first use: each schema is stored once."""
        assert self._writer is not None
        if name not in self._schema_ids:
            self._schema_ids[name] = self._writer.register_schema(
                name, SCHEMA_ENCODING, data if data is not None else schema_bytes(name))
        return self._schema_ids[name]

    def _write(self, topic: str, wall_time_ns: int, body: dict[str, Any] | bytes) -> None:
        """One time base: log_time = publish_time = the wall time (ns) of the cycle, event or
        frame (the loop's monotonic ``t`` stays in the state message)."""
        assert self._writer is not None
        data = body if isinstance(body, bytes) else json.dumps(body, separators=(",", ":")).encode()
        ns = wall_time_ns if wall_time_ns > 0 else time.time_ns()
        self._writer.add_message(self._channels[topic], log_time=ns, data=data, publish_time=ns)

    def _record_snapshot(self, snap: CycleSnapshot) -> None:
        ns = snap.wall_time_ns
        self._write(STATE_TOPIC, ns, snap.to_json_dict())
        self._write(FORCES_TOPIC, ns, foxglove.forces_message(snap))
        self._write(DISTANCE_TOPIC, ns, foxglove.distance_message(snap, self.options.margin_m))
        if snap.bodies:
            self._write(SCENE_TOPIC, ns, foxglove.scene_update(snap))
            for tf in foxglove.frame_transforms(snap):
                self._write(TF_TOPIC, ns, tf)
        self.stats.snapshots += 1
        self._last_cycle = snap.cycle

    def _record_event(self, event: ModeEvent) -> None:
        ns = event.wall_time_ns
        self._write(EVENT_TOPIC, ns, event.to_json_dict())
        self._write(LOG_TOPIC, ns, foxglove.log_for_event(event))
        self.stats.events += 1

    def _record_images(self) -> None:
        if self._throttle is None:
            return
        from drivers.image_channel import encode_frame

        now = self._clock()
        fmt = self.options.image_format
        # Take every camera's frame before encoding any (encoding takes ms): the frames then
        # come from one cycle, which replay needs to re-measure that cycle.
        taken = [(name, self._throttle.take(name, source, now)) for name, source in self._sources.items()]
        for name, frame in taken:
            if frame is None:
                continue
            ns = frame_wall_time_ns(frame.host_timestamp)
            data = (encode_frame(frame, name, ns) if fmt == "raw"
                    else encode_compressed(frame, name, ns, fmt, self.options.jpeg_quality))
            self._write(f"camera:{name}", ns, data)
            self.stats.images += 1

    def _flush(self) -> None:
        assert self._writer is not None and self._file is not None
        self._writer.flush()  # closes the chunk in progress and flushes the stream
        os.fsync(self._file.fileno())
        self.stats.flushes += 1
        self.stats.last_flushed_cycle = self._last_cycle
