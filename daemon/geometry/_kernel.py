"""The compiled kernel: distance, witness points, penetration depth and case of two solid
cylinders, on plain floats (numba ``njit``), shared by the scalar and the batch entry points.

Every vector is a 3-tuple of floats in one Cartesian frame; lengths in any consistent unit.
A cylinder is ``(c, d, L, r)``: centre ``c`` of its first end disk, unit axis ``d`` into the
body, length ``L`` (``inf`` = semi-infinite, the paper's body), radius ``r``.

Method (see :mod:`daemon.geometry.cases` for the case table):

* two semi-infinite cylinders not shown overlapping (the paper's setting): the pose is
  classified by the paper's conditions (:func:`_paper_case`) and computed by the paper's
  construction for its case (:func:`_paper_compute`):

  ===== =========================================================================== ========
  case  construction                                                                  paper
  ===== =========================================================================== ========
  I.1   b's lowest shell generator over a's disk; the gap along d_a, closed form      eq. 11
  I.2   common perpendicular of b's axis and a's axis line, a's foot clamped to its   12-13
        disk (a's rim when b is above), both radii truncated (chi), closed form
  I.3   point of b's upright disk (its diameter along d_a x d_b, clamped to the       14-15
        corner P_e) nearest a's axis, a's shell, closed form
  I.4   alternating projections between the two disk planes (P_b -> P_a -> P_b)      16-20
        until P_b moves by <= 4 ulp (linear convergence; 400 rounds at most)
  II.1  shells' common perpendicular on the projection plane, chi by both radii;     31
        (anti)parallel axes: the facing generators' gap
  II.2  b's rim, projected onto a's disk plane an ellipse, against a's circle: the   32-35
        rim angle where the ellipse normal passes through a's centre
  II.3  a's rim against b's shell (the point of a's rim nearest b's axis), and the   21-29
        shells' common perpendicular ("disk to shell", s = s_s)
  III.1 disk to disk: each rim against the other solid, 1-D rim search             36-43
  III.2 a's rim against b's shell as II.3, and b's rim against a's disk/rim         44
  IV.1  disk to disk as III.1                                                        45-51
  IV.2  the below cases' three features: shell pair, b's rim against a, a's rim    (as II)
        against b (the II.x sub-case alone certifies on only ~1/3 of these poses:
        the part of b above the plane meets a's disk)
  ===== =========================================================================== ========

  Iterative ones are Newton on the rim angle (bracketed by 8 samples, safeguarded by regula
  falsi and bisection, stopped once a step is below 1e-10 rad, i.e. the next error is below
  1 ulp; 100 steps at most: :func:`_bracketed_newton`). The PDF's equations are garbled;
  what is implemented is derived from the text and the figures: eq. 11's gap is
  ``-(dC . d_a) - D_b/2`` along -d_a at the foot of b's half-axis nearest C0_a (taken on b's
  own axis, not the projected one, so that points stay on b to rounding); eqs. 12-13 merge
  the "shell if C0_b is under the plane, rim otherwise" alternatives into a foot depth
  clamped at 0; eqs. 14-15's "projection of C0_a on x_b" is the clamp of -dC . (d_a x d_b)
  to +-D_b/2; eqs. 32-35 (regula falsi on the normal-angle error beta) are replaced by
  Newton on the equivalent stationarity condition ``g = p . p' = 0`` of the squared distance
  from a's axis, which is quadratically convergent; eqs. 21-29 and 36-51 (1-D searches along
  an ellipse arc and a line) are done as the rim searches of the general method, restricted
  to the rims the case names. Every answer is checked by the separating-axis bound below; an
  uncertified one (or a pose outside the paper's setting: d_a . d_b > 0 in II.2, II.3, IV.1,
  where b runs on below the plane and the constructions do not hold) falls back to the
  general method (``solve_status`` returns ``PAPER_FALLBACK``).
* separated pair, general method (every other pair, and the fallback): the distance is the
  minimum of the shell-shell candidate (``a``'s axis line projected onto ``a``'s disk plane
  against ``b``'s projected axis: the projection method's common-perpendicular, closed form,
  stable for nearly parallel axes) and, for every rim circle of either body,
  the 1-D problem ``min_theta dist(rim(theta), other solid)`` (point to solid
  cylinder is closed form). Each 1-D problem is bracketed by samples and its stationary point
  converged with Newton's method kept inside the bracket (regula falsi when a Newton step
  leaves it, bisection when regula falsi stalls; started at the secant root) on the analytic
  derivative to ~1 ulp of the angle (:func:`_bracketed_newton`, shared by every 1-D
  search). The answer is certified by the separating-axis lower bound ``-t(n)`` along the found
  direction; a dense re-search runs when the certificate does not close.
* overlap is proved by a witness point inside both solids (axis clipping, shell-shell, rims);
  the penetration depth is ``min_n t(n)``, ``t(n) = h_a(n) + h_b(-n)`` (support functions,
  closed form). t is smooth on the sphere except at the cone points +-d_a, +-d_b and along
  the great circles n . d_a = 0, n . d_b = 0, so its minimum is one of: +-d_a, +-d_b,
  +-d_a x d_b (closed form); the minimum along either circle (t is there a closed-form
  function of one angle, split at the vertices: 8 samples per half bracket its minima,
  Newton converges them); or an interior critical point (rim-rim: per pair of end rims, the
  a-rim point is closed form given b's rim point, leaving a 1-D problem along b's rim).
  Lower bounds skip every family, end pair and interval that cannot beat the best so far.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

INF = math.inf
TWO_PI = 2.0 * math.pi

# Layout of one result row (float64).
OUT_DISTANCE = 0
OUT_PA = 1
OUT_PB = 4
OUT_NORMAL = 7
OUT_PENETRATION = 10
OUT_CASE = 11
OUT_SIZE = 12

# Case ids; the labels are in daemon.geometry.cases.CASE_LABELS (same order).
C_I1, C_I2, C_I3, C_I4 = 0, 1, 2, 3
C_II1, C_II2, C_II3 = 4, 5, 6
C_III1, C_III2 = 7, 8
C_IV1, C_IV2 = 9, 10
C_F_SHELL_SHELL = 11
C_F_RIM_DISK = 12
C_F_DISK_RIM = 13
C_F_RIM_SHELL = 14
C_F_SHELL_RIM = 15
C_F_RIM_RIM = 16
C_P_DISK_A = 17
C_P_DISK_B = 18
C_P_SHELL_SHELL = 19
C_P_SHELL_RIM = 20
C_P_RIM_SHELL = 21
C_P_RIM_RIM = 22

# Feature codes of the closest point on a solid (for the finite labels).
FEAT_INSIDE = 0
FEAT_DISK = 1
FEAT_SHELL = 2
FEAT_RIM = 3

# Below this |d_a . d_b| the axes count as perpendicular for the paper's classification
# (Delta_1 = 0); the computed distance does not depend on it.
PERP_TOL = 1e-12

# Samples per rim circle: the fast pass, then 8x and 64x denser re-searches while the
# separating-axis certificate of the answer does not close (0.14 % of random pairs need the
# second pass).
NSAMP_FAST = 8
NSAMP_DENSE = 64

# Samples per 1-D penetration family (a great circle, one rim): constant angles, so the
# sampling costs no trig.
NFAM = 16
_FCOS = tuple([math.cos(TWO_PI * k / NFAM) for k in range(NFAM)])
_FSIN = tuple([math.sin(TWO_PI * k / NFAM) for k in range(NFAM)])
# One eighth of a sample interval: the rim-rim split's step.
_SPLIT_COS = math.cos(TWO_PI / NFAM / 8.0)
_SPLIT_SIN = math.sin(TWO_PI / NFAM / 8.0)

# |n . d| below this counts as n . d = 0 for a semi-infinite body's support (rounding only).
SNAP = 1e-12
RESIDUE = 2e-16
# |d_a x (d_b - d_a)| below this: the axes are parallel to rounding (1 ulp of a unit axis is
# ~1e-16 rad) and their kink circles coincide; the "lune" between them is noise, not geometry
# (it would only matter where the axes meet, > 1e11 D out). The reference uses the same cut.
PARALLEL_CROSS = 1e-14


@njit(cache=True, fastmath=False, error_model="numpy")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, fastmath=False, error_model="numpy")
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True, fastmath=False, error_model="numpy")
def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True, fastmath=False, error_model="numpy")
def _scale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


@njit(cache=True, fastmath=False, error_model="numpy")
def _axpy(s, x, y):
    """``y + s x``."""
    return (y[0] + s * x[0], y[1] + s * x[1], y[2] + s * x[2])


@njit(cache=True, fastmath=False, error_model="numpy")
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True, fastmath=False, error_model="numpy")
def _norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit(cache=True, fastmath=False, error_model="numpy")
def _unit(a):
    """``a / |a|``; the zero vector for a zero vector (callers check where it matters)."""
    n = _norm(a)
    if n == 0.0:
        return (0.0, 0.0, 0.0)
    return (a[0] / n, a[1] / n, a[2] / n)


@njit(cache=True, fastmath=False, error_model="numpy")
def _perp(v, d):
    """Component of ``v`` orthogonal to the unit vector ``d``."""
    return _axpy(-_dot(v, d), d, v)


@njit(cache=True, fastmath=False, error_model="numpy")
def _basis(d):
    """Two unit vectors (u, v) with (u, v, d) right-handed orthonormal."""
    ax, ay, az = abs(d[0]), abs(d[1]), abs(d[2])
    if ax <= ay and ax <= az:
        e = (1.0, 0.0, 0.0)
    elif ay <= az:
        e = (0.0, 1.0, 0.0)
    else:
        e = (0.0, 0.0, 1.0)
    u = _unit(_perp(e, d))
    v = _cross(d, u)
    return u, v


@njit(cache=True, fastmath=False, error_model="numpy")
def _closest_on_solid(p, c, d, length, r):
    """Closest point of the solid cylinder to ``p``: (squared distance, point, feature)."""
    rel = _sub(p, c)
    t = _dot(rel, d)
    w = _axpy(-t, d, rel)
    rho = _norm(w)
    tc = t
    axial_in = True
    if tc < 0.0:
        tc = 0.0
        axial_in = False
    elif tc > length:
        tc = length
        axial_in = False
    if rho <= r:
        if axial_in:
            return 0.0, p, FEAT_INSIDE
        q = _axpy(tc, d, _axpy(1.0, w, c))
        feat = FEAT_DISK
    else:
        q = _axpy(tc, d, _axpy(r / rho, w, c))
        feat = FEAT_SHELL if axial_in else FEAT_RIM
    e = _sub(p, q)
    return _dot(e, e), q, feat


@njit(cache=True, fastmath=False, error_model="numpy")
def _support(n, c, d, length, r, tie_target):
    """Support value ``h(n) = max n.x`` over the solid and a support point.

    Ties (a disk face or a shell generator facing ``n``) resolve to the support point nearest
    to ``tie_target`` so that overlap witnesses sit where the bodies meet.
    """
    nd = _dot(n, d)
    w = _axpy(-nd, d, n)
    wn = _norm(w)
    if nd > 0.0 and not (length == INF and nd <= SNAP):
        if length == INF:
            return INF, c
        ax = length
        h_ax = length * nd
    else:
        ax = 0.0
        h_ax = 0.0
    h = _dot(n, c) + h_ax + r * wn
    if wn > 1e-12:
        # Second projection: for n near +-d the first one leaves an along-axis residue of
        # ~eps / |w| relative, which would put the rim point off the disk plane.
        w = _perp(w, d)
        wn = _norm(w)
        radial = _scale(w, r / wn)
        if abs(nd) <= 1e-12:
            # Shell generator: choose the axial position nearest to the target.
            tt = _dot(_sub(tie_target, c), d)
            if tt < 0.0:
                tt = 0.0
            elif tt > length:
                tt = length
            ax = tt
        return h, _axpy(ax, d, _add(c, radial))
    # Disk face: the point of the disk nearest to the target.
    fc = _axpy(ax, d, c)
    rel = _perp(_sub(tie_target, fc), d)
    rn = _norm(rel)
    if rn > r:
        rel = _scale(rel, r / rn)
    return h, _add(fc, rel)


@njit(cache=True, fastmath=False, error_model="numpy")
def _snap(n, da, la, db, lb):
    """n projected onto n . d_a = 0 (or n . d_b = 0) when rounding put it within SNAP on the
    infinite side of a semi-infinite body."""
    nd = _dot(n, da)
    if la == INF and 0.0 < nd <= SNAP:
        n = _unit(_axpy(-nd, da, n))
    md = -_dot(n, db)
    if lb == INF and 0.0 < md <= SNAP:
        n = _unit(_axpy(md, db, n))
    return n


@njit(cache=True, fastmath=False, error_model="numpy")
def _sep_value(n, ca, da, la, ra, cb, db, lb, rb):
    """``t(n) = h_a(n) + h_b(-n)``: how far b must move along n to clear a (negative: gap)."""
    # The radial term uses |n - (n.d) d|, not sqrt(1 - (n.d)^2), which loses half the digits
    # near n = +-d. A semi-infinite body is unbounded along +d: a direction within SNAP of
    # n.d = 0 (rounding of a shell normal) is evaluated at its projection onto n.d = 0, so
    # it is neither infinite nor (being exactly a feasible direction) better than feasible.
    n = _snap(n, da, la, db, lb)
    # After the projections only rounding may remain: a direction that still points into a
    # semi-infinite body (e.g. outside the thin feasible lune of two nearly parallel ones)
    # is infeasible, its t infinite.
    nd = _dot(n, da)
    if la == INF and 0.0 < nd <= RESIDUE:
        nd = 0.0
    md = -_dot(n, db)
    if lb == INF and 0.0 < md <= RESIDUE:
        md = 0.0
    ha = _dot(n, ca) + ra * _norm(_axpy(-nd, da, n))
    if nd > 0.0:
        if la == INF:
            return INF
        ha += la * nd
    hb = -_dot(n, cb) + rb * _norm(_axpy(md, db, n))
    if md > 0.0:
        if lb == INF:
            return INF
        hb += lb * md
    return ha + hb


@njit(cache=True, fastmath=False, error_model="numpy")
def _rim_eval(ct, st, cr, u, v, rx, cy, dy, ly, ry, need_gp=True):
    """Rim point at angle (cos, sin) = (ct, st): squared distance to the solid y, its first
    and second derivatives / 2 along the angle, the rim point, the point on y, its feature.

    ``g = (p - q) . p'`` is continuous (projection onto a convex set is), so its sign
    changes bracket the minima; ``gp = (p' - q') . p' - (p - q) . (p - cr)`` with the
    Jacobian of the projection of the active feature drives Newton steps.
    """
    e1 = rx * ct
    e2 = rx * st
    rel = (e1 * u[0] + e2 * v[0], e1 * u[1] + e2 * v[1], e1 * u[2] + e2 * v[2])
    p = (cr[0] + rel[0], cr[1] + rel[1], cr[2] + rel[2])
    dp = (e1 * v[0] - e2 * u[0], e1 * v[1] - e2 * u[1], e1 * v[2] - e2 * u[2])
    d2, q, feat = _closest_on_solid(p, cy, dy, ly, ry)
    e = _sub(p, q)
    g = _dot(e, dp)
    if feat == FEAT_INSIDE:
        return d2, 0.0, 1.0, p, q, feat
    if not need_gp:
        return d2, g, 0.0, p, q, feat  # sampling only brackets on the sign of g
    dpd = _dot(dp, dy)
    if feat == FEAT_DISK:
        jj = dpd * dpd
    else:
        w = _perp(_sub(p, cy), dy)
        rho = _norm(w)
        dpp2 = _dot(dp, dp) - dpd * dpd
        dpw = _dot(dp, w) / rho
        tang = (ry / rho) * (dpp2 - dpw * dpw)
        jj = (dpp2 if feat == FEAT_SHELL else _dot(dp, dp)) - tang
    return d2, g, jj - _dot(e, rel), p, q, feat


# ------------------------------------------------------------------ the 1-D root finder
# Every iterative 1-D search of the kernel (rim against a solid, the penetration families,
# the paper path's rim against an axis) converges a sign change of g = f'/2 bracketed by
# samples with _bracketed_newton; these are its constants.
ROOT_MAX_STEPS = 100
# A Newton step below the tolerance (rad) is taken and ends the search. For the distance
# searches 1e-10: quadratic convergence puts the next error near step^2, far below 1 ulp of
# the angle, and each of their steps costs a closest-point search. The penetration families
# keep the stricter 1e-13 they had: their steps are cheap closed forms, and their minima can
# be flat (rim-rim), where Newton converges only linearly.
ROOT_STEP_TOL = 1e-10
ROOT_STEP_TOL_FAMILY = 1e-13
# A bracket narrower than this times (|lo| + 1) is ~2 ulp of the angle: nothing left to gain.
ROOT_BRACKET_REL = 4e-16
# Regula falsi closer than this fraction of the bracket to the last iterate is stalling
# (one end stuck): bisect instead.
ROOT_STALL = 0.1
# The cap test (a minimum that cannot beat the best so far ends the search early): only once
# Newton is nearly converged (a step below ROOT_CAP_STEP rad), on f's Newton model minimum
# less ROOT_CAP_SLACK more of the model's decrease, against the cap plus ROOT_CAP_MARGIN of it.
ROOT_CAP_STEP = 1e-3
ROOT_CAP_SLACK = 2.0
ROOT_CAP_MARGIN = 0.01

# How _bracketed_newton ended.
ROOT_DONE = 0  # at x, evaluated: g = 0 there, the bracket collapsed or the steps ran out
ROOT_STEPPED = 1  # x is the last Newton step (below the tolerance), not evaluated
ROOT_ABOVE_CAP = 2  # the extremum cannot beat the cap (x: the Newton step, not evaluated)


@njit(cache=True, fastmath=False, error_model="numpy")
def _secant(lo, hi, glo, ghi):
    """The secant root of g over the bracket, or its midpoint when rounding puts it outside."""
    x = lo - glo * (hi - lo) / (ghi - glo)
    return x if lo < x < hi else 0.5 * (lo + hi)


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _bracketed_newton(ev, args, lo, hi, glo, ghi, x, cap, tol):
    """Root of ``g`` in [lo, hi], where it changes sign (``glo``, ``ghi``: its end values), of
    ``ev(x, args) -> (f, g, g', extra)`` with ``g = f'/2`` and ``g' = f''/2`` (so that
    ``f - g^2 / g'`` is the Newton model's extremum); g from - to + brackets a minimum of f, from
    + to - a maximum.

    From ``x``: a Newton step where the curvature has the sign the bracket implies and the step
    stays inside the bracket; otherwise regula falsi on the bracket, or bisection when that
    stalls. Stops once a Newton step is below ``tol`` (taken, not evaluated), g is 0,
    the bracket is ~2 ulp wide or ``ROOT_MAX_STEPS`` evaluations are spent; or early, once
    nearly converged to a value of f that cannot beat ``cap`` (see ``ROOT_CAP_*``; ``cap = inf``:
    never).

    Returns ``(x, how, f_best, extra_best)``: ``how`` is one of ``ROOT_*``; ``f_best`` is the
    least f evaluated, with its ``extra`` (ties go to the later, converged iterate).
    """
    neg_lo = glo < 0.0
    f, g, gp, extra = ev(x, args)
    f_best, e_best = f, extra
    for it in range(ROOT_MAX_STEPS):
        if it > 0:
            f, g, gp, extra = ev(x, args)
            if f <= f_best:
                f_best, e_best = f, extra
        if g == 0.0:
            return x, ROOT_DONE, f_best, e_best
        if (g < 0.0) == neg_lo:
            lo, glo = x, g
        else:
            hi, ghi = x, g
        if hi - lo <= ROOT_BRACKET_REL * (abs(lo) + 1.0):
            return x, ROOT_DONE, f_best, e_best
        newton = False
        if (gp > 0.0) if neg_lo else (gp < 0.0):
            step = -g / gp
            xn = x + step
            inside = lo < xn < hi
            if (
                inside
                and abs(step) < ROOT_CAP_STEP
                and f - g * g / gp > cap + ROOT_CAP_MARGIN * abs(cap) + ROOT_CAP_SLACK * abs(g * step)
            ):
                return xn, ROOT_ABOVE_CAP, f_best, e_best
            if abs(step) <= tol:
                return xn, ROOT_STEPPED, f_best, e_best
            newton = inside
        if newton:
            x = xn
        else:
            xs = lo - glo * (hi - lo) / (ghi - glo)
            if not (lo < xs < hi) or abs(xs - x) < ROOT_STALL * (hi - lo):
                xs = 0.5 * (lo + hi)
            x = xs
    return x, ROOT_DONE, f_best, e_best


@njit(cache=True, fastmath=False, error_model="numpy")
def _rim_at(x, args):
    """``_rim_eval`` at the angle x in the root finder's form: (d2, g, g', (p, q, feature))."""
    cr, u, v, rx, cy, dy, ly, ry = args
    d2, g, gp, p, q, feat = _rim_eval(math.cos(x), math.sin(x), cr, u, v, rx, cy, dy, ly, ry)
    return d2, g, gp, (p, q, feat)


@njit(cache=True, fastmath=False, error_model="numpy")
def _refine(lo, hi, glo, ghi, x, cr, u, v, rx, cy, dy, ly, ry):
    """Stationary point of the rim distance in [lo, hi] with g(lo) < 0 <= g(hi), from x, by
    :func:`_bracketed_newton`. Returns the least (squared distance, rim point, point on y,
    feature) it met."""
    args = (cr, u, v, rx, cy, dy, ly, ry)
    x, how, best, (bp, bq, bf) = _bracketed_newton(_rim_at, args, lo, hi, glo, ghi, x, INF, ROOT_STEP_TOL)
    if how == ROOT_STEPPED:
        d2, _, _, (p, q, feat) = _rim_at(x, args)
        # '<=': the converged point; d2 is flat to rounding there.
        if d2 <= best:
            best, bp, bq, bf = d2, p, q, feat
    return best, bp, bq, bf


@njit(cache=True, fastmath=False, error_model="numpy")
def _rim_min(cr, dx, rx, cy, dy, ly, ry, nsamp, bound):
    """Global minimum over the rim circle (centre cr, normal dx, radius rx) of the squared
    distance to the solid y. Only minima that can beat ``bound`` (a distance) are refined:
    an interval of the sampling whose Lipschitz lower bound (the rim point moves at speed rx)
    cannot beat it is skipped.

    Returns (squared distance, rim point, point on y, feature of y); squared distance ``inf``
    when nothing beats the bound.
    """
    u, v = _basis(dx)
    h = TWO_PI / nsamp
    ch = math.cos(h)
    sh = math.sin(h)
    best = INF
    bp = cr
    bq = cr
    bf = FEAT_INSIDE
    ct, st = 1.0, 0.0
    d2_0, g_0, _, p, q, feat = _rim_eval(1.0, 0.0, cr, u, v, rx, cy, dy, ly, ry, False)
    if d2_0 == 0.0:
        return 0.0, p, q, FEAT_INSIDE
    best, bp, bq, bf = d2_0, p, q, feat
    d2_prev, g_prev = d2_0, g_0
    for k in range(1, nsamp + 1):
        if k == nsamp:
            d2, g = d2_0, g_0
        else:
            # Rotation recurrence instead of sin/cos: samples only bracket, so its
            # rounding drift (~k eps) does not matter; refinement uses exact angles.
            ct, st = ct * ch - st * sh, st * ch + ct * sh
            d2, g, _, p, q, feat = _rim_eval(ct, st, cr, u, v, rx, cy, dy, ly, ry, False)
            if d2 < best:
                best, bp, bq, bf = d2, p, q, feat
                if d2 == 0.0:
                    return 0.0, p, q, FEAT_INSIDE
        if g_prev < 0.0 and g >= 0.0:
            lower = 0.5 * (math.sqrt(d2_prev) + math.sqrt(d2) - rx * h)
            if lower < bound and (lower <= 0.0 or lower * lower < best):
                # Start Newton at the secant root of g over the bracket: far nearer the
                # stationary point than either sample, so fewer (trig-costly) steps.
                x0 = (k - 1) * h - g_prev * h / (g - g_prev)
                r2, rp, rq, rf = _refine((k - 1) * h, k * h, g_prev, g, x0, cr, u, v, rx, cy, dy, ly, ry)
                if r2 <= best:
                    best, bp, bq, bf = r2, rp, rq, rf
                    if r2 == 0.0:
                        return 0.0, rp, rq, FEAT_INSIDE
        d2_prev, g_prev = d2, g
    return best, bp, bq, bf


@njit(cache=True, fastmath=False, error_model="numpy")
def _clip_axis(cx, dx, lx, cy, dy, ly, ry):
    """Parameter of a point of x's axis segment inside the solid y, or -1.0 if none."""
    lo = 0.0
    hi = lx
    rel = _sub(cx, cy)
    # Axial slab 0 <= (rel + t dx).dy <= ly.
    a0 = _dot(rel, dy)
    a1 = _dot(dx, dy)
    if a1 == 0.0:
        if a0 < 0.0 or a0 > ly:
            return -1.0
    else:
        t0 = (0.0 - a0) / a1
        t1 = (ly - a0) / a1 if ly != INF else (INF if a1 > 0.0 else -INF)
        if t0 > t1:
            t0, t1 = t1, t0
        lo = max(lo, t0)
        hi = min(hi, t1)
    if lo > hi:
        return -1.0
    # Radial |w0 + t w1|^2 <= ry^2.
    w0 = _perp(rel, dy)
    # perp(d_x -+ d_y) = perp(d_x), without the cancellation for nearly (anti)parallel axes
    # (the parallel cut below must see the same angle as the shell-shell candidate).
    w1 = _perp(_sub(dx, dy) if a1 >= 0.0 else _add(dx, dy), dy)
    qa = _dot(w1, w1)
    qb = _dot(w0, w1)
    qc = _dot(w0, w0) - ry * ry
    if qa < PARALLEL_CROSS * PARALLEL_CROSS:
        # Axes parallel to rounding: the lateral offset is w0 all along (a 1e-16 rad turn
        # would otherwise "meet" the other axis ~1e13 m out, a witness of nothing).
        if qc > 0.0:
            return -1.0
    else:
        disc = qb * qb - qa * qc
        if disc < 0.0:
            return -1.0
        sq = math.sqrt(disc)
        # Stable roots of qa t^2 + 2 qb t + qc (no cancellation for nearly parallel axes).
        qq = -(qb + sq) if qb >= 0.0 else (-qb + sq)
        r1 = qq / qa
        r2 = qc / qq if qq != 0.0 else r1
        if r1 > r2:
            r1, r2 = r2, r1
        lo = max(lo, r1)
        hi = min(hi, r2)
    if lo > hi:
        return -1.0
    # Any parameter in [lo, hi] is a witness; stay near lo so that it is not far out along
    # a semi-infinite axis.
    return lo + 0.5 * min(hi - lo, ry)


