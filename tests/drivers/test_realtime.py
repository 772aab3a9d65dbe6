"""drivers.realtime.request_fifo: the one SCHED_FIFO request (stage workers, cameras, the loop)."""

from __future__ import annotations

import os
import threading

import pytest

from drivers import realtime


def test_not_requested_asks_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*_: object) -> None:
        raise AssertionError("sched_setscheduler called without a priority")

    monkeypatch.setattr(os, "sched_setscheduler", boom, raising=False)
    assert realtime.request_fifo(None) == "normal priority (not requested)"


@pytest.mark.parametrize(
    ("error_type_only", "why"),
    [(False, "PermissionError(1, 'Operation not permitted')"), (True, "PermissionError")],
)
def test_refused_says_why(monkeypatch: pytest.MonkeyPatch, error_type_only: bool, why: str) -> None:
    asked: list[tuple[int, int, int]] = []

    def refuse(tid: int, policy: int, param: os.sched_param) -> None:
        asked.append((tid, policy, param.sched_priority))
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    got = realtime.request_fifo(42, error_type_only=error_type_only)
    assert got == f"normal priority (SCHED_FIFO 42 not permitted: {why})"
    # The calling thread only, never the process (pid 0 would be the whole process's main thread).
    assert asked == [(threading.get_native_id(), os.SCHED_FIFO, 42)]


def test_granted(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", lambda *_: None)
    assert realtime.request_fifo(7) == "SCHED_FIFO 7"


def test_not_linux(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delattr(os, "sched_setscheduler")
    assert realtime.request_fifo(3).startswith("normal priority (SCHED_FIFO 3 not permitted: AttributeError(")
