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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from daemon.vision.edges import (
    falling_crossings,
    fit_erf_edges,
    fit_gap_edges,
    linear_crossings,
    sample_bilinear,
)
from daemon.vision.smallmath import median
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


def _huber_parallel_lines(
    pts: np.ndarray, side: np.ndarray, ref_dir: np.ndarray, iters: int = 4
) -> tuple[np.ndarray, float, float, np.ndarray, np.ndarray]:
    """Two parallel lines through the points of side +1 and side -1 (robust, Huber IRLS).

    Returns (unit direction along ref_dir, offsets c+ and c- along the normal
    n = (-dir_y, dir_x), weights (0 = rejected), residuals)."""
    pos = side == 1
    w = np.ones(len(pts))
    direction = ref_dir / np.linalg.norm(ref_dir)
    res = np.zeros(len(pts))
    c_pos = c_neg = 0.0
    x, y = pts[:, 0], pts[:, 1]
    for _ in range(iters):
        wp = np.where(pos, w, 0.0)
        wn = w - wp
        sp, sn = wp.sum(), wn.sum()
        mx = np.where(pos, (wp @ x) / sp, (wn @ x) / sn)
        my = np.where(pos, (wp @ y) / sp, (wn @ y) / sn)
        dx, dy = x - mx, y - my
        sxx, syy, sxy = w @ (dx * dx), w @ (dy * dy), w @ (dx * dy)
        theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # principal (long) direction
        direction = np.array([math.cos(theta), math.sin(theta)])
        if direction @ ref_dir < 0:
            direction = -direction
        n = np.array([-direction[1], direction[0]])
        proj = pts @ n
        c_pos = float((wp @ proj) / sp)
        c_neg = float((wn @ proj) / sn)
        res = proj - np.where(pos, c_pos, c_neg)
        a = np.abs(res)
        scale = max(1.4826 * float(median(a)), 0.02)
        k = 1.5 * scale
        w = np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))
        w[a > 6.0 * scale] = 0.0  # hard outliers (a jaw or dust on a caliper)
    return direction, c_pos, c_neg, w, res


