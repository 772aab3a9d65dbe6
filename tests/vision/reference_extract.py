"""The pure-numpy caliper pass of :mod:`daemon.vision.extract` as it was before the compiled
kernel (``daemon/vision/_extract_kernel.py``): the reference the kernel is tested against
(``test_extract_kernel.py``). Same formulas, numpy on small arrays; the erf and gap fits are
numba as they were then (the daemon's now accumulate the normal equations in scalars).

Two changes make it deterministic, so that it can be compared to 1e-9: the dot products
(``a @ b``, BLAS, whose summation order depends on the CPU's OpenBLAS kernel) are numpy sums of
the products (``np.sum``'s pairwise order, which the kernel reproduces), and the level planes'
``np.linalg.lstsq`` (LAPACK SVD) are the normal equations, solved by elimination. Mathematically
the same; the last bits differ, and through a coarse prior's second pass (whose calipers sit
where the first put them, and whose erf fits on noisy profiles need not converge in 14 steps)
such differences grew to ~1e-9 px: the original numpy pass was reproducible only to that across
machines. The verbatim original is in the history of this file."""

from __future__ import annotations

import math

import numba
import numpy as np

from daemon.vision.edges import INV_SQRT_2PI, SQRT2, _solve, sample_bilinear
from daemon.vision.extract import ExtractParams, Prior, _accept, _full_scale
from daemon.vision.types import CylinderObservation, Quality, RejectReason, VisionRejectedError


def median(values: np.ndarray) -> float:
    """Median of a 1-D array, as ``np.median`` gives it (NaN if any element is NaN or the array
    is empty), by sorting: the old pass's helper."""
    s = np.sort(np.asarray(values, dtype=float).ravel())
    n = len(s)
    if n == 0 or math.isnan(s[-1]):
        return math.nan
    h = n // 2
    if n % 2:
        return float(s[h])
    return float((s[h - 1] + s[h]) / 2.0)


@numba.njit(cache=True)
def fit_erf_edges(
    profiles: np.ndarray,
    x0_init: np.ndarray,
    s_init: np.ndarray,
    dark: np.ndarray,
    bright: np.ndarray,
    fit_levels: bool,
    s_max: float,
) -> np.ndarray:
    """Fit the erf edge to each profile (rows of ``profiles``, dark side first).

    Args:
        profiles: (P, n) grey levels sampled 1 px apart.
        x0_init, s_init: (P,) starting edge position (samples) and blur sigma.
        dark, bright: (P,) starting (or, with ``fit_levels`` False, fixed) levels.
        fit_levels: fit D and B too (4 parameters) or only x0 and s.
        s_max: largest sigma accepted (samples).

    Returns:
        (P, 6): x0, s, D, B, rms residual, ok (1.0/0.0).
    """
    P, n = profiles.shape
    out = np.zeros((P, 6))
    A = np.zeros((4, 4))
    g = np.zeros(4)
    for p in range(P):
        x0 = x0_init[p]
        s = max(s_init[p], 0.4)
        D = dark[p]
        B = bright[p]
        ok = False
        rms = 0.0
        npar = 4 if fit_levels else 2
        lam = 1e-3
        for _it in range(14):
            half = 3.5 * s + 2.0
            lo = max(0, int(math.floor(x0 - half)))
            hi = min(n - 1, int(math.ceil(x0 + half)))
            if hi - lo + 1 < npar + 3:
                break
            for i in range(4):
                g[i] = 0.0
                for k in range(4):
                    A[i, k] = 0.0
            sse = 0.0
            amp = B - D
            for i in range(lo, hi + 1):
                z = (i - x0) / s
                Phi = 0.5 * math.erfc(-z / SQRT2)
                phi = INV_SQRT_2PI * math.exp(-0.5 * z * z)
                r = profiles[p, i] - (D + amp * Phi)
                sse += r * r
                j0 = -amp * phi / s
                j1 = -amp * phi * z / s
                jac = (j0, j1, 1.0 - Phi, Phi)
                for a in range(npar):
                    g[a] += jac[a] * r
                    for b in range(npar):
                        A[a, b] += jac[a] * jac[b]
            for a in range(npar):
                A[a, a] *= 1.0 + lam
            if not _solve(A, g, npar):
                break
            step0 = max(-2.0 * s, min(2.0 * s, g[0]))
            x0 += step0
            s = max(0.3, min(s_max * 1.5, s + max(-0.5 * s, min(0.5 * s, g[1]))))
            if fit_levels:
                D += g[2]
                B += g[3]
            rms = math.sqrt(sse / (hi - lo + 1))
            if abs(step0) < 1e-5 and abs(g[1]) < 1e-4:
                ok = True
                break
        else:
            ok = True
        if not (0.0 <= x0 <= n - 1) or s > s_max or (B - D) <= 0.0:
            ok = False
        out[p, 0] = x0
        out[p, 1] = s
        out[p, 2] = D
        out[p, 3] = B
        out[p, 4] = rms
        out[p, 5] = 1.0 if ok else 0.0
    return out


