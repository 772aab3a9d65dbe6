"""Subpixel edges on 1-D profiles: a batched fit of the blurred-step (erf) model.

A back-lit edge blurred by a Gaussian PSF and integrated over pixels is
``I(x) = D + (B - D) Phi((x - x0) / s)`` (dark D at x < x0, bright B beyond). Fitting this model
by Gauss-Newton in a window of +-(3.5 s + 2) samples has no subpixel phase bias, unlike linear or
least-squares crossings (0.1-0.25 px peak to peak at s ~ 1 px); see the vision notes.
Profiles are sampled 1 px apart; x is in samples from the profile's start.
"""

from __future__ import annotations

import math

import numba
import numpy as np

SQRT2 = math.sqrt(2.0)
INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)

# Columns of a row of fit_erf_edges' result (one row per profile). Positions and sigmas are in
# samples (1 px apart) from the profile's start; levels in the profile's grey levels.
ERF_X0 = 0  #: edge position x0 (the 50 % point of the step), samples
ERF_S = 1  #: blur sigma s, samples
ERF_DARK = 2  #: dark level D (before the edge), grey levels
ERF_BRIGHT = 3  #: bright level B (beyond the edge), grey levels
ERF_RMS = 4  #: rms residual of the fit in its window, grey levels
ERF_OK = 5  #: 1.0 if the fit did not fail and 0 <= x0 <= n - 1, s <= s_max, B > D; else 0.0
ERF_COLS = ERF_OK + 1

# Columns of a row of fit_gap_edges' result (units as above).
GAP_X0 = 0  #: rising edge x0 (dark -> bright: the end of the part), samples
GAP_S0 = 1  #: its blur sigma s0, samples
GAP_X1 = 2  #: falling edge x1 (bright -> dark: the mating part), samples
GAP_S1 = 3  #: its blur sigma s1, samples
GAP_RMS = 4  #: rms residual of the fit in its window, grey levels
GAP_OK = 5  #: 1.0 if the fit converged and 0 <= x0 < x1 <= n - 1, s0 <= s_max; else 0.0
GAP_COLS = GAP_OK + 1


@numba.njit(cache=True, nogil=True)
def _solve(A: np.ndarray, b: np.ndarray, n: int) -> bool:
    """In-place Gaussian elimination with partial pivoting on the n x n block; b <- solution."""
    for i in range(n):
        p = i
        for r in range(i + 1, n):
            if abs(A[r, i]) > abs(A[p, i]):
                p = r
        if abs(A[p, i]) < 1e-300:
            return False
        if p != i:
            for k in range(n):
                A[i, k], A[p, k] = A[p, k], A[i, k]
            b[i], b[p] = b[p], b[i]
        for r in range(i + 1, n):
            f = A[r, i] / A[i, i]
            for k in range(i, n):
                A[r, k] -= f * A[i, k]
            b[r] -= f * b[i]
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for k in range(i + 1, n):
            acc -= A[i, k] * b[k]
        b[i] = acc / A[i, i]
    return True


@numba.njit(cache=True, nogil=True)
def _fill(
    A: np.ndarray,
    g: np.ndarray,
    a00: float,
    a01: float,
    a02: float,
    a03: float,
    a11: float,
    a12: float,
    a13: float,
    a22: float,
    a23: float,
    a33: float,
    g0: float,
    g1: float,
    g2: float,
    g3: float,
) -> None:
    """The symmetric 4 x 4 normal matrix and right-hand side from their accumulated sums."""
    A[0, 0], A[0, 1], A[0, 2], A[0, 3] = a00, a01, a02, a03
    A[1, 0], A[1, 1], A[1, 2], A[1, 3] = a01, a11, a12, a13
    A[2, 0], A[2, 1], A[2, 2], A[2, 3] = a02, a12, a22, a23
    A[3, 0], A[3, 1], A[3, 2], A[3, 3] = a03, a13, a23, a33
    g[0], g[1], g[2], g[3] = g0, g1, g2, g3


