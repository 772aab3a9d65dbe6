"""The live Foxglove view (issue 18) through a real ``foxglove.websocket.v1`` client.

A simulated loop (a 50 Hz thread on absolute deadlines, like the control loop, making a new
snapshot each cycle with moving bodies) feeds the real :class:`SinkDispatcher`, whose sink is the
:class:`FoxgloveLiveServer`. A ``websockets`` client negotiates the subprotocol, reads
``serverInfo`` and ``advertise``, subscribes to ``/scene`` and a camera image and decodes the
binary message frames, the way Foxglove does.
"""

from __future__ import annotations

import json
import math
import os
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import websockets.sync.client as websockets_sync

from daemon.recording import foxglove as fx
from daemon.recording.recorder import TOPIC_SCHEMAS
from daemon.runtime.sinks import SinkDispatcher
from daemon.runtime.snapshot import (
    BodyPose,
    CycleSnapshot,
    CylinderPose,
    Goal,
    LoopTiming,
    PairSeparation,
)
from daemon.telemetry.foxglove_live import (
    FoxgloveConfigError,
    FoxgloveLiveServer,
    FoxgloveOptions,
    build_live_server,
    options_from,
    parse_listen,
    projectors_from_vision,
)
from drivers.camera import Frame
from drivers.compressed_image import decode_compressed

# foxglove-sdk >= 0.8's server (like foxglove_bridge >= 3) names the foxglove.websocket.v1 protocol
# "foxglove.sdk.v1" (same messages, new name) and refuses the old name; Foxglove offers both.
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"
SUBPROTOCOL = "foxglove.sdk.v1"
REPO = Path(__file__).resolve().parents[2]
PERIOD = 0.02
MESSAGE_DATA = 0x01


