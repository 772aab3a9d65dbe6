"""One whole caliper pass of :func:`daemon.vision.extract.refine`, compiled (numba).

The same steps and formulas as the numpy pass it replaces (kept as the reference in
``tests/vision/reference_extract.py``): caliper points, bilinear profiles, side erf fits, Huber
parallel lines, end levels, end erf/gap fits, end-outline fit. The numpy version spent ~0.35 ms
per pass on dispatch over ~50-element arrays; here a pass costs about what its erf fits cost.

Sums, including those of products, use numpy's pairwise order (:func:`_pwsum`): the pass is bit
for bit the reference's (whose dot products are ``np.sum(a * b)``, not BLAS, whose order depends
on the CPU). No Python objects: the pass returns an integer status (``ST_*``), a few numbers for
the rejection message, the result numbers (``R_*`` indices) and the kept end-outline points;
:mod:`daemon.vision.extract` turns them into the typed rejection or the observation.
Coordinates: pixels of the image (ROI) unless noted.

Compile time (cold cache, ~30 s on a loaded 2-core machine) is mostly :func:`_fit_pass`, which
does not depend on the image type: a further image dtype costs only :func:`_profiles` and the
thin :func:`one_pass` (~3 s).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from daemon.vision.edges import (
    ERF_BRIGHT,
    ERF_DARK,
    ERF_OK,
    ERF_S,
    ERF_X0,
    GAP_OK,
    GAP_S0,
    GAP_X0,
    bilinear,
    falling_crossing,
    fit_erf_edges,
    fit_gap_edges,
    linear_crossing,
)

# Status codes of one_pass (the wrapper maps them to RejectReason and today's messages).
ST_OK = 0
ST_END_OUT_OF_VIEW = 1  #: an end caliper leaves the image
ST_BODY_OUT_OF_VIEW = 2  #: too few side calipers of one side inside the image
ST_SIDE_OUT_OF_FOCUS = 3  #: too few side fits, fitted blur too large (info[0] = blur px)
ST_SIDE_LOW_CONTRAST = 4  #: too few side fits, step too small (info[0] = step DN)
ST_SIDE_OCCLUDED = 5  #: too few side fits (info[0] = fitted, info[1] = profiles)
ST_SIDE_HIDDEN = 6  #: one side has too few fitted edges
ST_END_OCCLUDED = 7  #: too few end fits (info[0] = fitted, info[1] = profiles)

# Result vector of one_pass.
R_END_U, R_END_V = 0, 1  #: end-disk centre, full-sensor px
R_ANGLE = 2  #: rad, atan2 of the fitted direction
R_WIDTH = 3  #: px
R_CAP = 4  #: px, >= 0
R_EDGE_RMS, R_END_RMS, R_CONTRAST, R_BLUR, R_INLIERS = 5, 6, 7, 8, 9
R_HALF_WIDTH = 10  #: px, the next prior's half-width
N_RESULTS = 11

# numpy's error model: a degenerate division gives inf/NaN as in numpy, not an exception.
# nogil: the cameras' acquisition threads (frames for the next cycle) run while vision measures.
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _pwblock(v: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise-sum leaf (n <= 128): 8 running sums, combined pairwise."""
    if n < 8:
        r = -0.0
        for i in range(lo, lo + n):
            r += v[i]
        return r
    r0, r1, r2, r3 = v[lo], v[lo + 1], v[lo + 2], v[lo + 3]
    r4, r5, r6, r7 = v[lo + 4], v[lo + 5], v[lo + 6], v[lo + 7]
    i = 8
    top = n - n % 8
    while i < top:
        r0 += v[lo + i]
        r1 += v[lo + i + 1]
        r2 += v[lo + i + 2]
        r3 += v[lo + i + 3]
        r4 += v[lo + i + 4]
        r5 += v[lo + i + 5]
        r6 += v[lo + i + 6]
        r7 += v[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for k in range(i, n):
        res += v[lo + k]
    return res


@_jit
def _pwsum(v: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise sum of v[lo:lo+n] (the same order, so the same rounding as ``v.sum()``).

    numpy halves (to a multiple of 8) down to leaves of <= 128; the halving runs on an explicit
    stack here because numba's on-disk cache cannot hold recursive functions."""
    if n <= 128:
        return _pwblock(v, lo, n)
    s_lo = np.empty(128, dtype=np.int64)
    s_n = np.empty(128, dtype=np.int64)
    s_join = np.zeros(128, dtype=np.bool_)
    vals = np.empty(128)
    sp = 1
    nv = 0
    s_lo[0], s_n[0], s_join[0] = lo, n, False
    while sp > 0:
        sp -= 1
        l, m, join = s_lo[sp], s_n[sp], s_join[sp]
        if join:
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
        elif m <= 128:
            vals[nv] = _pwblock(v, l, m)
            nv += 1
        else:
            m2 = m // 2
            m2 -= m2 % 8
            s_lo[sp], s_n[sp], s_join[sp] = l, m, True
            s_lo[sp + 1], s_n[sp + 1], s_join[sp + 1] = l + m2, m - m2, False
            s_lo[sp + 2], s_n[sp + 2], s_join[sp + 2] = l, m2, False  # left half first
            sp += 3
    return vals[0]


@_jit
def _sum(v: np.ndarray) -> float:
    return _pwsum(v, 0, v.shape[0])


@_jit
def _sumprod(a: np.ndarray, b: np.ndarray) -> float:
    """``np.sum(a * b)`` (numpy's pairwise order; not BLAS's CPU-dependent ``a @ b``)."""
    prod = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        prod[i] = a[i] * b[i]
    return _sum(prod)


@_jit
def _median(v: np.ndarray) -> float:
    """The value ``np.median`` gives (NaN for an empty array or any NaN). Insertion sort: the
    arrays have ~50 elements, and numba's np.sort costs seconds of compile time."""
    n = v.shape[0]
    if n == 0:
        return math.nan
    s = np.empty(n)
    for i in range(n):
        x = v[i]
        if math.isnan(x):
            return math.nan
        j = i
        while j > 0 and s[j - 1] > x:
            s[j] = s[j - 1]
            j -= 1
        s[j] = x
    h = n // 2
    if n % 2:
        return s[h]
    return (s[h - 1] + s[h]) / 2.0


@_jit
def _linspace(start: float, stop: float, num: int) -> np.ndarray:
    """``np.linspace(start, stop, num)`` value for value (i * step + start, last = stop)."""
    out = np.empty(num)
    div = num - 1
    if div > 0:
        step = (stop - start) / div
        for i in range(num):
            out[i] = float(i) * step + start
        out[num - 1] = stop
    elif num == 1:
        out[0] = start
    return out


@_jit
def _row_means(profiles: np.ndarray, lo: int, k: int) -> np.ndarray:
    """Mean of columns lo .. lo+k-1 of every row (numpy's sequential order for k < 8)."""
    m = profiles.shape[0]
    out = np.empty(m)
    for i in range(m):
        acc = -0.0
        for j in range(lo, lo + k):
            acc += profiles[i, j]
        out[i] = acc / k
    return out


@_jit
def _huber_parallel_lines(
    x: np.ndarray, y: np.ndarray, pos: np.ndarray, ref_x: float, ref_y: float, iters: int
) -> tuple[float, float, float, float, np.ndarray, np.ndarray]:
    """Two parallel lines through the points of side +1 (``pos``) and side -1, Huber IRLS.

    Returns (direction x, y along ref, offsets c+ and c- along n = (-dir_y, dir_x), weights with
    0 = rejected, residuals)."""
    m = x.shape[0]
    w = np.ones(m)
    wp = np.empty(m)
    wn = np.empty(m)
    res = np.zeros(m)
    proj = np.empty(m)
    a = np.empty(m)
    pxx = np.empty(m)
    pyy = np.empty(m)
    pxy = np.empty(m)
    nref = math.sqrt(ref_x * ref_x + ref_y * ref_y)
    dx_, dy_ = ref_x / nref, ref_y / nref
    c_pos = 0.0
    c_neg = 0.0
    for _ in range(iters):
        for i in range(m):
            wp[i] = w[i] if pos[i] else 0.0
            wn[i] = w[i] - wp[i]
        sp = _sum(wp)
        sn = _sum(wn)
        mxp, mxn = _sumprod(wp, x) / sp, _sumprod(wn, x) / sn
        myp, myn = _sumprod(wp, y) / sp, _sumprod(wn, y) / sn
        for i in range(m):
            ddx = x[i] - (mxp if pos[i] else mxn)
            ddy = y[i] - (myp if pos[i] else myn)
            pxx[i] = w[i] * (ddx * ddx)
            pyy[i] = w[i] * (ddy * ddy)
            pxy[i] = w[i] * (ddx * ddy)
        sxx, syy, sxy = _sum(pxx), _sum(pyy), _sum(pxy)
        theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # principal (long) direction
        dx_, dy_ = math.cos(theta), math.sin(theta)
        if dx_ * ref_x + dy_ * ref_y < 0:
            dx_, dy_ = -dx_, -dy_
        n0, n1 = -dy_, dx_
        for i in range(m):
            proj[i] = x[i] * n0 + y[i] * n1
        c_pos = _sumprod(wp, proj) / sp
        c_neg = _sumprod(wn, proj) / sn
        for i in range(m):
            res[i] = proj[i] - (c_pos if pos[i] else c_neg)
            a[i] = abs(res[i])
        scale = max(1.4826 * _median(a), 0.02)
        k = 1.5 * scale
        for i in range(m):
            if a[i] > 6.0 * scale:
                w[i] = 0.0  # hard outliers (a jaw or dust on a caliper)
            elif a[i] <= k:
                w[i] = 1.0
            else:
                w[i] = k / max(a[i], 1e-12)
    return dx_, dy_, c_pos, c_neg, w, res


@_jit
def _end_levels(
    profiles: np.ndarray,
    centre: int,
    px: np.ndarray,
    py: np.ndarray,
    side_x: np.ndarray,
    side_y: np.ndarray,
    side_dark: np.ndarray,
    side_bright: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """End profiles corrected for the illumination gradient along them, and their dark and
    bright levels (see ``extract`` module notes: rho = D/B from the sides, the gradient g and the
    bright level from the plateaus of the profiles that reach bright field, else planes fitted to
    the side levels). ``px``, ``py``: the profiles' sample coordinates."""
    m, n = profiles.shape
    k = side_dark.shape[0]
    ratio = np.empty(k)
    for i in range(k):
        ratio[i] = side_dark[i] / max(side_bright[i], 1e-9)
    rho = _median(ratio)
    i_in = _row_means(profiles, 0, 5)
    i_out = _row_means(profiles, n - 5, 5)
    x_in, x_out = 2.0 - centre, (n - 3.0) - centre
    mid = 0.5 * (_median(side_dark) + _median(side_bright))
    valid = np.zeros(m, dtype=np.bool_)
    nv = 0
    for i in range(m):
        rise = 0
        for j in range(n):
            if profiles[i, j] >= mid:
                rise = j
                break
        stays = True
        for j in range(rise + 2, n):
            if profiles[i, j] < mid:
                stays = False
                break
        if stays and i_out[i] > mid and i_in[i] < mid:
            valid[i] = True
            nv += 1
    out = np.empty((m, n))
    dark = np.empty(m)
    bright = np.empty(m)
    if nv >= 3:
        gs = np.empty(nv)
        bs = np.empty(nv)
        c = 0
        for i in range(m):
            if valid[i]:
                R = i_in[i] / (rho * i_out[i])
                gs[c] = (1.0 - R) / (R * x_out - x_in)
                c += 1
        g = _median(gs)
        c = 0
        for i in range(m):
            if valid[i]:
                bs[c] = i_out[i] / (1.0 + g * x_out)
                c += 1
        b = _median(bs)
        for j in range(n):
            corr = 1.0 + g * float(j - centre)
            for i in range(m):
                out[i, j] = profiles[i, j] / corr
        for i in range(m):
            bright[i] = b
            dark[i] = rho * b
        return out, dark, bright
    # Planes D, B = c0 + c1 dx + c2 dy about the side points' mean, least squares (normal
    # equations of the centred design: the constant column is orthogonal to the others).
    mx = _sum(side_x) / k
    my = _sum(side_y) / k
    cd = _plane_fit(side_x, side_y, mx, my, side_dark)
    cb = _plane_fit(side_x, side_y, mx, my, side_bright)
    for i in range(m):
        for j in range(n):
            rx = px[i, j] - mx
            ry = py[i, j] - my
            D = cd[0] + rx * cd[1] + ry * cd[2]
            B = cb[0] + rx * cb[1] + ry * cb[2]
            out[i, j] = (profiles[i, j] - D) / max(B - D, 1e-9)
        dark[i] = 0.0
        bright[i] = 1.0
    return out, dark, bright


@_jit
def _plane_fit(x: np.ndarray, y: np.ndarray, mx: float, my: float, v: np.ndarray) -> np.ndarray:
    """Least-squares (c0, c1, c2) of v = c0 + c1 (x - mx) + c2 (y - my): normal equations
    (numpy-order sums of products), Gaussian elimination."""
    m = x.shape[0]
    rx = np.empty(m)
    ry = np.empty(m)
    for i in range(m):
        rx[i] = x[i] - mx
        ry[i] = y[i] - my
    one = np.ones(m)
    A = np.empty((3, 3))
    b = np.empty(3)
    A[0, 0] = _sumprod(one, one)
    A[0, 1] = A[1, 0] = _sumprod(one, rx)
    A[0, 2] = A[2, 0] = _sumprod(one, ry)
    A[1, 1] = _sumprod(rx, rx)
    A[1, 2] = A[2, 1] = _sumprod(rx, ry)
    A[2, 2] = _sumprod(ry, ry)
    b[0] = _sumprod(one, v)
    b[1] = _sumprod(rx, v)
    b[2] = _sumprod(ry, v)
    if not _solve3(A, b):
        b[0] = _sum(v) / m
        b[1] = 0.0
        b[2] = 0.0
    return b


@_jit
def _solve3(A: np.ndarray, b: np.ndarray) -> bool:
    """Gaussian elimination with partial pivoting, 3 x 3, in place; b <- solution."""
    for i in range(3):
        p = i
        for r in range(i + 1, 3):
            if abs(A[r, i]) > abs(A[p, i]):
                p = r
        if abs(A[p, i]) < 1e-300:
            return False
        if p != i:
            for c in range(3):
                A[i, c], A[p, c] = A[p, c], A[i, c]
            b[i], b[p] = b[p], b[i]
        for r in range(i + 1, 3):
            f = A[r, i] / A[i, i]
            for c in range(i, 3):
                A[r, c] -= f * A[i, c]
            b[r] -= f * b[i]
    for i in range(2, -1, -1):
        acc = b[i]
        for c in range(i + 1, 3):
            acc -= A[i, c] * b[c]
        b[i] = acc / A[i, i]
    return True


@_jit
def _calipers(
    h_img: int,
    w_img: int,
    e0: float,
    e1: float,
    a0: float,
    a1: float,
    hw: float,
    prior_cap: float,
    prior_blur: float,
    uncertainty: float,
    has_known_cap: bool,
    known_cap: float,
    n_side: int,
    side_t0: float,
    side_t1: float,
    n_end: int,
    end_s: float,
    min_side: int,
):
    """Caliper sample points (image px) around the prior end (e0, e1), direction (a0, a1):
    (status, W, W_in, side x, side y, side profile inside the image, side t, side sign, end x,
    end y, end profile base x, base y)."""
    n0, n1 = -a1, a0
    W = int(math.ceil(4.0 * prior_blur + 3.0 + uncertainty))
    L = 2 * W + 1
    # A coarse prior marks the silhouette tip, not the disk centre, and knows nothing of the end
    # ellipse: keep the side calipers clear of the cap, reach further in with the end calipers.
    coarse = uncertainty > 3.0 and not has_known_cap
    t_lo = max(side_t0, 1.0) if coarse else side_t0
    extra = int(math.ceil(0.45 * hw)) if coarse else 0
    # --- side calipers: inside (dark) -> outside, at +-(hw + x) from the midline ---
    ts = _linspace(t_lo, side_t1, n_side)
    n_all = 2 * n_side
    t_side = np.empty(n_all)
    sgn_side = np.empty(n_all)
    for i in range(n_side):
        t_side[i] = ts[i] * hw
        t_side[n_side + i] = ts[i] * hw
        sgn_side[i] = 1.0
        sgn_side[n_side + i] = -1.0
    sx = np.empty((n_all, L))
    sy = np.empty((n_all, L))
    in_side = np.zeros(n_all, dtype=np.bool_)
    n_in = 0
    n_in_pos = 0
    n_in_neg = 0
    for i in range(n_all):
        b0 = e0 + t_side[i] * a0
        b1 = e1 + t_side[i] * a1
        inside = True
        for j in range(L):
            c = sgn_side[i] * (hw + float(j - W))
            x = b0 + c * n0
            y = b1 + c * n1
            sx[i, j] = x
            sy[i, j] = y
            if not (x >= 0 and x <= w_img - 1 and y >= 0 and y <= h_img - 1):
                inside = False
        in_side[i] = inside
        if inside:
            n_in += 1
            if sgn_side[i] > 0:
                n_in_pos += 1
            else:
                n_in_neg += 1
    # --- end calipers: inside the body -> beyond the end, centred on the predicted outline ---
    W_in = W + extra
    Le = W_in + W + 1
    s_lin = _linspace(-end_s, end_s, n_end)
    b_pred = known_cap if has_known_cap else prior_cap
    base_e0 = np.empty(n_end)
    base_e1 = np.empty(n_end)
    ex = np.empty((n_end, Le))
    ey = np.empty((n_end, Le))
    end_inside = True
    for i in range(n_end):
        s = s_lin[i] * hw
        q = s / hw
        t_pred = -b_pred * math.sqrt(min(max(1.0 - q * q, 0.0), 1.0))
        base_e0[i] = (e0 + s * n0) + t_pred * a0
        base_e1[i] = (e1 + s * n1) + t_pred * a1
        for j in range(Le):
            xe = float(j - W_in)
            x = base_e0[i] - xe * a0
            y = base_e1[i] - xe * a1
            ex[i, j] = x
            ey[i, j] = y
            if not (x >= 0 and x <= w_img - 1 and y >= 0 and y <= h_img - 1):
                end_inside = False
    status = ST_OK
    if not end_inside:
        status = ST_END_OUT_OF_VIEW
    elif n_in_pos < min_side or n_in_neg < min_side:
        status = ST_BODY_OUT_OF_VIEW
    return status, W, W_in, sx, sy, in_side, t_side, sgn_side, ex, ey, base_e0, base_e1


@_jit
def _profiles(
    image: np.ndarray, sx: np.ndarray, sy: np.ndarray, in_side: np.ndarray, ex: np.ndarray, ey: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear side profiles (those inside the image, in order) and end profiles: the only part
    of the pass compiled per image dtype."""
    n_in = 0
    for i in range(in_side.shape[0]):
        if in_side[i]:
            n_in += 1
    L = sx.shape[1]
    ps = np.empty((n_in, L))
    r = 0
    for i in range(in_side.shape[0]):
        if in_side[i]:
            for j in range(L):
                ps[r, j] = bilinear(image, sx[i, j], sy[i, j])
            r += 1
    pe = np.empty(ex.shape)
    for i in range(ex.shape[0]):
        for j in range(ex.shape[1]):
            pe[i, j] = bilinear(image, ex[i, j], ey[i, j])
    return ps, pe


@_jit
def one_pass(
    image: np.ndarray,
    off_u: float,
    off_v: float,
    end_u: float,
    end_v: float,
    angle: float,
    hw: float,
    prior_cap: float,
    prior_blur: float,
    uncertainty: float,
    has_known_cap: bool,
    known_cap: float,
    scale: float,
    n_side: int,
    side_t0: float,
    side_t1: float,
    n_end: int,
    end_s: float,
    max_blur: float,
    min_contrast: float,
    min_side: int,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """One caliper pass around the prior (end at (end_u, end_v) full-sensor px, ``angle`` rad
    free end -> body, half-width ``hw`` px, cap, blur and uncertainty px) in ``image`` whose
    top-left pixel is (off_u, off_v) on the sensor.

    Returns (status, info[2] for the rejection message, results[N_RESULTS] (``R_*``), kept end
    points (M, 2) full-sensor px)."""
    a0, a1 = math.cos(angle), math.sin(angle)
    e0, e1 = end_u - off_u, end_v - off_v
    h_img, w_img = image.shape
    status, W, W_in, sx, sy, in_side, t_side, sgn_side, ex, ey, base_e0, base_e1 = _calipers(
        h_img, w_img, e0, e1, a0, a1, hw, prior_cap, prior_blur, uncertainty, has_known_cap, known_cap,
        n_side, side_t0, side_t1, n_end, end_s, min_side,
    )  # fmt: skip
    if status != ST_OK:
        return status, np.zeros(2), np.zeros(N_RESULTS), np.zeros((0, 2))
    ps, pe = _profiles(image, sx, sy, in_side, ex, ey)
    return _fit_pass(
        ps, pe, ex, ey, W, W_in, in_side, t_side, sgn_side, base_e0, base_e1, e0, e1, a0, a1,
        off_u, off_v, hw, prior_blur, has_known_cap, known_cap, scale, max_blur, min_contrast, min_side,
    )  # fmt: skip


@_jit
def _fit_pass(
    ps: np.ndarray,
    pe: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    W: int,
    W_in: int,
    in_side: np.ndarray,
    t_side: np.ndarray,
    sgn_side: np.ndarray,
    base_e0: np.ndarray,
    base_e1: np.ndarray,
    e0: float,
    e1: float,
    a0: float,
    a1: float,
    off_u: float,
    off_v: float,
    hw: float,
    prior_blur: float,
    has_known_cap: bool,
    known_cap: float,
    scale: float,
    max_blur: float,
    min_contrast: float,
    min_side: int,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """The fits of one pass on its sampled profiles (dtype-independent: compiled once)."""
    info = np.zeros(2)
    result = np.zeros(N_RESULTS)
    none_pts = np.zeros((0, 2))
    n0, n1 = -a1, a0
    n_in, L = ps.shape
    n_end = pe.shape[0]
    t_in = np.empty(n_in)
    sg_in = np.empty(n_in)
    r = 0
    for i in range(in_side.shape[0]):
        if in_side[i]:
            t_in[r] = t_side[i]
            sg_in[r] = sgn_side[i]
            r += 1
    # --- side edges (levels fitted per profile) ---
    dark0 = _row_means(ps, 0, 3)
    bright0 = _row_means(ps, L - 3, 3)
    x_init = np.empty(n_in)
    good_lin = np.zeros(n_in, dtype=np.bool_)
    for i in range(n_in):
        xl = linear_crossing(ps[i], dark0[i], bright0[i])
        good_lin[i] = not math.isnan(xl)
        x_init[i] = xl if good_lin[i] else float(W)
    s_init = np.full(n_in, max(prior_blur, 0.6))
    fit = fit_erf_edges(ps, x_init, s_init, dark0, bright0, True, max_blur * 1.5)
    ok = np.zeros(n_in, dtype=np.bool_)
    n_ok = 0
    n_ok_pos = 0
    for i in range(n_in):
        ok[i] = (
            fit[i, ERF_OK] > 0
            and good_lin[i]
            and (fit[i, ERF_BRIGHT] - fit[i, ERF_DARK]) > 0.5 * min_contrast * scale
        )
        if ok[i]:
            n_ok += 1
            if sg_in[i] == 1.0:
                n_ok_pos += 1
    if n_ok < min_side:
        steps = bright0 - dark0
        step = _median(steps)
        n_good = 0
        for i in range(n_in):
            if good_lin[i]:
                n_good += 1
        fitted_blur = 0.0
        if n_good > 0:
            blurs = np.empty(n_good)
            c = 0
            for i in range(n_in):
                if good_lin[i]:
                    blurs[c] = fit[i, ERF_S]
                    c += 1
            fitted_blur = _median(blurs)
        if fitted_blur > max_blur:
            info[0] = fitted_blur
            return ST_SIDE_OUT_OF_FOCUS, info, result, none_pts
        if step < min_contrast * scale:
            info[0] = step
            return ST_SIDE_LOW_CONTRAST, info, result, none_pts
        info[0] = n_ok
        info[1] = n_in
        return ST_SIDE_OCCLUDED, info, result, none_pts
    if n_ok_pos < min_side or n_ok - n_ok_pos < min_side:
        return ST_SIDE_HIDDEN, info, result, none_pts
    ex_pts = np.empty(n_ok)
    ey_pts = np.empty(n_ok)
    pos = np.empty(n_ok, dtype=np.bool_)
    f_dark = np.empty(n_ok)
    f_bright = np.empty(n_ok)
    f_blur = np.empty(n_ok)
    c = 0
    for i in range(n_in):
        if ok[i]:
            off = fit[i, ERF_X0] - W  # outward offset of the edge from the predicted hw
            cc = sg_in[i] * (hw + off)
            ex_pts[c] = (e0 + t_in[i] * a0) + cc * n0
            ey_pts[c] = (e1 + t_in[i] * a1) + cc * n1
            pos[c] = sg_in[i] == 1.0
            f_dark[c] = fit[i, ERF_DARK]
            f_bright[c] = fit[i, ERF_BRIGHT]
            f_blur[c] = fit[i, ERF_S]
            c += 1
    d0, d1, c_pos, c_neg, wts, res = _huber_parallel_lines(ex_pts, ey_pts, pos, a0, a1, 4)
    nn0, nn1 = -d1, d0
    n_kept = 0
    for i in range(n_ok):
        if wts[i] > 0:
            n_kept += 1
    sq = np.empty(n_kept)
    kx = np.empty(n_kept)
    ky = np.empty(n_kept)
    kd = np.empty(n_kept)
    kb = np.empty(n_kept)
    c = 0
    for i in range(n_ok):
        if wts[i] > 0:
            sq[c] = res[i] * res[i]
            kx[c] = ex_pts[i]
            ky[c] = ey_pts[i]
            kd[c] = f_dark[i]
            kb[c] = f_bright[i]
            c += 1
    edge_rms = math.sqrt(_sum(sq) / n_kept)
    width = abs(c_pos - c_neg)
    hw_new = 0.5 * width
    c_mid = 0.5 * (c_pos + c_neg)
    dark = _median(f_dark)
    bright = _median(f_bright)
    blur = _median(f_blur)
    # --- end outline (levels from the sides; vignetting: see _end_levels) ---
    pe, dk, br = _end_levels(pe, W_in, ex, ey, kx, ky, kd, kb)
    x_e = np.empty(n_end)
    good_e = np.zeros(n_end, dtype=np.bool_)
    for i in range(n_end):
        xl = linear_crossing(pe[i], dk[i], br[i])
        good_e[i] = not math.isnan(xl)
        x_e[i] = xl if good_e[i] else float(W_in)
    fit_e = fit_erf_edges(pe, x_e, np.full(n_end, blur), dk, br, False, max_blur * 1.5)
    # Profiles that turn dark again beyond the end see the mating part: fit both edges.
    x_back = np.empty(n_end)
    gap = np.zeros(n_end, dtype=np.bool_)
    n_gap = 0
    for i in range(n_end):
        x_back[i] = falling_crossing(pe[i], x_e[i], dk[i], br[i])
        gap[i] = good_e[i] and not math.isnan(x_back[i])
        if gap[i]:
            n_gap += 1
    if n_gap > 0:
        gp = np.empty((n_gap, pe.shape[1]))
        g0 = np.empty(n_gap)
        g1 = np.empty(n_gap)
        gd = np.empty(n_gap)
        gb = np.empty(n_gap)
        c = 0
        for i in range(n_end):
            if gap[i]:
                gp[c] = pe[i]
                g0[c] = x_e[i]
                g1[c] = x_back[i]
                gd[c] = dk[i]
                gb[c] = br[i]
                c += 1
        fg = fit_gap_edges(gp, g0, g1, np.full(n_gap, blur), gd, gb, max_blur * 1.5)
        c = 0
        for i in range(n_end):
            if gap[i]:
                fit_e[i, ERF_X0] = fg[c, GAP_X0]  # the gap fit's near edge (levels are fixed in both fits)
                fit_e[i, ERF_S] = fg[c, GAP_S0]
                fit_e[i, ERF_OK] = fg[c, GAP_OK]
                c += 1
    n_ok_e = 0
    for i in range(n_end):
        if fit_e[i, ERF_OK] > 0 and good_e[i]:
            n_ok_e += 1
    if n_ok_e < max(6, n_end // 2):
        info[0] = n_ok_e
        info[1] = n_end
        return ST_END_OCCLUDED, info, result, none_pts
    # Frame of the new lines: origin on the midline, nearest to the prior end.
    sh = c_mid - (nn0 * e0 + nn1 * e1)
    o0, o1 = e0 + sh * nn0, e1 + sh * nn1
    pts_u = np.empty(n_ok_e)
    pts_v = np.empty(n_ok_e)
    t_e = np.empty(n_ok_e)
    root = np.empty(n_ok_e)
    c = 0
    for i in range(n_end):
        if fit_e[i, ERF_OK] > 0 and good_e[i]:
            xe = fit_e[i, ERF_X0] - W_in
            pu = base_e0[i] - xe * a0
            pv = base_e1[i] - xe * a1
            pts_u[c] = pu
            pts_v[c] = pv
            r0_ = pu - o0
            r1_ = pv - o1
            t_e[c] = r0_ * d0 + r1_ * d1
            q = (r0_ * nn0 + r1_ * nn1) / hw_new
            root[c] = math.sqrt(min(max(1.0 - q * q, 0.0), 1.0))
            c += 1
    m = n_ok_e
    root2 = root * root
    t_root = t_e * root
    w_e = np.ones(m)
    w2 = np.empty(m)
    r_e = np.empty(m)
    ar = np.empty(m)
    t_c = 0.0
    b = 0.0
    for _ in range(4):
        if not has_known_cap:
            # Weighted least squares of t = t_c - b root: 2x2 normal equations.
            for i in range(m):
                w2[i] = w_e[i] * w_e[i]
            s0 = _sum(w2)
            s1 = _sumprod(w2, root)
            s2 = _sumprod(w2, root2)
            q0 = _sumprod(w2, t_e)
            q1 = _sumprod(w2, t_root)
            det = s0 * s2 - s1 * s1
            if det <= 1e-12 * max(s0 * s2, 1e-300):
                t_c, b = q0 / s0, 0.0
            else:
                t_c = (s2 * q0 - s1 * q1) / det
                b = (s1 * q0 - s0 * q1) / det
        else:
            b = known_cap
            for i in range(m):
                w2[i] = w_e[i] * (t_e[i] + b * root[i])
            t_c = _sum(w2) / _sum(w_e)
        for i in range(m):
            r_e[i] = t_e[i] - (t_c - b * root[i])
            ar[i] = abs(r_e[i])
        sc = max(1.4826 * _median(ar), 0.03)
        for i in range(m):
            if ar[i] > 6 * sc:
                w_e[i] = 0.0
            elif ar[i] <= 1.5 * sc:
                w_e[i] = 1.0
            else:
                w_e[i] = 1.5 * sc / max(ar[i], 1e-12)
    n_in_e = 0
    for i in range(m):
        if w_e[i] > 0:
            n_in_e += 1
    sq_e = np.empty(n_in_e)
    kept_pts = np.empty((n_in_e, 2))
    c = 0
    for i in range(m):
        if w_e[i] > 0:
            sq_e[c] = r_e[i] * r_e[i]
            kept_pts[c, 0] = pts_u[i] + off_u
            kept_pts[c, 1] = pts_v[i] + off_v
            c += 1
    result[R_END_U] = (o0 + t_c * d0) + off_u
    result[R_END_V] = (o1 + t_c * d1) + off_v
    result[R_ANGLE] = math.atan2(d1, d0)
    result[R_WIDTH] = width
    result[R_CAP] = max(b, 0.0)
    result[R_EDGE_RMS] = edge_rms
    result[R_END_RMS] = math.sqrt(_sum(sq_e) / n_in_e)
    result[R_CONTRAST] = bright - dark
    result[R_BLUR] = blur
    result[R_INLIERS] = (n_kept + n_in_e) / (n_in + n_end)
    result[R_HALF_WIDTH] = hw_new
    return ST_OK, info, result, kept_pts


@_jit
def refit_end(
    pts: np.ndarray, end_u: float, end_v: float, angle: float, half_width: float, cap: float
) -> tuple[float, float]:
    """The end outline t(s) = t_c - cap sqrt(1 - (s/hw)^2) with the cap known, through the kept
    end points (M, 2) about the end (end_u, end_v) along ``angle``: (t_c, rms residual), px."""
    d0, d1 = math.cos(angle), math.sin(angle)
    m = pts.shape[0]
    r = np.empty(m)
    for i in range(m):
        x = pts[i, 0] - end_u
        y = pts[i, 1] - end_v
        q = (x * -d1 + y * d0) / half_width
        r[i] = (x * d0 + y * d1) + cap * math.sqrt(min(max(1.0 - q * q, 0.0), 1.0))
    t_c = _sum(r) / m
    for i in range(m):
        r[i] = (r[i] - t_c) * (r[i] - t_c)
    return t_c, math.sqrt(_sum(r) / m)
