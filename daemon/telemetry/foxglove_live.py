"""The live Foxglove view: a :class:`daemon.runtime.snapshot.Sink` that serves the loop's output
over the ``foxglove.websocket.v1`` protocol (the ``foxglove-sdk`` server), so an operator opens
the rig in Foxglove ("Open connection" -> ``ws://127.0.0.1:8765``) with the shipped layout
(``deploy/foxglove/microrig-layout.json``).

Channels are the recording's (:data:`daemon.recording.recorder.TOPIC_SCHEMAS`, same JSON schemas
and message builders), plus ``/camera/<name>/image`` (``foxglove.CompressedImage``, throttled and
downsampled) and, when the cameras' projections are given, ``/camera/<name>/ends``
(``foxglove.ImageAnnotations``: each body's detected end and axis drawn on that image).

``publish`` / ``on_event`` only store the item (a :class:`~daemon.runtime.sink_queue.SinkQueue`:
latest-wins for snapshots, bounded for events) and return;
a thread of its own builds and logs the messages. The SDK queues at most
``message_backlog_size`` messages per client and drops the oldest for a client that does not
read, so a stalled client costs neither this thread nor the loop anything.

The server has no authentication: it listens on loopback unless ``allow_remote`` is set, and the
safe way in from another machine is an SSH tunnel (``ssh -L 8765:127.0.0.1:8765 rig-pc``).
"""

from __future__ import annotations

import argparse
import functools
import ipaddress
import json
import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from daemon.ports import PoseEstimator
from daemon.recording import foxglove as fx
from daemon.recording.images import FrameSources, FrameThrottle, downsample
from daemon.recording.recorder import (
    DISTANCE_TOPIC,
    EVENT_TOPIC,
    FORCES_TOPIC,
    LOG_TOPIC,
    SCENE_TOPIC,
    STATE_TOPIC,
    TF_TOPIC,
    TOPIC_SCHEMAS,
    frame_wall_time_ns,
)
from daemon.recording.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_bytes
from daemon.runtime.sink_queue import SinkQueue
from daemon.runtime.snapshot import CycleSnapshot, ModeEvent
from drivers.compressed_image import encode_compressed

if TYPE_CHECKING:  # imported where used: the SDK is needed only when the live view is served
    from foxglove import Channel, Context
    from foxglove.websocket import WebSocketServer

_logger = logging.getLogger(__name__)

DEFAULT_LISTEN = "127.0.0.1:8765"
IMAGE_SCHEMA = "foxglove.CompressedImage"
ANNOTATIONS_SCHEMA = "foxglove.ImageAnnotations"


class FoxgloveConfigError(ValueError):
    """A listen address that cannot be served: malformed, or off loopback without
    ``allow_remote`` (the message says which and why)."""


class FoxgloveUnavailableError(RuntimeError):
    """The ``foxglove-sdk`` package is missing, or its server did not start (port in use)."""


def image_topic(camera: str) -> str:
    return f"/camera/{camera}/image"


def ends_topic(camera: str) -> str:
    return f"/camera/{camera}/ends"


def parse_listen(text: str, where: str = "foxglove listen") -> tuple[str, int]:
    """``"HOST:PORT"`` (``"[::1]:8765"`` for IPv6) -> (host, port); port 0 picks a free one."""
    host, sep, port_text = text.strip().rpartition(":")
    if not sep or not host:
        raise FoxgloveConfigError(f"{where}: expected HOST:PORT (e.g. {DEFAULT_LISTEN}), got {text!r}")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        port = int(port_text)
    except ValueError:
        raise FoxgloveConfigError(f"{where}: port {port_text!r} is not a number (in {text!r})") from None
    if not 0 <= port <= 65535:
        raise FoxgloveConfigError(f"{where}: port {port} out of range 0..65535")
    return host, port


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost may resolve anywhere


@dataclass(frozen=True)
class FoxgloveOptions:
    """``host``/``port``: where the server listens (port 0: any free one); ``allow_remote``:
    permit a non-loopback ``host`` (no authentication: see the module docstring);
    ``image_period_s``: seconds between live frames of a camera (``None``: no images);
    ``image_max_side``: live frames are shrunk to this many pixels; ``image_format`` /
    ``jpeg_quality``: their encoding; ``margin_m``: the repulsion margin r plotted with the closest
    distance; ``message_backlog_size``: messages the SDK queues per client before dropping the oldest."""

    host: str = "127.0.0.1"
    port: int = 8765
    allow_remote: bool = False
    image_period_s: float | None = 0.2
    image_max_side: int | None = 512
    image_format: Literal["jpeg", "png"] = "jpeg"
    jpeg_quality: int = 80
    margin_m: float | None = None
    message_backlog_size: int = 256
    max_events: int = 1024

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise FoxgloveConfigError(f"foxglove port: {self.port} out of range 0..65535")
        if not self.allow_remote and not is_loopback(self.host):
            raise FoxgloveConfigError(
                f"foxglove listen {self.host}:{self.port}: not a loopback address. The Foxglove server has "
                "no authentication; keep it on 127.0.0.1 and reach it through an SSH tunnel "
                "(ssh -L 8765:127.0.0.1:8765 <rig>), or set [foxglove] allow_remote = true to serve "
                "the network"
            )
        if self.image_format not in ("jpeg", "png"):
            raise FoxgloveConfigError(
                f"foxglove image format: expected jpeg or png, got {self.image_format!r}")
        if self.image_period_s is not None and not self.image_period_s > 0:
            raise FoxgloveConfigError(f"foxglove image period: expected > 0 s, got {self.image_period_s}")
        if self.message_backlog_size < 1:
            raise FoxgloveConfigError(f"message_backlog_size: expected >= 1, got {self.message_backlog_size}")

    @classmethod
    def from_listen(cls, listen: str, allow_remote: bool = False, **kw: Any) -> FoxgloveOptions:
        host, port = parse_listen(listen)
        return cls(host=host, port=port, allow_remote=allow_remote, **kw)


