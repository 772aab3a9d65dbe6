"""Frame-to-frame tracking of one cylinder in one view, and of one cylinder in 3-D.

A tracker refines from its previous observation (one caliper pass); at start-up, after a
rejection or when told to, it runs the coarse search (near the predicted position if one is
given, keeping only blobs of the expected direction and width) and refines in two passes.
Every rejection is typed (:class:`~daemon.vision.types.VisionRejectedError`) and drops the track.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from daemon.vision.camera_model import CameraModel
from daemon.vision.coarse import coarse_search
from daemon.vision.extract import ExtractParams, Prior, prior_from, refine, refit_end
from daemon.vision.reconstruct import (
    MAX_RESIDUAL_PX,
    MIN_CONDITIONING,
    cap_px,
    expected_width_px,
    reconstruct,
)
from daemon.vision.types import CylinderObservation, CylinderPose3D, RejectReason, VisionRejectedError


@dataclass(frozen=True)
class TrackLimits:
    """Plausibility limits between consecutive frames (50 Hz) and against the known size."""

    max_jump_px: float = 40.0  #: end displacement per frame, px
    max_turn: float = math.radians(3.0)  #: axis angle change per frame, rad
    width_tolerance: float = 0.04  #: relative apparent-width mismatch
    max_jump_m: float = 150e-6  #: 3-D end displacement per frame, m
    max_turn_3d: float = math.radians(3.0)


def _angle_diff(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


class ViewTracker:
    """One cylinder in one camera."""

    def __init__(
        self,
        half_width_px: float | None = None,
        expected_angle: float | None = None,
        params: ExtractParams | None = None,
        limits: TrackLimits | None = None,
    ) -> None:
        self.half_width_px = half_width_px
        self.expected_angle = expected_angle
        self.params = params or ExtractParams()
        self.limits = limits or TrackLimits()
        self.last: CylinderObservation | None = None
        self.coarse_searches = 0

    def reset(self) -> None:
        self.last = None

    def update(
        self, image: np.ndarray, offset: tuple[int, int] = (0, 0), predicted: Prior | None = None
    ) -> CylinderObservation:
        try:
            return self._update(image, offset, predicted)
        except VisionRejectedError:
            self.last = None
            raise

    def _update(
        self, image: np.ndarray, offset: tuple[int, int], predicted: Prior | None
    ) -> CylinderObservation:
        if self.last is not None:
            obs = refine(image, prior_from(self.last), self.params, offset=offset)
            self._check_jump(obs, self.last)
        else:
            self.coarse_searches += 1
            exp = predicted.angle if predicted is not None else self.expected_angle
            cands = coarse_search(
                image,
                offset=offset,
                half_width_px=self.half_width_px,
                expected_angle=exp,
                near_px=predicted.end_px if predicted is not None else None,
            )
            if not cands:
                raise VisionRejectedError(
                    RejectReason.NOT_FOUND, "no cylinder of the expected direction and width"
                )
            obs = refine(image, cands[0].prior, self.params, offset=offset)
            if predicted is not None:
                self._check_jump(obs, None, predicted)
        if self.half_width_px and abs(0.5 * obs.width_px - self.half_width_px) > (
            self.limits.width_tolerance * self.half_width_px
        ):
            raise VisionRejectedError(
                RejectReason.WIDTH_MISMATCH,
                f"apparent width {obs.width_px:.1f} px, expected {2 * self.half_width_px:.1f} px",
            )
        self.last = obs
        return obs

    def _check_jump(
        self, obs: CylinderObservation, last: CylinderObservation | None, predicted: Prior | None = None
    ) -> None:
        ref_end = last.end_px if last is not None else predicted.end_px
        ref_angle = last.angle if last is not None else predicted.angle
        jump = math.hypot(float(obs.end_px[0]) - float(ref_end[0]), float(obs.end_px[1]) - float(ref_end[1]))
        if jump > self.limits.max_jump_px:
            raise VisionRejectedError(RejectReason.POSE_JUMP, f"end moved {jump:.1f} px in one frame")
        turn = _angle_diff(obs.angle, ref_angle)
        if turn > self.limits.max_turn:
            raise VisionRejectedError(
                RejectReason.POSE_JUMP, f"axis turned {math.degrees(turn):.2f} deg in one frame"
            )


class StereoTracker:
    """One cylinder (known diameter) in two or more calibrated views -> 3-D pose per frame."""

    def __init__(
        self,
        name: str,
        cameras: Sequence[CameraModel],
        diameter: float,
        *,
        expected_angles: Sequence[float | None] | None = None,
        params: ExtractParams | None = None,
        limits: TrackLimits | None = None,
        min_conditioning: float = MIN_CONDITIONING,
        max_residual_px: float = MAX_RESIDUAL_PX,
    ) -> None:
        if len(cameras) < 2:
            raise ValueError(f"cylinder {name!r}: needs at least two views")
        self.name = name
        self.cameras = tuple(cameras)
        self.radius = 0.5 * diameter
        self.limits = limits or TrackLimits()
        exp = list(expected_angles) if expected_angles is not None else [None] * len(cameras)
        # Half-width from the calibration: the apparent width of a 985 um part, ignoring the
        # (second-order) dependence on the axis direction.
        self.views = [
            ViewTracker(self.radius * cam.pixels_per_metre(), e, params, self.limits)
            for cam, e in zip(self.cameras, exp, strict=True)
        ]
        self.min_conditioning = min_conditioning
        self.max_residual_px = max_residual_px
        self.last: CylinderPose3D | None = None
        self.last_observations: list[CylinderObservation] = []

    def reset(self) -> None:
        self.last = None
        for v in self.views:
            v.reset()

    def update(
        self,
        images: Sequence[np.ndarray],
        offsets: Sequence[tuple[int, int]] | None = None,
        predicted: CylinderPose3D | None = None,
    ) -> CylinderPose3D:
        """Track in every view, reconstruct, re-fit the ends with the 3-D cap size, reconstruct
        again. Raises VisionRejectedError (the track is dropped) on any implausible measurement."""
        offs = list(offsets) if offsets is not None else [(0, 0)] * len(images)
        try:
            pred_priors: list[Prior | None] = [None] * len(self.cameras)
            if predicted is not None:
                pred_priors = [self._prior_for(cam, predicted) for cam in self.cameras]
            obs = [
                v.update(img, off, pp)
                for v, img, off, pp in zip(self.views, images, offs, pred_priors, strict=True)
            ]
            first = reconstruct(
                self.cameras,
                obs,
                min_conditioning=self.min_conditioning,
                max_residual_px=10 * self.max_residual_px,
            )
            refit = [
                refit_end(o, cap_px(cam, first.axis, self.radius))
                for o, cam in zip(obs, self.cameras, strict=True)
            ]
            for o, cam in zip(refit, self.cameras, strict=True):
                exp_w = expected_width_px(cam, first.axis, self.radius)
                if abs(o.width_px - exp_w) > self.limits.width_tolerance * exp_w:
                    raise VisionRejectedError(
                        RejectReason.WIDTH_MISMATCH,
                        f"camera {cam.name}: width {o.width_px:.1f} px, expected {exp_w:.1f} px",
                    )
            pose = reconstruct(
                self.cameras,
                refit,
                min_conditioning=self.min_conditioning,
                max_residual_px=self.max_residual_px,
            )
            if self.last is not None:
                d = (pose.end - self.last.end).tolist()
                jump = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
                if jump > self.limits.max_jump_m:
                    raise VisionRejectedError(
                        RejectReason.POSE_JUMP, f"end moved {jump * 1e6:.0f} um in one frame"
                    )
                a, b = pose.axis.tolist(), self.last.axis.tolist()
                cos_turn = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
                turn = math.acos(max(-1.0, min(1.0, cos_turn)))
                if turn > self.limits.max_turn_3d:
                    raise VisionRejectedError(
                        RejectReason.POSE_JUMP, f"axis turned {math.degrees(turn):.2f} deg"
                    )
        except VisionRejectedError:
            self.reset()
            raise
        self.last = pose
        self.last_observations = refit
        return pose

    def _prior_for(self, cam: CameraModel, pose: CylinderPose3D) -> Prior:
        e = cam.project(pose.end)
        u = cam.project_direction(pose.axis)
        return Prior(
            (float(e[0]), float(e[1])),
            math.atan2(u[1], u[0]),
            self.radius * cam.pixels_per_metre(),
            cap_px(cam, pose.axis, self.radius),
            1.5,
            8.0,
        )
