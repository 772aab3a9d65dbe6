"""Python entry points of the cylinder distance: one pair, raw floats, and batches.

All three call the same compiled kernel (:func:`daemon.geometry._kernel.solve_into`), so a
pair gives the same bits whichever way it is asked. Lengths in metres (any consistent unit);
every vector in one common frame (the rig's stage frame in the daemon).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.geometry import _kernel as k
from daemon.geometry.cases import CASE_LABELS
from daemon.geometry.types import Cylinder, Separation

ROW_FIELDS = (
    "distance",
    "pa_x",
    "pa_y",
    "pa_z",
    "pb_x",
    "pb_y",
    "pb_z",
    "n_x",
    "n_y",
    "n_z",
    "penetration",
    "case_id",
)
"""Layout of the flat row returned by :func:`separation_arrays`."""

_new = object.__new__
_set = object.__setattr__
_empty = np.empty
_OUT_SIZE = k.OUT_SIZE
_solve_packed = k.solve_packed_entry


class _RowSeparation(Separation):
    """A :class:`Separation` read lazily from the kernel's result row (the hot path builds
    no arrays or floats the caller does not look at). Behaves as a frozen Separation."""

    def __new__(cls, *args: object, **kwargs: object) -> Separation:
        # Constructed by field values (dataclasses.replace, copy): a plain Separation.
        return Separation(*args, **kwargs)  # type: ignore[arg-type]

    @property  # type: ignore[override]
    def distance(self) -> float:
        return float(self._row[0])

    @property  # type: ignore[override]
    def point_a(self) -> np.ndarray:
        return self._row[1:4]

    @property  # type: ignore[override]
    def point_b(self) -> np.ndarray:
        return self._row[4:7]

    @property  # type: ignore[override]
    def normal(self) -> np.ndarray:
        return self._row[7:10]

    @property  # type: ignore[override]
    def penetration(self) -> float:
        return float(self._row[10])

    @property  # type: ignore[override]
    def case(self) -> str:
        return CASE_LABELS[int(self._row[11])]

    @property
    def vector(self) -> np.ndarray:
        row = self._row
        return row[4:7] - row[1:4]

    @property
    def overlapping(self) -> bool:
        return self._row[10] > 0.0

    def __repr__(self) -> str:
        return (
            f"Separation(distance={self.distance!r}, point_a={self.point_a!r}, "
            f"point_b={self.point_b!r}, normal={self.normal!r}, "
            f"penetration={self.penetration!r}, case={self.case!r})"
        )

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        # Pickle / copy as a plain Separation.
        return (
            Separation,
            (
                self.distance,
                self.point_a.copy(),
                self.point_b.copy(),
                self.normal.copy(),
                self.penetration,
                self.case,
            ),
        )


def _from_row(row: np.ndarray) -> Separation:
    sep = _new(_RowSeparation)
    _set(sep, "_row", row)
    return sep


def separation(a: Cylinder, b: Cylinder) -> Separation:
    """Closest approach of the solid cylinders ``a`` and ``b``.

    ``a`` is the paper's reference body (its disk plane is the projection plane). Returns the
    distance (m), the closest points (on a, on b), the unit normal along which b moves away
    from a, the penetration depth (minimum translation distance of b along ``normal``; 0 when
    apart) and the case label (see :mod:`daemon.geometry.cases`).

    Raises:
        TypeError: when an argument is not a :class:`Cylinder`.
    """
    if type(a) is not Cylinder or type(b) is not Cylinder:
        for name, value in (("a", a), ("b", b)):
            if not isinstance(value, Cylinder):
                raise TypeError(f"{name}: expected a Cylinder, got {type(value).__name__}")
    # Hot path (~50 Hz x every cylinder pair): the Cylinders' cached buffers, a fresh row
    # filled in place, the compiled entry point; no per-call typing or re-validation.
    row = _empty(_OUT_SIZE)
    _solve_packed(a._buf, b._buf, row)  # noqa: SLF001
    sep = _new(_RowSeparation)
    _set(sep, "_row", row)
    return sep


PATH_NAMES = {k.PAPER_NONE: "general", k.PAPER_FALLBACK: "fallback", k.PAPER_TAKEN: "paper"}
"""Which path answered a pair (see :func:`separation_path`)."""


def separation_path(a: Cylinder, b: Cylinder, paper: bool = True) -> tuple[Separation, str]:
    """:func:`separation` plus the path that answered, for tests and the bench: ``"paper"``
    (two semi-infinite cylinders apart, the paper's construction for the case, certified),
    ``"fallback"`` (the paper's answer did not certify: the general method answered) or
    ``"general"`` (not a paper pose, or ``paper=False``, which forces the general method)."""
    row, status = k.solve_one_status(*a._packed, *b._packed, paper)  # noqa: SLF001
    return _from_row(row), PATH_NAMES[int(status)]


def separation_arrays(
    base_a: object,
    axis_a: object,
    length_a: float,
    diameter_a: float,
    base_b: object,
    axis_b: object,
    length_b: float,
    diameter_b: float,
) -> np.ndarray:
    """One pair from raw values (validated like :class:`Cylinder`); returns the flat row
    ``ROW_FIELDS`` (float64, 12): distance, point_a, point_b, normal, penetration, case_id.

    For hot loops that hold their poses as arrays and want no result object.
    """
    return k.solve_one(
        *Cylinder(base_a, axis_a, length_a, diameter_a)._packed,  # noqa: SLF001
        *Cylinder(base_b, axis_b, length_b, diameter_b)._packed,  # noqa: SLF001
    )


@dataclass(frozen=True, eq=False)
class BatchSeparation:
    """Separations of M pairs (row i = pair i), same meaning as :class:`Separation`.

    Attributes:
        distance: (M,) >= 0.
        point_a, point_b: (M, 3) closest (or, overlapping, witness) points.
        normal: (M, 3) unit; b moves along it to get away from a.
        penetration: (M,) minimum translation distance, 0 when apart.
        case_id: (M,) int, index into :data:`CASE_LABELS`.
    """

    distance: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray
    penetration: np.ndarray
    case_id: np.ndarray

    def __len__(self) -> int:
        return int(self.distance.shape[0])

    @property
    def vector(self) -> np.ndarray:
        """(M, 3) ``point_b - point_a``."""
        return self.point_b - self.point_a

    @property
    def cases(self) -> list[str]:
        return [CASE_LABELS[int(i)] for i in self.case_id]

    def __getitem__(self, i: int) -> Separation:
        return Separation(
            float(self.distance[i]),
            self.point_a[i].copy(),
            self.point_b[i].copy(),
            self.normal[i].copy(),
            float(self.penetration[i]),
            CASE_LABELS[int(self.case_id[i])],
        )


def _vectors(value: object, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr.reshape(1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected an (M, 3) array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ValueError(f"{name}[{bad}]: must be finite, got {arr[bad].tolist()}")
    return arr


def _scalars(value: object, name: str, m: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise ValueError(f"{name}: expected shape ({m},), got {arr.shape}")
    return arr


def _unit_rows(axis: np.ndarray, name: str) -> np.ndarray:
    # Same operation order as Cylinder.__post_init__, so the bits agree.
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    with np.errstate(over="ignore", invalid="ignore"):  # a huge row overflows to inf: named below
        norm = np.sqrt((x * x + y * y) + z * z)
    bad = ~(np.isfinite(norm) & (norm > 0.0))
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(f"{name}[{i}]: must be a non-zero finite vector, got {axis[i].tolist()}")
    # Rows already unit to rounding keep their bits (as in Cylinder).
    return np.where((np.abs(norm - 1.0) <= 4.0 * 2.220446049250313e-16)[:, None], axis, axis / norm[:, None])


def _validated(
    base_a: object,
    axis_a: object,
    length_a: object,
    diameter_a: object,
    base_b: object,
    axis_b: object,
    length_b: object,
    diameter_b: object,
) -> None:
    """Full argument check of :func:`separation_batch` in its documented order; raises the
    ValueError naming the argument and row. Only run once the fast path found a problem."""
    ba = _vectors(base_a, "base_a")
    bb = _vectors(base_b, "base_b")
    m = ba.shape[0]
    if bb.shape[0] != m:
        raise ValueError(f"base_b: expected {m} rows like base_a, got {bb.shape[0]}")
    da = _unit_rows(_vectors(axis_a, "axis_a"), "axis_a")
    db = _unit_rows(_vectors(axis_b, "axis_b"), "axis_b")
    for name, arr in (("axis_a", da), ("axis_b", db)):
        if arr.shape[0] != m:
            raise ValueError(f"{name}: expected {m} rows, got {arr.shape[0]}")
    la = _scalars(length_a, "length_a", m)
    lb = _scalars(length_b, "length_b", m)
    ra = 0.5 * _scalars(diameter_a, "diameter_a", m)
    rb = 0.5 * _scalars(diameter_b, "diameter_b", m)
    for name, arr in (("length_a", la), ("length_b", lb)):
        bad = np.isnan(arr) | (arr <= 0.0)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(f"{name}[{i}]: must be > 0 (or inf), got {arr[i]!r}")
    for name, arr in (("diameter_a", ra), ("diameter_b", rb)):
        bad = ~np.isfinite(arr) | (arr <= 0.0)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(f"{name}[{i}]: must be finite and > 0, got {2.0 * arr[i]!r}")


def _rows(value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr.reshape(1, 3)
    return np.ascontiguousarray(arr)


def _column(value: object, m: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    return np.ascontiguousarray(arr)


def separation_batch(
    base_a: object,
    axis_a: object,
    length_a: object,
    diameter_a: object,
    base_b: object,
    axis_b: object,
    length_b: object,
    diameter_b: object,
) -> BatchSeparation:
    """Separations of M pairs: bases and axes (M, 3), lengths (``inf`` allowed) and
    diameters (M,) or scalars. Row i is bit-for-bit ``separation`` of the same pair.

    Raises:
        ValueError: naming the argument and row of the first bad value.
    """
    # Fast path: shapes here (O(1)), values checked and axes normalised by the kernel in
    # its one pass over the rows; any problem re-runs the full check for the message.
    args = (base_a, axis_a, length_a, diameter_a, base_b, axis_b, length_b, diameter_b)
    ba, da, bb, db = _rows(base_a), _rows(axis_a), _rows(base_b), _rows(axis_b)
    m = ba.shape[0]
    la, dia_a, lb, dia_b = (_column(v, m) for v in (length_a, diameter_a, length_b, diameter_b))
    vec_shape = (m, 3)
    if not (
        ba.ndim == 2
        and ba.shape[1] == 3
        and da.shape == vec_shape
        and bb.shape == vec_shape
        and db.shape == vec_shape
        and la.shape == (m,)
        and dia_a.shape == (m,)
        and lb.shape == (m,)
        and dia_b.shape == (m,)
    ):
        _validated(*args)
        raise ValueError("separation_batch: inconsistent argument shapes")  # pragma: no cover
    distance = np.empty(m)
    point_a = np.empty((m, 3))
    point_b = np.empty((m, 3))
    normal = np.empty((m, 3))
    penetration = np.empty(m)
    case_id = np.empty(m, dtype=np.int64)
    bad = k.solve_batch_checked(
        ba, da, la, dia_a, bb, db, lb, dia_b, distance, point_a, point_b, normal, penetration, case_id
    )
    if bad:
        _validated(*args)
        raise ValueError(f"separation_batch: row {bad - 1}: invalid value")  # pragma: no cover
    return BatchSeparation(
        distance=distance,
        point_a=point_a,
        point_b=point_b,
        normal=normal,
        penetration=penetration,
        case_id=case_id,
    )