def moving_snapshot(cycle: int, t: float, wall_ns: int, loop: LoopTiming) -> CycleSnapshot:
    """Two bodies; b circles a (a different pose every cycle, so a stale scene is caught)."""
    phase = 2 * math.pi * cycle / 100
    cyl_a = CylinderPose((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 1e-3, 4e-3)
    cyl_b = CylinderPose((2e-3 * math.cos(phase), 2e-3 * math.sin(phase), 1e-3), (1.0, 0.0, 0.0),
                         0.5e-3, math.inf)
    d = 1.2e-4 + 1e-5 * math.sin(phase)
    return CycleSnapshot(
        t=t, wall_time_ns=wall_ns, cycle=cycle, mode="running", goal=Goal((1e-3, 2e-3, 3e-3)),
        bodies={"a": BodyPose(cyl_a.base_m, cyl_a.axis, (cyl_a,)),
                "b": BodyPose(cyl_b.base_m, cyl_b.axis, (cyl_b,))},
        min_distance_m=d, separations=(PairSeparation("a", "b", d, (d, 0.0, 0.0), 0.0, "parallel"),),
        u_a=(1e-5, 0.0, 0.0), u_r=(0.0, 2e-6, 0.0), u_s=(0.0, 0.0, 0.0), u_d=(0.0, 0.0, 0.0),
        u=(1e-5, 2e-6, 0.0), loop=loop,
    )


class SimLoop:
    """A 50 Hz loop on absolute deadlines that offers one snapshot per cycle to a dispatcher and
    measures its own period, overruns and the time each ``offer`` took."""

    def __init__(self, dispatcher: SinkDispatcher) -> None:
        self.dispatcher = dispatcher
        self.sent: dict[int, CycleSnapshot] = {}  # wall_time_ns -> snapshot
        self.periods: list[float] = []
        self.offer_s: list[float] = []
        self.overruns = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-loop", daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        deadline, prev, cycle = t0, None, 0
        while not self._stop.is_set():
            now = time.monotonic()
            if prev is not None:
                self.periods.append(now - prev)
            prev = now
            cycle += 1
            loop = LoopTiming(self.periods[-1] if self.periods else PERIOD, 0.0, self.overruns)
            snap = moving_snapshot(cycle, now - t0, time.time_ns(), loop)
            self.sent[snap.wall_time_ns] = snap
            start = time.perf_counter()
            self.dispatcher.offer(snap)
            self.offer_s.append(time.perf_counter() - start)
            deadline += PERIOD
            late = time.monotonic() - deadline
            if late > 0:
                missed = int(late // PERIOD) + 1
                self.overruns += missed
                deadline += missed * PERIOD
            else:
                time.sleep(-late)

    def __enter__(self) -> SimLoop:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


def gradient_frame(frame_id: int) -> Frame:
    image = (np.add.outer(np.arange(120), np.arange(160)) % 256).astype(np.uint8)
    return Frame(image=image, frame_id=frame_id, device_timestamp_ns=frame_id * 20_000_000,
                 host_timestamp=time.monotonic(), offset=(8, 4), binning=(1, 1))


def noise_frame(frame_id: int) -> Frame:
    """A full-size noisy frame (about 300 kB as JPEG): enough to fill any socket buffer fast."""
    image = np.random.default_rng(frame_id).integers(0, 256, (480, 640), dtype=np.uint8)
    return Frame(image=image, frame_id=frame_id, device_timestamp_ns=frame_id * 20_000_000,
                 host_timestamp=time.monotonic())


def camera_source(make: Callable[[int], Frame] = gradient_frame) -> Callable[[], Frame]:
    counter = {"n": 0}

    def latest() -> Frame:
        counter["n"] += 1
        return make(counter["n"] % 8)  # a few distinct frames: cheap to make, ids still advance

    return latest


def project_xy(points: np.ndarray) -> np.ndarray:
    """A stand-in camera model: 1 px per um in x and y."""
    return np.asarray(points, float)[:, :2] * 1e6 + 80.0


def _serve(make: Callable[[int], Frame], image_format: str):
    options = FoxgloveOptions(port=0, image_period_s=0.05, image_max_side=None, image_format=image_format,
                              margin_m=5e-5, message_backlog_size=64)
    server = FoxgloveLiveServer(options, frame_sources={"i": camera_source(make), "j": camera_source(make)},
                                projectors={"i": project_xy, "j": project_xy})
    server.start()
    dispatcher = SinkDispatcher([server])
    dispatcher.start()
    try:
        yield server, dispatcher
    finally:
        dispatcher.stop()  # closes the server too (the sink's close)


@pytest.fixture
def live():
    yield from _serve(gradient_frame, "png")


@pytest.fixture
def live_heavy():
    yield from _serve(noise_frame, "jpeg")


class Client:
    """A ``foxglove.websocket.v1`` client: the handshake, subscriptions, binary frames."""

    def __init__(self, port: int) -> None:
        self._connect = websockets_sync.connect(f"ws://127.0.0.1:{port}",
                                                subprotocols=[LEGACY_SUBPROTOCOL, SUBPROTOCOL],
                                                open_timeout=5, max_size=None)
        self.ws = self._connect.__enter__()
        self.channels: dict[str, dict] = {}
        self.server_info: dict = {}
        self.subs: dict[int, str] = {}

    def handshake(self, want: set[str], timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while not (self.server_info and want <= set(self.channels)):
            msg = json.loads(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                self.channels.update({ch["topic"]: ch for ch in msg["channels"]})

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sub_id = len(self.subs) + 1
            self.subs[sub_id] = topic
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, seconds: float) -> list[tuple[str, int, float, bytes]]:
        """(topic, log_time_ns, arrival monotonic s, payload) of every message frame received."""
        out = []
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                break
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                out.append((self.subs[sub_id], log_time, time.monotonic(), frame[13:]))
        return out

    def close(self) -> None:
        self._connect.__exit__(None, None, None)


def test_real_client_sees_scene_at_loop_rate_matching_the_same_cycle(live):
    server, dispatcher = live
    client = Client(server.port)
    try:
        assert client.ws.subprotocol == SUBPROTOCOL
        want = set(TOPIC_SCHEMAS) | {"/camera/i/image", "/camera/j/image", "/camera/i/ends"}
        with SimLoop(dispatcher) as loop:
            client.handshake(want)
            assert client.server_info["name"] == "microrig"
            for topic, schema in TOPIC_SCHEMAS.items():  # the recording's topics and schemas
                ch = client.channels[topic]
                assert (ch["schemaName"], ch["encoding"], ch["schemaEncoding"]) == (
                    schema, "json", "jsonschema")
            assert client.channels["/camera/i/image"]["schemaName"] == "foxglove.CompressedImage"
            client.subscribe("/scene", "/camera/i/image", "/camera/i/ends", "/microrig/forces")
            got = client.messages(2.0)
    finally:
        client.close()
    scenes = [m for m in got if m[0] == "/scene"]
    assert len(scenes) >= 10, f"only {len(scenes)} scene messages in 2 s"
    arrivals = [m[2] for m in scenes]
    rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
    assert rate >= 10.0, f"scene at {rate:.1f} Hz"
    for _, log_time, _, payload in scenes:
        snap = loop.sent[log_time]  # the cycle this scene was built from, by its wall time
        scene = json.loads(payload)
        assert scene == fx.scene_update(snap)  # same builder as the recording
        by_id = {e["id"]: e for e in scene["entities"]}
        centre_b = by_id["body/b"]["cylinders"][0]["pose"]["position"]
        assert (centre_b["x"], centre_b["y"]) == pytest.approx(
            (snap.bodies["b"].base_m[0] + fx.INFINITE_DRAW_LENGTH_M / 2, snap.bodies["b"].base_m[1]))
    assert len({m[1] for m in scenes}) == len(scenes), "the same cycle was sent twice"
    images = [m for m in got if m[0] == "/camera/i/image"]
    assert images, "no camera image"
    frame = decode_compressed(images[-1][3])
    assert np.array_equal(frame.image, gradient_frame(0).image)  # PNG: exact
    ends = [json.loads(m[3]) for m in got if m[0] == "/camera/i/ends"]
    assert ends, "no detected-end overlay"
    # Body a's end (0, 0, 0) m -> sensor pixel (80, 80) -> image pixel of a ROI at (8, 4), 1x1
    # binning, in Foxglove's convention (pixel (0, 0) spans 0..1): (72.5, 76.5).
    assert ends[-1]["points"][0]["points"][0] == {"x": 72.5, "y": 76.5}
    assert not [m for m in got if m[0] == "/camera/j/image"], "an unsubscribed channel was sent"
    forces = [json.loads(m[3]) for m in got if m[0] == "/microrig/forces"]
    assert forces and forces[-1]["u_a"]["x"] == pytest.approx(1e-5)
    assert server.stats.publish_errors == 0


def _rotate_z(q: dict) -> np.ndarray:
    qv, w, z = np.array([q["x"], q["y"], q["z"]]), q["w"], np.array([0.0, 0.0, 1.0])
    return z + 2 * w * np.cross(qv, z) + 2 * np.cross(qv, np.cross(qv, z))


def test_scene_cylinders_match_the_zenoh_state_of_the_same_cycle():
    """Foxglove and zenoh fed by one dispatcher: each /scene message's cylinders are those of
    the state zenoh published for the same cycle (matched by the cycle's wall time)."""
    from daemon.runtime.snapshot import CommandInbox
    from daemon.telemetry.client import RigClient
    from daemon.telemetry.server import TelemetryServer
    from daemon.telemetry.session import daemon_config
    from tests.telemetry.fakes import free_endpoint

    ep = free_endpoint()
    zenoh_server = TelemetryServer(daemon_config([ep]), "test", CommandInbox())
    zenoh_server.start()
    fox = FoxgloveLiveServer(FoxgloveOptions(port=0, image_period_s=None))
    fox.start()
    dispatcher = SinkDispatcher([fox, zenoh_server])
    dispatcher.start()
    states: dict[int, dict] = {}
    client = Client(fox.port)
    try:
        with RigClient(ep, "test") as zclient:
            sub = zclient.subscribe(zclient.keys.state, lambda st: states.setdefault(st["wall_time_ns"], st))
            time.sleep(0.2)  # zenoh declarations propagate asynchronously
            with SimLoop(dispatcher):
                client.handshake({"/scene"})
                client.subscribe("/scene")
                got = client.messages(1.5)
            time.sleep(0.2)
            del sub
    finally:
        client.close()
        dispatcher.stop()  # closes both servers
    scenes = [(log_time, json.loads(payload)) for topic, log_time, _, payload in got if topic == "/scene"]
    matched = [(states[t], scene) for t, scene in scenes if t in states]
    assert len(matched) >= 10 and len(matched) >= 0.8 * len(scenes), (len(matched), len(scenes))
    for state, scene in matched:
        by_id = {e["id"]: e for e in scene["entities"]}
        assert set(by_id) == {f"body/{n}" for n in state["bodies"]}
        for name, body in state["bodies"].items():
            for cyl, drawn in zip(body["cylinders"], by_id[f"body/{name}"]["cylinders"], strict=True):
                length = fx.INFINITE_DRAW_LENGTH_M if cyl["length_m"] is None else cyl["length_m"]
                centre = np.array(cyl["base_m"]) + np.array(cyl["axis"]) * length / 2
                p = drawn["pose"]["position"]
                assert np.allclose([p["x"], p["y"], p["z"]], centre, rtol=0, atol=1e-12)
                assert drawn["size"] == {"x": cyl["diameter_m"], "y": cyl["diameter_m"], "z": length}
                assert np.allclose(_rotate_z(drawn["pose"]["orientation"]), cyl["axis"], atol=1e-12)


def _open_stalled_client(port: int, topics: list[str]) -> socket.socket:
    """Connects, subscribes to ``topics`` and then never reads again (a tiny receive buffer, so
    the kernel's buffers fill at once and the server's per-client queue backs up)."""
    client = Client(port)
    client.handshake(set(topics))
    ids = {t: client.channels[t]["id"] for t in topics}
    client.close()
    # A raw socket with the WebSocket handshake by hand, so nothing reads behind our back.
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.sendall(
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        b"Sec-WebSocket-Protocol: " + SUBPROTOCOL.encode() + b"\r\n\r\n")
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    assert b" 101 " in head.split(b"\r\n")[0], head
    payload = json.dumps({"op": "subscribe", "subscriptions": [
        {"id": n + 1, "channelId": ids[t]} for n, t in enumerate(topics)]}).encode()
    mask = b"\x01\x02\x03\x04"
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    assert len(payload) < 65536
    length = bytes([0x80 | len(payload)]) if len(payload) < 126 else bytes([0x80 | 126]) + struct.pack(
        ">H", len(payload))
    sock.sendall(b"\x81" + length + mask + masked)  # a masked text frame (client to server)
    return sock


READER = """
import json, sys
from tests.telemetry.test_foxglove_live import Client
port, topics, seconds = int(sys.argv[1]), json.loads(sys.argv[2]), float(sys.argv[3])
client = Client(port)
client.handshake(set(topics))
client.subscribe(*topics)
print(sum(len(m[3]) for m in client.messages(seconds)))
client.close()
"""


def _loop_figures(dispatcher: SinkDispatcher, seconds: float) -> tuple[float, int, float, int]:
    """(p95 |period - 20 ms| in s, overruns, p99 offer time in s, cycles) of a simulated loop run."""
    with SimLoop(dispatcher) as loop:
        time.sleep(seconds)
    devs = sorted(abs(p - PERIOD) for p in loop.periods)
    offers = sorted(loop.offer_s)
    p95, p99 = devs[int(0.95 * (len(devs) - 1))], offers[int(0.99 * (len(offers) - 1))]
    return p95, loop.overruns, p99, len(offers)


BUSY_BASELINE_S = 0.001


@pytest.mark.realtime
def test_stalled_client_leaves_offer_and_the_loop_period_at_baseline(live_heavy):
    """Windows with and without a stalled client alternate (the machine's load drifts, so a
    baseline measured once, earlier, would not be comparable); a healthy client in its own
    process reads everything throughout."""
    server, dispatcher = live_heavy
    topics = ["/scene", "/tf", "/microrig/state", "/camera/i/image", "/camera/j/image"]
    pairs, window = 3, 1.0
    reader = subprocess.Popen(
        [sys.executable, "-c", READER, str(server.port), json.dumps(topics),
         str(pairs * (2 * window + 1) + 3)],
        stdout=subprocess.PIPE, text=True, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    baseline, stalled = [], []
    published = []
    try:
        deadline = time.monotonic() + 20
        while server.stats.images_published == 0 and time.monotonic() < deadline:
            time.sleep(0.05)  # the reader has subscribed (images are encoded only for a subscriber)
        for _ in range(pairs):
            baseline.append(_loop_figures(dispatcher, window))
            sock = _open_stalled_client(server.port, topics)
            try:
                time.sleep(0.5)  # its socket buffers fill and the server's queue for it backs up
                before = (server.stats.snapshots_published, server.stats.images_published)
                stalled.append(_loop_figures(dispatcher, window))
                published.append((server.stats.snapshots_published - before[0],
                                  server.stats.images_published - before[1], stalled[-1][3]))
            finally:
                sock.close()
        out, _ = reader.communicate(timeout=60)
    finally:
        if reader.poll() is None:
            reader.kill()
    read_bytes = int(out.split()[-1])
    print(f"\nreader got {read_bytes / 1e6:.1f} MB; (p95 |period dev| ms, overruns, p99 offer us) "
          f"baseline {[(round(b[0] * 1e3, 2), b[1], round(b[2] * 1e6)) for b in baseline]}, "
          f"stalled {[(round(b[0] * 1e3, 2), b[1], round(b[2] * 1e6)) for b in stalled]}; "
          f"published with a stalled client (snapshots, images, loop cycles) {published}")
    base_dev = statistics.median(b[0] for b in baseline)
    # A quiet machine keeps the period within ~0.3 ms (p95) without the stalled client. Beyond
    # BUSY_BASELINE_S the machine's own load (other processes on the 2 cores) moves the period by
    # more than the disturbance this test must resolve, and windows of 1 s vary by several ms
    # either way: no verdict, as test_load_zenoh gives none on a machine too busy for its load.
    if base_dev > BUSY_BASELINE_S:
        pytest.skip(f"machine too busy to resolve a disturbance: median p95 |period dev| without the "
                    f"stalled client is already {base_dev * 1e3:.1f} ms (quiet: < 0.3 ms)")
    # MBs a second go to a client that reads nothing, far beyond its socket buffers: the SDK's
    # per-client backlog fills and drops, and the publishing thread keeps going (a blocked one
    # would publish nothing for the whole window).
    assert read_bytes > 3e6, "the load is too light to fill a stalled client's buffers"
    for sent, images, cycles in published:
        assert sent >= 0.25 * cycles, f"publisher stalled: {sent} snapshots of {cycles} cycles"
        assert images >= 0.25 * 2 * cycles * PERIOD / 0.05, f"publisher stalled: {images} images"
    assert statistics.median(s[0] for s in stalled) <= 1.5 * base_dev + 0.002, "loop period disturbed"
    base_overruns = sum(b[1] for b in baseline)
    assert sum(s[1] for s in stalled) <= 2 * base_overruns + 2, "overruns with a stalled client"
    assert statistics.median(s[2] for s in stalled) <= statistics.median(b[2] for b in baseline) + 0.001, \
        "offer() slower with a stalled client"


def test_off_loopback_is_refused_unless_allowed():
    with pytest.raises(FoxgloveConfigError, match="not a loopback address.*SSH tunnel.*allow_remote"):
        FoxgloveOptions(host="0.0.0.0")
    with pytest.raises(FoxgloveConfigError, match=r"--foxglove: .*192\.168\.1\.5"):
        options_from("127.0.0.1:8765", False, flag="192.168.1.5:8765")
    assert FoxgloveOptions(host="0.0.0.0", allow_remote=True).host == "0.0.0.0"
    assert options_from(None, False).port == 8765
    assert parse_listen("[::1]:9000") == ("::1", 9000)
    assert FoxgloveOptions(host="::1").host == "::1"
    assert FoxgloveOptions(host="localhost").host == "localhost"
    for bad in ("8765", "host:port", "127.0.0.1:70000"):
        with pytest.raises(FoxgloveConfigError, match="listen"):
            parse_listen(bad)


def test_build_live_server_takes_projections_from_the_vision():
    class Vision:
        """The part of a PoseEstimator the view reads: its calibrated projections."""

        def __init__(self, views: int) -> None:
            self.views = views

        def projections(self):
            return (project_xy,) * self.views

    projectors = projectors_from_vision(["i", "j"], Vision(2))
    assert projectors == {"i": project_xy, "j": project_xy}
    assert projectors_from_vision(["i"], Vision(2)) == {}  # not the configured cameras: no overlay
    assert projectors_from_vision(["i", "j"], Vision(0)) == {}  # ground truth: no models
    server = build_live_server("127.0.0.1:0", False, None, {"i": camera_source(), "j": camera_source()},
                               projectors, margin_m=5e-5)
    with server:
        assert server.port > 0 and server.options.margin_m == 5e-5
        assert server.topics["/camera/j/ends"] == "foxglove.ImageAnnotations"
        assert server.topics["/camera/i/image"] == "foxglove.CompressedImage"


def test_median_offer_is_microseconds_without_clients(live):
    """The sink's publish is a slot store: the loop never waits for encoding."""
    _, dispatcher = live
    with SimLoop(dispatcher) as loop:
        time.sleep(0.5)
    assert statistics.median(loop.offer_s) < 0.001


# --- the shipped layout ---------------------------------------------------------------------------

LAYOUT = REPO / "deploy" / "foxglove" / "microrig-layout.json"
# Layout keys whose value is a topic or a message path ("/topic.field.sub") in Foxglove's format.
_PATH_KEYS = {"imageTopic", "topicToRender", "topicPath", "value", "path", "calibrationTopic"}
_TOPIC_MAP_KEYS = {"topics", "annotations"}


def layout_paths(node: object, out: set[str] | None = None) -> set[str]:
    """Every topic or message path the layout names."""
    out = set() if out is None else out
    if isinstance(node, dict):
        for key, value in node.items():
            if key in _PATH_KEYS and isinstance(value, str) and value.startswith("/"):
                out.add(value)
            elif key in _TOPIC_MAP_KEYS and isinstance(value, dict):
                out.update(k for k in value if k.startswith("/"))
            layout_paths(value, out)
    elif isinstance(node, list):
        for item in node:
            layout_paths(item, out)
    return out


def _topic_of(path: str, topics: set[str]) -> tuple[str, list[str]]:
    """Split a message path into its (longest matching) topic and the fields after it."""
    best = max((t for t in topics if path == t or path.startswith(t + ".")), key=len, default=None)
    if best is None:
        return path.split(".")[0], []
    rest = path[len(best):].lstrip(".")
    return best, rest.split(".") if rest else []


def test_layout_is_current_and_every_topic_and_field_it_names_exists(live):
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_layout", LAYOUT.parent / "make_layout.py")
    make_layout = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_layout)
    assert LAYOUT.read_text() == make_layout.render(), "microrig-layout.json is stale: run make_layout.py"
    layout = json.loads(LAYOUT.read_text())
    server, _ = live  # cameras i and j (as in the default config), with their projections
    advertised = server.topics
    from daemon.recording.schemas import SCHEMAS

    paths = layout_paths(layout)
    assert {"/scene", "/camera/i/image", "/camera/j/ends", "/log", "/microrig/distance.margin_m"} <= paths
    for path in sorted(paths):
        topic, fields = _topic_of(path, set(advertised))
        assert topic in advertised, f"layout names {path!r}: no channel {topic!r} among {sorted(advertised)}"
        schema = SCHEMAS[advertised[topic]]
        for name in fields:  # the message path's fields exist in the channel's schema
            assert name in schema.get("properties", {}), (
                f"layout path {path!r}: {advertised[topic]} has no field {name!r}")
            schema = schema["properties"][name]


def test_microrig_run_serves_the_live_view_by_default_on_loopback() -> None:
    """End to end: `microrig run` on the simulated rig serves the view (the config's [foxglove],
    on by default; here on a free loopback port through $MICRORIG_FOXGLOVE), a real client
    subscribes to /scene and one camera and decodes their frames while b moves."""
    import os
    import subprocess
    import sys

    from tests.reliability.test_load_zenoh import wait_ready
    from tests.telemetry.fakes import free_endpoint

    repo = Path(__file__).resolve().parents[2]
    ep = free_endpoint()
    port = int(free_endpoint().rsplit(":", 1)[1])
    env = {**os.environ, "PYTHONPATH": str(repo), "MICRORIG_FOXGLOVE": f"127.0.0.1:{port}"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "daemon", "run", "--duration", "120", "--listen", ep,
         "--goal", "1619 1314 -500 um"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=repo, env=env,
    )
    try:
        wait_ready(ep, proc)
        client = Client(port)
        try:
            client.handshake({"/scene", "/camera/i/image"}, timeout=20.0)
            client.subscribe("/scene", "/camera/i/image")
            got = client.messages(3.0)
        finally:
            client.close()
    finally:
        proc.terminate()
        proc.wait(30)
    scenes = [json.loads(payload) for topic, _, _, payload in got if topic == "/scene"]
    images = [payload for topic, _, _, payload in got if topic == "/camera/i/image"]
    assert len(scenes) >= 10, f"{len(scenes)} scene messages in 3 s"
    assert images and json.loads(images[-1])["format"] in ("jpeg", "png")
    assert all(entity["cylinders"] for scene in scenes[-3:] for entity in scene["entities"]), scenes[-1]