@numba.njit(cache=True)
def fit_gap_edges(
    profiles: np.ndarray,
    x0_init: np.ndarray,
    x1_init: np.ndarray,
    s_init: np.ndarray,
    dark: np.ndarray,
    bright: np.ndarray,
    s_max: float,
) -> np.ndarray:
    """Fit a bright gap between two dark parts, ``I = D + (B - D) (Phi((x-x0)/s0) - Phi((x-x1)/s1))``
    with fixed levels: the end of one part facing the end of the mating part a few pixels away,
    where both blurred edges fall in one profile. Returns (P, 6): x0, s0, x1, s1, rms, ok."""
    P, n = profiles.shape
    out = np.zeros((P, 6))
    A = np.zeros((4, 4))
    g = np.zeros(4)
    for p in range(P):
        x0 = x0_init[p]
        x1 = x1_init[p]
        s0 = max(s_init[p], 0.4)
        s1 = s0
        D = dark[p]
        amp = bright[p] - dark[p]
        ok = False
        rms = 0.0
        lam = 1e-3
        for _it in range(20):
            lo = max(0, int(math.floor(x0 - 3.5 * s0 - 2.0)))
            hi = min(n - 1, int(math.ceil(x1 + 3.5 * s1 + 2.0)))
            if hi - lo + 1 < 8:
                break
            for i in range(4):
                g[i] = 0.0
                for k in range(4):
                    A[i, k] = 0.0
            sse = 0.0
            for i in range(lo, hi + 1):
                z0 = (i - x0) / s0
                z1 = (i - x1) / s1
                P0 = 0.5 * math.erfc(-z0 / SQRT2)
                P1 = 0.5 * math.erfc(-z1 / SQRT2)
                f0 = INV_SQRT_2PI * math.exp(-0.5 * z0 * z0)
                f1 = INV_SQRT_2PI * math.exp(-0.5 * z1 * z1)
                r = profiles[p, i] - (D + amp * (P0 - P1))
                sse += r * r
                jac = (-amp * f0 / s0, -amp * f0 * z0 / s0, amp * f1 / s1, amp * f1 * z1 / s1)
                for a in range(4):
                    g[a] += jac[a] * r
                    for b in range(4):
                        A[a, b] += jac[a] * jac[b]
            for a in range(4):
                A[a, a] *= 1.0 + lam
            if not _solve(A, g, 4):
                break
            st0 = max(-s0, min(s0, g[0]))
            st2 = max(-s1, min(s1, g[2]))
            x0 += st0
            s0 = max(0.3, min(s_max * 1.5, s0 + max(-0.5 * s0, min(0.5 * s0, g[1]))))
            x1 += st2
            s1 = max(0.3, min(s_max * 1.5, s1 + max(-0.5 * s1, min(0.5 * s1, g[3]))))
            rms = math.sqrt(sse / (hi - lo + 1))
            if abs(st0) < 1e-5 and abs(st2) < 1e-5 and abs(g[1]) < 1e-4 and abs(g[3]) < 1e-4:
                ok = True
                break
        if not (0.0 <= x0 < x1 <= n - 1) or s0 > s_max:
            ok = False
        out[p, 0] = x0
        out[p, 1] = s0
        out[p, 2] = x1
        out[p, 3] = s1
        out[p, 4] = rms
        out[p, 5] = 1.0 if ok else 0.0
    return out


