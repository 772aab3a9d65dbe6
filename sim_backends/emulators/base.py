"""Common machinery of the line-based controller emulators: framing and fault injection."""

from __future__ import annotations

import abc
import collections
import random
import threading
from collections.abc import Mapping
from dataclasses import dataclass

from sim_backends.motion import SimAxis

#: commands kept in ``LineEmulator.received`` (the latest ones; ~70 kB per emulator).
RECEIVED_LOG_SIZE = 1000


@dataclass
class EmulatorFaults:
    """Fault knobs, changeable at any time (read on every command).

    Attributes:
        latency: seconds added before every reply is delivered.
        no_reply: swallow every reply (the host times out).
        garble: replace reply bytes by noise (terminator kept, so the line "arrives"), with at
            least one byte that is not printable ASCII, as a wrong baud rate gives.
        garble_after: if set, garble every reply after the first ``garble_after`` replies
            (a controller that identifies, then garbles).
        truncate: deliver only the first half of each reply, without terminator.
        reject: the controller refuses commands (``NG`` / error code / ``?``, per protocol).
        disconnected: the link is down (URL transport: I/O errors and open fails;
            pty: silence).
        identity: if set, the identity reply is this text (a different device on the port).
    """

    latency: float = 0.0
    no_reply: bool = False
    garble: bool = False
    garble_after: int | None = None
    truncate: bool = False
    reject: bool = False
    disconnected: bool = False
    identity: str | None = None


class LineEmulator(abc.ABC):
    """A controller that reads commands framed by ``rx_terminator`` and writes replies ended
    by ``tx_terminator``. Subclasses implement ``handle(command) -> reply lines``.

    Args:
        axes: controller channel (1-based) -> ``SimAxis``; one pulse is one ``SimAxis`` step.
        faults: fault knobs (a fresh ``EmulatorFaults`` if omitted).
        seed: seeds the garbling noise (deterministic tests).

    ``received`` holds the last ``RECEIVED_LOG_SIZE`` commands (terminator stripped), oldest
    first.
    """

    driver_name: str = ""
    rx_terminator: bytes = b"\r"
    tx_terminator: bytes = b"\r"
    baudrate: int = 9600

    def __init__(
        self, axes: Mapping[int, SimAxis], faults: EmulatorFaults | None = None, seed: int = 0
    ) -> None:
        if not axes:
            raise ValueError(f"{type(self).__name__}: needs at least one axis")
        self.axes: dict[int, SimAxis] = dict(sorted(axes.items()))
        self.faults = faults if faults is not None else EmulatorFaults()
        # The latest commands seen, for tests and debugging; bounded, so that an emulator
        # serving a daemon for days does not grow with it.
        self.received: collections.deque[str] = collections.deque(maxlen=RECEIVED_LOG_SIZE)
        self.lock = threading.RLock()
        self._rng = random.Random(seed)
        self._inbuf = bytearray()
        self._replies = 0  # reply lines produced (for ``faults.garble_after``)

    def feed(self, data: bytes) -> list[bytes]:
        """Bytes from the host -> reply frames to send back (faults applied)."""
        out: list[bytes] = []
        with self.lock:
            self._inbuf += data
            for token in self._split():
                text = token.decode("ascii", errors="replace").strip()
                if not text:
                    continue
                self.received.append(text)
                for line in self.handle(text):
                    frame = self._apply_faults(line.encode("ascii", errors="replace") + self.tx_terminator)
                    if frame:
                        out.append(frame)
        return out

    def reset_input(self) -> None:
        with self.lock:
            self._inbuf.clear()

    def _split(self) -> list[bytes]:
        tokens = []
        while True:
            index = self._inbuf.find(self.rx_terminator)
            if index < 0:
                return tokens
            tokens.append(bytes(self._inbuf[:index]))
            del self._inbuf[: index + len(self.rx_terminator)]

    def _apply_faults(self, frame: bytes) -> bytes:
        f = self.faults
        if f.no_reply or f.disconnected:
            return b""
        self._replies += 1
        if f.garble or (f.garble_after is not None and self._replies > f.garble_after):
            size = max(1, len(frame) - len(self.tx_terminator))
            body = bytearray(self._rng.choice(b"#%&*@^~\x00\xff\x7f") for _ in range(size))
            body[self._rng.randrange(size)] = self._rng.choice(b"\x00\x7f\x80\xe0\xf8\xfe\xff")
            frame = bytes(body) + self.tx_terminator
        if f.truncate:
            frame = frame[: max(1, (len(frame) - len(self.tx_terminator)) // 2)]
        return frame

    def channel_axis(self, channel: int) -> SimAxis | None:
        return self.axes.get(channel)

    @abc.abstractmethod
    def handle(self, command: str) -> list[str]:
        """One command (terminator stripped) -> reply lines (without terminator)."""
