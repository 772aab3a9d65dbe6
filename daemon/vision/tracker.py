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
from daemon.vision.types import (
    CylinderObservation,
    CylinderPose3D,
    HiddenInViewsError,
    RejectReason,
    VisionRejectedError,
)

#: A view that lost a part the other views still track runs a coarse search (costly: a few ms)
#: on every this-many-th frame, a single caliper pass where the part should be on the others.
HIDDEN_SEARCH_EVERY = 5
#: A pose predicted for a part hidden in some views must project within this of what each view
#: that still sees it measures (end-disk centre, m in the stage frame; image axis angle, rad):
#: ~1.5 px of the default (2x2-binned) views, a fifth of the 50 um hard minimum separation.
CONFIRM_OFFSET_M = 10e-6
CONFIRM_TURN = math.radians(0.3)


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
        self, image: np.ndarray, offset: tuple[float, float] = (0, 0), predicted: Prior | None = None
    ) -> CylinderObservation:
        try:
            return self._update(image, offset, predicted)
        except VisionRejectedError:
            self.last = None
            raise

    def _update(
        self, image: np.ndarray, offset: tuple[float, float], predicted: Prior | None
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
        return self._accept(obs)

    def search_near(self, image: np.ndarray, offset: tuple[float, float], near: Prior) -> CylinderObservation:
        """A coarse search keeping the part of ``near``'s direction closest to it, with no jump
        limit (the part may have moved far while it was hidden here; the other views and the
        3-D consistency check judge it)."""
        try:
            self.coarse_searches += 1
            cands = coarse_search(
                image,
                offset=offset,
                half_width_px=self.half_width_px,
                expected_angle=near.angle,
                near_px=near.end_px,
            )
            if not cands:
                raise VisionRejectedError(
                    RejectReason.NOT_FOUND, "no cylinder of the expected direction and width"
                )
            return self._accept(refine(image, cands[0].prior, self.params, offset=offset))
        except VisionRejectedError:
            self.last = None
            raise

    def reacquire(self, image: np.ndarray, offset: tuple[float, float], prior: Prior) -> CylinderObservation:
        """One caliper pass at ``prior`` (where the part should be), no coarse search: the cheap
        retry of a view that lost a part the other views still track."""
        try:
            obs = refine(image, prior, self.params, offset=offset)
            self._check_jump(obs, None, prior)
            return self._accept(obs)
        except VisionRejectedError:
            self.last = None
            raise

    def _accept(self, obs: CylinderObservation) -> CylinderObservation:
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
        self._hidden_frames = 0
        self._reacquired: list[int] = []  # views found again this frame after hiding

    def reset(self) -> None:
        self.last = None
        self._hidden_frames = 0
        for v in self.views:
            v.reset()

    def update(
        self,
        images: Sequence[np.ndarray],
        offsets: Sequence[tuple[float, float]] | None = None,
        predicted: CylinderPose3D | None = None,
    ) -> CylinderPose3D:
        """Track in every view, reconstruct, re-fit the ends with the 3-D cap size, reconstruct
        again. Raises VisionRejectedError (the track is dropped) on any implausible measurement.

        A part lost in some views but still tracked in the others (the mating part passing in
        front of it, say) raises :class:`HiddenInViewsError` instead and keeps the track: the
        last full pose and the views that still see the part. Each frame a hidden view retries
        with one caliper pass where the last full pose projects, and every
        ``HIDDEN_SEARCH_EVERY``-th frame with a coarse search near it (the part may have moved
        meanwhile). Lost in every view, the track is dropped."""
        offs = list(offsets) if offsets is not None else [(0, 0)] * len(images)
        try:
            obs = self._observe(images, offs, predicted)
            try:
                pose, refit = self._fit(obs)
            except VisionRejectedError as err:
                if not self._reacquired:
                    raise
                raise self._still_hidden(obs, err) from err
        except HiddenInViewsError:
            raise  # the track stays: the views that still see the part keep theirs
        except VisionRejectedError:
            self.reset()
            raise
        self.last = pose
        self.last_observations = refit
        self._hidden_frames = 0
        return pose

    def _fit(self, obs: list[CylinderObservation]) -> tuple[CylinderPose3D, list[CylinderObservation]]:
        """Reconstruct, re-fit the ends with the 3-D cap size, check widths, reconstruct again,
        check the jump from the last pose (not across a hidden spell: the part moved unseen)."""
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
        if self.last is not None and self._hidden_frames == 0:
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
                raise VisionRejectedError(RejectReason.POSE_JUMP, f"axis turned {math.degrees(turn):.2f} deg")
        return pose, refit

    def _still_hidden(self, obs: list[CylinderObservation], err: VisionRejectedError) -> HiddenInViewsError:
        """A hidden view found something that does not fit the other views (the mating part's
        silhouette, say): it stays hidden, the views tracked all along keep the part."""
        hidden: dict[str, str] = {}
        seen: list[tuple[CameraModel, CylinderObservation]] = []
        for k, (v, cam, o) in enumerate(zip(self.views, self.cameras, obs, strict=True)):
            if k in self._reacquired:
                v.reset()
                hidden[cam.name] = f"found again but {err}"
            else:
                seen.append((cam, o))
        self._hidden_frames += 1
        assert self.last is not None  # a view is only reacquired while the track stays
        return HiddenInViewsError(self.last, hidden, seen)

    def _observe(
        self,
        images: Sequence[np.ndarray],
        offsets: Sequence[tuple[float, float]],
        predicted: CylinderPose3D | None,
    ) -> list[CylinderObservation]:
        """One observation per view, or :class:`HiddenInViewsError` when only some views have one."""
        self._reacquired = []
        if predicted is not None or self.last is None:
            priors = [None if predicted is None else self._prior_for(c, predicted) for c in self.cameras]
            return [
                v.update(img, off, pp)
                for v, img, off, pp in zip(self.views, images, offsets, priors, strict=True)
            ]
        search = self._hidden_frames % HIDDEN_SEARCH_EVERY == HIDDEN_SEARCH_EVERY - 1
        self._reacquired = [k for k, v in enumerate(self.views) if v.last is None]
        obs: list[CylinderObservation | None] = []
        hidden: dict[str, str] = {}
        first_error: VisionRejectedError | None = None
        for v, cam, img, off in zip(self.views, self.cameras, images, offsets, strict=True):
            try:
                if v.last is not None:
                    obs.append(v.update(img, off))
                elif search:
                    obs.append(v.search_near(img, off, self._prior_for(cam, self.last)))
                else:
                    obs.append(v.reacquire(img, off, self._prior_for(cam, self.last)))
            except VisionRejectedError as err:
                obs.append(None)
                hidden[cam.name] = str(err)
                first_error = first_error or err
        if not hidden:
            return obs  # type: ignore[return-value]
        seen = [(cam, o) for cam, o in zip(self.cameras, obs, strict=True) if o is not None]
        if not seen:
            raise first_error  # type: ignore[misc]  # lost everywhere: the track is dropped
        self._hidden_frames += 1
        raise HiddenInViewsError(self.last, hidden, seen)

    def disagreement(
        self,
        seen: Sequence[tuple[CameraModel, CylinderObservation]],
        end: np.ndarray,
        axis: np.ndarray,
        slack_m: float = 0.0,
    ) -> str | None:
        """``None`` when a candidate pose (end-disk centre, m; unit axis; stage frame) projects
        onto what every view in ``seen`` observes within ``CONFIRM_OFFSET_M + slack_m`` and
        ``CONFIRM_TURN``, else which view disagrees and by how much. ``slack_m`` (m, >= 0): how
        far the candidate itself may be off (e.g. stage odometry between two readings)."""
        limit = CONFIRM_OFFSET_M + max(0.0, float(slack_m))
        for cam, obs in seen:
            residual, turn = self._view_residual(cam, obs, end, axis)
            offset_m = math.hypot(float(residual[0]), float(residual[1])) / cam.pixels_per_metre()
            if offset_m > limit or turn > CONFIRM_TURN:
                return (
                    f"camera {cam.name} sees it {offset_m * 1e6:.1f} um and {math.degrees(turn):.2f} deg "
                    f"from there (limits {limit * 1e6:.0f} um, "
                    f"{math.degrees(CONFIRM_TURN):.2f} deg)"
                )
        return None

    def fused_end(
        self, seen: Sequence[tuple[CameraModel, CylinderObservation]], end: np.ndarray, axis: np.ndarray
    ) -> np.ndarray:
        """A candidate end-disk centre (m, stage frame) moved onto what the views in ``seen``
        measure: the least 3-D shift that puts its projection on each view's measured end. With
        one view that shift lies in the view's image plane, so the candidate's depth along
        that view (which the view cannot see) is kept."""
        rows, residuals = [], []
        for cam, obs in seen:
            residual, _ = self._view_residual(cam, obs, end, axis)
            rows.append(cam.J)
            residuals.append(residual)
        J = np.vstack(rows)
        shift = np.linalg.lstsq(J, np.concatenate(residuals), rcond=None)[0]  # minimum norm
        return np.asarray(end, dtype=float) + shift

    def _view_residual(
        self, cam: CameraModel, obs: CylinderObservation, end: np.ndarray, axis: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """(measured minus projected end-disk centre, px; image axis angle difference, rad)."""
        ref = refit_end(obs, cap_px(cam, axis, self.radius))
        e = cam.project(end)
        u = cam.project_direction(axis)
        residual = np.array([float(ref.end_px[0]) - float(e[0]), float(ref.end_px[1]) - float(e[1])])
        return residual, _angle_diff(math.atan2(float(u[1]), float(u[0])), ref.angle)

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
