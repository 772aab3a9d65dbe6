"""Back-lit microscope images of cylinders, exact at the outline (the simulated cameras' optics).

Model, per camera and frame:

* Each cylinder projects orthographically (``daemon.vision.camera_model``) onto its exact
  silhouette: the convex hull of its two end-disk ellipses = ellipse ∪ parallelogram ∪ ellipse.
  A semi-infinite cylinder is cut beyond the region of interest.
* Coverage of a pixel by one object is ``Phi(-sd / sigma_eff)`` with ``sd`` the exact signed
  distance (px) to the silhouette, ``sigma_eff^2 = sigma^2 + 1/12`` (Gaussian blur convolved with
  the pixel box), ``sigma = sqrt(blur_sigma^2 + (defocus_sigma_per_m * dz)^2)`` where ``dz`` (m)
  is the depth of the nearest axis point from the focal plane: blur grows along a tilted part.
  Coverages of separate objects add (blur acts on transmitted light), clipped to 1.
* Intensity ``I = V (bg (1 - C) + fg C)`` with vignetting ``V = 1 - vignetting r^2`` (r: distance
  from the sensor centre over the half-diagonal); shot and read noise as in EMVA 1288,
  ``var = I / electrons_per_dn + read_noise^2`` (DN), then rounded to the output depth.

The analytic value is computed only in a band of ``4 sigma_eff + 2`` px around each outline;
elsewhere the coverage is exactly 0 or 1 to within 3e-5. This is the ground truth the vision
tests measure against; OpenCV's anti-aliased ``fillPoly`` biases edges by ~0.44 px and is not used.
The kernel is compiled with numba and works on 8x8 tiles, so only tiles near an outline cost
more than a constant fill.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from daemon.geometry.types import Cylinder
from daemon.vision.camera_model import CameraModel

#: (x, y, width, height) of a region of interest on the full sensor, pixels.
Roi = tuple[int, int, int, int]

_TILE = 8

# Slots of the per-cylinder parameter vector (_cylinder_params packs it, the kernels read it).
# Image quantities are in ROI pixel coordinates (x = column, y = row, origin at the ROI's
# top-left pixel); "unit" vectors are unit length in that frame.
P_P0X = 0  #: near end-disk centre (the cylinder's base), x, px
P_P0Y = 1  #: near end-disk centre, y, px
P_P1X = 2  #: far end-disk centre (of the visible length), x, px
P_P1Y = 3  #: far end-disk centre, y, px
P_MAJX = 4  #: end ellipse's major-axis direction, unit vector, x
P_MAJY = 5  #: end ellipse's major-axis direction, unit vector, y
P_SEMI_A = 6  #: end ellipse's semi-major axis, px
P_SEMI_B = 7  #: end ellipse's semi-minor axis, px (~0: the disk is seen edge-on)
P_WX = 8  #: half-chord w (end-ellipse point farthest across the axis, from the centre), x, px
P_WY = 9  #: half-chord w, y, px
P_HAS_PAR = 10  #: 1.0 if the silhouette has a parallelogram between the end ellipses, else 0.0
P_AXX = 11  #: projected axis direction, x, px per m along the 3-D axis
P_AXY = 12  #: projected axis direction, y, px per m along the 3-D axis
P_LENGTH = 13  #: visible length along the 3-D axis, m (the far end cut beyond the ROI)
P_Z0 = 14  #: depth of the base from the focal plane along the view, m
P_ZDIR = 15  #: depth change per metre along the axis (view direction . axis), m/m
P_BAND = 16  #: half-width of the band around the outline computed analytically, px
P_LOX = 17  #: bounding box of the silhouette plus the band, min x, px
P_LOY = 18  #: bounding box, min y, px
P_HIX = 19  #: bounding box, max x, px
P_HIY = 20  #: bounding box, max y, px
P_AXNORM = 21  #: length of the projected axis (P_AXX, P_AXY), px/m
P_UX = 22  #: projected axis direction, unit vector, x
P_UY = 23  #: projected axis direction, unit vector, y
P_HALF = 24  #: half-width h of the parallelogram across the axis, px
P_WT = 25  #: component of w along the axis (w . u), px
P_LEN_PX = 26  #: projected visible length (P_AXNORM * P_LENGTH), px
P_VX = 27  #: conjugate semi-diameter v of the end ellipse, pointing along the axis, x, px
P_VY = 28  #: conjugate semi-diameter v, y, px
_NPARAM = P_VY + 1  # length of the parameter vector: 29 floats


@dataclass(frozen=True)
class RenderParams:
    """Optics and sensor of a simulated camera. Grey levels are given on an 8-bit scale (DN)."""

    background: float = 200.0  #: bright field, DN
    foreground: float = 30.0  #: fully covered (dark part), DN
    blur_sigma: float = 0.8  #: in-focus Gaussian PSF sigma, px
    #: Blur sigma growth per metre of defocus, px/m (~ NA / (2 pixel)): NA 0.02, a typical 1x telecentric
    #: lens, so the paper's start pose 1.3 mm off camera i's focal plane is still measurable.
    defocus_sigma_per_m: float = 3.0e3
    focus_depth: float = 0.0  #: focal plane {q : d . q = focus_depth}, m along the view
    vignetting: float = 0.15  #: relative fall-off at the sensor corner
    electrons_per_dn: float = 39.0  #: conversion gain K (shot noise var = I / K)
    read_noise: float = 0.6  #: DN rms
    bit_depth: int = 8  #: 8 -> uint8; 9..16 -> uint16 with levels scaled by 2^(b-8)
    noise: bool = True

    def __post_init__(self) -> None:
        if not 8 <= self.bit_depth <= 16:
            raise ValueError(f"bit_depth: expected 8..16, got {self.bit_depth}")
        if self.blur_sigma < 0 or self.defocus_sigma_per_m < 0:
            raise ValueError("blur_sigma and defocus_sigma_per_m must be >= 0")


def _cylinder_params(cyl: Cylinder, cam: CameraModel, roi: Roi, p: RenderParams) -> np.ndarray | None:
    """Silhouette geometry of one cylinder in ROI pixel coordinates, packed for the kernel."""
    x0, y0, w, h = roi
    J = cam.J
    origin = np.array([x0, y0], dtype=float)
    d = cam.view_direction
    a = cyl.axis
    p0 = cam.project(cyl.base) - origin
    ax2 = J @ a  # px per metre along the axis
    ax2_norm = float(np.linalg.norm(ax2))
    # Disk of radius R normal to a projects to the ellipse {M x : |x| <= 1}.
    e1 = np.cross(a, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.5:
        e1 = np.cross(a, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    M = cyl.radius * np.column_stack([J @ e1, J @ e2])
    U, S, _ = np.linalg.svd(M)
    A, B = float(S[0]), float(S[1])
    zdir = float(d @ a)
    z0 = float(d @ cyl.base) - p.focus_depth
    # Visible length: the far end is cut well outside the ROI for long/semi-infinite parts.
    if ax2_norm < 1e-9:
        length = 0.0
    else:
        corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=float)
        reach = float(np.max(np.linalg.norm(corners - p0, axis=1))) + A + 64.0
        length = min(cyl.length, reach / ax2_norm)
    sig_end = [math.hypot(p.blur_sigma, p.defocus_sigma_per_m * (z0 + t * zdir)) for t in (0.0, length)]
    band = 4.0 * math.sqrt(max(sig_end) ** 2 + 1.0 / 12.0) + 2.0
    p1 = p0 + ax2 * length
    # Cull: bounding box of the silhouette plus the band against the ROI.
    lo = np.minimum(p0, p1) - A - band
    hi = np.maximum(p0, p1) + A + band
    if hi[0] < 0 or hi[1] < 0 or lo[0] > w or lo[1] > h:
        return None
    if ax2_norm >= 1e-9 and length > 0:
        u = ax2 / ax2_norm
        nperp = np.array([-u[1], u[0]])
        mt = M.T @ nperp
        half = float(np.linalg.norm(mt))
        xw = mt / half if half > 0 else np.array([1.0, 0.0])
        wv = M @ xw
        # Conjugate semi-diameter, pointing along the axis: the end ellipse's outer half-arcs
        # are p0 + cos(f) w - sin(f) v and p1 + cos(f) w + sin(f) v, f in [0, pi].
        vv = M @ np.array([-xw[1], xw[0]])
        if vv @ u < 0:
            vv = -vv
        has_par = 1.0 if half > 1e-9 else 0.0
    else:
        u = np.array([1.0, 0.0])
        half = 0.0
        wv = np.zeros(2)
        vv = np.zeros(2)
        has_par = 0.0
    out = np.zeros(_NPARAM)
    out[P_P0X], out[P_P0Y] = p0
    out[P_P1X], out[P_P1Y] = p1
    out[P_MAJX], out[P_MAJY] = U[:, 0]
    out[P_SEMI_A] = A
    out[P_SEMI_B] = B
    out[P_WX], out[P_WY] = wv
    out[P_HAS_PAR] = has_par
    out[P_AXX], out[P_AXY] = ax2
    out[P_LENGTH] = length
    out[P_Z0] = z0
    out[P_ZDIR] = zdir
    out[P_BAND] = band
    out[P_LOX], out[P_LOY] = lo
    out[P_HIX], out[P_HIY] = hi
    out[P_AXNORM] = ax2_norm
    out[P_UX], out[P_UY] = u
    out[P_HALF] = half
    out[P_WT] = float(wv @ u)
    out[P_LEN_PX] = ax2_norm * length
    out[P_VX], out[P_VY] = vv
    return out


@numba.njit(cache=True)
def _ellipse_foot(e0: float, e1: float, q0: float, q1: float) -> tuple[float, float, float]:
    """Signed distance from (q0, q1) to the ellipse (x/e0)^2 + (y/e1)^2 = 1 (e0 >= e1 >= 0) and
    the closest point (x, y) on it (Eberly's method; the root by monotone Newton). A flat
    ellipse (e1 ~ 0) is a segment: distance >= 0."""
    y0 = abs(q0)
    y1 = abs(q1)
    sx = 1.0 if q0 >= 0.0 else -1.0
    sy = 1.0 if q1 >= 0.0 else -1.0
    if e1 < 1e-9:
        x0 = min(y0, e0)
        return math.sqrt((y0 - x0) ** 2 + y1 * y1), sx * x0, 0.0
    if e0 - e1 <= 1e-12 * e0:  # a circle
        r = math.sqrt(y0 * y0 + y1 * y1)
        if r == 0.0:
            return -e0, e0, 0.0
        return r - e0, e0 * q0 / r, e0 * q1 / r
    # Points within 1e-7 semi-axes of an ellipse axis are on it: the Newton start s = z1 - 1
    # would sit at the pole of 1/(s+1); the distance changes by < 1e-7 semi-axes.
    if y0 < 1e-7 * e0:
        y0 = 0.0
    if y1 < 1e-7 * e1:
        y1 = 0.0
    z0 = y0 / e0
    z1 = y1 / e1
    g = z0 * z0 + z1 * z1 - 1.0
    sign = 1.0 if g >= 0.0 else -1.0
    if y1 > 0.0:
        if y0 > 0.0:
            if g == 0.0:
                return 0.0, q0, q1
            # Root of F(s) = (n0/(s+r0))^2 + (z1/(s+1))^2 - 1, convex and decreasing on s > -1:
            # Newton from s = z1 - 1 (where F >= 0) converges monotonically from the left.
            r0 = (e0 / e1) * (e0 / e1)
            n0 = r0 * z0
            s = z1 - 1.0
            for _ in range(40):
                ra = n0 / (s + r0)
                rb = z1 / (s + 1.0)
                f = ra * ra + rb * rb - 1.0
                df = -2.0 * (ra * ra / (s + r0) + rb * rb / (s + 1.0))
                step = f / df
                s -= step
                if abs(step) <= 1e-13 * (1.0 + abs(s)):
                    break
            x0 = r0 * y0 / (s + r0)
            x1 = y1 / (s + 1.0)
            return sign * math.sqrt((x0 - y0) ** 2 + (x1 - y1) ** 2), sx * x0, sy * x1
        return sign * abs(y1 - e1), 0.0, sy * e1
    numer = e0 * y0
    denom = e0 * e0 - e1 * e1
    if numer < denom:
        xd = numer / denom
        x0 = e0 * xd
        x1 = e1 * math.sqrt(max(1.0 - xd * xd, 0.0))
        return sign * math.sqrt((x0 - y0) ** 2 + x1 * x1), sx * x0, x1
    return sign * abs(y0 - e0), sx * e0, 0.0


@numba.njit(cache=True)
def _ellipse_distance(e0: float, e1: float, y0: float, y1: float) -> float:
    """Signed distance to the ellipse (see :func:`_ellipse_foot`)."""
    return _ellipse_foot(e0, e1, y0, y1)[0]


@numba.njit(cache=True)
def _coverage(sd: float, sig: float) -> float:
    """0.5 erfc(sd / (sig sqrt 2)): Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7, i.e. < 3e-5 DN
    on a 200 DN step), ~3x cheaper than math.erfc."""
    x = abs(sd) / (sig * 1.4142135623730951)
    t = 1.0 / (1.0 + 0.3275911 * x)
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))))
    half_erfc = 0.5 * poly * math.exp(-x * x)
    return half_erfc if sd >= 0.0 else 1.0 - half_erfc


@numba.njit(cache=True)
def _segment_distance(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    dx = bx - ax
    dy = by - ay
    ll = dx * dx + dy * dy
    t = 0.0 if ll == 0.0 else ((px - ax) * dx + (py - ay) * dy) / ll
    t = min(max(t, 0.0), 1.0)
    qx = ax + t * dx - px
    qy = ay + t * dy - py
    return math.sqrt(qx * qx + qy * qy)


@numba.njit(cache=True)
def _parallelogram_sd_exact(px: float, py: float, c: np.ndarray) -> float:
    """Signed distance to the parallelogram p0 +- w, p1 +- w from its four edges."""
    ax, ay = c[P_P0X] + c[P_WX], c[P_P0Y] + c[P_WY]
    bx, by = c[P_P1X] + c[P_WX], c[P_P1Y] + c[P_WY]
    cx, cy = c[P_P1X] - c[P_WX], c[P_P1Y] - c[P_WY]
    dx, dy = c[P_P0X] - c[P_WX], c[P_P0Y] - c[P_WY]
    dist = min(
        min(_segment_distance(px, py, ax, ay, bx, by), _segment_distance(px, py, bx, by, cx, cy)),
        min(_segment_distance(px, py, cx, cy, dx, dy), _segment_distance(px, py, dx, dy, ax, ay)),
    )
    s1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    s2 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
    s3 = (dx - cx) * (py - cy) - (dy - cy) * (px - cx)
    s4 = (ax - dx) * (py - dy) - (ay - dy) * (px - dx)
    inside = (s1 >= 0 and s2 >= 0 and s3 >= 0 and s4 >= 0) or (s1 <= 0 and s2 <= 0 and s3 <= 0 and s4 <= 0)
    return -dist if inside else dist


@numba.njit(cache=True)
def _parallelogram_sd(px: float, py: float, c: np.ndarray) -> float:
    """Signed distance to the parallelogram between the end chords (exact).

    Local frame: t along the projected axis u, n across it; the sides are n = +-h, the chords
    run along w (w . u = w_t), so in the sheared coordinate s = t - (w_t / h) n the
    parallelogram is 0 <= s <= L, |n| <= h. The common cases (inside, beside a side) are closed
    form; corners and the regions beyond the chords fall back to the four segment distances.
    """
    if c[P_HAS_PAR] == 0.0:
        return 1e30
    rx = px - c[P_P0X]
    ry = py - c[P_P0Y]
    t = rx * c[P_UX] + ry * c[P_UY]
    nn = -rx * c[P_UY] + ry * c[P_UX]
    h = c[P_HALF]
    wt = c[P_WT]
    length = c[P_LEN_PX]
    an = abs(nn)
    if an <= h:
        s = t - (wt / h) * nn
        if 0.0 <= s <= length:
            k = h / math.sqrt(h * h + wt * wt)
            return -min(h - an, min(s, length - s) * k)
        return _parallelogram_sd_exact(px, py, c)
    lo = wt if nn > 0 else -wt
    if lo <= t <= lo + length:
        return an - h
    return _parallelogram_sd_exact(px, py, c)


@numba.njit(cache=True)
def _ellipse_sd_at(
    px: float, py: float, cx: float, cy: float, c: np.ndarray, limit: float, far_end: bool
) -> tuple[float, bool]:
    """Signed distance to one end ellipse and whether its closest point lies on the outer arc
    (beyond the chord, so on the silhouette's outline). Returns a bound beyond +-limit when the
    point is certainly farther than ``limit`` from the ellipse (outside or inside)."""
    rx = px - cx
    ry = py - cy
    r = math.sqrt(rx * rx + ry * ry)
    if r - c[P_SEMI_A] > limit:
        return r - c[P_SEMI_A], False
    if c[P_SEMI_B] - r > limit:
        return r - c[P_SEMI_B], False
    u0 = rx * c[P_MAJX] + ry * c[P_MAJY]
    u1 = -rx * c[P_MAJY] + ry * c[P_MAJX]
    sd, f0, f1 = _ellipse_foot(c[P_SEMI_A], c[P_SEMI_B], u0, u1)
    if c[P_HAS_PAR] == 0.0:
        return sd, True
    # Foot in the parallelogram's sheared coordinate s (0 at the near chord, L at the far one).
    fx = cx + f0 * c[P_MAJX] - f1 * c[P_MAJY] - c[P_P0X]
    fy = cy + f0 * c[P_MAJY] + f1 * c[P_MAJX] - c[P_P0Y]
    t = fx * c[P_UX] + fy * c[P_UY]
    nn = -fx * c[P_UY] + fy * c[P_UX]
    s = t - (c[P_WT] / c[P_HALF]) * nn
    outer = s >= c[P_LEN_PX] - 1e-9 if far_end else s <= 1e-9
    return sd, outer


@numba.njit(cache=True)
def _outer_arc_distance(px: float, py: float, cx: float, cy: float, c: np.ndarray, sv: float) -> float:
    """Distance to the outer half-arc cx + cos(f) w + sv sin(f) v, f in [0, pi]: the best of 17
    samples, refined by golden-section search in the neighbouring brackets."""
    best_k = 0
    best = 1e300
    for k in range(17):
        f = math.pi * k / 16.0
        ex = cx + math.cos(f) * c[P_WX] + sv * math.sin(f) * c[P_VX] - px
        ey = cy + math.cos(f) * c[P_WY] + sv * math.sin(f) * c[P_VY] - py
        d2 = ex * ex + ey * ey
        if d2 < best:
            best = d2
            best_k = k
    lo = math.pi * max(best_k - 1, 0) / 16.0
    hi = math.pi * min(best_k + 1, 16) / 16.0
    gr = 0.5 * (math.sqrt(5.0) - 1.0)
    for _ in range(32):
        f1 = hi - gr * (hi - lo)
        f2 = lo + gr * (hi - lo)
        ex = cx + math.cos(f1) * c[P_WX] + sv * math.sin(f1) * c[P_VX] - px
        ey = cy + math.cos(f1) * c[P_WY] + sv * math.sin(f1) * c[P_VY] - py
        d1 = ex * ex + ey * ey
        ex = cx + math.cos(f2) * c[P_WX] + sv * math.sin(f2) * c[P_VX] - px
        ey = cy + math.cos(f2) * c[P_WY] + sv * math.sin(f2) * c[P_VY] - py
        d2 = ex * ex + ey * ey
        if d1 < d2:
            hi = f2
        else:
            lo = f1
        best = min(best, min(d1, d2))
    return math.sqrt(best)


@numba.njit(cache=True)
def _cyl_sd(px: float, py: float, c: np.ndarray, limit: float) -> float:
    """Signed distance (px) to the silhouette ellipse ∪ parallelogram ∪ ellipse.

    Outside, the distance to a union is the least distance to its pieces. Inside, the pieces'
    own boundaries partly run inside the union (chords, inner half-arcs), so the depth is the
    distance to the outline proper: the two side segments and the outer half-arcs. Values
    beyond +-limit may be bounds only.
    """
    sd_p = _parallelogram_sd(px, py, c)
    if sd_p < -limit:
        return sd_p
    sd0, outer0 = _ellipse_sd_at(px, py, c[P_P0X], c[P_P0Y], c, limit, False)
    if sd0 < -limit:
        return sd0
    sd1, outer1 = 1e30, False
    if c[P_LENGTH] > 0.0:
        sd1, outer1 = _ellipse_sd_at(px, py, c[P_P1X], c[P_P1Y], c, limit, True)
        if sd1 < -limit:
            return sd1
    if sd_p >= 0.0 and sd0 >= 0.0 and sd1 >= 0.0:
        return min(sd_p, min(sd0, sd1))
    if sd0 > limit and sd1 > limit:
        # Inside the parallelogram only and more than ``limit`` from both end ellipses (hence
        # from the chords and corners): the parallelogram's own depth is the outline's.
        return sd_p
    depth = 1e30
    if c[P_HAS_PAR] != 0.0:
        depth = min(
            _segment_distance(
                px, py, c[P_P0X] + c[P_WX], c[P_P0Y] + c[P_WY], c[P_P1X] + c[P_WX], c[P_P1Y] + c[P_WY]
            ),
            _segment_distance(
                px, py, c[P_P0X] - c[P_WX], c[P_P0Y] - c[P_WY], c[P_P1X] - c[P_WX], c[P_P1Y] - c[P_WY]
            ),
        )
    # An inner-arc foot does not rule out a closer point on the outer arc (near the corners the
    # arc bends with radius b^2/a, ~1 px for a slightly tilted part): search the outer arc.
    # The outer arcs lie beyond the chord lines, so k * (distance across the chord) bounds the
    # distance to them from below; depths beyond ``limit`` need no precision.
    s_p = 0.0
    k = 1.0
    if c[P_HAS_PAR] != 0.0:
        rx = px - c[P_P0X]
        ry = py - c[P_P0Y]
        s_p = (rx * c[P_UX] + ry * c[P_UY]) - (c[P_WT] / c[P_HALF]) * (-rx * c[P_UY] + ry * c[P_UX])
        k = c[P_HALF] / math.sqrt(c[P_HALF] * c[P_HALF] + c[P_WT] * c[P_WT])
    cap = min(depth, limit)
    if sd0 < limit:
        if outer0 or c[P_HAS_PAR] == 0.0:
            depth = min(depth, abs(sd0))
        elif max(s_p, 0.0) * k < cap:
            depth = min(depth, _outer_arc_distance(px, py, c[P_P0X], c[P_P0Y], c, -1.0))
    if sd1 < limit:
        if outer1:
            depth = min(depth, abs(sd1))
        elif max(c[P_LEN_PX] - s_p, 0.0) * k < cap:
            depth = min(depth, _outer_arc_distance(px, py, c[P_P1X], c[P_P1Y], c, 1.0))
    return -depth


@numba.njit(cache=True)
def _sigma_at(px: float, py: float, c: np.ndarray, blur: float, defocus: float) -> float:
    t = 0.0
    if c[P_AXNORM] > 1e-9:
        t = ((px - c[P_P0X]) * c[P_AXX] + (py - c[P_P0Y]) * c[P_AXY]) / (c[P_AXNORM] * c[P_AXNORM])
        t = min(max(t, 0.0), c[P_LENGTH])
    dz = c[P_Z0] + t * c[P_ZDIR]
    s = defocus * dz
    return math.sqrt(blur * blur + s * s + 1.0 / 12.0)


@numba.njit(cache=True)
def _render_kernel(cyl, w, h, blur, defocus, level_bg, level_fg, sig_bg, sig_fg, z, gain, read_var, top, out):
    """Fill ``out`` (h, w): coverage per pixel (tile-culled), intensity, noise, rounding.

    ``level_bg`` / ``level_fg`` (h, w) are the vignetted bright / dark levels and ``sig_bg`` /
    ``sig_fg`` their noise sigmas; ``z`` is h*w standard-normal samples (empty: no noise);
    var = I * gain + read_var.
    """
    n = cyl.shape[0]
    half_diag = math.sqrt(2.0) * 0.5 * _TILE
    near = np.zeros(max(n, 1), dtype=np.bool_)
    noisy = z.size > 0
    uw = np.uint64(w)
    for ty in range(0, h, _TILE):
        for tx in range(0, w, _TILE):
            tw = min(_TILE, w - tx)
            th = min(_TILE, h - ty)
            cxm = tx + 0.5 * (tw - 1)
            cym = ty + 0.5 * (th - 1)
            tile_cov = 0.0  # 0: empty, 1: full, -1: per pixel
            any_near = False
            for k in range(n):
                near[k] = False
                c = cyl[k]
                if cxm + half_diag < c[P_LOX] or cym + half_diag < c[P_LOY]:
                    continue
                if cxm - half_diag > c[P_HIX] or cym - half_diag > c[P_HIY]:
                    continue
                lim = c[P_BAND] + half_diag
                sd = _cyl_sd(cxm, cym, c, lim)
                if sd < -lim:
                    tile_cov = 1.0
                    any_near = False
                    break
                if sd <= lim:
                    near[k] = True
                    any_near = True
            # Unsigned pixel indices: numba then knows they are not negative (no wrap-around
            # test per access), which lets LLVM vectorise the constant tiles (~9x faster).
            if not any_near:
                # Constant tile: precomputed level and sigma, no per-pixel maths.
                lv = level_bg if tile_cov == 0.0 else level_fg
                sg = sig_bg if tile_cov == 0.0 else sig_fg
                for i in range(th):
                    yy = np.uint64(ty + i)
                    for j in range(tw):
                        xx = np.uint64(tx + j)
                        val = lv[yy, xx]
                        if noisy:
                            val += sg[yy, xx] * z[yy * uw + xx]
                        out[yy, xx] = min(max(math.floor(val + 0.5), 0.0), top)
                continue
            for i in range(th):
                yy = np.uint64(ty + i)
                for j in range(tw):
                    xx = np.uint64(tx + j)
                    total = 0.0
                    for k in range(n):
                        if not near[k]:
                            continue
                        c = cyl[k]
                        sd = _cyl_sd(float(xx), float(yy), c, c[P_BAND])
                        if sd < -c[P_BAND]:
                            total = 1.0
                            break
                        if sd > c[P_BAND]:
                            continue
                        sig = _sigma_at(float(xx), float(yy), c, blur, defocus)
                        total += _coverage(sd, sig)
                    cov = min(total, 1.0)
                    b = level_bg[yy, xx]
                    val = b - (b - level_fg[yy, xx]) * cov
                    if noisy:
                        val += math.sqrt(val * gain + read_var) * z[yy * uw + xx]
                    out[yy, xx] = min(max(math.floor(val + 0.5), 0.0), top)


_LEVEL_CACHE: dict[tuple, tuple[np.ndarray, ...]] = {}


def _levels(
    cam: CameraModel, roi: Roi, bg: float, fg: float, strength: float, gain: float, read_var: float
) -> tuple[np.ndarray, ...]:
    """Vignetted bright and dark levels over the ROI and their noise sigmas (cached: a camera
    keeps its ROI for many frames)."""
    key = (cam.width, cam.height, roi, bg, fg, strength, gain, read_var)
    v = _LEVEL_CACHE.get(key)
    if v is None:
        x0, y0, w, h = roi
        cx, cy = (cam.width - 1) / 2.0, (cam.height - 1) / 2.0
        r2max = cx * cx + cy * cy
        xs = (np.arange(x0, x0 + w, dtype=np.float64) - cx) ** 2
        ys = (np.arange(y0, y0 + h, dtype=np.float64) - cy) ** 2
        vig = 1.0 - strength * (ys[:, None] + xs[None, :]) / r2max
        lb, lf = bg * vig, fg * vig
        v = tuple(
            a.astype(np.float32)
            for a in (lb, lf, np.sqrt(lb * gain + read_var), np.sqrt(lf * gain + read_var))
        )
        if len(_LEVEL_CACHE) > 16:
            _LEVEL_CACHE.clear()
        _LEVEL_CACHE[key] = v
    return v


class _NoiseBank:
    """Standard-normal samples for frames too large to draw fresh at 50 Hz: one fixed bank,
    read from a random offset chosen by the caller's generator (frames stay reproducible)."""

    SIZE = 1 << 23  # 32 MB; covers a full 5 MP frame
    _bank: np.ndarray | None = None

    @classmethod
    def take(cls, n: int, rng: np.random.Generator) -> np.ndarray:
        if cls._bank is None:
            cls._bank = np.random.default_rng(20261213).standard_normal(cls.SIZE, dtype=np.float32)
        if n > cls.SIZE:
            return rng.standard_normal(n, dtype=np.float32)
        start = int(rng.integers(0, cls.SIZE - n + 1))
        return cls._bank[start : start + n]


#: Frames up to this many pixels get fresh noise from the caller's generator; larger ones a
#: random slice of the fixed bank (drawing 5 M normals costs ~45 ms).
FRESH_NOISE_PIXELS = 65_536


def full_roi(cam: CameraModel) -> Roi:
    return (0, 0, cam.width, cam.height)


def render(
    cylinders: Sequence[Cylinder],
    camera_model: CameraModel,
    roi: Roi | None = None,
    rng: np.random.Generator | None = None,
    params: RenderParams | None = None,
) -> np.ndarray:
    """Render the back-lit image of ``cylinders`` (stage frame, m) seen by ``camera_model``.

    Args:
        cylinders: parts, gripper jaws, tools: every object is a (finite or semi-infinite)
            solid cylinder.
        camera_model: the affine camera (full-sensor pixels).
        roi: (x, y, width, height) on the full sensor; ``None`` = the full frame. Pixel (0, 0) of
            the result is full-sensor pixel (x, y).
        rng: noise source; ``None`` = a fresh unseeded generator.
        params: optics and sensor; default :class:`RenderParams`.

    Returns:
        (height, width) uint8 (or uint16 for ``params.bit_depth`` > 8).
    """
    p = params or RenderParams()
    rng = rng if rng is not None else np.random.default_rng()
    x0, y0, w, h = roi if roi is not None else full_roi(camera_model)
    if w <= 0 or h <= 0:
        raise ValueError(f"roi: width and height must be positive, got {roi}")
    roi_t = (int(x0), int(y0), int(w), int(h))
    packed = [q for c in cylinders if (q := _cylinder_params(c, camera_model, roi_t, p)) is not None]
    cyl = np.array(packed, dtype=np.float64).reshape(-1, _NPARAM)
    scale = float(2 ** (p.bit_depth - 8))
    gain = scale / p.electrons_per_dn
    read_var = (p.read_noise * scale) ** 2
    levels = _levels(
        camera_model, roi_t, p.background * scale, p.foreground * scale, p.vignetting, gain, read_var
    )
    n = roi_t[2] * roi_t[3]
    if p.noise:
        z = rng.standard_normal(n, dtype=np.float32) if n <= FRESH_NOISE_PIXELS else _NoiseBank.take(n, rng)
    else:
        z = np.zeros(0, dtype=np.float32)
    out = np.empty((roi_t[3], roi_t[2]), dtype=np.uint8 if p.bit_depth == 8 else np.uint16)
    # Shot noise in electrons scales with the level; read noise in DN scales with the depth.
    _render_kernel(
        cyl,
        roi_t[2],
        roi_t[3],
        float(p.blur_sigma),
        float(p.defocus_sigma_per_m),
        *levels,
        z,
        gain,
        read_var,
        float(2**p.bit_depth - 1),
        out,
    )
    return out