def _sample(image: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Bilinear samples at (xs, ys), straight from the integer image (no rounding, no copy)."""
    return sample_bilinear(
        image, np.ascontiguousarray(xs, dtype=np.float64), np.ascontiguousarray(ys, dtype=np.float64)
    )


def _end_levels(
    profiles: np.ndarray,
    centre: int,
    pts: np.ndarray,
    side_at: np.ndarray,
    side_dark: np.ndarray,
    side_bright: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """End profiles corrected for a multiplicative illumination gradient along them, and their
    dark and bright levels.

    The part-to-field ratio rho = D/B does not depend on the illumination, so the side profiles
    give it; each end profile's inner (dark) and outer (bright) plateaus then fix the gradient g
    of I(x) = (1 + g x) f(x) along it (x from the expected edge). g and the bright level are
    medians over the profiles whose outer end is bright field (not the mating part); with fewer
    than three such profiles the levels are planes fitted to the side profiles' levels.
    """
    n = profiles.shape[1]
    rho = float(median(side_dark / np.maximum(side_bright, 1e-9)))
    # Plateaus: 5 samples at each end (the profiles reach 4 sigma + 3 px beyond the edge).
    i_in = profiles[:, :5].mean(axis=1)
    i_out = profiles[:, -5:].mean(axis=1)
    x_in, x_out = 2.0 - centre, (n - 3.0) - centre
    mid = 0.5 * (median(side_dark) + median(side_bright))
    # The outer plateau is usable where the profile stays bright after its first rise.
    rise = np.argmax(profiles >= mid, axis=1)
    idx = np.arange(n)[None, :]
    stays = ~np.any((profiles < mid) & (idx > rise[:, None] + 1), axis=1)
    valid = stays & (i_out > mid) & (i_in < mid)
    if np.count_nonzero(valid) >= 3:
        R = i_in[valid] / (rho * i_out[valid])
        g = float(median((1.0 - R) / (R * x_out - x_in)))
        corr = 1.0 + g * (np.arange(n) - centre)
        out = profiles / corr[None, :]
        bright = np.full(len(profiles), float(median(i_out[valid] / (1.0 + g * x_out))))
        return out, rho * bright, bright
    A = np.column_stack([np.ones(len(side_at)), side_at - side_at.mean(axis=0)])
    cd, *_ = np.linalg.lstsq(A, side_dark, rcond=None)
    cb, *_ = np.linalg.lstsq(A, side_bright, rcond=None)
    rel = pts - side_at.mean(axis=0)
    D = cd[0] + rel[..., 0] * cd[1] + rel[..., 1] * cd[2]
    B = cb[0] + rel[..., 0] * cb[1] + rel[..., 1] * cb[2]
    m = len(profiles)
    return (profiles - D) / np.maximum(B - D, 1e-9), np.zeros(m), np.ones(m)


def _one_pass(
    image: np.ndarray,
    offset: np.ndarray,
    prior: Prior,
    p: ExtractParams,
    known_cap_px: float | None,
    scale: float,
) -> tuple[CylinderObservation, Prior]:
    h_img, w_img = image.shape
    hw = prior.half_width_px
    a = np.array([math.cos(prior.angle), math.sin(prior.angle)])
    nrm = np.array([-a[1], a[0]])
    end = np.asarray(prior.end_px, dtype=float) - offset
    W = int(math.ceil(4.0 * prior.blur_px + 3.0 + prior.uncertainty_px))
    xs = np.arange(-W, W + 1, dtype=float)
    # A coarse prior marks the silhouette tip, not the disk centre, and knows nothing of the end
    # ellipse (cap up to ~hw for a steep view): keep the side calipers clear of the cap and
    # reach further into the body with the end calipers.
    coarse = prior.uncertainty_px > 3.0 and known_cap_px is None
    t_lo = max(p.side_t[0], 1.0) if coarse else p.side_t[0]
    extra = int(math.ceil(0.45 * hw)) if coarse else 0
    # Side profiles: inside (dark) -> outside, at +-(hw + x) from the midline.
    ts = np.linspace(t_lo, p.side_t[1], p.n_side) * hw
    t_side = np.concatenate([ts, ts])
    sgn_side = np.concatenate([np.ones(p.n_side), -np.ones(p.n_side)])
    base_side = end + t_side[:, None] * a
    pts_side = base_side[:, None, :] + (sgn_side[:, None] * (hw + xs)[None, :])[:, :, None] * nrm
    # End profiles: inside the body -> beyond the end, centred on the predicted outline.
    W_in = W + extra
    xs_e = np.arange(-W_in, W + 1, dtype=float)
    s_end = np.linspace(-p.end_s, p.end_s, p.n_end) * hw
    b_pred = prior.cap_px if known_cap_px is None else known_cap_px
    t_pred = -b_pred * np.sqrt(np.clip(1.0 - (s_end / hw) ** 2, 0.0, 1.0))
    base_end = end + s_end[:, None] * nrm + t_pred[:, None] * a
    pts_end = base_end[:, None, :] - xs_e[None, :, None] * a

    def _inside(q: np.ndarray) -> np.ndarray:
        ok_x = (q[..., 0] >= 0) & (q[..., 0] <= w_img - 1)
        return (ok_x & (q[..., 1] >= 0) & (q[..., 1] <= h_img - 1)).all(axis=1)

    in_side = _inside(pts_side)
    if not _inside(pts_end).all():
        raise VisionRejectedError(
            RejectReason.OUT_OF_VIEW,
            f"end at ({prior.end_px[0]:.0f}, {prior.end_px[1]:.0f}) px is too close to the image border",
        )
    for sgn in (1, -1):
        if np.count_nonzero(in_side & (sgn_side == sgn)) < p.min_side_profiles:
            raise VisionRejectedError(RejectReason.OUT_OF_VIEW, "too little of the body is in view")
    ps = _sample(image, pts_side[in_side, :, 0], pts_side[in_side, :, 1])
    pe = _sample(image, pts_end[..., 0], pts_end[..., 1])
    # --- side edges (levels fitted per profile) ---
    dark0 = ps[:, :3].mean(axis=1)
    bright0 = ps[:, -3:].mean(axis=1)
    x_lin = linear_crossings(ps, dark0, bright0)
    good_lin = np.isfinite(x_lin)
    x_init = np.where(good_lin, x_lin, W)
    s_init = np.full(len(ps), max(prior.blur_px, 0.6))
    fit = fit_erf_edges(ps, x_init, s_init, dark0, bright0, True, p.max_blur_px * 1.5)
    ok = (fit[:, 5] > 0) & good_lin
    contrast_all = fit[:, 3] - fit[:, 2]
    ok &= contrast_all > 0.5 * p.min_contrast * scale
    if np.count_nonzero(ok) < p.min_side_profiles:
        step = float(median(bright0 - dark0))
        fitted_blur = float(median(fit[good_lin, 1])) if good_lin.any() else 0.0
        if fitted_blur > p.max_blur_px:
            raise VisionRejectedError(
                RejectReason.OUT_OF_FOCUS, f"edge blur sigma ~{fitted_blur:.1f} px > {p.max_blur_px}"
            )
        if step < p.min_contrast * scale:
            raise VisionRejectedError(
                RejectReason.LOW_CONTRAST, f"part-to-field step {step:.1f} of full scale {scale:.0f}"
            )
        raise VisionRejectedError(
            RejectReason.OCCLUDED, f"only {np.count_nonzero(ok)} of {len(ps)} side edge profiles fit"
        )
    t_ok = t_side[in_side][ok]
    sg_ok = sgn_side[in_side][ok]
    offs = fit[ok, 0] - W  # outward offset of the edge from the predicted hw
    edge_pts = end + t_ok[:, None] * a + (sg_ok * (hw + offs))[:, None] * nrm
    for sgn in (1, -1):
        if np.count_nonzero(sg_ok == sgn) < p.min_side_profiles:
            raise VisionRejectedError(RejectReason.OCCLUDED, "one side edge is hidden")
    direction, c_pos, c_neg, wts, res = _huber_parallel_lines(edge_pts, sg_ok, a)
    n_new = np.array([-direction[1], direction[0]])
    kept = wts > 0
    edge_rms = float(np.sqrt(np.mean(res[kept] ** 2)))
    width = abs(c_pos - c_neg)
    hw_new = 0.5 * width
    c_mid = 0.5 * (c_pos + c_neg)
    dark = float(median(fit[ok, 2]))
    bright = float(median(fit[ok, 3]))
    blur = float(median(fit[ok, 1]))
    # --- end outline (levels from the sides) ---
    # Vignetting makes the levels vary across the field (else the end shifts by ~0.1 px at 4 px
    # blur): see _end_levels.
    pe, dk, br = _end_levels(pe, W_in, pts_end, edge_pts[kept], fit[ok, 2][kept], fit[ok, 3][kept])
    x_lin_e = linear_crossings(pe, dk, br)
    good_e = np.isfinite(x_lin_e)
    x_e = np.where(good_e, x_lin_e, W_in)
    fit_e = fit_erf_edges(pe, x_e, np.full(len(pe), blur), dk, br, False, p.max_blur_px * 1.5)
    # Profiles that turn dark again beyond the end see the mating part: fit both edges.
    x_back = falling_crossings(pe, x_e, dk, br)
    gap = good_e & np.isfinite(x_back)
    if gap.any():
        fg = fit_gap_edges(
            pe[gap],
            x_e[gap],
            x_back[gap],
            np.full(int(gap.sum()), blur),
            dk[gap],
            br[gap],
            p.max_blur_px * 1.5,
        )
        fit_e[gap, 0] = fg[:, 0]
        fit_e[gap, 1] = fg[:, 1]
        fit_e[gap, 5] = fg[:, 5]
    ok_e = (fit_e[:, 5] > 0) & good_e
    if np.count_nonzero(ok_e) < max(6, p.n_end // 2):
        raise VisionRejectedError(
            RejectReason.OCCLUDED, f"only {np.count_nonzero(ok_e)} of {len(pe)} end profiles fit"
        )
    end_pts = base_end[ok_e] - (fit_e[ok_e, 0] - W_in)[:, None] * a
    # Frame of the new lines: origin on the midline, nearest to the prior end.
    origin = end + (c_mid - float(n_new @ end)) * n_new
    rel = end_pts - origin
    t_e = rel @ direction
    s_e = rel @ n_new
    root = np.sqrt(np.clip(1.0 - (s_e / hw_new) ** 2, 0.0, 1.0))
    w_e = np.ones(len(t_e))
    for _ in range(4):
        if known_cap_px is None:
            # Weighted least squares of t = t_c - b root: 2x2 normal equations.
            w2 = w_e * w_e
            s0, s1, s2 = float(w2.sum()), float(w2 @ root), float(w2 @ (root * root))
            r0, r1 = float(w2 @ t_e), float(w2 @ (t_e * root))
            det = s0 * s2 - s1 * s1
            if det <= 1e-12 * max(s0 * s2, 1e-300):
                t_c, b = r0 / s0, 0.0
            else:
                t_c = (s2 * r0 - s1 * r1) / det
                b = (s1 * r0 - s0 * r1) / det
        else:
            b = float(known_cap_px)
            t_c = float(np.sum(w_e * (t_e + b * root)) / np.sum(w_e))
        r_e = t_e - (t_c - b * root)
        sc = max(1.4826 * float(median(np.abs(r_e))), 0.03)
        w_e = np.where(np.abs(r_e) <= 1.5 * sc, 1.0, 1.5 * sc / np.maximum(np.abs(r_e), 1e-12))
        w_e[np.abs(r_e) > 6 * sc] = 0.0
    end_rms = float(np.sqrt(np.mean(r_e[w_e > 0] ** 2)))
    new_end = origin + t_c * direction + offset
    n_total = len(ps) + len(pe)
    inliers = (np.count_nonzero(kept) + np.count_nonzero(w_e > 0)) / n_total
    q = Quality(edge_rms, end_rms, bright - dark, blur, inliers)
    obs = CylinderObservation(
        new_end, math.atan2(direction[1], direction[0]), width, max(b, 0.0), q, end_pts[w_e > 0] + offset
    )
    nxt = Prior((float(new_end[0]), float(new_end[1])), obs.angle, hw_new, max(b, 0.0), blur, 2.0)
    return obs, nxt


def refine(
    image: np.ndarray,
    prior: Prior,
    params: ExtractParams | None = None,
    *,
    offset: tuple[int, int] = (0, 0),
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
    off = np.asarray(offset, dtype=float)
    obs, nxt = _one_pass(image, off, prior, p, known_cap_px, scale)
    # A prior from the previous frame is close enough for one pass (the calipers meet straight
    # edges obliquely but still on the edge); coarse priors get the second, re-centred pass.
    passes = 1 if prior.uncertainty_px <= 3.0 else p.passes
    for _ in range(passes - 1):
        obs, nxt = _one_pass(image, off, nxt, p, known_cap_px, scale)
    return _accept(obs, p, scale)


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
    d = obs.direction
    n = np.array([-d[1], d[0]])
    rel = pts - obs.end_px
    t = rel @ d
    s = rel @ n
    root = np.sqrt(np.clip(1.0 - (s / (0.5 * obs.width_px)) ** 2, 0.0, 1.0))
    r = t + cap_px * root
    t_c = float(np.mean(r))
    resid = float(np.sqrt(np.mean((r - t_c) ** 2)))
    q = replace(obs.quality, end_residual_px=resid)
    return replace(obs, end_px=obs.end_px + t_c * d, cap_px=cap_px, quality=q)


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
