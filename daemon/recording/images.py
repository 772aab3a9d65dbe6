"""Downsampled camera frames for live telemetry and recordings.

A frame is shrunk by an integer block-average factor so that its larger side is at most
``max_side`` pixels; the factor is folded into ``Frame.binning`` so that the pixel-to-sensor
convention of :mod:`drivers.camera` still holds for the smaller image. It lives with the
recording, the lower of the two layers that use it (the live views of :mod:`daemon.telemetry`
are above it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import replace

import cv2
import numpy as np

from drivers.camera import Frame

#: Where images come from: camera name -> a non-blocking ``latest()`` (``Camera.latest``).
FrameSources = Mapping[str, Callable[[], Frame | None]]


def downsample(frame: Frame, max_side: int | None) -> Frame:
    """``frame`` shrunk so that max(height, width) <= ``max_side`` (``None``: unchanged)."""
    if max_side is None:
        return frame
    if max_side < 1:
        raise ValueError(f"max_side: expected >= 1 pixel, got {max_side}")
    height, width = frame.image.shape
    k = math.ceil(max(height, width) / max_side)
    if k <= 1:
        return frame
    h, w = height // k, width // k
    if h == 0 or w == 0:
        raise ValueError(f"frame {width}x{height} is too thin to shrink by {k}")
    # INTER_AREA with an integer factor is the k x k block mean (OpenCV, off the GIL).
    cropped = np.ascontiguousarray(frame.image[: h * k, : w * k])
    image = cv2.resize(cropped, (w, h), interpolation=cv2.INTER_AREA)
    return replace(frame, image=image, binning=(frame.binning[0] * k, frame.binning[1] * k))


class FrameThrottle:
    """Yields a camera's newest frame at most every ``period_s`` (by the caller's clock) and
    never the same frame twice."""

    def __init__(self, period_s: float) -> None:
        if not period_s > 0:
            raise ValueError(f"image period: expected > 0 s, got {period_s}")
        self.period_s = period_s
        self._last_time: dict[str, float] = {}
        self._last_id: dict[str, int] = {}

    def due(self, camera: str, now: float) -> bool:
        last = self._last_time.get(camera)
        return last is None or now - last >= self.period_s

    def take(self, camera: str, source: Callable[[], Frame | None], now: float) -> Frame | None:
        if not self.due(camera, now):
            return None
        frame = source()
        if frame is None or self._last_id.get(camera) == frame.frame_id:
            return None
        self._last_time[camera] = now
        self._last_id[camera] = frame.frame_id
        return frame
