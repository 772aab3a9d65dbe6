"""Per-view cylinder extraction: calipers + erf edges + robust lines + end-ellipse fit.

Given a prior (end point, axis angle, half-width; from the previous frame, from the stage
prediction, or from :func:`~daemon.vision.coarse.coarse_search`), one pass when tracking (the
previous frame is close enough) or two passes from a coarse prior, each:

1. 48 side calipers across the two side edges (0.2 to 3 half-widths from the end; from 1 half-
   width for a coarse prior, clear of an unknown end ellipse) and 25 end calipers along the axis
   across the end outline (|s| < 0.8 half-width), sampled bilinearly straight from the image;
2. a subpixel erf edge per profile (:mod:`daemon.vision.edges`). The end profiles use fixed
   levels: the part/field ratio from the side profiles, the illumination gradient and level from
   the profiles' plateaus where they reach bright field; a profile that turns dark again beyond
   the end sees the mating part and is fitted with both edges of the gap;
3. a robust (Huber IRLS) fit of two parallel lines -> angle, midline, width;
4. the end outline t(s) = t_c - b sqrt(1 - (s/hw)^2) (the end disk's ellipse; b = 0 untilted),
   weighted least squares in (t_c, b), or in t_c alone when b is known from the 3-D axis
   (:func:`refit_end`).

Everything the calipers do not touch is ignored, so gripper jaws further up the body and the
mating part beyond the end do not disturb the result. Coordinates: full-sensor pixels; an
image may be an ROI whose top-left pixel is ``offset`` on the sensor.

A pass is one compiled kernel (:func:`daemon.vision._extract_kernel.one_pass`, numba); this
module turns priors and parameters into its arguments, its numbers into observations and its
status into the typed rejection. :func:`warm_up` compiles it (``VisionPoseEstimator`` does so
while configuring).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from daemon.vision import _extract_kernel as k
from daemon.vision.types import CylinderObservation, Quality, RejectReason, VisionRejectedError


@dataclass(frozen=True)
class Prior:
    """Where a cylinder is expected in one view (full-sensor px; angle rad, free end -> body)."""

    end_px: tuple[float, float]
    angle: float
    half_width_px: float
    cap_px: float = 0.0
    blur_px: float = 1.5
    uncertainty_px: float = 8.0  #: how far the edges may be from the prediction


@dataclass(frozen=True)
class ExtractParams:
    """Caliper layout and acceptance limits of :func:`refine`."""

    n_side: int = 24  #: profiles per side
    side_t: tuple[float, float] = (0.2, 3.0)  #: side calipers, half-widths from the end
    n_end: int = 25
    end_s: float = 0.8  #: end calipers span +-end_s half-widths across
    passes: int = 2
    max_blur_px: float = 8.0
    min_contrast: float = 0.12  #: of the image's full scale (0.12 * 255 ~ 31 DN)
    min_inlier_fraction: float = 0.6
    max_edge_residual_px: float = 0.5
    max_end_residual_px: float = 0.8
    min_side_profiles: int = 8


def _full_scale(image: np.ndarray) -> float:
    if image.dtype == np.uint8:
        return 255.0
    if image.dtype == np.uint16:
        top = float(image.max())
        for bits in (10, 12, 14, 16):
            if top <= 2**bits - 1:
                return float(2**bits - 1)
    return float(max(image.max(), 1.0))


def _one_pass(
    image: np.ndarray,
    offset: tuple[float, float],
    prior: Prior,
    p: ExtractParams,
    known_cap_px: float | None,
    scale: float,
) -> tuple[CylinderObservation, Prior]:
    """One caliper pass (compiled: :func:`daemon.vision._extract_kernel.one_pass`) -> the
    observation and the next pass's prior; a failed pass raises its typed rejection."""
    status, info, r, end_pts = k.one_pass(
        image,
        offset[0],
        offset[1],
        float(prior.end_px[0]),
        float(prior.end_px[1]),
        float(prior.angle),
        float(prior.half_width_px),
        float(prior.cap_px),
        float(prior.blur_px),
        float(prior.uncertainty_px),
        known_cap_px is not None,
        0.0 if known_cap_px is None else float(known_cap_px),
        scale,
        p.n_side,
        float(p.side_t[0]),
        float(p.side_t[1]),
        p.n_end,
        float(p.end_s),
        float(p.max_blur_px),
        float(p.min_contrast),
        p.min_side_profiles,
    )
    if status != k.ST_OK:
        raise _rejection(status, info, prior, p, scale)
    q = Quality(
        float(r[k.R_EDGE_RMS]),
        float(r[k.R_END_RMS]),
        float(r[k.R_CONTRAST]),
        float(r[k.R_BLUR]),
        float(r[k.R_INLIERS]),
    )
    angle, cap, blur = float(r[k.R_ANGLE]), float(r[k.R_CAP]), float(r[k.R_BLUR])
    end = (float(r[k.R_END_U]), float(r[k.R_END_V]))
    obs = CylinderObservation(np.array(end), angle, float(r[k.R_WIDTH]), cap, q, end_pts)
    return obs, Prior(end, angle, float(r[k.R_HALF_WIDTH]), cap, blur, 2.0)


