"""The daemon's pose estimator on real images: frames of every camera -> bodies in the stage
frame (:class:`daemon.ports.PoseEstimator`).

One :class:`~daemon.vision.tracker.StereoTracker` per body tracks the end of its first
(enveloping) cylinder in every calibrated view; a body's image direction (free end -> body) is
derived from the calibration: the upper arm's part hangs with its axis along stage +z, the
lower arm's part stands with its axis along -z. Binned frames are measured through the binned
camera models (:mod:`daemon.vision.binning`): one set of trackers per binning. A rejected body
is left out of the measurement and named, with the typed reason, in ``rejected``; the loop then holds.
A body lost in some views only goes to ``occluded`` with its last full pose and a check against
the views that still see it (the loop may carry it on its stages' travel).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from daemon.geometry.types import Body, Cylinder
from daemon.ports import FloatArray, FrameLike, Measurement, OccludedBody, Projection
from daemon.vision.binning import binned_camera, binned_offset
from daemon.vision.camera_model import CameraModel
from daemon.vision.extract import warm_up
from daemon.vision.tracker import StereoTracker
from daemon.vision.types import HiddenInViewsError, VisionRejectedError

#: How much of a part beyond its end must be in view to be measured: the vision needs 8 of its
#: 24 side calipers per side (spread over 0.2-3 half-widths from the end, ExtractParams) inside
#: the image, i.e. ~1.05 half-widths; a little more here. And the margin beyond the outline.
REACH_HALF_WIDTHS = 1.5
FIELD_MARGIN_PX = 24.0

#: A stage-frame 3-vector (m for a point; unit-free for a direction).
Vector = FloatArray | Sequence[float]


@dataclass(frozen=True)
class BodySpec:
    """A body to track: its enveloping cylinder's diameter and length (m) and whether its axis
    (from the end disk into the body) runs along stage +z (upper arm) or -z (lower arm)."""

    name: str
    diameter: float
    length: float = math.inf
    axis_up: bool = True


def image_direction(camera: CameraModel, axis: Sequence[float]) -> float:
    """Image angle (rad, atan2(dv, du)) of a stage-frame direction."""
    u = camera.J @ np.asarray(axis, dtype=float)
    return math.atan2(u[1], u[0])


class VisionPoseEstimator:
    """``estimate(frames)`` with ``frames``: camera name -> :class:`drivers.camera.Frame`."""

    def __init__(self, cameras: Sequence[CameraModel], bodies: Sequence[BodySpec]) -> None:
        if len(cameras) < 2:
            raise ValueError(f"pose estimation needs two or more calibrated cameras, got {len(cameras)}")
        self.cameras = tuple(cameras)
        self.bodies = tuple(bodies)
        # Compile the caliper pass now (while configuring), not in the loop's first cycles.
        warm_up()
        self._trackers: dict[tuple[int, ...], dict[str, StereoTracker]] = {}
        self.trackers = self._trackers_for(tuple((1, 1) for _ in self.cameras))
        #: camera name -> (x0, y0, x1, y1) of its latest frame on the full sensor (px)
        self._fields: dict[str, tuple[float, float, float, float]] = {}

    def _trackers_for(self, binnings: tuple[tuple[int, int], ...]) -> dict[str, StereoTracker]:
        """The trackers of one combination of per-camera binnings (made on first use)."""
        key = tuple(b for pair in binnings for b in pair)
        if key not in self._trackers:
            cams = [binned_camera(c, b) for c, b in zip(self.cameras, binnings, strict=True)]
            self._trackers[key] = {
                b.name: StereoTracker(
                    b.name,
                    cams,
                    b.diameter,
                    expected_angles=[
                        image_direction(c, (0.0, 0.0, 1.0 if b.axis_up else -1.0)) for c in cams
                    ],
                )
                for b in self.bodies
            }
        return self._trackers[key]

    def reset(self) -> None:
        """Drop every track: the next frames get a coarse search (as after a rejection)."""
        for trackers in self._trackers.values():
            for tracker in trackers.values():
                tracker.reset()

    def projections(self) -> tuple[Projection, ...]:
        """Each calibrated camera's ``project`` (rig frame m -> full-sensor px), in camera order."""
        return tuple(camera.project for camera in self.cameras)

    def field_margin_px(self, body: str, end: Vector, axis: Vector) -> float | None:
        """How far inside the cameras' current fields (ROIs) ``body`` would be with its
        end-disk centre at ``end`` (m, stage frame) and axis ``axis`` (px; negative: out):
        the least, over every view and over the end and the body the side calipers need
        (``REACH_HALF_WIDTHS`` half-widths along the axis), of the image point's distance
        inside the ROI less a half-width plus ``FIELD_MARGIN_PX``. ``None`` before the first
        frames or for a body the vision does not know."""
        found = self._field_margin(body, end, axis)
        return None if found is None else found[0]

    def cannot_measure(self, body: str, end: Vector, axis: Vector) -> str | None:
        """Why ``body`` with its end-disk centre at ``end`` (m, stage frame) and axis ``axis``
        could not be measured in the cameras' current fields, or ``None`` when it could
        (:meth:`field_margin_px` >= 0: a little stricter than the vision itself, never
        looser). A goal that takes the part out of that field would leave the rig holding,
        unable to see it and so unable to move it back. ``None`` too before the first frames."""
        found = self._field_margin(body, end, axis)
        if found is None or found[0] >= 0.0:
            return None
        _, cam, need_px, reach_m = found
        return (
            f"body {body} would leave camera {cam}'s field there (its end and the "
            f"{reach_m * 1e3:.2f} mm of body beyond it must stay {need_px:.0f} px inside the ROI)"
        )

    def _field_margin(self, body: str, end: Vector, axis: Vector) -> tuple[float, str, float, float] | None:
        """(margin px, the view where it is least, the px it needs there, reach m), or None."""
        spec = next((b for b in self.bodies if b.name == body), None)
        if spec is None:
            return None
        e, a = np.asarray(end, dtype=float), np.asarray(axis, dtype=float)
        r = 0.5 * spec.diameter
        worst: tuple[float, str, float, float] | None = None
        for cam in self.cameras:
            field = self._fields.get(cam.name)
            if field is None:
                return None
            x0, y0, x1, y1 = field
            need = r * cam.pixels_per_metre() + FIELD_MARGIN_PX
            for t in np.linspace(0.0, REACH_HALF_WIDTHS * r, 5):
                u, v = cam.project(e + t * a)
                inside = min(u - x0, x1 - u, v - y0, y1 - v) - need
                if worst is None or inside < worst[0]:
                    worst = (float(inside), cam.name, need, REACH_HALF_WIDTHS * r)
        return worst

    def estimate(self, frames: Mapping[str, FrameLike]) -> Measurement:
        missing = [c.name for c in self.cameras if c.name not in frames]
        stamp = min((f.host_timestamp for f in frames.values()), default=0.0)
        if missing:
            return Measurement({}, stamp, (f"no frame from camera {', '.join(missing)}",))
        binnings = tuple((int(bx), int(by)) for bx, by in (frames[c.name].binning for c in self.cameras))
        for c, (bx, by) in zip(self.cameras, binnings, strict=True):
            f = frames[c.name]
            h, w = f.image.shape[:2]
            x0, y0 = (float(v) for v in f.offset)
            self._fields[c.name] = (x0, y0, x0 + w * bx, y0 + h * by)
        trackers = self._trackers_for(binnings)
        images = [frames[c.name].image for c in self.cameras]
        offsets = [
            binned_offset(frames[c.name].offset, b)
            for c, b in zip(self.cameras, binnings, strict=True)
        ]
        bodies: dict[str, Body] = {}
        rejected: list[str] = []
        occluded: dict[str, OccludedBody] = {}
        for spec in self.bodies:
            tracker = trackers[spec.name]
            try:
                pose = tracker.update(images, offsets)
            except HiddenInViewsError as e:
                occluded[spec.name] = _occluded(spec, tracker, e)
                continue
            except VisionRejectedError as e:
                rejected.append(f"body {spec.name}: {e}")
                continue
            bodies[spec.name] = _body(spec, pose.end, pose.axis)
        return Measurement(bodies, stamp, tuple(rejected), occluded)


def _body(spec: BodySpec, end: FloatArray, axis: FloatArray) -> Body:
    return Body(spec.name, (Cylinder(end, axis, spec.length, spec.diameter),))


def _occluded(spec: BodySpec, tracker: StereoTracker, err: HiddenInViewsError) -> OccludedBody:
    """What the loop needs to carry a body hidden in some views: its last full pose, a check of
    a candidate pose against the views that still see it, and the candidate moved onto them."""
    seen = list(err.seen)

    def disagreement(candidate: Body, slack_m: float = 0.0) -> str | None:
        c = candidate.cylinders[0]
        return tracker.disagreement(seen, c.base, c.axis, slack_m)

    def fused(candidate: Body) -> Body:
        c = candidate.cylinders[0]
        return candidate.translated(tracker.fused_end(seen, c.base, c.axis) - c.base)

    return OccludedBody(
        _body(spec, err.last.end, err.last.axis), f"body {spec.name}: {err}", disagreement, fused
    )
