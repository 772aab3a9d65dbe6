"""Independent, certified reference for the distance and penetration depth of two solid cylinders.

Nothing here uses ``daemon.geometry`` code: a cylinder is read only through its four attributes
(``base``, ``axis``, ``length``, ``diameter``), so any object with those works.

How the reference works (all lengths in one consistent unit, e.g. metres):

* **Primal (upper bound, with points).** The projection of a point onto a solid cylinder is closed
  form (clip the axial coordinate to [0, L], clip the radial one to r). By a normal-cone argument
  the closest pair of two disjoint solid cylinders is either the shell-shell pair on the common
  perpendicular of non-parallel axes (valid when both feet lie on the axis segments), or can be
  chosen with one point on one of the (up to four) rim circles. Each rim term is the 1-D function
  ``f(phi) = |rim(phi) - P_other(rim(phi))|``: it is sampled at 360 angles, each discrete minimum is
  refined by golden section on f and then by bisection on the *unnormalised* stationarity residual
  ``(rim - P(rim)) . rim'(phi)``, whose root is found to machine precision even when f is 1e-9 D
  (dividing by f would lose 1/f of the precision). A rim point inside the other solid, or a
  common perpendicular shorter than the sum of radii, is a witness of contact.
* **Dual (lower bound).** For every unit n, ``LB(n) = min_B n.y - max_A n.x = -(h_A(n) + h_B(-n))``
  with closed-form support functions ``h(n) = n.C0 + max(0, L n.d) + r |n - (n.d) d|``. A
  semi-infinite cylinder is handled analytically: its support function is +inf for n.d > 0, so
  the search runs on the feasible part of the sphere only (no long finite stand-in is needed).
  The normal from the primal points is snapped onto the feature normals (d, the planes
  perpendicular to d_a and d_b, d_a x d_b), because where a support set is a face or a segment the
  bound is first-order sensitive to the normal; then a pattern search polishes it. Each separated
  answer carries ``gap = UB - LB`` (validated <= 1e-12 D, plus ~1e-15 of the distance and of the
  coordinates involved: rounding alone, at 1e4 D apart or with closest points 1e5 D out).
* **Penetration depth** = minimum translation distance = ``min over |n| = 1 of h_A(n) + h_B(-n)``
  (the same function; for overlapping bodies it is positive). It is minimised globally: 1500
  Fibonacci directions, structured candidates (+-d_a, +-d_b, +-d_a x d_b, centre offsets and their
  projections), dense 1-D scans of the two kink great circles n.d_a = 0 and n.d_b = 0 (where the
  minimiser often sits) refined by golden section, and a pattern search from the best starts.
  A semi-infinite body's +inf is tested strictly (n.d > 0), except for directions built on its
  kink circle. For two semi-infinite bodies with nearly parallel axes the feasible directions
  form a lune ~angle wide that no sampling resolves; its vertex d_a x d_b is formed as
  d_a x (d_b -+ d_a) (accurate to relative rounding) and evaluated as lying on both circles;
  a direction built on one kink circle is judged by its projection onto that circle
  (n.(d_other - d_own), exact), and free directions within max(1e-6, 1e-15 / angle) rad of
  the vertex are not trusted (the lune is narrower there than the rounding of n.d).
  Unit axes are read bit for bit (no renormalisation), so the reference sees the very lines the
  implementation sees: with closest points 1e5 m out a 1e-16 rad turn moves the answer 1e-11 m.
  Overlap itself is certified by a point inside both solids (rim witness, common-perpendicular
  witness, or alternating projections).

The reference costs a few milliseconds per call (NumPy); it is a test oracle, not a controller.
``tests/geometry/test_property_reference.py`` validates it (primal/dual gap, poses with a distance
known by construction, a brute-force sphere scan for the penetration depth).

``tests/bench/bench_geometry.py`` (``make bench``) times ``separation`` and ``separation_batch``
per paper case and per family (finite, overlapping, degenerate) beside coal (default and tight
requests) and python-fcl on the same poses, and reports each one's largest distance and
closest-point error against this reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class Solid:
    """A solid cylinder in the reference's own terms: base centre C0, unit axis d into the body,
    length L (``math.inf`` = semi-infinite), radius r."""

    base: np.ndarray
    axis: np.ndarray
    length: float
    radius: float

    @property
    def finite(self) -> bool:
        return math.isfinite(self.length)


def solid(cyl: object) -> Solid:
    """Read any cylinder-like object (``base``, ``axis``, ``length``, ``diameter``)."""
    base = np.asarray(cyl.base, dtype=float).reshape(3)  # type: ignore[attr-defined]
    axis = np.asarray(cyl.axis, dtype=float).reshape(3)  # type: ignore[attr-defined]
    norm = float(np.linalg.norm(axis))
    # An axis that is already unit to rounding is used bit for bit: renormalising would turn
    # it by ~1e-16 rad, which moves closest points 1e5 m out (near-parallel semi-infinite
    # axes) by ~1e-11 m, and the reference must see the very lines the implementation sees.
    if abs(norm - 1.0) > 4 * np.finfo(float).eps:
        axis = axis / norm
    return Solid(base, axis, float(cyl.length), 0.5 * float(cyl.diameter))  # type: ignore[attr-defined]


def _shifted(s: Solid, origin: np.ndarray) -> Solid:
    return Solid(s.base - origin, s.axis, s.length, s.radius)


def cross(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x x y over the last axis (np.cross is slow for the small arrays used here)."""
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    y0, y1, y2 = y[..., 0], y[..., 1], y[..., 2]
    return np.stack([x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0], axis=-1)


