"""Whether each camera's newest frame is fit to measure: the loop's frame-health watchdog.

Per camera and cycle: whether the camera reports a fault (``camera_fault``; a fresh frame from
it is still measured, the fault alone holds the rig), and the first of these its frame shows:

* no frame at all (``no_frame``);
* a stale frame: received more than ``stale_after_s`` ago (``stale_frame``);
* a frozen frame: the same frame (id and device timestamp) for longer than ``stale_after_s``,
  or a sensor that re-sends bit-identical pixels under new ids (a stuck readout) for that long
  (``frozen_frame``).

Pure: no threads, no I/O, no clock. The loop passes each camera's fault and frame with the
cycle's time (s, on the loop's ``time.monotonic()`` clock, as the frames' ``host_timestamp``);
the messages are the loop's hold reasons word for word.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.ports import FrameLike, ImageArray
from daemon.runtime.modes import Hazard

#: Frames with fewer pixels than this (placeholders of the ground-truth sim cameras) carry no
#: image to compare.
MIN_FINGERPRINT_PIXELS = 256


@dataclass(frozen=True)
class FrameVerdict:
    """One camera's frame, judged for one cycle.

    Attributes:
        camera_fault: the camera reports a fault (``camera_fault``), or ``None``.
        problem: why its frame is not measured (``no_frame``, ``stale_frame``,
            ``frozen_frame``), or ``None``: the frame is fit.
    """

    camera_fault: Hazard | None = None
    problem: Hazard | None = None

    @property
    def fit(self) -> bool:
        """Whether the frame may be measured."""
        return self.problem is None

    @property
    def hazards(self) -> tuple[Hazard, ...]:
        """The fault, then the problem (the loop's order of hold reasons)."""
        return tuple(h for h in (self.camera_fault, self.problem) if h is not None)


@dataclass
class _Seen:
    """What one camera last delivered, and since when (loop clock, s)."""

    key: tuple[int, int] | None = None  #: (frame id, device timestamp ns)
    key_since: float = 0.0
    pixels: int | None = None  #: fingerprint of the image
    pixels_since: float = 0.0


class FrameWatchdog:
    """Judges each camera's newest frame once per cycle.

    Args:
        stale_after_s: a frame older than this (s) is stale; the same frame, or the same pixels,
            for longer than this is frozen.
    """

    def __init__(self, stale_after_s: float) -> None:
        self.stale_after_s = stale_after_s
        self._seen: dict[str, _Seen] = {}

    def check(
        self, camera: str, now: float, fault: Exception | None, frame: FrameLike | None
    ) -> FrameVerdict:
        """The verdict on ``camera``'s ``frame`` (``None``: it has none) at loop time ``now`` (s),
        given the ``fault`` it reports. A stale frame leaves what was seen of the camera as it
        was, and so does a frozen one for its pixels: repeats are timed from their first sight."""
        camera_fault = None if fault is None else Hazard("camera_fault", f"camera {camera} fault: {fault}")
        return FrameVerdict(camera_fault, self._problem(camera, now, frame))

    def _problem(self, camera: str, now: float, frame: FrameLike | None) -> Hazard | None:
        if frame is None:
            return Hazard("no_frame", f"no frame from camera {camera}")
        stale = self.stale_after_s
        age = now - float(frame.host_timestamp)
        if age > stale:
            return Hazard("stale_frame", f"stale frame from camera {camera} ({age * 1e3:.0f} ms old)")
        seen = self._seen.setdefault(camera, _Seen())
        key = (int(frame.frame_id), int(frame.device_timestamp_ns))
        if seen.key != key:
            seen.key, seen.key_since = key, now
        elif now - seen.key_since > stale:
            repeated = now - seen.key_since
            return Hazard(
                "frozen_frame",
                f"frozen frame from camera {camera} (frame {key[0]} for {repeated * 1e3:.0f} ms)",
            )
        return self._frozen_pixels(camera, seen, now, frame.image)

    def _frozen_pixels(self, camera: str, seen: _Seen, now: float, image: ImageArray) -> Hazard | None:
        """A sensor that re-sends the same pixels under new frame ids (a stuck readout) is a
        frozen frame too: no two exposures of a real, noisy sensor are bit-identical."""
        fingerprint = pixel_fingerprint(image)
        if fingerprint is None:
            return None
        if seen.pixels != fingerprint:
            seen.pixels, seen.pixels_since = fingerprint, now
            return None
        repeated = now - seen.pixels_since
        if repeated <= self.stale_after_s:
            return None
        return Hazard(
            "frozen_frame",
            f"frozen frame from camera {camera} (identical pixels for {repeated * 1e3:.0f} ms)",
        )


def pixel_fingerprint(image: ImageArray) -> int | None:
    """A cheap hash of ~2000 pixels spread over the image (~10 us), or None without pixels."""
    if not isinstance(image, np.ndarray) or image.size < MIN_FINGERPRINT_PIXELS or image.ndim != 2:
        return None
    h, w = image.shape
    step = max(1, int(math.sqrt(h * w / 2000.0)))
    return hash(image[::step, ::step].tobytes())
