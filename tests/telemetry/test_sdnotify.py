"""sd_notify against a fake systemd socket (path and abstract ``@`` forms)."""

from __future__ import annotations

import os
import socket

import pytest

from daemon.runtime.sdnotify import (
    SdNotifier,
    SdNotifyError,
    StartupExtender,
    socket_address,
    watchdog_period_s,
)


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _bound(address: str | bytes) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(2.0)
    return sock


def _drain(sock: socket.socket) -> list[str]:
    sock.settimeout(0.05)
    out = []
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except TimeoutError:
        return out


@pytest.fixture(params=["path", "abstract"])
def fake_systemd(request, tmp_path):
    if request.param == "path":
        value = str(tmp_path / "notify.sock")
        sock = _bound(value)
    else:
        value = f"@microrig-test-{os.getpid()}-{id(tmp_path)}"
        sock = _bound(b"\0" + value[1:].encode())
    yield value, sock
    sock.close()


def test_sequence_ready_watchdog_status_stopping(fake_systemd):
    value, sock = fake_systemd
    clock = FakeClock()
    env = {"NOTIFY_SOCKET": value, "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}
    n = SdNotifier(env, clock=clock)
    assert n.enabled and n.watchdog_timeout_s == pytest.approx(2.0)
    assert n.ready("running, 50 Hz")
    assert n.ready() is False  # READY=1 only once, nothing else to say
    assert n.watchdog()
    clock.t += 0.4
    assert n.watchdog() is False  # rate-limited to a quarter of the 2 s timeout
    clock.t += 0.2
    assert n.watchdog()
    assert n.status("hold: stale frame\nfrom cam0")
    assert n.stopping()
    n.close()
    assert _drain(sock) == [
        "READY=1\nSTATUS=running, 50 Hz",
        "WATCHDOG=1",
        "WATCHDOG=1",
        "STATUS=hold: stale frame from cam0",
        "STOPPING=1",
    ]


def test_noop_without_notify_socket():
    n = SdNotifier({}, clock=FakeClock())
    assert not n.enabled
    assert n.ready() is False and n.watchdog() is False and n.status("x") is False
    assert n.sent == 0


def test_watchdog_off_for_other_pid_or_unset(fake_systemd):
    value, sock = fake_systemd
    assert watchdog_period_s({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"}, pid=os.getpid()) is None
    assert watchdog_period_s({}, pid=5) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "nonsense"}, pid=5) is None
    n = SdNotifier({"NOTIFY_SOCKET": value}, clock=FakeClock())
    assert n.watchdog() is False
    assert _drain(sock) == []


def test_addresses_and_bad_socket_value():
    assert socket_address("/run/systemd/notify") == "/run/systemd/notify"
    assert socket_address("@abc") == b"\0abc"
    with pytest.raises(SdNotifyError, match="absolute path"):
        SdNotifier({"NOTIFY_SOCKET": "relative/sock"})
    with pytest.raises(SdNotifyError, match="abstract"):
        socket_address("@")


def test_send_failure_is_counted_not_raised(tmp_path):
    n = SdNotifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")}, clock=FakeClock())
    assert n.ready() is False
    assert n.errors == 1
    with pytest.raises(ValueError, match="KEY=value"):
        n.notify("no equals sign")


def test_extend_timeout_datagram(fake_systemd):
    value, sock = fake_systemd
    n = SdNotifier({"NOTIFY_SOCKET": value}, clock=FakeClock())
    assert n.extend_timeout(30.0, "starting: compiling\nkernels")
    with pytest.raises(ValueError, match="seconds > 0"):
        n.extend_timeout(0)
    n.close()
    assert _drain(sock) == ["EXTEND_TIMEOUT_USEC=30000000\nSTATUS=starting: compiling kernels"]


class SteppingClock:
    """Each read is one second later: the extender's budget counts reads, not wall time."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1.0
        return self.t


def test_startup_extender_until_stopped_and_within_its_budget(fake_systemd):
    value, sock = fake_systemd
    n = SdNotifier({"NOTIFY_SOCKET": value})
    # Budget 2.5 "s" on a clock that steps 1 s per read: exactly two extensions, then it gives up
    # (a start-up that hangs must still end in systemd's timeout).
    ext = StartupExtender(n, interval_s=0.01, step_s=30.0, budget_s=2.5, clock=SteppingClock())
    ext.start("starting: loading")
    ext._thread.join(5)  # noqa: SLF001 - it ends by itself once the budget is spent
    assert not ext._thread.is_alive() and ext.extensions == 2  # noqa: SLF001
    assert _drain(sock) == ["EXTEND_TIMEOUT_USEC=30000000\nSTATUS=starting: loading"] * 2
    # Stopped (READY=1): no more extensions; a phase is still a STATUS= line.
    ext2 = StartupExtender(n, interval_s=0.01, step_s=30.0, budget_s=1e9)
    ext2.start("starting: opening devices")
    ext2.phase("starting: warming up")
    ext2.stop()
    ext2.join()
    sent = ext2.extensions
    assert sent >= 1
    assert "STATUS=starting: warming up" in _drain(sock)
    assert ext2.extensions == sent
    n.close()


def test_startup_extender_is_a_noop_without_systemd():
    ext = StartupExtender(SdNotifier({}))
    ext.start("starting")
    ext.stop()
    ext.join()
    assert ext.extensions == 0 and ext._thread is None  # noqa: SLF001
    with pytest.raises(ValueError, match="interval_s < step_s"):
        StartupExtender(SdNotifier({}), interval_s=30.0, step_s=10.0)
