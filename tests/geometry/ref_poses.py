"""Pose generators for the geometry tests and the benchmark (seeded NumPy, no solver involved).

A pose is a pair of :class:`Pose` values (C0, unit d into the body, L or ``math.inf``, D), in
metres at the rig's scale (diameters around 1 mm).

``touching_pair`` builds a pair whose distance is known *by construction*: pick a unit n, put
a's support point p along n (closed form), then place b so that its support point along -n is
p + delta n. Then a lies in {x: n.x <= n.p}, b in {y: n.y >= n.p + delta} and |q - p| = delta, so
the distance is exactly delta (up to rounding), with no solver in the loop. Choosing n along an
axis, perpendicular to it, or generic puts the contact on a disk face, the shell or a rim.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tests.geometry.reference import Solid, support_point

SCALE = 1e-3  # metres: diameters are drawn in [0.5, 1.5] mm


@dataclass(frozen=True)
class Pose:
    base: np.ndarray
    axis: np.ndarray
    length: float
    diameter: float


def unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def random_unit(rng: np.random.Generator) -> np.ndarray:
    while True:
        v = rng.normal(size=3)
        n = np.linalg.norm(v)
        if n > 1e-3:
            return v / n


def perpendicular_unit(rng: np.random.Generator, d: np.ndarray) -> np.ndarray:
    v = random_unit(rng)
    v = v - (v @ d) * d
    return v / np.linalg.norm(v)


def _length(rng: np.random.Generator, finite: bool, diameter: float) -> float:
    return float(rng.uniform(0.2, 6.0) * diameter) if finite else math.inf


def random_pose(rng: np.random.Generator, finite: bool, centre_spread: float = 3.0) -> Pose:
    d = float(rng.uniform(0.5, 1.5) * SCALE)
    base = rng.uniform(-centre_spread, centre_spread, 3) * SCALE
    return Pose(base, random_unit(rng), _length(rng, finite, d), d)


def random_pair(rng: np.random.Generator, finite_a: bool, finite_b: bool) -> tuple[Pose, Pose]:
    """Uniformly random axes and positions within a few diameters (about a third overlap)."""
    return random_pose(rng, finite_a), random_pose(rng, finite_b)


def _as_solid(p: Pose) -> Solid:
    return Solid(np.asarray(p.base, float), unit(p.axis), p.length, 0.5 * p.diameter)


CONTACT_KINDS = (
    "generic",
    "shell-a",
    "face-a",
    "shell-shell",
    "face-face",
    "shell-face",
    "parallel-shells",
    "near-parallel-shells",
)


def rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation of v about the unit ``axis``."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * (axis @ v) * (1 - c)


def touching_pair(
    rng: np.random.Generator, delta: float, finite_a: bool, finite_b: bool, kind: str = "generic"
) -> tuple[Pose, Pose]:
    """A pair at distance exactly ``delta`` (>= 0) by construction (see the module docstring)."""
    a = random_pose(rng, finite_a)
    da = unit(a.axis)
    if kind in ("generic",):
        n = random_unit(rng)
    elif kind in ("shell-a", "shell-shell", "shell-face", "parallel-shells", "near-parallel-shells"):
        n = perpendicular_unit(rng, da)
    elif kind in ("face-a", "face-face"):
        n = -da if (not finite_a or rng.random() < 0.5) else da
    else:
        raise ValueError(f"kind: unknown contact kind {kind!r}, expected one of {CONTACT_KINDS}")
    if not finite_a and n @ da > 0:  # a semi-infinite body has no support beyond its axis
        n = n - 2 * (n @ da) * da
    if kind == "shell-shell":
        db = perpendicular_unit(rng, n)
    elif kind in ("face-face", "shell-face"):
        db = n.copy() if (not finite_b or rng.random() < 0.5) else -n
    elif kind == "parallel-shells":
        db = da.copy() if rng.random() < 0.5 else -da
    elif kind == "near-parallel-shells":  # tilted about n, so n stays perpendicular to d_b
        db = rotate(da if rng.random() < 0.5 else -da, n, float(10.0 ** rng.uniform(-9, -1)))
    else:
        db = random_unit(rng)
    if not finite_b and n @ db < 0:
        db = db - 2 * (n @ db) * n if "parallel" not in kind else -db
    diameter_b = float(rng.uniform(0.5, 1.5) * SCALE)
    b0 = Pose(np.zeros(3), db, _length(rng, finite_b, diameter_b), diameter_b)
    p = support_point(_as_solid(a), n)[0]
    q = support_point(_as_solid(b0), -n)[0]
    return a, Pose(p + delta * n - q, db, b0.length, diameter_b)


def overlapping_pair(rng: np.random.Generator, finite_a: bool, finite_b: bool) -> tuple[Pose, Pose]:
    """Random axes with b's base within 0.8 mm of a's (mostly overlapping)."""
    a, b = random_pair(rng, finite_a, finite_b)
    return a, Pose(a.base + rng.uniform(-0.8, 0.8, 3) * SCALE, b.axis, b.length, b.diameter)


DEGENERATE_FAMILIES = (
    "perpendicular",
    "parallel",
    "antiparallel",
    "coaxial",
    "faces-facing",
    "disk-in-plane",
    "touching",
    "near",
)


def _aligned_axis(rng: np.random.Generator) -> np.ndarray:
    e = np.zeros(3)
    e[int(rng.integers(3))] = 1.0 if rng.random() < 0.5 else -1.0
    return e


def degenerate_pair(
    rng: np.random.Generator, family: str, finite_a: bool, finite_b: bool
) -> tuple[Pose, Pose]:
    """A pair from one degenerate family. Half of the time the axes are coordinate axes, so
    perpendicular / parallel / in-plane hold exactly in floating point; otherwise they hold to
    rounding (~1e-17)."""
    if family == "touching":
        kind = CONTACT_KINDS[int(rng.integers(len(CONTACT_KINDS)))]
        return touching_pair(rng, 0.0, finite_a, finite_b, kind)
    if family == "near":
        kind = CONTACT_KINDS[int(rng.integers(len(CONTACT_KINDS)))]
        delta = 10.0 ** rng.uniform(-9.0, 4.0) * SCALE
        return touching_pair(rng, delta, finite_a, finite_b, kind)
    aligned = rng.random() < 0.5
    a = random_pose(rng, finite_a)
    if aligned:
        a = Pose(a.base, _aligned_axis(rng), a.length, a.diameter)
    da = np.asarray(a.axis, dtype=float)
    db_d = float(rng.uniform(0.5, 1.5) * SCALE)
    lb = _length(rng, finite_b, db_d)
    ra, rb = 0.5 * a.diameter, 0.5 * db_d

    def lateral(radius: float) -> np.ndarray:
        if aligned:
            k = int(np.flatnonzero(da == 0.0)[int(rng.integers(2))])
            e = np.zeros(3)
            e[k] = 1.0
            other = np.zeros(3)
            other[int(np.flatnonzero((da == 0.0) & (e == 0.0))[0])] = 1.0
            ang = rng.uniform(0, 2 * math.pi)
            return radius * (math.cos(ang) * e + math.sin(ang) * other)
        return radius * perpendicular_unit(rng, da)

    if family == "perpendicular":
        if aligned:
            k = int(np.flatnonzero(da == 0.0)[int(rng.integers(2))])
            db = np.zeros(3)
            db[k] = 1.0 if rng.random() < 0.5 else -1.0
        else:
            db = perpendicular_unit(rng, da)
        base = a.base + rng.uniform(-3, 3, 3) * SCALE
    elif family in ("parallel", "antiparallel"):
        db = da.copy() if family == "parallel" else -da
        base = a.base + rng.uniform(-3, 3, 3) * SCALE
    elif family == "coaxial":
        db = da.copy() if rng.random() < 0.5 else -da
        base = a.base + float(rng.uniform(-4, 8)) * SCALE * da
    elif family == "faces-facing":
        # a's base face and b's base face parallel, facing each other, overlapping laterally.
        db = -da
        gap = float(rng.choice([0.0, 1e-9, 1e-6, 1e-3, 0.3, -1e-6, -0.2])) * SCALE
        base = a.base - gap * da + lateral(float(rng.uniform(0, 0.95)) * (ra + rb))
    elif family == "disk-in-plane":
        # b's disk exactly in a's disk plane, b on either side of it.
        db = da.copy() if rng.random() < 0.5 else -da
        base = a.base + lateral(float(rng.uniform(0, 2.0)) * (ra + rb))
    else:
        raise ValueError(f"family: unknown {family!r}, expected one of {DEGENERATE_FAMILIES}")
    return a, Pose(base, db, lb, db_d)


HARD_FAMILIES = ("near-parallel", "thin-disk-rod", "tilted-caps")


def hard_pair(rng: np.random.Generator, family: str, finite_a: bool, finite_b: bool) -> tuple[Pose, Pose]:
    """Stress poses: axes 1e-9 .. 1e-1 rad from (anti)parallel; thin disks (L 0.02-0.3 D)
    against rods; finite cylinders whose end caps face each other tilted (rim against rim)."""
    a = random_pose(rng, finite_a, centre_spread=1.0)
    da = unit(a.axis)
    diameter_b = float(rng.uniform(0.5, 1.5) * SCALE)
    if family == "near-parallel":
        tilt = perpendicular_unit(rng, da)
        db = rotate(da if rng.random() < 0.5 else -da, tilt, float(10.0 ** rng.uniform(-9, -1)))
        base = a.base + rng.uniform(-2, 2, 3) * SCALE
        return a, Pose(base, db, _length(rng, finite_b, diameter_b), diameter_b)
    if family == "thin-disk-rod":
        length = float(rng.uniform(0.02, 0.3) * diameter_b)
        base = a.base + rng.uniform(-1.5, 1.5, 3) * SCALE
        return a, Pose(base, random_unit(rng), length, diameter_b)
    if family == "tilted-caps":
        # b's base cap faces a's base cap across a small gap, both tilted by up to 30 deg.
        db = rotate(-da, perpendicular_unit(rng, da), float(rng.uniform(0, 0.5)))
        gap = float(10.0 ** rng.uniform(-6, 0)) * SCALE
        side = rng.uniform(-0.5, 0.5) * a.diameter * perpendicular_unit(rng, da)
        base = a.base - (gap + 0.5 * a.diameter) * da + side
        return a, Pose(base, db, _length(rng, finite_b, diameter_b), diameter_b)
    raise ValueError(f"family: unknown {family!r}, expected one of {HARD_FAMILIES}")