@dataclass
class FoxgloveStats:
    snapshots_published: int = 0
    snapshots_skipped: int = 0  # replaced in the slot before the thread got to them
    events_published: int = 0
    events_dropped: int = 0
    images_published: int = 0
    publish_errors: int = 0


class FoxgloveLiveServer:
    """``start()`` starts the WebSocket server and advertises the channels; ``close()`` (also
    the Sink's close) stops it. ``projectors``: camera name -> rig-frame points (N, 3) m ->
    full-sensor pixels (N, 2) (``CameraModel.project``), for the detected-ends overlay."""

    def __init__(
        self,
        options: FoxgloveOptions | None = None,
        frame_sources: FrameSources | None = None,
        projectors: Mapping[str, fx.Projector] | None = None,
        clock: Callable[[], float] = time.monotonic,
        name: str = "microrig",
    ) -> None:
        self.options = options or FoxgloveOptions()
        self.stats = FoxgloveStats()
        self._sources = dict(frame_sources or {})
        self._projectors = {k: v for k, v in (projectors or {}).items() if k in self._sources}
        self._clock = clock
        self._name = name
        period = self.options.image_period_s
        self._throttle = FrameThrottle(period) if period is not None and self._sources else None
        self._queue: SinkQueue[CycleSnapshot, ModeEvent] = SinkQueue(1, self.options.max_events)
        self._latest: CycleSnapshot | None = None  # for the overlays of the next images
        self._thread: threading.Thread | None = None
        self._server: WebSocketServer | None = None
        self._context: Context | None = None
        self._channels: dict[str, Channel] = {}

    # --- lifecycle ---------------------------------------------------------------------

    @property
    def port(self) -> int:
        """The port listened on (the chosen one when the options said 0)."""
        if self._server is None:
            raise RuntimeError("Foxglove server not started")
        return int(self._server.port)

    @property
    def topics(self) -> dict[str, str | None]:
        """topic -> schema name of every advertised channel (each has one; the SDK's type allows none)."""
        return {topic: ch.schema_name() for topic, ch in self._channels.items()}

    def start(self) -> None:
        if self._server is not None:
            raise RuntimeError("Foxglove server already started")
        try:
            import foxglove
        except ImportError as err:
            raise FoxgloveUnavailableError(
                "the live Foxglove view needs the foxglove-sdk package (pip install foxglove-sdk), "
                "or turn it off with --no-foxglove"
            ) from err
        o = self.options
        self._context = foxglove.Context()  # our channels only (not the SDK's global context)
        for topic, schema in self._all_topics().items():
            self._channels[topic] = foxglove.Channel(
                topic, message_encoding=MESSAGE_ENCODING, context=self._context,
                schema=foxglove.Schema(name=schema, encoding=SCHEMA_ENCODING, data=schema_bytes(schema)))
        try:
            self._server = foxglove.start_server(
                name=self._name, host=o.host, port=o.port, context=self._context,
                message_backlog_size=o.message_backlog_size)
        except Exception as err:  # the SDK raises a plain RuntimeError for a busy port
            raise FoxgloveUnavailableError(
                f"Foxglove server on {o.host}:{o.port} did not start: {err}") from err
        self._thread = threading.Thread(target=self._run, name="microrig-foxglove", daemon=True)
        self._thread.start()
        _logger.info("Foxglove live view on ws://%s:%d", o.host, self.port)

    def _all_topics(self) -> dict[str, str]:
        topics = dict(TOPIC_SCHEMAS)
        if self._throttle is not None:
            topics.update({image_topic(name): IMAGE_SCHEMA for name in self._sources})
            topics.update({ends_topic(name): ANNOTATIONS_SCHEMA for name in self._projectors})
        return topics

    def close(self) -> None:
        self._queue.stop()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()

    def __enter__(self) -> FoxgloveLiveServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- Sink --------------------------------------------------------------------------

    def publish(self, snapshot: CycleSnapshot) -> None:
        if self._queue.put_snapshot(snapshot):
            self.stats.snapshots_skipped += 1

    def on_event(self, event: ModeEvent) -> None:
        if self._queue.put_event(event):
            self.stats.events_dropped += 1

    # --- publishing thread -------------------------------------------------------------

    def _run(self) -> None:
        wait = self._throttle.period_s if self._throttle is not None else None
        while True:
            batch = self._queue.take(wait)
            if batch.stopping:
                return
            snapshot = batch.latest
            try:
                for event in batch.events:
                    self._log(EVENT_TOPIC, event.wall_time_ns, event.to_json_dict())
                    self._log(LOG_TOPIC, event.wall_time_ns, fx.log_for_event(event))
                    self.stats.events_published += 1
                if snapshot is not None:
                    self._publish_snapshot(snapshot)
                self._publish_images()
            except Exception:
                self.stats.publish_errors += 1
                if self.stats.publish_errors == 1:
                    _logger.exception("Foxglove publish failed (further failures counted, not logged)")

    def _log(self, topic: str, ns: int, body: dict[str, Any] | Callable[[], dict[str, Any]] | bytes) -> bool:
        channel = self._channels[topic]
        if not channel.has_sinks():  # nobody subscribed: skip building and encoding
            return False
        if callable(body):
            body = body()
        data = body if isinstance(body, bytes) else json.dumps(body, separators=(",", ":")).encode()
        channel.log(data, log_time=ns if ns > 0 else time.time_ns())
        return True

    def _publish_snapshot(self, snap: CycleSnapshot) -> None:
        ns = snap.wall_time_ns
        self._latest = snap
        self._log(STATE_TOPIC, ns, snap.to_json_dict)
        self._log(FORCES_TOPIC, ns, lambda: fx.forces_message(snap))
        self._log(DISTANCE_TOPIC, ns, lambda: fx.distance_message(snap, self.options.margin_m))
        self._log(SCENE_TOPIC, ns, lambda: fx.scene_update(snap))
        if self._channels[TF_TOPIC].has_sinks():
            for tf in fx.frame_transforms(snap):
                self._log(TF_TOPIC, ns, tf)
        self.stats.snapshots_published += 1

    def _publish_images(self) -> None:
        if self._throttle is None:
            return
        o = self.options
        now = self._clock()
        taken = [(name, self._throttle.take(name, source, now)) for name, source in self._sources.items()
                 if self._channels[image_topic(name)].has_sinks()]  # all before encoding: one cycle's
        for name, frame in taken:
            if frame is None:
                continue
            small = downsample(frame, o.image_max_side)
            ns = frame_wall_time_ns(frame.host_timestamp)
            data = encode_compressed(small, name, ns, o.image_format, o.jpeg_quality)
            if self._log(image_topic(name), ns, data):
                self.stats.images_published += 1
            project, snap = self._projectors.get(name), self._latest
            if project is not None and snap is not None:
                annotations = functools.partial(
                    fx.image_annotations, snap, project, small.offset, small.binning
                )
                self._log(ends_topic(name), ns, annotations)