@njit(cache=True, fastmath=False, error_model="numpy")
def _shell_shell(ca, da, la, ra, cb, db, lb, rb):
    """Common perpendicular of the axes with both feet strictly inside the axis ranges.

    Computed as the projection method does: project b's axis onto a's disk plane and find the
    point of that projected segment nearest a's (projected) axis point. Returns
    (ok, axis distance, foot on a, foot on b, unit direction a->b).
    """
    dc = _sub(cb, ca)
    w0 = _perp(dc, da)
    # perp(d_b -+ d_a) = perp(d_b), but d_b -+ d_a is exact for nearly (anti)parallel axes,
    # so w1 keeps its digits down to the parallel cut (the reference's, 1e-14 rad).
    w1 = _perp(_sub(db, da) if _dot(da, db) >= 0.0 else _add(db, da), da)
    vv = _dot(w1, w1)
    zero = (0.0, 0.0, 0.0)
    if vv < PARALLEL_CROSS * PARALLEL_CROSS:
        return False, 0.0, zero, zero, zero
    t = -_dot(w0, w1) / vv
    if not (0.0 < t < lb):
        return False, 0.0, zero, zero, zero
    s = _dot(dc, da) + t * _dot(db, da)
    if not (0.0 < s < la):
        return False, 0.0, zero, zero, zero
    fa = _axpy(s, da, ca)
    fb = _axpy(t, db, cb)
    # Distance and normal from the common normal n = d_a x (d_b - d_a) (= d_a x d_b, but
    # accurate for nearly parallel axes): |dC . n| is well conditioned even when the feet
    # lie far out, where w = w0 + t w1 rounds at the scale of t.
    n = _unit(_cross(da, _sub(db, da)))
    proj = _dot(dc, n)
    dist = abs(proj)
    if dist > 0.0:
        nrm = n if proj > 0.0 else _scale(n, -1.0)
    else:
        nrm = n
    return True, dist, fa, fb, nrm