def _rejection(status: int, info: np.ndarray, prior: Prior, p: ExtractParams, scale: float) -> Exception:
    """The typed rejection (and the operator's message) of a failed pass."""
    if status == k.ST_END_OUT_OF_VIEW:
        return VisionRejectedError(
            RejectReason.OUT_OF_VIEW,
            f"end at ({prior.end_px[0]:.0f}, {prior.end_px[1]:.0f}) px is too close to the image border",
        )
    if status == k.ST_BODY_OUT_OF_VIEW:
        return VisionRejectedError(RejectReason.OUT_OF_VIEW, "too little of the body is in view")
    if status == k.ST_SIDE_OUT_OF_FOCUS:
        return VisionRejectedError(
            RejectReason.OUT_OF_FOCUS, f"edge blur sigma ~{info[0]:.1f} px > {p.max_blur_px}"
        )
    if status == k.ST_SIDE_LOW_CONTRAST:
        return VisionRejectedError(
            RejectReason.LOW_CONTRAST, f"part-to-field step {info[0]:.1f} of full scale {scale:.0f}"
        )
    if status == k.ST_SIDE_OCCLUDED:
        return VisionRejectedError(
            RejectReason.OCCLUDED, f"only {int(info[0])} of {int(info[1])} side edge profiles fit"
        )
    if status == k.ST_SIDE_HIDDEN:
        return VisionRejectedError(RejectReason.OCCLUDED, "one side edge is hidden")
    if status == k.ST_END_OCCLUDED:
        return VisionRejectedError(
            RejectReason.OCCLUDED, f"only {int(info[0])} of {int(info[1])} end profiles fit"
        )
    raise AssertionError(f"one_pass: unknown status {status}")


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) the pass for the camera image types (uint8, uint16),
    once per process, on a synthetic part: no compilation in the 50 Hz loop's first cycles.
    Cold (a fresh clone) this takes ~20 s; from the cache ~0.3 s."""
    global _warm
    if _warm:
        return
    yy, xx = np.mgrid[0:96, 0:96]
    dark = (np.abs(xx - 48.0) < 12.0) & (yy > 40)  # a part from below, end at row 40
    for dtype, top in ((np.uint8, 200), (np.uint16, 3000)):
        image = np.where(dark, top // 5, top).astype(dtype)
        for cap in (None, 0.0):
            try:
                refine(image, Prior((48.0, 40.0), math.pi / 2, 12.0, uncertainty_px=8.0), known_cap_px=cap)
            except VisionRejectedError:
                pass  # only the compilation matters
    k.refit_end(np.zeros((4, 2)), 0.0, 0.0, 0.0, 1.0, 0.0)
    _warm = True


def refine(
    image: np.ndarray,
    prior: Prior,
    params: ExtractParams | None = None,
    *,
    offset: tuple[float, float] = (0, 0),
    known_cap_px: float | None = None,
) -> CylinderObservation:
    """Measure one cylinder near ``prior`` in ``image`` (2-D, mono; dark part on bright field).

    Raises:
        VisionRejectedError: with the typed reason when the measurement is implausible.
    """
    p = params or ExtractParams()
    if image.ndim != 2:
        raise ValueError(f"image: expected a 2-D mono image, got shape {image.shape}")
    scale = _full_scale(image)
    image = _kernel_image(image)
    off = (float(offset[0]), float(offset[1]))
    obs, nxt = _one_pass(image, off, prior, p, known_cap_px, scale)
    # A prior from the previous frame is close enough for one pass (the calipers meet straight
    # edges obliquely but still on the edge); coarse priors get the second, re-centred pass.
    passes = 1 if prior.uncertainty_px <= 3.0 else p.passes
    for _ in range(passes - 1):
        obs, nxt = _one_pass(image, off, nxt, p, known_cap_px, scale)
    return _accept(obs, p, scale)


def _kernel_image(image: np.ndarray) -> np.ndarray:
    """The image as one of the array types the pass is compiled for (C-contiguous, writeable;
    uint8, uint16 or float64: the samples are the same), so no other type triggers a compile."""
    if image.dtype not in (np.uint8, np.uint16, np.float64):
        return np.ascontiguousarray(image, dtype=np.float64)
    if not (image.flags.c_contiguous and image.flags.writeable):
        return np.array(image, order="C", copy=True)
    return image


def _accept(obs: CylinderObservation, p: ExtractParams, scale: float) -> CylinderObservation:
    q = obs.quality
    if q.contrast_dn < p.min_contrast * scale:
        raise VisionRejectedError(
            RejectReason.LOW_CONTRAST, f"contrast {q.contrast_dn:.1f} of full scale {scale:.0f}"
        )
    if q.blur_px > p.max_blur_px:
        raise VisionRejectedError(
            RejectReason.OUT_OF_FOCUS, f"edge blur sigma {q.blur_px:.2f} px > {p.max_blur_px}"
        )
    if q.inlier_fraction < p.min_inlier_fraction:
        raise VisionRejectedError(
            RejectReason.OCCLUDED, f"only {100 * q.inlier_fraction:.0f} % of the profiles fit"
        )
    if q.edge_residual_px > p.max_edge_residual_px:
        raise VisionRejectedError(RejectReason.BAD_FIT, f"side-edge residual {q.edge_residual_px:.3f} px")
    if q.end_residual_px > p.max_end_residual_px:
        raise VisionRejectedError(RejectReason.BAD_FIT, f"end-outline residual {q.end_residual_px:.3f} px")
    return obs


def refit_end(obs: CylinderObservation, cap_px: float) -> CylinderObservation:
    """Re-fit the end with the cap (end-ellipse semi-minor axis, px) known from the 3-D axis:
    removes the collinearity of the end position and the cap size in the single-view fit."""
    pts = obs.end_edge_px
    if len(pts) < 4:
        return obs
    e = obs.end_px
    t_c, resid = k.refit_end(
        np.ascontiguousarray(pts, dtype=np.float64),
        float(e[0]),
        float(e[1]),
        float(obs.angle),
        0.5 * float(obs.width_px),
        float(cap_px),
    )
    q = obs.quality
    quality = Quality(q.edge_residual_px, resid, q.contrast_dn, q.blur_px, q.inlier_fraction)
    d0, d1 = math.cos(obs.angle), math.sin(obs.angle)
    end = np.array([e[0] + t_c * d0, e[1] + t_c * d1])
    return CylinderObservation(end, obs.angle, obs.width_px, cap_px, quality, obs.end_edge_px)


def prior_from(obs: CylinderObservation, uncertainty_px: float = 3.0) -> Prior:
    """The next frame's prior from this frame's observation."""
    return Prior(
        (float(obs.end_px[0]), float(obs.end_px[1])),
        obs.angle,
        0.5 * obs.width_px,
        obs.cap_px,
        max(obs.quality.blur_px, 0.6),
        uncertainty_px,
    )


def with_uncertainty(prior: Prior, uncertainty_px: float) -> Prior:
    return replace(prior, uncertainty_px=uncertainty_px)