# --- wiring helpers (for daemon/cli/run_cmd.py) -------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--foxglove HOST:PORT`` and ``--no-foxglove`` (mutually exclusive)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--foxglove",
        metavar="HOST:PORT",
        help="serve the live Foxglove view here, port 0: any free one (default: $MICRORIG_FOXGLOVE,"
        f" HOST:PORT or off, else the config's, {DEFAULT_LISTEN})",
    )
    group.add_argument("--no-foxglove", action="store_true", help="no live Foxglove view")


def options_from(
    listen: str | None, allow_remote: bool, flag: str | None = None, **kw: Any
) -> FoxgloveOptions:
    """The options from the config's ``[foxglove] listen`` / ``allow_remote`` and the
    ``--foxglove`` flag (the flag wins; ``allow_remote`` comes from the config only)."""
    where = "--foxglove" if flag else "[foxglove] listen"
    host, port = parse_listen(flag or listen or DEFAULT_LISTEN, where)
    try:
        return FoxgloveOptions(host=host, port=port, allow_remote=allow_remote, **kw)
    except FoxgloveConfigError as err:
        raise FoxgloveConfigError(f"{where}: {err}") from None


def projectors_from_vision(camera_names: Sequence[str], vision: PoseEstimator) -> dict[str, fx.Projector]:
    """Camera name -> the projection of its calibrated model, from the loop's estimator (its
    :meth:`~daemon.ports.PoseEstimator.projections`, in config order); empty when the vision has
    none (ground-truth rig)."""
    projections = vision.projections()
    if not projections or len(projections) != len(camera_names):
        return {}
    return dict(zip(camera_names, projections, strict=True))


def build_live_server(
    listen: str | None,
    allow_remote: bool,
    flag: str | None = None,
    frame_sources: FrameSources | None = None,
    projectors: Mapping[str, fx.Projector] | None = None,
    **options: Any,
) -> FoxgloveLiveServer:
    """The server for ``microrig run`` (not started): ``listen`` / ``allow_remote`` from the
    config, ``flag`` from ``--foxglove``; ``options`` are more :class:`FoxgloveOptions` fields
    (``margin_m``, ``image_period_s``, ...)."""
    return FoxgloveLiveServer(options_from(listen, allow_remote, flag, **options), frame_sources, projectors)
