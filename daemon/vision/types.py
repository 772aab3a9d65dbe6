"""Value types of the vision pipeline: per-view cylinder observations, 3-D poses, rejections.

Image coordinates are full-sensor pixels (u = column rightward, v = row downward, pixel centres
on integers); angles in radians unless a name ends in ``_deg``; 3-D values in the stage frame, m.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # HiddenInViewsError.seen's annotation only
    from daemon.vision.camera_model import CameraModel


class RejectReason(enum.Enum):
    """Why a measurement was not accepted; the daemon holds (does not servo) on any of them."""

    NOT_FOUND = "not_found"  #: coarse search found no matching part
    OUT_OF_VIEW = "out_of_view"  #: the end or its calipers leave the image / ROI
    OCCLUDED = "occluded"  #: too few edge profiles fit (something covers the edges)
    OUT_OF_FOCUS = "out_of_focus"  #: fitted blur beyond the limit
    LOW_CONTRAST = "low_contrast"  #: part/background step too small
    BAD_FIT = "bad_fit"  #: edge-line or end-fit residual too large
    POSE_JUMP = "pose_jump"  #: moved more than plausible since the previous frame
    WIDTH_MISMATCH = "width_mismatch"  #: apparent width differs from the known diameter
    INCONSISTENT_VIEWS = "inconsistent_views"  #: the views disagree beyond the calibration residual
    DEGENERATE = "degenerate"  #: axis (nearly) in the plane of the viewing directions


class VisionRejectedError(Exception):
    """A measurement was rejected; ``reason`` is typed, ``detail`` says by how much."""

    def __init__(self, reason: RejectReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


class DegenerateAxisError(VisionRejectedError):
    """The axis lies (nearly) in the plane of the viewing directions: both views back-project
    it to almost the same plane, so its elevation is unobservable. The end point is still
    triangulated (``end``, m) and ``conditioning`` (0..1) says how close to degenerate."""

    def __init__(self, conditioning: float, end: np.ndarray, limit: float) -> None:
        super().__init__(
            RejectReason.DEGENERATE,
            f"axis conditioning {conditioning:.4f} < {limit}: the axis is within "
            f"~{math.degrees(math.asin(min(1.0, conditioning))):.1f} deg of the plane of "
            "the viewing directions; add a view or tilt the part",
        )
        self.conditioning = conditioning
        self.end = end


class HiddenInViewsError(VisionRejectedError):
    """The part was lost in some views (occluded by the mating part, say) while the others still
    track it. Not a measurement: it carries what is needed to check a pose predicted by other
    means (the stages' travel since ``last``) against the views that still see the part.

    Attributes:
        last: the last pose measured in every view (stage frame, m).
        hidden: camera name -> why that view lost the part.
        seen: (camera, observation) of each view that still tracks it this frame.
    """

    def __init__(
        self,
        last: CylinderPose3D,
        hidden: dict[str, str],
        seen: list[tuple[CameraModel, CylinderObservation]],
    ) -> None:
        lost = "; ".join(f"camera {name}: {why}" for name, why in hidden.items())
        super().__init__(
            RejectReason.OCCLUDED, f"lost in {len(hidden)} of {len(hidden) + len(seen)} views ({lost})"
        )
        self.last = last
        self.hidden = hidden
        self.seen = seen


@dataclass(frozen=True)
class Quality:
    """How trustworthy one per-view measurement is.

    Attributes:
        edge_residual_px: RMS distance of side-edge points from the two fitted lines.
        end_residual_px: RMS residual of the end-outline (ellipse) fit.
        contrast_dn: background minus part grey level (DN of the image).
        blur_px: median fitted edge sigma (focus measure; ~0.8-1 px in focus).
        inlier_fraction: share of caliper profiles whose edge fit converged and was kept.
        score: 0..1 summary (1 = ideal) for display and thresholds.
    """

    edge_residual_px: float
    end_residual_px: float
    contrast_dn: float
    blur_px: float
    inlier_fraction: float

    @property
    def score(self) -> float:
        res = max(self.edge_residual_px, self.end_residual_px)
        s = (
            self.inlier_fraction
            / (1.0 + (res / 0.2) ** 2)
            / (1.0 + (max(self.blur_px - 1.5, 0.0) / 3.0) ** 2)
        )
        return float(max(0.0, min(1.0, s)))


@dataclass(frozen=True)
class CylinderObservation:
    """One cylinder seen in one camera.

    Attributes:
        end_px: projection of the end-disk centre C0, full-sensor px (u, v).
        angle: direction from the free end into the body, atan2(dv, du), rad in (-pi, pi].
        width_px: apparent diameter (distance between the two side lines), px.
        cap_px: semi-minor axis of the end-disk ellipse (px; 0 when the axis is in the image
            plane).
        quality: see :class:`Quality`.
        end_edge_px: (M, 2) the end-outline edge points kept by the fit (full-sensor px), so the
            end can be re-fitted with the cap size from the 3-D axis without resampling.
    """

    end_px: np.ndarray
    angle: float
    width_px: float
    cap_px: float
    quality: Quality
    end_edge_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)

    @property
    def direction(self) -> np.ndarray:
        return np.array([math.cos(self.angle), math.sin(self.angle)])

    @property
    def angle_deg(self) -> float:
        return math.degrees(self.angle)


@dataclass(frozen=True)
class CylinderPose3D:
    """A cylinder's end-disk centre and axis in the stage frame from two or more views.

    Attributes:
        end: end-disk centre C0, m.
        axis: unit vector from the disk into the body.
        residual_px: RMS of the triangulation residual over all image coordinates, px (a 1-d.o.f.
            consistency check with two views).
        conditioning: 0..1; sine of the angle between the back-projected planes (two views).
            Near 0 the axis lies in the plane of the viewing directions and is unobservable.
        axis_residual: RMS of the per-view angle mismatch after the fit, rad (3+ views).
    """

    end: np.ndarray
    axis: np.ndarray
    residual_px: float
    conditioning: float
    axis_residual: float = 0.0
