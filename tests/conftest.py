"""Suite-wide set-up: the hypothesis depth profiles, the numba cache, the real-time group for
pytest-xdist, and the loop-sink fixture the tests share."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.depth import register_profiles

REPO = Path(__file__).resolve().parents[1]

# One known numba cache for the suite and the daemons it starts (inherited by subprocesses), so
# a second run is warm; `make test` exports the same directory. Set before numba is imported.
os.environ.setdefault("NUMBA_CACHE_DIR", str(REPO / ".venv" / "numba-cache"))

register_profiles()

REALTIME_GROUP = "realtime"
# Tests whose assertions are about real time (the loop's period and overruns under a flood or a
# stalled client, an e-stop's latency, the watchdog, frames lost on a loop that keeps its
# period): under `--dist loadgroup` they share one xdist worker, so they never run beside each
# other (only beside ordinary tests, which is load they must tolerate: each measures against its
# own baseline or skips, saying why). Tests that merely run a real daemon and assert outcomes
# (the goal reached, the fault held and named, no collision, a resume refused) are not here:
# load only makes them slower, so they spread over the workers like the rest.
# By module path, so the test files need no edits; a test elsewhere opts in with the marker.
REALTIME_MODULES = (
    "tests/daemon/test_loop_stats.py",
    "tests/deploy/test_notify_daemon.py",
    "tests/reliability/test_load_zenoh.py",
    "tests/reliability/test_query_flood.py",
    "tests/reliability/test_local_estop.py",
    "tests/reliability/test_camera_recovery.py",
    "tests/telemetry/test_foxglove_live.py",
)


# Modules that hold a machine-wide resource for their whole run, each kept on one worker: the
# Aravis tests' fake GigE camera answers on UDP port 3956 of 127.0.0.1, one at a time (a file
# lock), so split over two workers one would sit waiting for the other's module to end.
EXCLUSIVE_MODULES = {
    "tests/drivers/test_aravis_camera.py": "aravis-fake-camera",
}


def _repo_path(item: pytest.Item) -> str | None:
    try:
        return Path(item.path).resolve().relative_to(REPO).as_posix()
    except ValueError:
        return None


def _is_realtime(item: pytest.Item) -> bool:
    return _repo_path(item) in REALTIME_MODULES or item.get_closest_marker(REALTIME_GROUP) is not None


def pytest_configure(config: pytest.Config) -> None:
    # Declared here too, so that a run without pytest-xdist (-p no:xdist) accepts the marker.
    config.addinivalue_line("markers", "xdist_group(name): tests kept on one xdist worker")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if _is_realtime(item):
            item.add_marker(pytest.mark.realtime)
            item.add_marker(pytest.mark.xdist_group(REALTIME_GROUP))
        elif (group := EXCLUSIVE_MODULES.get(_repo_path(item) or "")) is not None:
            item.add_marker(pytest.mark.xdist_group(group))


class CaptureSink:
    """The loop's sink in tests (``offer`` / ``event``, called on the loop thread): keeps every
    snapshot and event. List appends are atomic, so a test thread may read while the loop runs."""

    def __init__(self) -> None:
        self.snapshots: list[Any] = []
        self.events: list[Any] = []

    def offer(self, snapshot: Any) -> None:
        self.snapshots.append(snapshot)

    def event(self, event: Any) -> None:
        self.events.append(event)


@pytest.fixture
def capture_sink() -> CaptureSink:
    """A fresh :class:`CaptureSink`."""
    return CaptureSink()


def own_endpoint_env(directory: str) -> dict[str, str]:
    """The environment entries that give a daemon started now its own live-view port (any free
    one) and its own local e-stop socket in ``directory``: for a module- or session-scoped
    fixture that starts ``microrig run``, which runs before the per-test
    :func:`own_daemon_endpoints` has set them (a short directory: socket paths hold 107 bytes)."""
    return {
        "MICRORIG_FOXGLOVE": "127.0.0.1:0",
        "MICRORIG_ESTOP_SOCKET": os.path.join(directory, "estop.sock"),
    }


@pytest.fixture(autouse=True)
def own_daemon_endpoints(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Every ``microrig run`` a test starts (in process or as a subprocess, which inherits the
    environment) serves its live Foxglove view on a free port and its local e-stop socket in a
    directory of the test's own, so daemons of tests running side by side never collide on
    127.0.0.1:8765 or on the desk's default socket. A test that passes --foxglove or
    --estop-socket chooses for itself. (A short directory: Unix socket paths hold 107 bytes.)"""
    directory = tempfile.mkdtemp(prefix="mr-")
    for name, value in own_endpoint_env(directory).items():
        monkeypatch.setenv(name, value)
    yield
    shutil.rmtree(directory, ignore_errors=True)
