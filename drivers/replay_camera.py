"""A camera that serves the frames of an MCAP recording (format: :mod:`drivers.image_channel`).

``ReplayCamera(path, camera_name, speed=1.0, loop=False)``:

* ``speed`` > 0: frames come out in real time scaled by ``speed`` (2.0 = twice as fast), paced
  by the recorded host timestamps; a consumer slower than that sees the newest frame only.
* ``speed=None``: "as fast as asked" (lock-step): the next recorded frame is released as soon as
  the previous one has been taken by :meth:`grab`, so every frame is seen exactly once.
* trigger mode ``software``: each :meth:`trigger` releases the next recorded frame.
* ``loop=True`` starts again at the end; frame ids and device timestamps keep increasing (each
  pass adds the recording's span), so a loop is not counted as dropped frames. Without ``loop``
  the end of the recording is a :class:`DisconnectedError` fault after the last frame.
* Unlike a device, a replay is not reopened after an error (:meth:`Camera._recovers_from`):
  the end of the recording or a bad message is in the file, and reading it again would serve
  the recording from its start. The fault stays until acquisition restarts (:meth:`rewind`,
  or ``deactivate()`` and ``activate()``).
* Frame ids are the recorded ones, so frames the recorder skipped (it throttles images) count
  as dropped frames of the replay.

ROI and binning are honoured by cropping (and block-averaging, for a binning that is a multiple
of the recorded one); an ROI outside the recorded region raises LimitError. Exposure, gain and
frame rate are stored but do not change the recorded pixels. Deactivating and activating again
resumes where it was; :meth:`rewind` goes back to the first frame.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from drivers.camera import Camera, CameraInfo, CameraSettings, Frame, Roi, TriggerMode
from drivers.compressed_image import decode_image
from drivers.errors import DeviceError, DisconnectedError, LimitError, ProtocolError
from drivers.image_channel import ImageMessageError, topic_for


class ReplayCamera(Camera):
    def __init__(
        self,
        path: str | os.PathLike[str],
        camera_name: str,
        *,
        speed: float | None = 1.0,
        loop: bool = False,
        settings: CameraSettings | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(camera_name, settings)
        if speed is not None and not (speed > 0.0):
            raise ValueError(f"replay speed: expected > 0 or None (lock-step), got {speed!r}")
        self.path = Path(path)
        self.topic = topic_for(camera_name)
        self.speed = speed
        self.loop = loop
        self._clock = clock
        self._file = None
        self._messages: Iterator[Frame] | None = None
        self._pending: Frame | None = None  # read ahead, not yet served
        self._first: Frame | None = None
        self._last: Frame | None = None
        self._span_ids = 0
        self._span_ns = 0
        self._period_s = 0.0
        self._pass = 0
        self._t0_host = 0.0
        self._t0_rec = 0.0
        self._triggers = 0
        self._trigger_event = threading.Event()

    @property
    def device_label(self) -> str:
        return f"replay camera {self.name} ({self.path})"

    # ------------------------------------------------------------------ reading
    def _iter_frames(self, reverse: bool = False) -> Iterator[Frame]:
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        with open(self.path, "rb") as stream:
            try:
                reader = make_reader(stream)
                for schema, _channel, message in reader.iter_messages(topics=[self.topic], reverse=reverse):
                    try:
                        yield decode_image(message.data, schema.name if schema is not None else None)
                    except ImageMessageError as err:
                        raise ProtocolError(
                            self.device_label, f"message at log time {message.log_time} ns: {err}"
                        ) from err
            except McapError as err:
                raise ProtocolError(self.device_label, f"not a readable MCAP file: {err}") from err

    def _scan(self) -> None:
        """First and last frame (the recording's span), read once at open through the MCAP
        index (two messages decoded, however long the recording)."""
        forward, backward = self._iter_frames(), self._iter_frames(reverse=True)
        try:
            first, last = next(forward, None), next(backward, None)
        finally:
            forward.close()  # generators: closing them closes the file
            backward.close()
        if first is None or last is None:
            raise DisconnectedError(self.device_label, f"no messages on topic {self.topic}")
        self._first, self._last = first, last
        self._span_ids = last.frame_id - first.frame_id + 1
        steps = max(self._span_ids - 1, 1)
        period_ns = (last.device_timestamp_ns - first.device_timestamp_ns) // steps
        self._span_ns = last.device_timestamp_ns - first.device_timestamp_ns + period_ns
        self._period_s = (last.host_timestamp - first.host_timestamp) / steps

    def _next_recorded(self) -> Frame | None:
        if self._pending is None:
            assert self._messages is not None
            self._pending = next(self._messages, None)
        return self._pending

    def rewind(self) -> None:
        """Serve from the first frame again (stops and restarts acquisition if running)."""
        with self._lock:
            running = self.acquiring
            self._stop_acquisition()
            self._drop_reader()
            self._messages = self._iter_frames()
            self._pending = None
            self._pass = 0
            self._t0_host = self._clock()
            self._t0_rec = self._first.host_timestamp if self._first else 0.0
            if running:
                self._start_acquisition()

    def _drop_reader(self) -> None:
        if self._messages is not None:
            self._messages.close()  # type: ignore[attr-defined]  (a generator: closes the file)
        self._messages = None
        self._pending = None

    # ------------------------------------------------------------------ Camera hooks
    def _do_open(self) -> tuple[CameraInfo, tuple[int, int]]:
        if not self.path.is_file():
            raise DisconnectedError(self.device_label, "recording file not found")
        self._scan()
        assert self._first is not None
        roi = self._first.roi
        info = CameraInfo("microrig", "replay", self.name, "replay", str(self.path))
        self.rewind()
        return info, (roi.x + roi.width, roi.y + roi.height)

    def _do_close(self) -> None:
        self._drop_reader()

    def _recovers_from(self, error: DeviceError) -> bool:
        return False  # see the module docstring

    def _check_roi(self, roi: Roi, binning: tuple[int, int]) -> None:
        super()._check_roi(roi, binning)
        assert self._first is not None
        recorded = self._first.roi
        if roi.x < recorded.x or roi.y < recorded.y:
            raise LimitError(
                self.device_label,
                f"ROI origin ({roi.x}, {roi.y}) is outside the recorded region starting at "
                f"({recorded.x}, {recorded.y})",
            )

    def _do_apply(self, settings: CameraSettings, changed: frozenset[str]) -> None:
        assert self._first is not None
        rec_h, rec_v = self._first.binning
        if settings.binning[0] % rec_h or settings.binning[1] % rec_v:
            raise LimitError(
                self.device_label,
                f"binning {settings.binning[0]}x{settings.binning[1]} is not a multiple of the "
                f"recorded {rec_h}x{rec_v}",
            )

    def _do_activate(self) -> None:
        self._t0_host = self._clock()
        nxt = self._pending
        self._t0_rec = (
            nxt.host_timestamp if nxt is not None else (self._first.host_timestamp if self._first else 0.0)
        )
        self._triggers = 0

    def _do_deactivate(self) -> None:
        pass

    def _do_trigger(self) -> None:
        with self._cond:
            self._triggers += 1
        self._trigger_event.set()

    def _do_acquire(self, timeout: float) -> Frame | None:
        settings = self.settings
        if settings.trigger is TriggerMode.SOFTWARE:
            if not self._take_trigger(timeout):
                return None
        elif settings.trigger is not TriggerMode.FREE_RUN:
            time.sleep(timeout)  # no hardware line on a recording: nothing ever fires
            return None
        elif self.speed is None:
            with self._cond:
                if not self._cond.wait_for(lambda: self._grabbed == self._slot.received, timeout):
                    return None
        recorded = self._next_recorded()
        if recorded is None:
            if not self.loop:
                raise DisconnectedError(self.device_label, "end of recording")
            assert self._first is not None and self._last is not None
            self._drop_reader()
            self._messages = self._iter_frames()
            self._pass += 1
            # The first frame of the next pass is due one recorded period after the last one.
            last_due = self._t0_host + (self._last.host_timestamp - self._t0_rec) / (self.speed or 1.0)
            self._t0_host = last_due + self._period_s / (self.speed or 1.0)
            self._t0_rec = self._first.host_timestamp
            recorded = self._next_recorded()
            if recorded is None:
                raise DisconnectedError(self.device_label, "recording became empty")
        if settings.trigger is TriggerMode.FREE_RUN and self.speed is not None:
            due = self._t0_host + (recorded.host_timestamp - self._t0_rec) / self.speed
            wait = due - self._clock()
            if wait > timeout:
                time.sleep(timeout)
                return None
            if wait > 0:
                time.sleep(wait)
        self._pending = None
        settings = self.settings  # as they are now, after the wait
        try:
            return self._serve(recorded, settings)
        except LimitError:
            # This frame's region does not hold the ROI (the ROI moved during recording).
            self._report_lost(1, recorded.frame_id + self._pass * self._span_ids)
            return None

    def _take_trigger(self, timeout: float) -> bool:
        if not self._trigger_event.wait(timeout):
            return False
        with self._cond:
            self._triggers -= 1
            if self._triggers <= 0:
                self._triggers = 0
                self._trigger_event.clear()
        return True

    def _serve(self, recorded: Frame, settings: CameraSettings) -> Frame:
        region = recorded.roi
        roi = settings.roi or region
        rec_h, rec_v = recorded.binning
        if not (
            roi.x >= region.x
            and roi.y >= region.y
            and roi.x + roi.width <= region.x + region.width
            and roi.y + roi.height <= region.y + region.height
        ):
            raise LimitError(self.device_label, f"frame {recorded.frame_id} does not cover the ROI")
        if (roi.x - region.x) % rec_h or (roi.y - region.y) % rec_v:
            raise LimitError(self.device_label, "ROI origin is not on the recorded binning grid")
        c0, r0 = (roi.x - region.x) // rec_h, (roi.y - region.y) // rec_v
        image = recorded.image[r0 : r0 + roi.height // rec_v, c0 : c0 + roi.width // rec_h]
        fh, fv = settings.binning[0] // rec_h, settings.binning[1] // rec_v
        if fh > 1 or fv > 1:
            h, w = image.shape[0] // fv, image.shape[1] // fh
            blocks = image[: h * fv, : w * fh].reshape(h, fv, w, fh).astype(np.float64)
            image = np.rint(blocks.mean(axis=(1, 3))).astype(recorded.image.dtype)
        else:
            image = image.copy()
        return Frame(
            image=image,
            frame_id=recorded.frame_id + self._pass * self._span_ids,
            device_timestamp_ns=recorded.device_timestamp_ns + self._pass * self._span_ns,
            host_timestamp=time.monotonic(),
            offset=(roi.x, roi.y),
            binning=settings.binning,
        )
