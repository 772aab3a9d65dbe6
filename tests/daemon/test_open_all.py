"""open_all: every device is tried, one error names each failure, the started ones are closed."""

from __future__ import annotations

import pytest

from daemon.runtime.assemble import RigStartError, open_all
from drivers.errors import DeviceTimeoutError


class Device:
    def __init__(self, name: str, fails: bool) -> None:
        self.name, self.fails, self.active = name, fails, False

    def configure(self) -> None:
        if self.fails:
            raise DeviceTimeoutError(self.name, "no reply within 0.5 s")

    def activate(self) -> None:
        self.active = True


def test_all_or_none_with_every_failure_named() -> None:
    made: dict[str, Device] = {}
    closed: list[str] = []

    def create(name: str) -> Device:
        made[name] = Device(name, fails=name in ("lift", "yaw"))
        return made[name]

    def close_all(started) -> None:
        closed.extend(started)

    with pytest.raises(RigStartError) as info:
        open_all(["upper", "lift", "yaw"], create, lambda n: f"stage {n}", close_all)
    message = str(info.value)
    assert "stage lift: lift: no reply within 0.5 s" in message and "stage yaw:" in message
    assert "upper" not in message and closed == ["upper"]


def test_an_unexpected_error_type_is_not_swallowed() -> None:
    def create(name: str) -> Device:
        raise RuntimeError("a bug")

    with pytest.raises(RuntimeError, match="a bug"):
        open_all(["upper"], create, str, lambda started: None)


def test_all_started_when_none_fails() -> None:
    started = open_all(["a", "b"], lambda n: Device(n, False), str, lambda s: None)
    assert list(started) == ["a", "b"] and all(d.active for d in started.values())
