"""Drivers fed arbitrary reply bytes through the real serial link: identification and polling
either succeed or raise a typed ``DeviceError`` — never another exception, never a hang."""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import DeviceError
from drivers.registry import create_stage_controller
from sim_backends.emulators import LineEmulator, register_url, unregister_url
from sim_backends.motion import AxisDynamics, SimAxis
from tests.depth import examples
from tests.drivers.emulated_stage import axis_configs

_names = itertools.count()
_DYN = AxisDynamics(max_velocity=1.0, max_acceleration=1.0, step=1e-6, hard_min=-1.0, hard_max=1.0)


class Scripted(LineEmulator):
    """Answers every command with the next scripted raw reply (bytes sent as they are)."""

    def __init__(self, rx_terminator: bytes, replies: list[bytes]) -> None:
        super().__init__({1: SimAxis("1", _DYN), 2: SimAxis("2", _DYN)})
        self.rx_terminator = rx_terminator
        self.tx_terminator = b""
        self._replies = itertools.cycle(replies or [b""])

    def feed(self, data: bytes) -> list[bytes]:
        with self.lock:
            self._inbuf += data
            return [next(self._replies) for _ in self._split()]

    def handle(self, command: str) -> list[str]:  # not used: feed() answers raw bytes
        return []


replies = st.lists(
    st.one_of(
        st.binary(max_size=40),
        st.sampled_from([b"OK\r\n", b"NG\r\n", b"0\r", b"66\r", b"SURUGA,DS102,0,VER4.00\r", b"V1.10\r\n"]),
        st.text(alphabet="0123456789+-., KXLMWBR\r\n", max_size=40).map(str.encode),
    ),
    min_size=1,
    max_size=6,
)

RX = {"suruga-ds102": b"\r", "sigma-shot": b"\r\n", "micos-corvus": b" "}


def _exercise(driver: str, script: list[bytes]) -> None:
    name = f"fuzz-{next(_names)}"
    url = register_url(name, Scripted(RX[driver], script))
    ctl = create_stage_controller(driver, url, axis_configs(driver), timeout=0.02)
    try:
        ctl._do_open()
        for step in (ctl._do_identify, lambda: ctl._do_poll("a"), lambda: ctl._do_poll("b")):
            try:
                step()
            except DeviceError:
                pass
    finally:
        ctl._do_close()
        unregister_url(name)


@settings(max_examples=examples(40), deadline=None)
@given(replies)
def test_ds102_driver_survives_any_reply(script):
    _exercise("suruga-ds102", script)


@settings(max_examples=examples(40), deadline=None)
@given(replies)
def test_shot_driver_survives_any_reply(script):
    _exercise("sigma-shot", script)


@settings(max_examples=examples(40), deadline=None)
@given(replies)
def test_corvus_driver_survives_any_reply(script):
    _exercise("micos-corvus", script)