@numba.njit(cache=True, nogil=True)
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
        (P, ERF_COLS): x0, s, D, B, rms residual, ok (1.0/0.0); columns ``ERF_*``.
    """
    P, n = profiles.shape
    out = np.zeros((P, ERF_COLS))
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
            # Normal equations with scalar accumulators (the matrix is symmetric: the same sums,
            # in the same order, as accumulating every A[a, b], at ~60 % of the cost).
            g0 = g1 = g2 = g3 = 0.0
            a00 = a01 = a02 = a03 = a11 = a12 = a13 = a22 = a23 = a33 = 0.0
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
                g0 += j0 * r
                g1 += j1 * r
                a00 += j0 * j0
                a01 += j0 * j1
                a11 += j1 * j1
                if fit_levels:
                    j2 = 1.0 - Phi
                    g2 += j2 * r
                    g3 += Phi * r
                    a02 += j0 * j2
                    a03 += j0 * Phi
                    a12 += j1 * j2
                    a13 += j1 * Phi
                    a22 += j2 * j2
                    a23 += j2 * Phi
                    a33 += Phi * Phi
            _fill(A, g, a00, a01, a02, a03, a11, a12, a13, a22, a23, a33, g0, g1, g2, g3)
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
        out[p, ERF_X0] = x0
        out[p, ERF_S] = s
        out[p, ERF_DARK] = D
        out[p, ERF_BRIGHT] = B
        out[p, ERF_RMS] = rms
        out[p, ERF_OK] = 1.0 if ok else 0.0
    return out


@numba.njit(cache=True, nogil=True)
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
    where both blurred edges fall in one profile. Returns (P, GAP_COLS): x0, s0, x1, s1, rms,
    ok; columns ``GAP_*``."""
    P, n = profiles.shape
    out = np.zeros((P, GAP_COLS))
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
            g0 = g1 = g2 = g3 = 0.0
            a00 = a01 = a02 = a03 = a11 = a12 = a13 = a22 = a23 = a33 = 0.0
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
                j0 = -amp * f0 / s0
                j1 = -amp * f0 * z0 / s0
                j2 = amp * f1 / s1
                j3 = amp * f1 * z1 / s1
                g0 += j0 * r
                g1 += j1 * r
                g2 += j2 * r
                g3 += j3 * r
                a00 += j0 * j0
                a01 += j0 * j1
                a02 += j0 * j2
                a03 += j0 * j3
                a11 += j1 * j1
                a12 += j1 * j2
                a13 += j1 * j3
                a22 += j2 * j2
                a23 += j2 * j3
                a33 += j3 * j3
            _fill(A, g, a00, a01, a02, a03, a11, a12, a13, a22, a23, a33, g0, g1, g2, g3)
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
        out[p, GAP_X0] = x0
        out[p, GAP_S0] = s0
        out[p, GAP_X1] = x1
        out[p, GAP_S1] = s1
        out[p, GAP_RMS] = rms
        out[p, GAP_OK] = 1.0 if ok else 0.0
    return out


@numba.njit(cache=True, nogil=True)
def _clip01(v: float) -> float:
    """np.clip(v, 0, 1) (NaN stays NaN)."""
    if v < 0.0:
        return 0.0
    if v > 1.0:
        return 1.0
    return v


@numba.njit(cache=True, nogil=True)
def linear_crossing(profile: np.ndarray, dark: float, bright: float) -> float:
    """First 50 % crossing of one profile by linear interpolation (samples; NaN if none or if
    the profile starts above the level): the starting point of the erf fit."""
    level = 0.5 * (dark + bright)
    for j in range(profile.shape[0]):
        if profile[j] >= level:
            if j == 0:
                return math.nan
            y0 = profile[j - 1]
            y1 = profile[j]
            return (j - 1) + _clip01((level - y0) / (y1 - y0))
    return math.nan


@numba.njit(cache=True, nogil=True)
def falling_crossing(profile: np.ndarray, start: float, dark: float, bright: float) -> float:
    """First 50 % crossing of one profile back to dark after sample ``start`` (NaN if none; a
    NaN start finds none)."""
    level = 0.5 * (dark + bright)
    after = 1e9 if math.isnan(start) else start
    n = profile.shape[0]
    for j in range(n):
        if profile[j] < level and j > after + 1:
            i1 = min(max(j, 1), n - 1)
            y0 = profile[i1 - 1]
            y1 = profile[i1]
            return (i1 - 1) + _clip01((y0 - level) / (y0 - y1))
    return math.nan


@numba.njit(cache=True, nogil=True)
def linear_crossings(profiles: np.ndarray, dark: np.ndarray, bright: np.ndarray) -> np.ndarray:
    """:func:`linear_crossing` of every row of ``profiles`` (P, n) with its levels (P,)."""
    out = np.empty(profiles.shape[0])
    for p in range(profiles.shape[0]):
        out[p] = linear_crossing(profiles[p], dark[p], bright[p])
    return out


@numba.njit(cache=True, nogil=True)
def falling_crossings(
    profiles: np.ndarray, start: np.ndarray, dark: np.ndarray, bright: np.ndarray
) -> np.ndarray:
    """:func:`falling_crossing` of every row of ``profiles`` (P, n) after ``start`` (P,)."""
    out = np.empty(profiles.shape[0])
    for p in range(profiles.shape[0]):
        out[p] = falling_crossing(profiles[p], start[p], dark[p], bright[p])
    return out


@numba.njit(cache=True, nogil=True)
def bilinear(image: np.ndarray, x: float, y: float) -> float:
    """Bilinear sample of ``image`` (any integer or float dtype, 2-D) at column x, row y,
    clamped to the image."""
    h, w = image.shape
    x = min(max(x, 0.0), w - 1.000001)
    y = min(max(y, 0.0), h - 1.000001)
    x0 = int(x)
    y0 = int(y)
    fx = x - x0
    fy = y - y0
    top = image[y0, x0] * (1.0 - fx) + image[y0, x0 + 1] * fx
    bot = image[y0 + 1, x0] * (1.0 - fx) + image[y0 + 1, x0 + 1] * fx
    return top * (1.0 - fy) + bot * fy


@numba.njit(cache=True, nogil=True)
def sample_bilinear(image: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` (any integer or float dtype, 2-D) at (xs, ys) (same shape,
    2-D), coordinates clamped to the image: no float copy of the image is made."""
    out = np.empty(xs.shape)
    for i in range(xs.shape[0]):
        for j in range(xs.shape[1]):
            out[i, j] = bilinear(image, xs[i, j], ys[i, j])
    return out
