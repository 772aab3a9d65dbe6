"""Value types of the geometry: solid cylinders, bodies made of cylinders, separations.

Frames: every vector is in one common Cartesian frame (the rig's stage frame in the daemon),
in metres (the geometry itself is unit-agnostic: any consistent length unit works).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

_EPS = 2.220446049250313e-16


def _vector3(value: object, name: str) -> np.ndarray:
    try:
        v = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected 3 numbers, got {value!r}") from err
    if v.shape != (3,):
        raise ValueError(f"{name}: expected 3 numbers, got {v.shape[0]}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: must be finite, got {v.tolist()}")
    return v


@dataclass(frozen=True, eq=False)
class Cylinder:
    """A solid right circular cylinder.

    Attributes:
        base: centre of the end disk C0, shape (3,).
        axis: unit vector d from that disk into the body (normalised on construction).
        length: ``math.inf`` for the paper's semi-infinite body, else the distance to the
            second disk that closes the body.
        diameter: D > 0.
    """

    base: np.ndarray
    axis: np.ndarray
    length: float
    diameter: float

    def __post_init__(self) -> None:
        base = _vector3(self.base, "base")
        axis = _vector3(self.axis, "axis")
        # Same operation order as the batch path (daemon.geometry.separation) so that a
        # Cylinder and an array row normalise to the same bits.
        norm = math.sqrt((axis[0] * axis[0] + axis[1] * axis[1]) + axis[2] * axis[2])
        if norm == 0.0 or not math.isfinite(norm):
            raise ValueError(f"axis: must be a non-zero finite vector, got {axis.tolist()}")
        length = float(self.length)
        diameter = float(self.diameter)
        if math.isnan(length) or length <= 0.0:
            raise ValueError(f"length: must be > 0 (or math.inf), got {self.length!r}")
        if not math.isfinite(diameter) or diameter <= 0.0:
            raise ValueError(f"diameter: must be finite and > 0, got {self.diameter!r}")
        base.flags.writeable = False
        # Already unit (to rounding): keep the bits, so normalising is idempotent and a
        # Cylinder's axis fed back into any entry point gives the same answer.
        unit = axis.copy() if abs(norm - 1.0) <= 4.0 * _EPS else axis / norm
        unit.flags.writeable = False
        object.__setattr__(self, "base", base)
        object.__setattr__(self, "axis", unit)
        object.__setattr__(self, "length", length)
        object.__setattr__(self, "diameter", diameter)
        # Plain floats for the compiled kernel (base, axis, length, radius): the thin
        # fast path of separation() skips re-validation and re-boxing.
        object.__setattr__(
            self,
            "_packed",
            (*base.tolist(), *unit.tolist(), length, 0.5 * diameter),
        )
        # The same 8 floats as one read-only float64 buffer: the single-call path hands the
        # kernel two arrays (cheaper to unbox than 16 floats).
        buf = np.array(self._packed)
        buf.flags.writeable = False
        object.__setattr__(self, "_buf", buf)

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter

    @property
    def is_semi_infinite(self) -> bool:
        return math.isinf(self.length)

    def moved(self, base: object | None = None, axis: object | None = None) -> Cylinder:
        """A copy with a new base and/or axis (same length and diameter)."""
        return Cylinder(
            self.base if base is None else base,
            self.axis if axis is None else axis,
            self.length,
            self.diameter,
        )


@dataclass(frozen=True, eq=False)
class Separation:
    """The closest approach of two solid cylinders a and b.

    Attributes:
        distance: >= 0; 0 when the bodies touch or overlap.
        point_a, point_b: closest points on the surfaces of a and b; when they overlap, the
            witness points of the penetration (on a's and b's surfaces).
        normal: unit vector along which b must move to get away from a.
        penetration: 0 when apart; else the length of the shortest translation of b (along
            ``normal``) that separates the bodies.
        case: which configuration decided the answer (the paper's ``"I.1"`` ... ``"IV.2"`` for
            two semi-infinite cylinders; see :mod:`daemon.geometry` for the other labels).
    """

    distance: float
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray
    penetration: float
    case: str

    @property
    def vector(self) -> np.ndarray:
        """``point_b - point_a``: the distance vector s of the paper (eq. 20)."""
        return self.point_b - self.point_a

    @property
    def overlapping(self) -> bool:
        return self.penetration > 0.0


@dataclass(frozen=True)
class Body:
    """A rigid body enveloped by one or more cylinders (a part, a pair of gripper fingers, a
    cylinder-enveloped tool). ``name`` identifies it in telemetry and errors."""

    name: str
    cylinders: tuple[Cylinder, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        cylinders = tuple(self.cylinders)
        if not cylinders:
            raise ValueError(f"body {self.name!r}: needs at least one cylinder")
        object.__setattr__(self, "cylinders", cylinders)

    def translated(self, shift: object) -> Body:
        """The same body moved by ``shift`` (m, 3-vector, the frame of its cylinders)."""
        delta = _vector3(shift, f"body {self.name!r}: shift")
        return Body(self.name, tuple(c.moved(base=c.base + delta) for c in self.cylinders))