def orthonormal_frame(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors u, v with (u, v, d) right-handed orthonormal."""
    k = int(np.argmin(np.abs(d)))
    e = np.zeros(3)
    e[k] = 1.0
    u = cross(d, e)
    u /= np.linalg.norm(u)
    return u, cross(d, u)


# ---------------------------------------------------------------- point <-> solid (closed form)
def project(s: Solid, x: np.ndarray) -> np.ndarray:
    """Nearest points of the solid cylinder to points x (N,3) (x itself when inside)."""
    x = np.atleast_2d(x)
    rel = x - s.base
    t = rel @ s.axis
    w = rel - t[:, None] * s.axis
    rho = np.linalg.norm(w, axis=1)
    tc = np.clip(t, 0.0, s.length)
    scale = np.where(rho > s.radius, s.radius / np.where(rho > 0, rho, 1.0), 1.0)
    return s.base + tc[:, None] * s.axis + scale[:, None] * w


def point_distance(s: Solid, x: np.ndarray) -> np.ndarray:
    """Distance from points (N,3) to the solid (0 inside)."""
    x = np.atleast_2d(x)
    return np.linalg.norm(x - project(s, x), axis=1)


def surface_distance(s: Solid, x: np.ndarray) -> np.ndarray:
    """Distance from points (N,3) to the boundary surface of the solid (inside or outside)."""
    x = np.atleast_2d(x)
    rel = x - s.base
    t = rel @ s.axis
    rho = np.linalg.norm(rel - t[:, None] * s.axis, axis=1)
    outside = point_distance(s, x)
    inner = np.minimum(s.radius - rho, t)
    if s.finite:
        inner = np.minimum(inner, s.length - t)
    return np.where(outside > 0.0, outside, np.maximum(inner, 0.0))


# ------------------------------------------------------------------------- support functions
def support(s: Solid, n: np.ndarray, on_circle: bool = False) -> np.ndarray:
    """h(n) = max over the solid of n.x for unit rows n (N,3); +inf where unbounded.

    A semi-infinite solid is unbounded along any n with n.d > 0, tested strictly: a tolerance
    would let a search exploit directions just outside the feasible set, and where two
    semi-infinite bodies leave only a lune of width theta that error is amplified by 1/theta.
    ``on_circle=True`` is for directions built on the great circle n.d = 0 (value taken there).
    """
    n = np.atleast_2d(n)
    nd = n @ s.axis
    perp = np.linalg.norm(n - nd[:, None] * s.axis, axis=1)
    h = n @ s.base + s.radius * perp
    if s.finite:
        return h + s.length * np.maximum(nd, 0.0)
    return h if on_circle else np.where(nd > 0.0, np.inf, h)


def support_point(s: Solid, n: np.ndarray) -> np.ndarray:
    """A point of the solid where n.x is maximal (N,3) (one of them when the set is a face)."""
    n = np.atleast_2d(n)
    nd = n @ s.axis
    perp = n - nd[:, None] * s.axis
    pn = np.linalg.norm(perp, axis=1)
    # Below 1e-12 the perpendicular part is rounding noise (not even perpendicular to d): n is
    # the face normal and the disk centre is a support point.
    big = pn > 1e-12
    radial = np.where(big[:, None], perp / np.where(big, pn, 1.0)[:, None], 0.0)
    radial = radial - (radial @ s.axis)[:, None] * s.axis
    t = np.where(nd > 0, s.length if s.finite else 0.0, 0.0)
    return s.base + t[:, None] * s.axis + s.radius * radial


def mtd_function(a: Solid, b: Solid, n: np.ndarray, on_a: bool = False, on_b: bool = False) -> np.ndarray:
    """F(n) = h_a(n) + h_b(-n): minus the separation of the slabs along n. min F over the unit
    sphere is -distance when apart and the penetration depth (MTD) when overlapping.
    ``on_a`` / ``on_b``: n lies on the kink circle of a / b by construction."""
    return support(a, n, on_a) + support(b, -np.atleast_2d(n), on_b)


# |d_a x d_b| below this: the axes are parallel to rounding (~100 ulps); the feet of a common
# perpendicular would carry an error ~eps |w| / |d_a x d_b|, i.e. anywhere.
_PARALLEL_CROSS = 1e-14


def parallel_axes(a: Solid, b: Solid) -> bool:
    """Axes parallel or antiparallel to rounding: their kink circles coincide (to 1e-14 rad)."""
    return vertex_direction(a, b) is None


def thin_lune(a: Solid, b: Solid) -> bool:
    """Two semi-infinite bodies with nearly the same axis direction: the directions that can
    push them apart form a lune narrower than 1e-6 rad."""
    c = float(a.axis @ b.axis)
    return not a.finite and not b.finite and c > 0 and 1.0 - c * c < 1e-12 and not parallel_axes(a, b)


def vertex_direction(a: Solid, b: Solid) -> np.ndarray | None:
    """d_a x d_b formed as d_a x (d_b -+ d_a) (accurate for nearly parallel axes), unit."""
    near = b.axis - a.axis if a.axis @ b.axis > 0 else b.axis + a.axis
    c = cross(a.axis, near)
    nc = float(np.linalg.norm(c))
    return None if nc < _PARALLEL_CROSS else c / nc


# ------------------------------------------------------------------------------------ primal
@dataclass(frozen=True)
class _Primal:
    value: float  # upper bound on the distance (0 with a witness of contact)
    point_a: np.ndarray
    point_b: np.ndarray
    contact: bool


def _rim_points(
    s: Solid, t: np.ndarray, phi: np.ndarray, u: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Points rim(t, phi) and their derivative d rim / d phi, (N,3) each."""
    c, sn = np.cos(phi)[:, None], np.sin(phi)[:, None]
    centre = s.base + t[:, None] * s.axis
    return centre + s.radius * (c * u + sn * v), s.radius * (-sn * u + c * v)


def _rim_candidates(s: Solid, other: Solid, n_samples: int = 360, n_refine: int = 4):
    """Best (value, point on s's rims, nearest point on other) over all rims of s."""
    rims = [0.0] + ([s.length] if s.finite else [])
    u, v = orthonormal_frame(s.axis)
    h = 2.0 * math.pi / n_samples

    def f(t: np.ndarray, ph: np.ndarray) -> np.ndarray:
        p, _ = _rim_points(s, t, ph, u, v)
        return np.linalg.norm(p - project(other, p), axis=1)

    def g(t: np.ndarray, ph: np.ndarray) -> np.ndarray:
        p, tan = _rim_points(s, t, ph, u, v)
        return np.einsum("ij,ij->i", p - project(other, p), tan)

    phi = np.tile(np.arange(n_samples) * h, len(rims))
    ts = np.repeat(np.array(rims), n_samples)
    fv = f(ts, phi).reshape(len(rims), n_samples)
    is_min = (fv <= np.roll(fv, 1, axis=1)) & (fv <= np.roll(fv, -1, axis=1))
    picks = []
    for r in range(len(rims)):
        idx = np.flatnonzero(is_min[r])
        picks.append(r * n_samples + idx[np.argsort(fv[r, idx], kind="stable")][:n_refine])
    idx = np.concatenate(picks)
    t, phi0 = ts[idx], phi[idx]
    lo, hi = phi0 - h, phi0 + h
    # golden section on f down to a 1e-9 bracket ...
    for _ in range(42):
        x1 = hi - GOLDEN * (hi - lo)
        x2 = lo + GOLDEN * (hi - lo)
        left = f(t, x1) <= f(t, x2)
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
    golden = 0.5 * (lo + hi)
    # ... then bisection on the unnormalised stationarity residual, to machine precision
    blo, bhi = golden - 1e-6, golden + 1e-6
    ok = (g(t, blo) < 0) & (g(t, bhi) > 0)
    for _ in range(48):
        mid = 0.5 * (blo + bhi)
        neg = g(t, mid) < 0
        blo = np.where(neg, mid, blo)
        bhi = np.where(neg, bhi, mid)
    refined = np.where(ok, 0.5 * (blo + bhi), golden)
    tt = np.concatenate([t, t, t])
    cand = np.concatenate([phi0, golden, refined])
    vals = f(tt, cand)
    k = int(np.argmin(vals))
    p, _ = _rim_points(s, tt[k : k + 1], cand[k : k + 1], u, v)
    return float(vals[k]), p[0], project(other, p)[0]


def _shell_shell(a: Solid, b: Solid):
    """Common-perpendicular candidate of two non-parallel axes with both feet on the segments."""
    # d_a x (d_b -+ d_a) = d_a x d_b, but accurate to relative rounding for nearly parallel axes
    # (the plain product has absolute error ~1e-16, i.e. relative 1e-8 at 1e-8 rad).
    c = cross(a.axis, b.axis - a.axis if a.axis @ b.axis > 0 else b.axis + a.axis)
    c2 = float(c @ c)
    if c2 < _PARALLEL_CROSS**2:  # parallel to rounding: no common perpendicular (the rims decide)
        return None
    w = b.base - a.base
    s = float(cross(w, b.axis) @ c) / c2
    t = float(cross(w, a.axis) @ c) / c2
    if not (0.0 <= s <= a.length and 0.0 <= t <= b.length):
        return None
    p = a.base + s * a.axis
    q = b.base + t * b.axis
    dist = abs(float(w @ c)) / math.sqrt(c2)
    u = q - p
    nu = np.linalg.norm(u)
    u = c / math.sqrt(c2) * math.copysign(1.0, float(w @ c)) if nu == 0 else u / nu
    gap = dist - a.radius - b.radius
    if gap > 0:
        return gap, p + a.radius * u, q - b.radius * u, False
    x = p + min(a.radius, dist) * u
    return 0.0, x, x, True


def primal(a: Solid, b: Solid, n_samples: int = 360, n_refine: int = 4) -> _Primal:
    """Upper bound on the distance, with the points realising it (or a contact witness)."""
    best = _Primal(math.inf, a.base, b.base, False)
    ss = _shell_shell(a, b)
    if ss is not None:
        best = _Primal(ss[0], ss[1], ss[2], ss[3])
    va, pa, pb = _rim_candidates(a, b, n_samples, n_refine)
    if va < best.value:
        best = _Primal(va, pa, pb, va <= 0.0)
    vb, qb, qa = _rim_candidates(b, a, n_samples, n_refine)
    if vb < best.value:
        best = _Primal(vb, qa, qb, vb <= 0.0)
    return best


# -------------------------------------------------------------------------------------- dual
def _unit(v: np.ndarray) -> np.ndarray:
    v = np.atleast_2d(v)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def fibonacci_sphere(m: int) -> np.ndarray:
    i = np.arange(m) + 0.5
    z = 1.0 - 2.0 * i / m
    rho = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def _tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = np.argmin(np.abs(n), axis=1)
    e = np.eye(3)[k]
    e1 = _unit(cross(n, e))
    return e1, cross(n, e1)


def pattern_search(
    a: Solid, b: Solid, starts: np.ndarray, step: float = 2e-2, min_step: float = 1e-15, iters: int = 600
) -> tuple[np.ndarray, np.ndarray]:
    """Locally minimise F on the sphere from each start (rows): compass search with a rotating
    set of 8 directions (rotation helps on kinks that are not axis-aligned)."""
    n = _unit(starts)
    fn = mtd_function(a, b, n)
    steps = np.full(len(n), step)
    ang = np.arange(8) * (2 * math.pi / 8)
    for it in range(iters):
        live = steps > min_step
        if not live.any():
            break
        e1, e2 = _tangent_basis(n)
        off = ang + it * 0.61803398875
        dirs = np.cos(off)[None, :, None] * e1[:, None, :] + np.sin(off)[None, :, None] * e2[:, None, :]
        trial = _unit((n[:, None, :] + steps[:, None, None] * dirs).reshape(-1, 3)).reshape(-1, 8, 3)
        ft = mtd_function(a, b, trial.reshape(-1, 3)).reshape(-1, 8)
        k = np.argmin(ft, axis=1)
        fbest = ft[np.arange(len(n)), k]
        better = (fbest < fn) & live
        n = np.where(better[:, None], trial[np.arange(len(n)), k], n)
        fn = np.where(better, fbest, fn)
        steps = np.where(better, np.minimum(steps * 1.5, step), steps * 0.5)
    return n, fn


def _circle_search(a: Solid, b: Solid, which: str, m: int = 720, n_refine: int = 3):
    """min F on the great circle n.d = 0 of a or b (a kink of F): dense scan + golden section."""
    d = a.axis if which == "a" else b.axis
    par = parallel_axes(a, b)
    flags = {"on_a": which == "a" or par, "on_b": which == "b" or par}
    u, v = orthonormal_frame(d)

    def circle(psi: np.ndarray) -> np.ndarray:
        return np.cos(psi)[:, None] * u + np.sin(psi)[:, None] * v

    lune = thin_lune(a, b)

    def value(pts: np.ndarray) -> np.ndarray:
        if not lune:
            return mtd_function(a, b, pts, **flags)
        # Thin lune: the other axis's n.d is rounding-level along much of the circle; judge the
        # direction projected onto the circle, n.d_other - (n.d_own) c = n.(d_other - d_own)
        # + (n.d_own)(1 - c), where d_other - d_own is exact.
        own, other = (a.axis, b.axis) if which == "a" else (b.axis, a.axis)
        proj = pts @ (other - own) + (pts @ own) * (1.0 - float(a.axis @ b.axis))
        bad = proj < 0.0 if which == "a" else proj > 0.0
        return np.where(bad, np.inf, mtd_function(a, b, pts, on_a=True, on_b=True))

    h = 2 * math.pi / m
    psi = np.arange(m) * h
    fv = value(circle(psi))
    finite = np.isfinite(fv)
    if not finite.any():
        return np.empty((0, 3)), np.empty(0)
    is_min = finite & (fv <= np.roll(fv, 1)) & (fv <= np.roll(fv, -1))
    idx = np.flatnonzero(is_min)
    idx = idx[np.argsort(fv[idx], kind="stable")][:n_refine]
    lo, hi = psi[idx] - h, psi[idx] + h
    for _ in range(80):
        x1 = hi - GOLDEN * (hi - lo)
        x2 = lo + GOLDEN * (hi - lo)
        left = value(circle(x1)) <= value(circle(x2))
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
    # keep both ends of the final bracket: a minimum on the edge of a semi-infinite body's
    # feasible arc is approached from the finite side
    cand = np.concatenate([psi[idx], 0.5 * (lo + hi), lo, hi])
    pts = circle(cand)
    return pts, value(pts)


def structured_directions(a: Solid, b: Solid, extra: np.ndarray | None = None) -> np.ndarray:
    da, db = a.axis, b.axis
    w = b.base - a.base
    if b.finite:
        w = w + 0.5 * b.length * db
    if a.finite:
        w = w - 0.5 * a.length * da
    rows = [da, db, w, w - (w @ da) * da, w - (w @ db) * db]
    rows = [r for r in rows if np.linalg.norm(r) > 1e-300]
    rows = rows + [-r for r in rows]
    if extra is not None:
        rows += list(np.atleast_2d(extra))
    return _unit(np.array(rows))


def minimise_mtd_function(a: Solid, b: Solid, extra: np.ndarray | None = None, n_fib: int = 1500):
    """Global minimum of F over the unit sphere: (value, unit n). Value < 0: -distance (apart);
    value > 0: penetration depth (overlap)."""
    cands = [structured_directions(a, b, extra), fibonacci_sphere(n_fib)]
    vals = [mtd_function(a, b, c) for c in cands]
    best_n, best_f = [], []
    vertex = vertex_direction(a, b)
    if vertex is not None:  # on both kink circles by construction
        pm = np.array([vertex, -vertex])
        best_n.append(pm)
        best_f.append(mtd_function(a, b, pm, on_a=True, on_b=True))
    for which in ("a", "b"):
        pts, fv = _circle_search(a, b, which)
        best_n.append(pts)
        best_f.append(fv)
    allc = np.concatenate(cands + best_n)
    allf = np.concatenate(vals + best_f)
    nv = 0 if vertex is None else 2
    if thin_lune(a, b) and vertex is not None:
        allf = _drop_near_vertex(
            allc, allf, vertex, keep=sum(len(c) for c in cands), nv=nv, angle=_lune_angle(a, b)
        )
    order = np.argsort(allf, kind="stable")
    starts: list[np.ndarray] = []
    for i in order:
        if not np.isfinite(allf[i]) or len(starts) >= 8:
            break
        if all(float(allc[i] @ s) < math.cos(0.03) for s in starts):
            starts.append(allc[i])
    n, fn = pattern_search(a, b, np.array(starts))
    if thin_lune(a, b) and vertex is not None:
        fn = np.where(np.abs(n @ vertex) > math.cos(_near_vertex(_lune_angle(a, b))), np.inf, fn)
    allc = np.concatenate([allc, n])
    allf = np.concatenate([allf, fn])
    k = int(np.argmin(allf))
    return float(allf[k]), allc[k]


def _lune_angle(a: Solid, b: Solid) -> float:
    return float(np.linalg.norm(cross(a.axis, b.axis - a.axis)))


def _near_vertex(angle: float) -> float:
    """Radius (rad) around the vertices of a lune ``angle`` wide within which a free (not
    circle-built) direction is judged on rounding: the lune is ~angle x s wide at s from a
    vertex, against ~1e-16 of rounding in n.d; 1e-15 / angle keeps a 10x margin."""
    return min(max(1e-6, 1e-15 / angle), 0.5)


def _drop_near_vertex(
    allc: np.ndarray, allf: np.ndarray, vertex: np.ndarray, keep: int, nv: int, angle: float
) -> np.ndarray:
    """In a thin lune, free directions near the vertices +-d_a x d_b (:func:`_near_vertex`)
    are judged on rounding: drop them (rows before ``keep``); the exact vertices and the
    circle-built candidates (judged by their projection onto their circle) stay."""
    near = np.abs(allc @ vertex) > math.cos(_near_vertex(angle))
    near[keep:] = False
    return np.where(near, np.inf, allf)


def feature_normals(a: Solid, b: Solid, x: np.ndarray) -> np.ndarray:
    """Candidate push directions from the local features at a contact point x (both signs):
    the radial and axial normals of a and of b there, and t_a x t_b (rim tangents), the common
    normal of a rim-rim contact. Touching poses need them: pb - pa is then rounding noise."""
    rows = []
    tangents = []
    for s in (a, b):
        rel = x - s.base
        radial = rel - (rel @ s.axis) * s.axis
        nr = float(np.linalg.norm(radial))
        rows.append(s.axis)
        if nr > 0:
            radial = radial / nr
            rows.append(radial)
            tangents.append(cross(s.axis, radial))
    if len(tangents) == 2:
        rows.append(cross(tangents[0], tangents[1]))
    rows = [r for r in rows if np.linalg.norm(r) > 1e-300]
    return _unit(np.array(rows + [-r for r in rows]))


def certify_separation(a: Solid, b: Solid, pa: np.ndarray, pb: np.ndarray) -> tuple[float, np.ndarray]:
    """Best lower bound LB(n) on the distance near the primal normal: (LB, n)."""
    n0 = pb - pa
    if np.linalg.norm(n0) == 0:
        return -math.inf, np.array([0.0, 0.0, 1.0])
    n0 = n0 / np.linalg.norm(n0)
    da, db = a.axis, b.axis
    par = parallel_axes(a, b)
    rows, flags = [n0], [(False, False)]
    pa_, pb_ = n0 - (n0 @ da) * da, n0 - (n0 @ db) * db
    for v, f in ((pa_, (True, par)), (pb_, (par, True))):
        if np.linalg.norm(v) > 0:
            rows.append(v / np.linalg.norm(v))
            flags.append(f)
    vertex = vertex_direction(a, b)
    if vertex is not None:
        rows.append(vertex * math.copysign(1.0, float(vertex @ n0)))
        flags.append((True, True))
    for d in (da, db):
        rows.append(d * math.copysign(1.0, float(n0 @ d)))
        flags.append((False, False))
    cands = np.array(rows)
    fv = np.array([mtd_function(a, b, c, on_a=f[0], on_b=f[1])[0] for c, f in zip(cands, flags, strict=True)])
    k = int(np.argmin(fv))
    if thin_lune(a, b):  # a local search would only find rounding in a lune this thin
        return float(-fv[k]), cands[k]
    n, fn = pattern_search(a, b, cands[k : k + 1], step=1e-4)
    if fn[0] < fv[k]:
        return float(-fn[0]), n[0]
    return float(-fv[k]), cands[k]


def alternating_projections(a: Solid, b: Solid, x0: np.ndarray, iters: int = 2000) -> np.ndarray | None:
    """A point in both solids, if alternating projections find one."""
    x = np.asarray(x0, dtype=float).reshape(1, 3)
    scale = max(a.radius, b.radius)
    for _ in range(iters):
        y = project(b, x)
        x = project(a, y)
        if np.linalg.norm(project(b, x) - x) <= 1e-14 * scale:
            return x[0]
    return None


# ------------------------------------------------------------------------------------ result
@dataclass(frozen=True)
class Reference:
    """The reference answer for a pair (a, b), in the caller's frame.

    signed_distance: distance when apart (>0), minus the penetration depth when overlapping.
    point_a, point_b: closest points when apart; when overlapping, the support points of a along
        ``normal`` and of b along ``-normal`` (their gap along ``normal`` is the depth).
    normal: unit; b moves along it to get away from a.
    upper, lower: primal and dual bounds on the distance (separated answers); ``gap`` = upper-lower.
    certified: separated with gap <= 1e-12 D, or overlapping with a common point found.
    """

    signed_distance: float
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray
    upper: float
    lower: float
    certified: bool
    witness: np.ndarray | None = None

    @property
    def distance(self) -> float:
        return max(self.signed_distance, 0.0)

    @property
    def penetration(self) -> float:
        return max(-self.signed_distance, 0.0)

    @property
    def gap(self) -> float:
        return self.upper - self.lower


def coordinate_scale(*points: np.ndarray) -> float:
    """Largest coordinate magnitude among points (relative to a's base): the rounding scale."""
    return float(max(np.max(np.abs(p)) for p in points))


def reference(a_cyl: object, b_cyl: object) -> Reference:
    """Certified signed distance of two cylinder-like objects (see the module docstring)."""
    a0, b0 = solid(a_cyl), solid(b_cyl)
    origin = a0.base.copy()
    a, b = _shifted(a0, origin), _shifted(b0, origin)
    scale = max(a.radius, b.radius) * 2.0
    pr = primal(a, b)
    # Certification tolerance: 1e-12 D, plus a few ulps of the distance and of the coordinates
    # involved (at 1e4 D apart, or with near-parallel axes meeting 1e5 D away, rounding alone is
    # ~1e-12 D).
    tol = 1e-12 * scale + 1e-15 * pr.value + 1e-15 * coordinate_scale(pr.point_a, pr.point_b, b.base)
    pa, pb = pr.point_a + origin, pr.point_b + origin
    base_scale = coordinate_scale(a0.base, b0.base) + scale
    if not pr.contact and pr.value > 0:
        lb, n = certify_separation(a, b, pr.point_a, pr.point_b)
        if lb > 0 and pr.value - lb <= 1e-9 * scale:
            return _apart(pr.value, lb, pa, pb, n, tol, base_scale)
        # The local certificate failed: a denser primal first (a missed rim minimum), ...
        dense = primal(a, b, n_samples=4096, n_refine=16)
        if dense.value < pr.value:
            pr = dense
            pa, pb = pr.point_a + origin, pr.point_b + origin
            if pr.contact or pr.value <= 0:
                return _overlap(a, b, origin, pr.point_a)
            lb, n = certify_separation(a, b, pr.point_a, pr.point_b)
            if lb > 0 and pr.value - lb <= 1e-9 * scale:
                return _apart(pr.value, lb, pa, pb, n, tol, base_scale)
        # ... then decide globally.
        extra = np.vstack([n[None, :], feature_normals(a, b, pr.point_a), feature_normals(a, b, pr.point_b)])
        fmin, n = minimise_mtd_function(a, b, extra=extra)
        if fmin < 0:
            return _apart(pr.value, -fmin, pa, pb, n, tol, base_scale)
        witness = alternating_projections(a, b, 0.5 * (pr.point_a + pr.point_b))
        if witness is None:  # touching within rounding, or unresolved: report the bounds
            return Reference(pr.value, pa, pb, n, pr.value, -fmin, False)
    else:
        witness = pr.point_a
    return _overlap(a, b, origin, witness)


def _apart(
    ub: float, lb: float, pa: np.ndarray, pb: np.ndarray, n: np.ndarray, tol: float, base_scale: float
) -> Reference:
    """Separated answer: the primal value (``base_scale`` is kept for the record: with the
    accurate cross product the primal no longer rounds at far-out closest points)."""
    del base_scale
    return Reference(ub, pa, pb, n, ub, lb, ub - lb <= tol)


def _overlap(a: Solid, b: Solid, origin: np.ndarray, witness: np.ndarray) -> Reference:
    """Overlapping (or touching) pair with a common point: depth by the global MTD search."""
    fmin, n = minimise_mtd_function(a, b, extra=feature_normals(a, b, witness))
    pa = support_point(a, n)[0]
    pb = support_point(b, -n)[0]
    if fmin < 0:  # contact witness on the boundary but a separating plane: exactly touching
        fmin = 0.0
    return Reference(-fmin, pa + origin, pb + origin, n, 0.0, -fmin, True, witness + origin)