def linear_crossings(profiles: np.ndarray, dark: np.ndarray, bright: np.ndarray) -> np.ndarray:
    """First 50 % crossing per profile by linear interpolation (samples; NaN if none): the
    starting point of the erf fit."""
    level = 0.5 * (dark + bright)[:, None]
    above = profiles >= level
    first = np.argmax(above, axis=1)
    valid = above.any(axis=1) & (first > 0)
    idx = np.clip(first, 1, profiles.shape[1] - 1)
    rows = np.arange(profiles.shape[0])
    y0 = profiles[rows, idx - 1]
    y1 = profiles[rows, idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (level[:, 0] - y0) / (y1 - y0)
    x = idx - 1 + np.clip(frac, 0.0, 1.0)
    return np.where(valid, x, np.nan)


def falling_crossings(
    profiles: np.ndarray, start: np.ndarray, dark: np.ndarray, bright: np.ndarray
) -> np.ndarray:
    """First 50 % crossing back to dark after sample ``start`` per profile (NaN if none)."""
    level = 0.5 * (dark + bright)[:, None]
    idx = np.arange(profiles.shape[1])[None, :]
    below = (profiles < level) & (idx > np.nan_to_num(start, nan=1e9)[:, None] + 1)
    first = np.argmax(below, axis=1)
    valid = below.any(axis=1)
    rows = np.arange(profiles.shape[0])
    i1 = np.clip(first, 1, profiles.shape[1] - 1)
    y0 = profiles[rows, i1 - 1]
    y1 = profiles[rows, i1]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (y0 - level[:, 0]) / (y0 - y1)
    x = i1 - 1 + np.clip(frac, 0.0, 1.0)
    return np.where(valid, x, np.nan)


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
        mx = np.where(pos, np.sum(wp * x) / sp, np.sum(wn * x) / sn)
        my = np.where(pos, np.sum(wp * y) / sp, np.sum(wn * y) / sn)
        dx, dy = x - mx, y - my
        sxx, syy, sxy = np.sum(w * (dx * dx)), np.sum(w * (dy * dy)), np.sum(w * (dx * dy))
        theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # principal (long) direction
        direction = np.array([math.cos(theta), math.sin(theta)])
        if direction[0] * ref_dir[0] + direction[1] * ref_dir[1] < 0:
            direction = -direction
        n = np.array([-direction[1], direction[0]])
        proj = x * n[0] + y * n[1]
        c_pos = float(np.sum(wp * proj) / sp)
        c_neg = float(np.sum(wn * proj) / sn)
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


def _plane_fit(rel: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Least-squares (c0, c1, c2) of v = c0 + c1 rel_x + c2 rel_y (rel centred): the normal
    equations, solved by Gaussian elimination with partial pivoting."""
    x, y = rel[:, 0].copy(), rel[:, 1].copy()
    one = np.ones(len(v))
    cols = (one, x, y)
    A = np.array([[np.sum(p * q) for q in cols] for p in cols])
    b = np.array([np.sum(p * v) for p in cols])
    for i in range(3):
        piv = i + int(np.argmax(np.abs(A[i:, i])))
        if abs(A[piv, i]) < 1e-300:
            return np.array([np.sum(v) / len(v), 0.0, 0.0])
        A[[i, piv]], b[[i, piv]] = A[[piv, i]], b[[piv, i]]
        for r in range(i + 1, 3):
            f = A[r, i] / A[i, i]
            A[r, i:] -= f * A[i, i:]
            b[r] -= f * b[i]
    for i in range(2, -1, -1):
        acc = b[i]
        for c in range(i + 1, 3):
            acc -= A[i, c] * b[c]
        b[i] = acc / A[i, i]
    return b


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
    centre = np.array([np.sum(side_at[:, 0].copy()), np.sum(side_at[:, 1].copy())]) / len(side_at)
    cd = _plane_fit(side_at - centre, side_dark)
    cb = _plane_fit(side_at - centre, side_bright)
    rel = pts - centre
    D = cd[0] + rel[..., 0] * cd[1] + rel[..., 1] * cd[2]
    B = cb[0] + rel[..., 0] * cb[1] + rel[..., 1] * cb[2]
    m = len(profiles)
    return (profiles - D) / np.maximum(B - D, 1e-9), np.zeros(m), np.ones(m)


def reference_one_pass(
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
    origin = end + (c_mid - (n_new[0] * end[0] + n_new[1] * end[1])) * n_new
    rel = end_pts - origin
    t_e = rel[:, 0] * direction[0] + rel[:, 1] * direction[1]
    s_e = rel[:, 0] * n_new[0] + rel[:, 1] * n_new[1]
    root = np.sqrt(np.clip(1.0 - (s_e / hw_new) ** 2, 0.0, 1.0))
    w_e = np.ones(len(t_e))
    for _ in range(4):
        if known_cap_px is None:
            # Weighted least squares of t = t_c - b root: 2x2 normal equations.
            w2 = w_e * w_e
            s0, s1, s2 = float(w2.sum()), float(np.sum(w2 * root)), float(np.sum(w2 * (root * root)))
            r0, r1 = float(np.sum(w2 * t_e)), float(np.sum(w2 * (t_e * root)))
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


def reference_refine(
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
    obs, nxt = reference_one_pass(image, off, prior, p, known_cap_px, scale)
    # A prior from the previous frame is close enough for one pass (the calipers meet straight
    # edges obliquely but still on the edge); coarse priors get the second, re-centred pass.
    passes = 1 if prior.uncertainty_px <= 3.0 else p.passes
    for _ in range(passes - 1):
        obs, nxt = reference_one_pass(image, off, nxt, p, known_cap_px, scale)
    return _accept(obs, p, scale)