@njit(cache=True, fastmath=False, error_model="numpy")
def _gc_eval(phi, args):
    """Great-circle family, in the root finder's form: ``f = ak cos + bb sin + r_y sqrt(sin^2 +
    cc2 cos^2)`` (t(n) less the constant r_x), half its first and second derivatives along phi,
    and phi; ``args = (ak, bb, s2, cc2, r_y)`` with ``s2 = 1 - cc2``."""
    ak, bb, s2, cc2, ry = args
    c = math.cos(phi)
    s = math.sin(phi)
    w2 = s * s + cc2 * c * c
    w = math.sqrt(w2)
    f = ak * c + bb * s + ry * w
    if w == 0.0:
        return f, 0.0, 0.0, phi  # n = +-d_y: a cone point (a closed-form candidate)
    g = -ak * s + bb * c + ry * s2 * s * c / w
    h = -ak * c - bb * s + ry * s2 * ((c * c - s * s) * w2 - s2 * s * s * c * c) / (w2 * w)
    return f, 0.5 * g, 0.5 * h, phi


@njit(cache=True, fastmath=False, error_model="numpy")
def _circle_family(dx, rx, dy, ly, ry, sigma, c0, best, bn, fam, fam_id, ca, da, la, ra, cb, db, lb, rb):
    """Minimum of t(n) on the great circle n . d_x = 0 (x's shell generator against y), lowering
    (best, bn, fam). There ``t = n . (C_a - C_b) + r_x + L_y max(0, sigma n . d_y) + r_y |P_y n|``
    (``sigma`` -1 for y = b, +1 for y = a); with e1 along sigma P_x d_y, e2 = d_x x e1 and
    n = cos(phi) e1 + sin(phi) e2 that is ``(A + K) cos + B sin + r_y sqrt(sin^2 + cc^2 cos^2)``
    with K = L_y |P_x d_y| on the half cos > 0 (infeasible there for a semi-infinite y) and 0 on
    the other. Each half is smooth between the vertices +-d_a x d_b (closed-form candidates):
    8 sample intervals bracket its minima, Newton converges them; the candidate's value is the
    full t(n)."""
    # P_x d_y = P_x (d_y -+ d_x), whose difference is exact for nearly (anti)parallel axes.
    py = _perp(_sub(dy, dx) if _dot(dx, dy) >= 0.0 else _add(dy, dx), dx)
    s = _norm(py)
    if s > 1e-300:
        # Projected twice: for nearly parallel axes the first projection is mostly rounding.
        e1 = _scale(_unit(_perp(_scale(py, 1.0 / s), dx)), sigma)
    else:
        e1, _ = _basis(dx)
    e2 = _cross(dx, e1)
    cc = _dot(dx, dy)
    cc2 = cc * cc
    s2 = 1.0 - cc2
    aa = _dot(e1, c0)
    bb = _dot(e2, c0)
    # On the circle t >= r_x + r_y |cc| - |P_x c0| (|P_y n| >= |cc|, the end term >= 0).
    if not rx + ry * abs(cc) - math.sqrt(aa * aa + bb * bb) < best:
        return best, bn, fam
    for half in range(2):
        if half == 0:
            k0 = NFAM // 4  # phi in [pi/2, 3 pi/2]: cos <= 0, y's end term off
            ak = aa
        else:
            k0 = 3 * NFAM // 4  # phi in [-pi/2, pi/2]
            if ly != INF:
                ak = aa + ly * s
            elif s <= SNAP:
                ak = aa  # (anti)parallel axes: sigma n . d_y ~ 0 all round, feasible (see _snap)
            else:
                continue
        # On the half (sign(cos) = sgn): ak cos + bb sin >= -|bb| if sgn * ak >= 0.
        sgn = -1.0 if half == 0 else 1.0
        lin = abs(bb) if sgn * ak >= 0.0 else math.sqrt(ak * ak + bb * bb)
        if not rx + ry * abs(cc) - lin < best:
            continue
        gp = 0.0
        fmin = INF
        kmin = k0
        refined = False
        for j in range(NFAM // 2 + 1):
            k = (k0 + j) % NFAM
            c = _FCOS[k]
            sn = _FSIN[k]
            w = math.sqrt(sn * sn + cc2 * c * c)
            g = -ak * sn + bb * c + (ry * s2 * sn * c / w if w > 0.0 else 0.0)
            f = ak * c + bb * sn + ry * w
            if f < fmin and 0 < j < NFAM // 2:
                fmin, kmin = f, k
            if j > 0 and gp < 0.0 and g >= 0.0:
                refined = True
                lo = TWO_PI * (k0 + j - 1) / NFAM
                hi = lo + TWO_PI / NFAM
                # The samples' g is f', _gc_eval's f'/2: halved (exactly) to match its scale.
                # cap = best - r_x: t >= f + r_x on the circle.
                glo, ghi = 0.5 * gp, 0.5 * g
                phi, how, _, _ = _bracketed_newton(
                    _gc_eval, (ak, bb, s2, cc2, ry), lo, hi, glo, ghi, _secant(lo, hi, glo, ghi), best - rx,
                    ROOT_STEP_TOL_FAMILY,
                )
                if how == ROOT_ABOVE_CAP:
                    gp = g
                    continue
                n = _axpy(math.sin(phi), e2, _scale(e1, math.cos(phi)))
                val = _sep_value(n, ca, da, la, ra, cb, db, lb, rb)
                if val < best and (best == INF or val < best - 1e-15 * abs(best)):
                    best, bn, fam = val, n, fam_id
            gp = g
        if not refined:
            # No interior minimum bracketed (e.g. coaxial bodies: t constant on the circle).
            n = _axpy(_FSIN[kmin], e2, _scale(e1, _FCOS[kmin]))
            val = _sep_value(n, ca, da, la, ra, cb, db, lb, rb)
            if val < best and (best == INF or val < best - 1e-15 * abs(best)):
                best, bn, fam = val, n, fam_id
    return best, bn, fam


@njit(cache=True, fastmath=False, error_model="numpy")
def _rr_eval(phi, args):
    """Rim-rim family along b's rim angle phi, in the root finder's form: y = c_q + r_b u_b(phi)
    (a point of -b's end rim in the Minkowski difference), a's rim point u_a = sigma P_a y /
    |P_a y| closed form, x = y + r_a u_a. Returns E = |x|^2 = (y . d_a)^2 + (|P_a y| + sigma
    r_a)^2, half its first two derivatives (P_a y = w0 + cos w1 + sin w2, y . d_a = a0 + a1 cos
    + a2 sin) and phi: (E, E'/2, E''/2, phi); ``args = (w0, w1, w2, a0, a1, a2, r_a, sigma)``."""
    w0, w1, w2, a0, a1, a2, ra, sigma = args
    c = math.cos(phi)
    s = math.sin(phi)
    p = _axpy(s, w2, _axpy(c, w1, w0))
    dp = _axpy(c, w2, _scale(w1, -s))
    rho = _norm(p)
    a = a0 + a1 * c + a2 * s
    da_ = -a1 * s + a2 * c
    dda = -(a1 * c + a2 * s)
    if rho == 0.0:
        return INF, 0.0, 0.0, phi
    pdp = _dot(p, dp)
    drho = pdp / rho
    # p'' = -(p - w0)
    ddrho = (_dot(dp, dp) - _dot(p, _sub(p, w0)) - drho * drho) / rho
    m = rho + sigma * ra
    g = a * da_ + m * drho
    gp = da_ * da_ + a * dda + drho * drho + m * ddrho
    return a * a + m * m, g, gp, phi


@njit(cache=True, fastmath=False, error_model="numpy")
def _rr_base(c, s, w0, w1, w2, a0, a1, a2):
    """The branch-free part of a rim-rim sample at (cos, sin) of b's rim angle: |P_a y|, its
    first two derivatives, y . d_a and its first two derivatives."""
    p = _axpy(s, w2, _axpy(c, w1, w0))
    rho = _norm(p)
    a = a0 + a1 * c + a2 * s
    if rho == 0.0:
        return rho, 0.0, 0.0, a, 0.0, 0.0
    dp = _axpy(c, w2, _scale(w1, -s))
    drho = _dot(p, dp) / rho
    ddrho = (_dot(dp, dp) - _dot(p, _sub(p, w0)) - drho * drho) / rho
    return rho, drho, ddrho, a, a2 * c - a1 * s, -(a1 * c + a2 * s)


@njit(cache=True, fastmath=False, error_model="numpy")
def _rr_branch(b, ra, sigma):
    """(|P_a y|, y . d_a, g = E'/2, E, g') of one branch from a ``_rr_base`` sample."""
    rho, drho, ddrho, a, da_, dda = b
    if rho == 0.0:
        return rho, a, 0.0, 0.0, 0.0
    m = rho + sigma * ra
    return rho, a, a * da_ + m * drho, a * a + m * m, da_ * da_ + a * dda + drho * drho + m * ddrho


@njit(cache=True, fastmath=False, error_model="numpy")
def _rr_sample(c, s, w0, w1, w2, a0, a1, a2, ra, sigma):
    """(|P_a y|, y . d_a, g = E'/2, E, g') of the rim-rim family at (cos, sin) of b's rim angle."""
    return _rr_branch(_rr_base(c, s, w0, w1, w2, a0, a1, a2), ra, sigma)


@njit(cache=True, fastmath=False, error_model="numpy")
def _rr_candidate(lo, hi, glo, ghi, cap, fp, bodies):
    """t(n) at the rim-rim critical point bracketed by [lo, hi] and its normal (INF when it
    cannot beat ``cap`` = best^2)."""
    cq, e1, e2, w0, w1, w2, a0, a1, a2, _, sigma, _ = fp
    ca, da, la, ra, cb, db, lb, rb = bodies
    # cap = best^2: the candidate's t >= |x| cannot beat the best once E is above it.
    phi, how, _, _ = _bracketed_newton(
        _rr_eval, (w0, w1, w2, a0, a1, a2, ra, sigma), lo, hi, glo, ghi, _secant(lo, hi, glo, ghi), cap,
        ROOT_STEP_TOL_FAMILY,
    )
    if how == ROOT_ABOVE_CAP:
        return INF, da
    ub = _axpy(math.sin(phi), e2, _scale(e1, math.cos(phi)))
    y = _add(cq, _scale(ub, rb))
    pa = _perp(y, da)
    pn = _norm(pa)
    if pn == 0.0:
        return INF, da
    ua = _scale(pa, sigma / pn)
    x = _axpy(ra, ua, y)
    best = INF
    bn = da
    if _norm(x) > 0.0:
        bn = _unit(x)
        best = _sep_value(bn, ca, da, la, ra, cb, db, lb, rb)
    # x / |x| has no digits left when the bodies barely overlap (x ~ 0); the surface normal
    # t_a x t_b (rim tangents) is well conditioned there, oriented so that n . u_a > 0.
    nt = _cross(_cross(da, ua), _cross(db, ub))
    if _norm(nt) > 1e-3:
        nt = _unit(nt)
        if _dot(nt, ua) < 0.0:
            nt = _scale(nt, -1.0)
        val = _sep_value(nt, ca, da, la, ra, cb, db, lb, rb)
        if val < best:
            best, bn = val, nt
    return best, bn


@njit(cache=True, fastmath=False, error_model="numpy")
def _hermite_roots(g0, d0, g1, d1):
    """True when the cubic Hermite interpolant of g on [0, 1] (ends g0, g1, slopes d0, d1)
    changes sign more often than its ends show, at 8 points: a pair of roots may hide there."""
    n = 0
    prev = g0 < 0.0
    for k in range(1, 9):
        t = k / 8.0
        t2 = t * t
        t3 = t2 * t
        v = (
            (2.0 * t3 - 3.0 * t2 + 1.0) * g0
            + (t3 - 2.0 * t2 + t) * d0
            + (3.0 * t2 - 2.0 * t3) * g1
            + (t3 - t2) * d1
        )
        if k == 8:
            v = g1
        neg = v < 0.0
        if neg != prev:
            n += 1
        prev = neg
    return n > 1


@njit(cache=True, fastmath=False, error_model="numpy")
def _rr_low(r0, y0, r1, y1, w, ra, rb, amp, sigma, ea):
    """Lower bound of E = |x|^2 over a rim-rim interval of width w from its end samples
    (|P_a y|, y . d_a), as |rho'| <= r_b and |(y . d_a)'| <= amp; INF where no critical point
    can be one of t: where the '-' branch has no support point (|P_a y| >= r_a throughout), or
    where x . d_a = y . d_a keeps the sign of the other end pair's side of n . d_a = 0 (t is
    that pair's support function only on its side; ``ea`` 1: a's far end, n . d_a > 0)."""
    if ea == 1:
        if not 0.5 * (y0 + y1 + amp * w) > 0.0:
            return INF
    elif not 0.5 * (y0 + y1 - amp * w) < 0.0:
        return INF
    alo = max(0.5 * (abs(y0) + abs(y1) - amp * w), 0.0)
    if sigma > 0.0:
        m = max(0.5 * (r0 + r1 - rb * w), 0.0) + ra
    else:
        if not 0.5 * (r0 + r1 - rb * w) < ra:
            return INF
        m = max(ra - 0.5 * (r0 + r1 + rb * w), 0.0)
    return alo * alo + m * m


@njit(cache=True, fastmath=False, error_model="numpy")
def _rr_leaf(lo, w, s0, s1, fp, bodies, best, bn, fam):
    """One rim-rim interval [lo, lo + w] with end samples s = (|P_a y|, y . d_a, g, E, g'): the
    critical point a sign change of g brackets, unless the interval's bound is not below the
    best or it is a maximum of E whose ends are both above the best. ``fp`` is the end pair's
    family (c_q, e1, e2, w0, w1, w2, a0, a1, a2, amp, sigma, ea), ``bodies`` the pair."""
    cq, e1, e2, w0, w1, w2, a0, a1, a2, amp, sigma, ea = fp
    ca, da, la, ra, cb, db, lb, rb = bodies
    r0, y0, g0, e0, _ = s0
    r1, y1, g1, e1_, _ = s1
    if not (r0 > 0.0 and r1 > 0.0 and (g0 < 0.0) != (g1 < 0.0)):
        return best, bn, fam
    if not (g0 < 0.0 or min(e0, e1_) < best * best):
        return best, bn, fam
    if not _rr_low(r0, y0, r1, y1, w, ra, rb, amp, sigma, ea) < best * best:
        return best, bn, fam
    val, n = _rr_candidate(lo, lo + w, g0, g1, best * best, fp, bodies)
    if val < best and (best == INF or val < best - 1e-15 * abs(best)):
        best, bn, fam = val, n, C_P_RIM_RIM
    return best, bn, fam


@njit(cache=True, fastmath=False, error_model="numpy")
def _rr_split(lo, w, s0, s1, fp, bodies, best, bn, fam):
    """[lo, lo + w] in 8 leaves (skipped when its bound is not below the best): where g' changes
    sign, g may have two roots between the ends (a minimum of E next to a maximum, as near a
    cusp of x(phi) on the '-' branch) that the ends' signs do not show."""
    _, _, _, w0, w1, w2, a0, a1, a2, amp, sigma, ea = fp
    ra = bodies[3]
    rb = bodies[7]
    if not _rr_low(s0[0], s0[1], s1[0], s1[1], w, ra, rb, amp, sigma, ea) < best * best:
        return best, bn, fam
    ws = w / 8.0
    # Sub-sample angles by rotation from (cos, sin) of lo (a few ulp off: they only bracket).
    c = math.cos(lo)
    sn = math.sin(lo)
    sp = s0
    for kk in range(1, 9):
        c, sn = c * _SPLIT_COS - sn * _SPLIT_SIN, sn * _SPLIT_COS + c * _SPLIT_SIN
        if kk == 8:
            ss = s1
        else:
            ss = _rr_sample(c, sn, w0, w1, w2, a0, a1, a2, ra, sigma)
        best, bn, fam = _rr_leaf(lo + (kk - 1) * ws, ws, sp, ss, fp, bodies, best, bn, fam)
        sp = ss
    return best, bn, fam


@njit(cache=True, fastmath=False, error_model="numpy")
def _rr_pair_low(q, ca, da, la, ra, cb, db, lb, rb, amp, sab):
    """Lower bound of |x| on the rim-rim family of end pair q (bit 0: a's far end, bit 1:
    b's far end; INF for a semi-infinite body's far end): |x| >= |c_q| - r_a - r_b,
    |x . d_a| >= |c_q . d_a| - r_b |P_b d_a|, |x . d_b| >= |c_q . d_b| - r_a |P_a d_b|."""
    ea = q & 1
    eb = q >> 1
    if (ea == 1 and la == INF) or (eb == 1 and lb == INF):
        return INF
    cq = _sub(_axpy(la, da, ca) if ea == 1 else ca, _axpy(lb, db, cb) if eb == 1 else cb)
    return max(_norm(cq) - ra - rb, abs(_dot(cq, da)) - amp, abs(_dot(cq, db)) - ra * sab)


@njit(cache=True, fastmath=False, error_model="numpy")
def _rim_rim_family(best, bn, fam, ca, da, la, ra, cb, db, lb, rb):
    """Interior critical points of t(n) off the great circles, lowering (best, bn, fam).

    Per pair of end rims (the ends n faces), t = n . c_q + r_a |P_a n| + r_b |P_b n| is the
    support function of the sum of the two end disks; its critical points x = t n satisfy
    x = c_q + r_a u_a + r_b u_b, x . (d_a x u_a) = x . (d_b x u_b) = 0. The first makes
    u_a = +-P_a y / |P_a y| (y = c_q + r_b u_b), so they are the critical points of the 1-D
    E(phi) = |x|^2 = (y . d_a)^2 + (|P_a y| +- r_a)^2 along b's rim angle phi, one branch per
    sign; the '-' one is a support point only where |P_a y| < r_a. Each point gives the
    candidate t(x / |x|) >= |x|, so an end pair whose |x| is bounded below by the best so far
    is skipped (most are), as is a bracket of a maximum of E whose ends are above it.
    Sampling: 16 intervals; where y passes near a's axis, u_a turns fast (rate <= r_b / |P_a
    y|) and the '-' branch has a maximum between two minima there, so those intervals are
    subdivided until u_a turns by <= pi/4 per step (at most 64 steps)."""
    py = _perp(_sub(da, db) if _dot(da, db) >= 0.0 else _add(da, db), db)  # as in _circle_family
    sab = _norm(py)
    if sab > 1e-300:
        e1 = _unit(_perp(_scale(py, 1.0 / sab), db))  # twice, as in _circle_family
    else:
        e1, _ = _basis(db)
    e2 = _cross(db, e1)
    w1 = _scale(_perp(e1, da), rb)
    w2 = _scale(_perp(e2, da), rb)
    a1 = rb * _dot(e1, da)
    a2 = rb * _dot(e2, da)
    amp = math.sqrt(a1 * a1 + a2 * a2)
    h = TWO_PI / NFAM
    bodies = (ca, da, la, ra, cb, db, lb, rb)
    # End pairs by their lower bound, the most promising first (its answer prunes the others).
    l0 = _rr_pair_low(0, ca, da, la, ra, cb, db, lb, rb, amp, sab)
    l1 = _rr_pair_low(1, ca, da, la, ra, cb, db, lb, rb, amp, sab)
    l2 = _rr_pair_low(2, ca, da, la, ra, cb, db, lb, rb, amp, sab)
    l3 = _rr_pair_low(3, ca, da, la, ra, cb, db, lb, rb, amp, sab)
    for _ in range(4):
        q, lq = 0, l0
        if l1 < lq:
            q, lq = 1, l1
        if l2 < lq:
            q, lq = 2, l2
        if l3 < lq:
            q, lq = 3, l3
        if not lq < best:
            break
        if q == 0:
            l0 = INF
        elif q == 1:
            l1 = INF
        elif q == 2:
            l2 = INF
        else:
            l3 = INF
        ea = q & 1
        eb = q >> 1
        cq = _sub(_axpy(la, da, ca) if ea == 1 else ca, _axpy(lb, db, cb) if eb == 1 else cb)
        a0 = _dot(cq, da)
        w0 = _perp(cq, da)
        low_a = max(abs(a0) - amp, 0.0)
        plus = math.sqrt(low_a * low_a + ra * ra) < best
        fp_p = (cq, e1, e2, w0, w1, w2, a0, a1, a2, amp, 1.0, ea)
        fp_m = (cq, e1, e2, w0, w1, w2, a0, a1, a2, amp, -1.0, ea)
        b0 = _rr_base(_FCOS[0], _FSIN[0], w0, w1, w2, a0, a1, a2)
        sp0 = _rr_branch(b0, ra, 1.0)
        sm0 = _rr_branch(b0, ra, -1.0)
        for j in range(NFAM):
            k = (j + 1) % NFAM
            b1 = _rr_base(_FCOS[k], _FSIN[k], w0, w1, w2, a0, a1, a2)
            sp1 = _rr_branch(b1, ra, 1.0)
            sm1 = _rr_branch(b1, ra, -1.0)
            for branch in range(2):
                if branch == 0:
                    if not plus:
                        continue
                    sigma, s0, s1 = 1.0, sp0, sp1
                else:
                    sigma, s0, s1 = -1.0, sm0, sm1
                # Split where g' changes sign, and on the '-' branch where y may pass near a's
                # axis (u_a turns at up to r_b / |P_a y| there; |rho'| <= r_b).
                near_axis = sigma < 0.0 and s0[0] + s1[0] - rb * h < rb
                if near_axis or _hermite_roots(s0[2], s0[4] * h, s1[2], s1[4] * h):
                    best, bn, fam = _rr_split(
                        j * h, h, s0, s1, fp_m if sigma < 0.0 else fp_p, bodies, best, bn, fam
                    )
                else:
                    best, bn, fam = _rr_leaf(
                        j * h, h, s0, s1, fp_m if sigma < 0.0 else fp_p, bodies, best, bn, fam
                    )
            sp0, sm0 = sp1, sm1
    return best, bn, fam


@njit(cache=True, fastmath=False, error_model="numpy")
def _penetration(ca, da, la, ra, cb, db, lb, rb, hint):
    """Minimum translation distance of b out of a: (depth, unit normal, family case id).

    ``t(n) = h_a(n) + h_b(-n)`` is smooth on the sphere but for cone points at +-d_a, +-d_b
    and kinks along the great circles n . d_a = 0 and n . d_b = 0 (the end terms switch), so
    its minimum is one of: the cone points and the circles' crossings +-d_a x d_b (closed
    form), a minimum along either circle (1-D, :func:`_circle_family`), or an interior
    critical point (rim-rim, 1-D per pair of end rims, :func:`_rim_rim_family`)."""
    if la == INF and lb == INF and _dot(da, db) > 0.0:
        cr = _cross(da, _sub(db, da))
        if _norm(cr) < 1e-6:
            return _thin_lune(ca, da, ra, cb, db, rb, cr)
    best = INF
    bn = hint
    fam = C_P_RIM_RIM
    for sgn in (1.0, -1.0):
        n = _scale(da, sgn)
        val = _sep_value(n, ca, da, la, ra, cb, db, lb, rb)
        if val < best:
            best, bn, fam = val, n, C_P_DISK_A
        n = _scale(db, sgn)
        val = _sep_value(n, ca, da, la, ra, cb, db, lb, rb)
        if val < best:
            best, bn, fam = val, n, C_P_DISK_B
    # d_a x (d_b -+ d_a) = d_a x d_b exactly, but accurate for nearly (anti)parallel axes
    # (d_b -+ d_a is exact there).
    cr = _cross(da, _sub(db, da) if _dot(da, db) >= 0.0 else _add(db, da))
    if _norm(cr) > 0.0:
        cu = _unit(cr)
        for sgn in (1.0, -1.0):
            n = _scale(cu, sgn)
            val = _sep_value(n, ca, da, la, ra, cb, db, lb, rb)
            if val < best:
                best, bn, fam = val, n, C_P_SHELL_SHELL
    c0 = _sub(ca, cb)
    best, bn, fam = _circle_family(
        da, ra, db, lb, rb, -1.0, c0, best, bn, fam, C_P_SHELL_RIM, ca, da, la, ra, cb, db, lb, rb
    )
    best, bn, fam = _circle_family(
        db, rb, da, la, ra, 1.0, c0, best, bn, fam, C_P_RIM_SHELL, ca, da, la, ra, cb, db, lb, rb
    )
    return _rim_rim_family(best, bn, fam, ca, da, la, ra, cb, db, lb, rb)


@njit(cache=True, fastmath=False, error_model="numpy")
def _thin_lune(ca, da, ra, cb, db, rb, cr):
    """Penetration of two semi-infinite bodies with (nearly) the same axis direction, closed
    form. b can only leave along n with n . d_a <= 0 <= n . d_b: a lune narrower than the
    axis angle (< 1e-6 rad) around the great circle between the axes, where
    t(n) = r_a + r_b - n . (C0_b - C0_a) up to r phi^2. Its minimum over the lune is at the
    lune's vertices +-d_a x d_b or at the maximiser of n . (C0_b - C0_a) on a boundary arc
    when that point is feasible. (A search would wander off the lune by rounding.) Axes
    parallel to rounding (``|cr| < PARALLEL_CROSS``) have no lune: the maximiser on the
    circle is feasible whatever the rounding sign of n . (d_b - d_a)."""
    dc = _sub(cb, ca)
    best = INF
    bn = da
    # Axes parallel to rounding: no lune, the whole circle n . d = 0 is feasible. (Taking a
    # 1-ulp cross product as a vertex let rounding signs reject the sideways push below and
    # left the vertex, up to r_a + r_b - |offset| too deep.)
    has_vertex = _norm(cr) >= PARALLEL_CROSS
    cu = _unit(cr)
    for kk in range(4):
        if kk < 2:
            if not has_vertex:
                continue
            n = cu if kk == 0 else _scale(cu, -1.0)
        elif kk == 2:
            # Projected twice: for a coaxial pose the first projection is rounding noise.
            n = _unit(_perp(_unit(_perp(dc, da)), da))
            if has_vertex and _dot(n, _sub(db, da)) < 0.0:
                continue  # n . d_b < 0: outside the lune (n . d_a = 0)
        else:
            n = _unit(_perp(_unit(_perp(dc, db)), db))
            if has_vertex and _dot(n, _sub(da, db)) > 0.0:
                continue  # n . d_a > 0
        if n[0] == 0.0 and n[1] == 0.0 and n[2] == 0.0:
            if has_vertex:
                continue  # coaxial in a real lune: only its vertices are sure to be feasible
            u, _ = _basis(da)  # coaxial, parallel: every direction on the circle is as good
            n = u
        val = (
            _dot(n, _sub(ca, cb))
            + ra * _norm(_axpy(-_dot(n, da), da, n))
            + rb * _norm(_axpy(-_dot(n, db), db, n))
        )
        if val < best:
            best, bn = val, n
    return best, bn, C_P_SHELL_SHELL


@njit(cache=True, fastmath=False, error_model="numpy")
def _paper_case(ca, da, ra, cb, db, rb):
    """The paper's case I.1 ... IV.2 of two semi-infinite cylinders, from its conditions
    (a is the reference body, b classified against a's disk plane)."""
    dc = _sub(cb, ca)
    c = _dot(da, db)
    hb = _dot(dc, da)  # > 0: b's disk centre below a's disk plane (on a's side)
    sin_t = _norm(_cross(da, db))  # accurate near parallel, unlike sqrt(1 - c^2)
    dpc0 = _perp(dc, da)  # projection of Delta C0 on a's disk plane
    pdb_raw = _perp(db, da)
    pn = _norm(pdb_raw)
    pdb = _scale(pdb_raw, 1.0 / pn) if pn > 0.0 else (0.0, 0.0, 0.0)
    s0 = _dot(dpc0, pdb)
    if abs(c) <= PERP_TOL:
        if s0 >= 0.0:
            vnear = dpc0
            foot_on_ray = False
        else:
            vnear = _axpy(-s0, pdb, dpc0)
            foot_on_ray = True
        if _norm(vnear) <= ra:
            return C_I1
        if foot_on_ray:
            return C_I2
        if hb >= 0.0:
            return C_I3
        return C_I4
    if hb > rb * sin_t:
        # Below the projection plane: C1 is where b's axis line meets the plane.
        dpc1 = _axpy(-hb / c, pdb_raw, dpc0)
        s1 = _dot(dpc1, pdb)
        if s0 * s1 <= 0.0:
            return C_II1
        if _norm(dpc0) - _norm(dpc1) <= 0.0:
            return C_II2
        return C_II3
    if hb < -rb * sin_t:
        if s0 > 0.0:
            return C_III1
        return C_III2
    # b's disk crosses a's disk plane along the chord q1 q2 (rim angles +-alpha0 from the
    # rim's lowest point). IV.1 (disk to disk) when C0_a lies "below the vectors v_i": beyond
    # the normal lines of the projected rim at both q1 and q2, on the side of the arc above
    # the plane (the normal fan of that arc; the text before eq. 46).
    if sin_t <= 1e-15:
        return C_IV2  # parallel axes: b's disk lies in a's disk plane
    e2 = _unit(_cross(da, db))
    e1 = _unit(_axpy(-c, db, da))
    kappa = min(1.0, max(-1.0, -hb / (rb * sin_t)))
    a0 = math.acos(kappa)
    pe1 = _perp(e1, da)
    for sgn in (1.0, -1.0):
        al = sgn * a0
        q = _axpy(rb * math.sin(al), e2, _axpy(rb * math.cos(al), pe1, dpc0))
        tang = _axpy(rb * math.cos(al), e2, _scale(pe1, -rb * math.sin(al)))
        # Towards the above-plane arc (around alpha = pi) from this chord end.
        if -_dot(q, _scale(tang, sgn)) <= 0.0:
            return C_IV2
    return C_IV1


@njit(cache=True, fastmath=False, error_model="numpy")
def _finite_case(feat_a, feat_b):
    """Label id of a separated pair from the features carrying the two closest points."""
    if feat_a == FEAT_RIM and feat_b == FEAT_RIM:
        return C_F_RIM_RIM
    if feat_a == FEAT_RIM:
        return C_F_RIM_DISK if feat_b == FEAT_DISK else C_F_RIM_SHELL
    if feat_b == FEAT_RIM:
        return C_F_DISK_RIM if feat_a == FEAT_DISK else C_F_SHELL_RIM
    return C_F_SHELL_SHELL


@njit(cache=True, fastmath=False, error_model="numpy")
def _outward(q, feat, cy, dy, ly):
    """Outward unit normal of the solid y at its surface point q (shell: radial, disk: -+d),
    or a zero vector on a rim. Taken from the feature, not from the tiny gap vector, whose
    direction is only accurate to eps * |q| / gap."""
    if feat == FEAT_SHELL:
        # Projected twice: far out along the axis one projection leaves eps |q - c| / r.
        return _unit(_perp(_unit(_perp(_sub(q, cy), dy)), dy))
    if feat == FEAT_DISK:
        t = _dot(_sub(q, cy), dy)
        if ly == INF or t <= 0.5 * ly:
            return _scale(dy, -1.0)
        return dy
    return (0.0, 0.0, 0.0)


@njit(cache=True, fastmath=False, error_model="numpy")
def _search(ca, da, la, ra, cb, db, lb, rb, nsamp, out):
    """Primal search. Returns True with a witness inside both in ``out[OUT_PA]`` if it finds an
    overlap; else writes the best separated pair and returns False."""
    best = INF
    pa = ca
    pb = cb
    fa = FEAT_SHELL
    fb = FEAT_SHELL
    best_n = (0.0, 0.0, 0.0)
    ok, dist, ffa, ffb, nrm = _shell_shell(ca, da, la, ra, cb, db, lb, rb)
    if ok:
        gap = dist - ra - rb
        if gap <= 0.0:
            w = _axpy(ra * (dist / (ra + rb)) if dist > 0 else 0.0, nrm, ffa)
            out[OUT_PA], out[OUT_PA + 1], out[OUT_PA + 2] = w[0], w[1], w[2]
            return True
        best = gap
        pa = _axpy(ra, nrm, ffa)
        pb = _axpy(-rb, nrm, ffb)
        best_n = nrm
    # Rims in order of their lower bound dist(rim centre, other) - r, so that the best
    # candidate comes early and prunes the rest.
    ea = _axpy(la, da, ca) if la != INF else ca
    eb = _axpy(lb, db, cb) if lb != INF else cb
    d2, _, _ = _closest_on_solid(ca, cb, db, lb, rb)
    b0 = math.sqrt(d2) - ra
    d2, _, _ = _closest_on_solid(ea, cb, db, lb, rb)
    b1 = math.sqrt(d2) - ra if la != INF else INF
    d2, _, _ = _closest_on_solid(cb, ca, da, la, ra)
    b2 = math.sqrt(d2) - rb
    d2, _, _ = _closest_on_solid(eb, ca, da, la, ra)
    b3 = math.sqrt(d2) - rb if lb != INF else INF
    for _ in range(4):
        rim = 0
        low = b0
        if b1 < low:
            rim, low = 1, b1
        if b2 < low:
            rim, low = 2, b2
        if b3 < low:
            rim, low = 3, b3
        if low >= best:
            break
        if rim == 0:
            b0 = INF
            d2, p, q, feat = _rim_min(ca, da, ra, cb, db, lb, rb, nsamp, best)
        elif rim == 1:
            b1 = INF
            d2, p, q, feat = _rim_min(ea, da, ra, cb, db, lb, rb, nsamp, best)
        elif rim == 2:
            b2 = INF
            d2, p, q, feat = _rim_min(cb, db, rb, ca, da, la, ra, nsamp, best)
        else:
            b3 = INF
            d2, p, q, feat = _rim_min(eb, db, rb, ca, da, la, ra, nsamp, best)
        if d2 == 0.0:
            out[OUT_PA], out[OUT_PA + 1], out[OUT_PA + 2] = p[0], p[1], p[2]
            return True
        if d2 < INF and math.sqrt(d2) < best:
            best = math.sqrt(d2)
            if rim < 2:
                pa, pb, fa, fb = p, q, FEAT_RIM, feat
                best_n = _scale(_outward(q, feat, cb, db, lb), -1.0)
            else:
                pa, pb, fa, fb = q, p, feat, FEAT_RIM
                best_n = _outward(q, feat, ca, da, la)
            if best_n[0] == 0.0 and best_n[1] == 0.0 and best_n[2] == 0.0:
                best_n = _unit(_sub(pb, pa))
    out[OUT_DISTANCE] = best
    out[OUT_NORMAL], out[OUT_NORMAL + 1], out[OUT_NORMAL + 2] = best_n[0], best_n[1], best_n[2]
    out[OUT_PA], out[OUT_PA + 1], out[OUT_PA + 2] = pa[0], pa[1], pa[2]
    out[OUT_PB], out[OUT_PB + 1], out[OUT_PB + 2] = pb[0], pb[1], pb[2]
    out[OUT_CASE] = _finite_case(fa, fb)
    return False


# ------------------------------------------------------------------ the paper's own path
# Two semi-infinite cylinders apart: after _paper_case has classified the pose, each case is
# computed with the construction the paper gives for it (closed forms for I.1, I.2, I.3,
# II.1; 1-D searches converged by Newton to ~1 ulp for the others). The answer is then
# certified by the separating-axis bound exactly as the general method's is; when it does
# not close, solve_into falls back to the general method (status PAPER_FALLBACK).
PAPER_NONE = -1  # not a paper pose (finite body, or overlapping)
PAPER_FALLBACK = 0  # paper path uncertified: the general method answered
PAPER_TAKEN = 1  # the paper path's answer, certified
DISK_ROUNDS = 400  # alternating projections of case I.4, at most


@njit(cache=True, fastmath=False, error_model="numpy")
def _ellipse_eval(x, aa, uu, vv):
    """Squared distance (from the line) of the point ``aa + cos x uu + sin x vv`` of the
    projected rim ellipse, its half-derivative g and the derivative of g."""
    cx = math.cos(x)
    sx = math.sin(x)
    p = (aa[0] + cx * uu[0] + sx * vv[0], aa[1] + cx * uu[1] + sx * vv[1], aa[2] + cx * uu[2] + sx * vv[2])
    dp = (cx * vv[0] - sx * uu[0], cx * vv[1] - sx * uu[1], cx * vv[2] - sx * uu[2])
    g = _dot(p, dp)
    gp = _dot(dp, dp) - (_dot(p, uu) * cx + _dot(p, vv) * sx)
    return _dot(p, p), g, gp


@njit(cache=True, fastmath=False, error_model="numpy")
def _ellipse_at(x, args):
    """``_ellipse_eval`` in the root finder's form: (f, g, g', x); ``args = (aa, uu, vv)``."""
    aa, uu, vv = args
    f, g, gp = _ellipse_eval(x, aa, uu, vv)
    return f, g, gp, x


@njit(cache=True, fastmath=False, error_model="numpy")
def _rim_to_axis(cr, dr, rr, cy, dy):
    """Point of the rim circle (centre cr, normal dr, radius rr) nearest to the axis line of
    y (point cy, unit dy): the projection method's 1-D problem. Projected onto the plane
    normal to dy the rim is the ellipse ``A + cos x U + sin x V`` and the squared distance
    to the line is ``|A + cos x U + sin x V|^2``, smooth in x: 8 samples bracket the
    minima (sign changes of g), :func:`_bracketed_newton` converges each.
    Returns (squared distance, angle, rim point)."""
    u, v = _basis(dr)
    aa = _perp(_sub(cr, cy), dy)
    uu = _scale(_perp(u, dy), rr)
    vv = _scale(_perp(v, dy), rr)
    h = TWO_PI / NSAMP_FAST
    f0, g0, _ = _ellipse_eval(0.0, aa, uu, vv)
    best, bx = f0, 0.0
    fprev, gprev = f0, g0
    for kk in range(1, NSAMP_FAST + 1):
        if kk == NSAMP_FAST:
            f, g = f0, g0
        else:
            f, g, _ = _ellipse_eval(kk * h, aa, uu, vv)
            if f < best:
                best, bx = f, kk * h
        if gprev < 0.0 and g >= 0.0:
            lo, hi = (kk - 1) * h, kk * h
            args = (aa, uu, vv)
            x0 = lo if fprev <= f else hi
            x, how, fx, xx = _bracketed_newton(_ellipse_at, args, lo, hi, gprev, g, x0, INF, ROOT_STEP_TOL)
            if fx <= best:
                best, bx = fx, xx
            if how == ROOT_STEPPED:
                fx, _, _, _ = _ellipse_at(x, args)
                if fx <= best:
                    best, bx = fx, x
        fprev, gprev = f, g
    p = _axpy(rr * math.sin(bx), v, _axpy(rr * math.cos(bx), u, cr))
    return best, bx, p


@njit(cache=True, fastmath=False, error_model="numpy")
def _rim_to_shell(cr, dr, rr, cy, dy, ry):
    """A rim circle against the (semi-infinite) shell of y: (ok, distance, rim point, shell
    point). Not ok when the foot on y's axis falls before y's disk or the rim reaches
    inside the shell's radius (then the shell is not the closest feature)."""
    f, _, p = _rim_to_axis(cr, dr, rr, cy, dy)
    t = _dot(_sub(p, cy), dy)
    w = _perp(_perp(_sub(p, cy), dy), dy)
    rho = _norm(w)
    if t < 0.0 or rho <= ry:
        return False, INF, p, p
    q = _axpy(t, dy, _axpy(ry / rho, w, cy))
    return True, rho - ry, p, q


@njit(cache=True, fastmath=False, error_model="numpy")
def _rim_to_solid(cr, dr, rr, cy, dy, ry, rim_is_a, bound):
    """A rim circle against the whole semi-infinite solid y (disk face, rim and shell), by
    the general 1-D rim search: (distance, point on a, point on b, normal a -> b); distance
    ``inf`` when nothing on the rim beats ``bound``."""
    d2, p, q, feat = _rim_min(cr, dr, rr, cy, dy, INF, ry, NSAMP_FAST, bound)
    if rim_is_a:
        pa, pb = p, q
        n = _scale(_outward(q, feat, cy, dy, INF), -1.0)
    else:
        pa, pb = q, p
        n = _outward(q, feat, cy, dy, INF)
    if n[0] == 0.0 and n[1] == 0.0 and n[2] == 0.0:
        n = _unit(_sub(pb, pa))
    return math.sqrt(d2) if d2 < INF else INF, pa, pb, n


@njit(cache=True, fastmath=False, error_model="numpy")
def _disk_point(p, c, d, r):
    """Point of the disk (centre c, unit normal d, radius r) nearest to p: p projected onto
    the disk's plane, then pulled onto the circle when outside it (eqs. 16-19)."""
    w = _perp(_sub(p, c), d)
    wn = _norm(w)
    if wn > r:
        w = _scale(w, r / wn)
    return _add(c, w)


@njit(cache=True, fastmath=False, error_model="numpy")
def _disk_disk(ca, da, ra, cb, db, rb):
    """Case I.4, the paper's alternating projections between the two disk planes: P_b from
    C0_b, P_a the point of a's disk nearest P_b, P_b the point of b's disk nearest P_a, until
    P_b moves by no more than 4 ulp of the coordinates (400 rounds at most). They converge
    linearly (by ~1/2 a round where two rims meet: ~45 rounds to machine precision; a
    finish by the rim searches after a few rounds was tried and was neither faster nor as
    often certified). (distance, P_a, P_b, normal a -> b)."""
    pb = cb
    pa = ca
    scale = 4.0 * 2.220446049250313e-16 * (_norm(ca) + _norm(cb) + ra + rb)
    for _ in range(DISK_ROUNDS):
        pa = _disk_point(pb, ca, da, ra)
        pn = _disk_point(pa, cb, db, rb)
        moved = _norm(_sub(pn, pb))
        pb = pn
        if moved <= scale:
            break
    pa = _disk_point(pb, ca, da, ra)
    return _norm(_sub(pb, pa)), pa, pb, _unit(_sub(pb, pa))


@njit(cache=True, fastmath=False, error_model="numpy")
def _paper_compute(case, ca, da, ra, cb, db, rb):
    """The paper's construction for ``case``: (distance, point on a, point on b, unit normal
    a -> b); distance ``inf`` when the construction does not apply to the pose."""
    dc = _sub(cb, ca)
    zero = (0.0, 0.0, 0.0)
    if case == C_I1:
        # Eq. 11: b's lowest shell generator over a's disk; the gap is along d_a. The point of
        # b's half-axis nearest to C0_a in projection, taken on b's own axis (t >= 0).
        t = max(0.0, -_dot(dc, db))
        pb = _axpy(rb, _unit(_perp(da, db)), _axpy(t, db, cb))
        depth = _dot(_sub(pb, ca), da)
        pa = _axpy(-depth, da, pb)
        if depth >= 0.0 or _norm(_perp(_sub(pa, ca), da)) > ra:
            return INF, pa, pb, zero
        return -depth, pa, pb, _scale(da, -1.0)
    if case == C_I2:
        # Eqs. 12-13: the common perpendicular of b's axis with a's axis line; its foot on a
        # clamped to a's disk (b above the plane: a's rim), then both radii truncated (chi).
        w1 = _perp(db, da)
        t = -_dot(_perp(dc, da), w1) / _dot(w1, w1)
        f = _axpy(t, db, cb)
        v = _perp(_sub(f, ca), da)
        vn = _norm(v)
        if t <= 0.0 or vn <= ra:
            return INF, f, f, zero
        pa = _axpy(max(0.0, _dot(_sub(f, ca), da)), da, _axpy(ra / vn, v, ca))
        e = _sub(f, pa)
        en = _norm(e)
        if en <= rb:
            return INF, pa, f, zero
        n = _scale(e, 1.0 / en)
        return en - rb, pa, _axpy(-rb, n, f), n
    if case == C_I3:
        # Eqs. 14-15: b's disk stands on its edge across a's plane; the point of its diameter
        # along d_a x d_b nearest a's axis (the corner when beyond b's radius), then a's
        # shell (the foot's depth h >= 0 lies on a's axis range).
        e2 = _unit(_cross(da, db))
        tw = -_dot(dc, e2)
        tw = min(rb, max(-rb, tw))
        pb = _axpy(tw, e2, cb)
        v = _perp(_perp(_sub(pb, ca), da), da)
        vn = _norm(v)
        s = _dot(_sub(pb, ca), da)
        if vn <= ra or s < 0.0:
            return INF, pb, pb, zero
        pa = _axpy(s, da, _axpy(ra / vn, v, ca))
        n = _scale(v, 1.0 / vn)
        return _norm(_sub(pb, pa)), pa, pb, n
    if case == C_II1:
        # Eq. 31: shell to shell, the common perpendicular found on the projection plane.
        ok, dist, ffa, ffb, nrm = _shell_shell(ca, da, INF, ra, cb, db, INF, rb)
        c = _dot(da, db)
        hb = _dot(dc, da)
        if not ok and _norm(_perp(db, da)) <= 1e-12 and hb > 0.0:
            # Parallel axes (p d_b = 0, no common perpendicular): the generators face each
            # other over the depths 0..h (antiparallel; its midpoint stands for the segment)
            # or h..inf (same direction; b's disk edge stands for it).
            v = _perp(_perp(dc, da), da)
            vn = _norm(v)
            if vn <= ra + rb:
                return INF, ca, cb, zero
            nrm = _scale(v, 1.0 / vn)
            depth = 0.5 * hb if c < 0.0 else hb
            pa = _axpy(ra, nrm, _axpy(depth, da, ca))
            pb = _axpy(-rb, nrm, _axpy((depth - hb) / c, db, cb))
            return vn - ra - rb, pa, pb, nrm
        if not ok or dist - ra - rb <= 0.0:
            return INF, ca, cb, zero
        return dist - ra - rb, _axpy(ra, nrm, ffa), _axpy(-rb, nrm, ffb), nrm
    if case == C_II2:
        # Eqs. 32-35: b's rim (an ellipse on the projection plane) against a's shell (a
        # circle there): the rim point nearest a's axis, by Newton on the rim angle.
        ok, dist, p, q = _rim_to_shell(cb, db, rb, ca, da, ra)
        if not ok:
            return INF, ca, cb, zero
        n = _unit(_perp(_unit(_perp(_sub(q, ca), da)), da))
        return dist, q, p, n
    if case == C_II3 or case == C_III2:
        # Eqs. 21-29 / 44: a's rim (its disk's border) against b's shell, a 1-D convex search
        # along the rim; for III.2 b's rim may also sit over a's disk face, for II.3 the
        # shells' common perpendicular may be the nearer (the "line" of eq. 29).
        best = INF
        bpa, bpb, bn = ca, cb, zero
        ok, dist, p, q = _rim_to_shell(ca, da, ra, cb, db, rb)
        if ok:
            best, bpa, bpb = dist, p, q
            bn = _scale(_unit(_perp(_unit(_perp(_sub(q, cb), db)), db)), -1.0)
        if case == C_III2:
            d, pa, pb, n = _rim_to_solid(cb, db, rb, ca, da, ra, False, best)
            if d < best:
                best, bpa, bpb, bn = d, pa, pb, n
        else:
            ok, dist, ffa, ffb, nrm = _shell_shell(ca, da, INF, ra, cb, db, INF, rb)
            if ok and 0.0 < dist - ra - rb < best:
                best, bpa, bpb, bn = dist - ra - rb, _axpy(ra, nrm, ffa), _axpy(-rb, nrm, ffb), nrm
        return best, bpa, bpb, bn
    if case == C_I4:
        return _disk_disk(ca, da, ra, cb, db, rb)
    # III.1 (eqs. 36-43), IV.1 (eqs. 45-51): disk to disk by a 1-D search. The closest pair
    # of two disks has a rim point on one side: each rim against the other solid by the
    # 1-D rim search (Newton on the rim angle to ~1 ulp).
    return _disks_by_rims(ca, da, ra, cb, db, rb, INF)


@njit(cache=True, fastmath=False, error_model="numpy")
def _disks_by_rims(ca, da, ra, cb, db, rb, bound):
    """Disk to disk as two 1-D rim searches, the rim with the lower bound (distance of its
    centre to the other solid, minus its radius) first so that its answer prunes the other;
    only answers below ``bound`` count. (distance, point on a, point on b, normal a -> b)."""
    d2a, _, _ = _closest_on_solid(ca, cb, db, INF, rb)
    d2b, _, _ = _closest_on_solid(cb, ca, da, INF, ra)
    low_a = math.sqrt(d2a) - ra
    low_b = math.sqrt(d2b) - rb
    first_a = low_a <= low_b
    best = bound
    bpa, bpb, bn = ca, cb, (0.0, 0.0, 0.0)
    for k in range(2):
        rim_a = (k == 0) == first_a
        if (low_a if rim_a else low_b) >= best:
            continue  # this rim cannot beat the best so far
        if rim_a:
            d, pa, pb, n = _rim_to_solid(ca, da, ra, cb, db, rb, True, best)
        else:
            d, pa, pb, n = _rim_to_solid(cb, db, rb, ca, da, ra, False, best)
        if d < best:
            best, bpa, bpb, bn = d, pa, pb, n
    if not best < bound:
        return INF, ca, cb, (0.0, 0.0, 0.0)
    return best, bpa, bpb, bn


@njit(cache=True, fastmath=False, error_model="numpy")
def _paper_solve(ca, da, ra, cb, db, rb, tol, out):
    """Paper path for two semi-infinite cylinders not shown overlapping: writes the answer
    and returns True when the separating-axis certificate closes, else returns False."""
    case = _paper_case(ca, da, ra, cb, db, rb)
    if _dot(da, db) > 0.0 and (case == C_II2 or case == C_II3 or case == C_IV1):
        # Outside the paper's setting (b's axis points into a's side, so b runs on below
        # the plane): these constructions do not hold there (measured: 0 % certify). II.1's
        # closed form is cheap to try (it holds for parallel axes).
        return False
    if case == C_IV2:
        # b's disk crosses the plane. "As below" (its II.x sub-case alone) certifies on only
        # ~1/3 of random IV.2 poses: the part of b above the plane meets a's disk or rim.
        # So all three features of the below cases: II.1's shell pair (closed form), then
        # b's rim against all of a (II.2's feature, with a's disk) and a's rim against all
        # of b (II.3's), by the 1-D rim searches pruned by the best so far.
        d = INF
        pa, pb, n = ca, cb, (0.0, 0.0, 0.0)
        ok, dist, ffa, ffb, nrm = _shell_shell(ca, da, INF, ra, cb, db, INF, rb)
        if ok and dist - ra - rb > 0.0:
            d, pa, pb, n = dist - ra - rb, _axpy(ra, nrm, ffa), _axpy(-rb, nrm, ffb), nrm
        d1, pa1, pb1, n1 = _disks_by_rims(ca, da, ra, cb, db, rb, d)
        if d1 < d:
            d, pa, pb, n = d1, pa1, pb1, n1
    else:
        d, pa, pb, n = _paper_compute(case, ca, da, ra, cb, db, rb)
    if not (0.0 < d < INF) or (n[0] == 0.0 and n[1] == 0.0 and n[2] == 0.0):
        return False
    if -_sep_value(n, ca, da, INF, ra, cb, db, INF, rb) < d - tol:
        return False
    out[OUT_DISTANCE] = d
    out[OUT_PA], out[OUT_PA + 1], out[OUT_PA + 2] = pa[0], pa[1], pa[2]
    out[OUT_PB], out[OUT_PB + 1], out[OUT_PB + 2] = pb[0], pb[1], pb[2]
    out[OUT_NORMAL], out[OUT_NORMAL + 1], out[OUT_NORMAL + 2] = n[0], n[1], n[2]
    out[OUT_PENETRATION] = 0.0
    out[OUT_CASE] = case
    return True


@njit(cache=True, fastmath=False, error_model="numpy")
def solve_into(ca, da, la, ra, cb, db, lb, rb, out):
    """Solve one pair into ``out`` (length OUT_SIZE). Vectors are 3-tuples, ``r`` radii."""
    solve_status(ca, da, la, ra, cb, db, lb, rb, out, True)


@njit(cache=True, fastmath=False, error_model="numpy")
def solve_status(ca, da, la, ra, cb, db, lb, rb, out, use_paper):
    """:func:`solve_into` that also says which path answered (``PAPER_NONE``, ``PAPER_FALLBACK``
    or ``PAPER_TAKEN``); ``use_paper=False`` forces the general method (for comparison)."""
    status = PAPER_NONE
    overlap = False
    w = ca
    n = da
    for x in range(2):
        if x == 0:
            tpar = _clip_axis(ca, da, la, cb, db, lb, rb)
            if tpar >= 0.0:
                w = _axpy(tpar, da, ca)
                overlap = True
                break
        else:
            tpar = _clip_axis(cb, db, lb, ca, da, la, ra)
            if tpar >= 0.0:
                w = _axpy(tpar, db, cb)
                overlap = True
                break
    if not overlap:
        tol = 1e-11 * max(ra, rb) + 1e-15 * (_norm(ca) + _norm(cb))
        if use_paper and la == INF and lb == INF:
            if _paper_solve(ca, da, ra, cb, db, rb, tol, out):
                return PAPER_TAKEN
            status = PAPER_FALLBACK
        best_d = INF
        best_pa = ca
        best_pb = cb
        best_case = C_F_SHELL_SHELL
        best_n = da
        certified = False
        for npass in range(3):
            nsamp = NSAMP_FAST if npass == 0 else (NSAMP_DENSE if npass == 1 else NSAMP_DENSE * 8)
            overlap = _search(ca, da, la, ra, cb, db, lb, rb, nsamp, out)
            if overlap:
                break
            d = out[OUT_DISTANCE]
            if d < best_d:
                best_d = d
                best_pa = (out[OUT_PA], out[OUT_PA + 1], out[OUT_PA + 2])
                best_pb = (out[OUT_PB], out[OUT_PB + 1], out[OUT_PB + 2])
                best_case = out[OUT_CASE]
                best_n = (out[OUT_NORMAL], out[OUT_NORMAL + 1], out[OUT_NORMAL + 2])
            n = best_n
            if -_sep_value(n, ca, da, la, ra, cb, db, lb, rb) >= best_d - tol:
                certified = True
                break
        if not overlap and not certified:
            # Last resort (never seen in tests): alternating projections from the best pair
            # converge to a common point if the solids overlap, else to a closest pair.
            x = best_pb
            for _ in range(2000):
                _, y, _ = _closest_on_solid(x, ca, da, la, ra)
                d2, x, _ = _closest_on_solid(y, cb, db, lb, rb)
                if d2 == 0.0:
                    break
            dd = math.sqrt(d2)
            if dd <= tol:
                overlap = True
                out[OUT_PA], out[OUT_PA + 1], out[OUT_PA + 2] = x[0], x[1], x[2]
            elif dd < best_d:
                best_d, best_pa, best_pb = dd, y, x
                n = _unit(_sub(best_pb, best_pa))
        if overlap:
            w = (out[OUT_PA], out[OUT_PA + 1], out[OUT_PA + 2])
        else:
            out[OUT_DISTANCE] = best_d
            out[OUT_PA], out[OUT_PA + 1], out[OUT_PA + 2] = best_pa[0], best_pa[1], best_pa[2]
            out[OUT_PB], out[OUT_PB + 1], out[OUT_PB + 2] = best_pb[0], best_pb[1], best_pb[2]
            out[OUT_NORMAL], out[OUT_NORMAL + 1], out[OUT_NORMAL + 2] = n[0], n[1], n[2]
            out[OUT_PENETRATION] = 0.0
            out[OUT_CASE] = best_case
            if la == INF and lb == INF:
                out[OUT_CASE] = _paper_case(ca, da, ra, cb, db, rb)
            return status
    # Overlap: minimum translation distance of b along the best separating normal.
    depth, n, fam = _penetration(ca, da, la, ra, cb, db, lb, rb, _unit(_add(_sub(cb, ca), db)))
    n = _snap(n, da, la, db, lb)  # the direction the depth was evaluated at
    if depth < 0.0:
        depth = 0.0
    # Support ties (a shell generator, a face) resolve towards the witness; a witness far
    # out along nearly parallel semi-infinite axes would give points that round at its
    # scale, so then resolve towards the bases (the support points are equally valid).
    near = max(ra, rb) + _norm(_sub(cb, ca))
    if _norm(_sub(w, ca)) > 1e3 * near:
        w = _scale(_add(ca, cb), 0.5)
    _, sa = _support(n, ca, da, la, ra, w)
    _, sb = _support(_scale(n, -1.0), cb, db, lb, rb, w)
    out[OUT_DISTANCE] = 0.0
    out[OUT_PA], out[OUT_PA + 1], out[OUT_PA + 2] = sa[0], sa[1], sa[2]
    out[OUT_PB], out[OUT_PB + 1], out[OUT_PB + 2] = sb[0], sb[1], sb[2]
    out[OUT_NORMAL], out[OUT_NORMAL + 1], out[OUT_NORMAL + 2] = n[0], n[1], n[2]
    out[OUT_PENETRATION] = depth
    out[OUT_CASE] = fam
    return status


@njit(cache=True, fastmath=False, error_model="numpy")
def solve_one(ax, ay, az, dax, day, daz, la, ra, bx, by, bz, dbx, dby, dbz, lb, rb):
    """Scalar entry point: one pair from plain floats (axes already unit); returns a row."""
    out = np.empty(OUT_SIZE)
    solve_into((ax, ay, az), (dax, day, daz), la, ra, (bx, by, bz), (dbx, dby, dbz), lb, rb, out)
    return out


_PACKED = types.Array(types.float64, 1, "C", readonly=True)


@njit(
    types.void(_PACKED, _PACKED, types.Array(types.float64, 1, "C")),
    cache=True,
    fastmath=False,
    error_model="numpy",
)
def solve_packed_into(pa, pb, out):
    """Scalar entry point of :func:`daemon.geometry.separation`: two cylinders packed as
    read-only float64 buffers ``(cx, cy, cz, dx, dy, dz, L, r)`` (axes already unit) into the
    caller's row ``out`` (OUT_SIZE). Compiled for this one signature, so the wrapper can call
    the compiled entry point (:data:`solve_packed_entry`) without numba's per-call typing."""
    solve_into(
        (pa[0], pa[1], pa[2]),
        (pa[3], pa[4], pa[5]),
        pa[6],
        pa[7],
        (pb[0], pb[1], pb[2]),
        (pb[3], pb[4], pb[5]),
        pb[6],
        pb[7],
        out,
    )


# The compiled wrapper of the one overload (numba's dispatcher resolves types on every call;
# this skips that). Falls back to the dispatcher should numba's layout ever differ.
solve_packed_entry = getattr(
    solve_packed_into.overloads.get(solve_packed_into.signatures[0]), "entry_point", solve_packed_into
)


@njit(cache=True, fastmath=False, error_model="numpy")
def solve_one_status(ax, ay, az, dax, day, daz, la, ra, bx, by, bz, dbx, dby, dbz, lb, rb, use_paper):
    """:func:`solve_one` plus the path status (see :func:`solve_status`), for tests and the
    bench: ``(row, status)``."""
    out = np.empty(OUT_SIZE)
    st = solve_status(
        (ax, ay, az), (dax, day, daz), la, ra, (bx, by, bz), (dbx, dby, dbz), lb, rb, out, use_paper
    )
    return out, st


@njit(cache=True, fastmath=False, error_model="numpy")
def solve_batch(base_a, axis_a, len_a, rad_a, base_b, axis_b, len_b, rad_b, out):
    """Batch entry point: rows i of (M,3)/(M,) arrays (unit axes) into ``out`` (M, OUT_SIZE),
    one row after the other (tests and the bench; the daemon's is ``solve_batch_checked``)."""
    m = base_a.shape[0]
    for i in range(m):
        solve_into(
            (base_a[i, 0], base_a[i, 1], base_a[i, 2]),
            (axis_a[i, 0], axis_a[i, 1], axis_a[i, 2]),
            len_a[i],
            rad_a[i],
            (base_b[i, 0], base_b[i, 1], base_b[i, 2]),
            (axis_b[i, 0], axis_b[i, 1], axis_b[i, 2]),
            len_b[i],
            rad_b[i],
            out[i],
        )


@njit(cache=True, fastmath=False, error_model="numpy")
def solve_batch_checked(
    base_a, axis_a, len_a, dia_a, base_b, axis_b, len_b, dia_b, dist, pa, pb, nrm, pen, case
):
    """Batch entry point of :func:`daemon.geometry.separation_batch`: validates, normalises
    and solves row i of raw (M,3)/(M,) arrays in one pass, straight into the result arrays
    ``dist`` (M,), ``pa``, ``pb``, ``nrm`` (M,3), ``pen`` (M,), ``case`` (M,) int.

    Axes are normalised exactly as :class:`daemon.geometry.types.Cylinder` does (same
    operations in the same order, rows unit to 4 ulp kept), radii are ``0.5 * diameter``,
    so a row gives the bits of the scalar call. Returns 0, or ``i + 1`` for the first row i
    with a value the Python wrapper rejects (it then re-checks to name the argument)."""
    m = base_a.shape[0]
    row = np.empty(OUT_SIZE)
    for i in range(m):
        ax, ay, az = base_a[i, 0], base_a[i, 1], base_a[i, 2]
        bx, by, bz = base_b[i, 0], base_b[i, 1], base_b[i, 2]
        ux, uy, uz = axis_a[i, 0], axis_a[i, 1], axis_a[i, 2]
        vx, vy, vz = axis_b[i, 0], axis_b[i, 1], axis_b[i, 2]
        la = len_a[i]
        lb = len_b[i]
        ra = 0.5 * dia_a[i]
        rb = 0.5 * dia_b[i]
        na = math.sqrt((ux * ux + uy * uy) + uz * uz)
        nb = math.sqrt((vx * vx + vy * vy) + vz * vz)
        finite = (ax - ax) + (ay - ay) + (az - az) + (bx - bx) + (by - by) + (bz - bz) == 0.0
        if not (
            finite
            and math.isfinite(ux + uy + uz)
            and math.isfinite(vx + vy + vz)
            and math.isfinite(na)
            and na > 0.0
            and math.isfinite(nb)
            and nb > 0.0
            and la > 0.0
            and lb > 0.0
            and math.isfinite(ra)
            and ra > 0.0
            and math.isfinite(rb)
            and rb > 0.0
        ):
            return i + 1
        if not abs(na - 1.0) <= 4.0 * 2.220446049250313e-16:
            ux, uy, uz = ux / na, uy / na, uz / na
        if not abs(nb - 1.0) <= 4.0 * 2.220446049250313e-16:
            vx, vy, vz = vx / nb, vy / nb, vz / nb
        solve_into((ax, ay, az), (ux, uy, uz), la, ra, (bx, by, bz), (vx, vy, vz), lb, rb, row)
        dist[i] = row[OUT_DISTANCE]
        pa[i, 0], pa[i, 1], pa[i, 2] = row[OUT_PA], row[OUT_PA + 1], row[OUT_PA + 2]
        pb[i, 0], pb[i, 1], pb[i, 2] = row[OUT_PB], row[OUT_PB + 1], row[OUT_PB + 2]
        nrm[i, 0], nrm[i, 1], nrm[i, 2] = row[OUT_NORMAL], row[OUT_NORMAL + 1], row[OUT_NORMAL + 2]
        pen[i] = row[OUT_PENETRATION]
        case[i] = int(row[OUT_CASE])
    return 0
