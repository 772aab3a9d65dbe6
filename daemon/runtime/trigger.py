"""The loop's software trigger for real cameras: :meth:`SoftwareTrigger.fire` returns at once
and a worker thread sends each camera's trigger command.

A GenICam ``TriggerSoftware`` is a register write over the control channel (a GVCP or USB3
Vision round trip, about a millisecond, longer on a busy link), which the 50 Hz loop must not
wait for. A fire that finds the previous one still being sent is coalesced (counted in
:attr:`SoftwareTrigger.coalesced`): the cameras then skip one exposure, which the loop sees as
an older frame, not as a burst of late ones. A camera that refuses its trigger is reported by
the next :meth:`fire` (raised there, so the loop turns it into a hazard) and not retried
before then.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from typing import Protocol


class Triggerable(Protocol):
    name: str

    def trigger(self) -> None: ...


class SoftwareTrigger:
    """One trigger line for ``cameras`` (started on construction; :meth:`close`)."""

    def __init__(self, cameras: Mapping[str, Triggerable] | Sequence[Triggerable]) -> None:
        self.cameras = list(cameras.values() if isinstance(cameras, Mapping) else cameras)
        self.fired = 0
        self.coalesced = 0
        self._pending = threading.Event()
        self._busy = False
        self._closed = False
        self._error: BaseException | None = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="microrig-trigger", daemon=True)
        self._thread.start()

    def __call__(self) -> None:
        self.fire()

    def fire(self) -> None:
        """Ask for one exposure of every camera; raises the previous trigger's failure."""
        with self._lock:
            error, self._error = self._error, None
            if self._closed:
                raise RuntimeError("software trigger closed")
            if self._busy or self._pending.is_set():
                self.coalesced += 1
            else:
                self.fired += 1
                self._pending.set()
        if error is not None:
            raise error

    def _run(self) -> None:
        while True:
            self._pending.wait()
            with self._lock:
                if self._closed:
                    return
                self._pending.clear()
                self._busy = True
            try:
                for camera in self.cameras:
                    camera.trigger()
            except Exception as err:  # noqa: BLE001 - handed to the loop by the next fire()
                with self._lock:
                    self._error = err
            finally:
                with self._lock:
                    self._busy = False

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._pending.set()
        self._thread.join(timeout=2.0)
