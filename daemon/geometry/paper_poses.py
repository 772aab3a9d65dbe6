"""The poses of the paper's Table I, reconstructed in 3-D from what its two cameras see.

Table I gives per pose the image angles ``phi`` of both axes in the two horizontal cameras
``i`` and ``j`` and the offsets ``(du_i, dv_i, du_j)`` of b's disk centre from a's in those
images (mm); the simulation uses ``D_a = 4 mm``, ``D_b = 5 mm`` and semi-infinite bodies.

Reconstruction (documented choice; the paper does not state its camera model):

* rig frame x, y horizontal, z up; camera ``i`` looks along +y (image u = +x), camera ``j``
  along -x (image u = +y); both image v axes are +z (up). So
  ``C0_b - C0_a = (du_i, du_j, dv_i)``.
* ``phi`` is read as the angle of the axis line from the world vertical in each view (the
  reading under which a standing ``a`` has ``phi = 180`` and rows 1-4 are the perpendicular
  poses the paper says they are; the literal "from the image horizontal" gives parallel axes
  there). A line seen at ``phi_i``, ``phi_j`` has direction
  ``(sin phi_i cos phi_j, cos phi_i sin phi_j, cos phi_i cos phi_j)``; when it is horizontal
  in both views, ``(sin phi_i, sin phi_j, 0)``.
* images show lines, not directions: ``d_a`` is taken pointing down (into a, below its top
  disk), ``d_b`` up (into b, above its bottom disk); a horizontal axis keeps the sign above.

With this reading 10 of the 14 rows get the paper's label from the paper's conditions; row 6
(II.2) has ``dv_i = 0`` so b's disk centre lies in a's disk plane (a crossing, IV.x), row 8 is
labelled III.2 (our decoding of the III.1 condition puts a ahead of b's lean), row 11's angles
(0 deg in one view, 48 deg in the other) are inconsistent for one line (its reconstruction
overlaps), and row 12 (IV.1) comes out IV.2: a's centre lies beyond the rim normal at one chord
end only (the paper's camera orientation or handedness may differ from ours).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.geometry.types import Cylinder

DIAMETER_A = 4e-3  # m, section V-A
DIAMETER_B = 5e-3  # m

# (paper case, phi_ai, phi_aj, phi_bi, phi_bj in deg, du_i, dv_i, du_j in mm): Table I.
TABLE_I: tuple[tuple[str, float, float, float, float, float, float, float], ...] = (
    ("I.1", 90, 90, -90, 90, -2, -1, -3),
    ("I.2", 90, 90, -90, 90, -2, 3, -3),
    ("I.3", 90, 90, -90, 90, -2, -3, 5),
    ("I.4", 90, 90, -90, 90, -3, -4, -1),
    ("II.1", 180, 180, -45, 45, -3, -3, -4),
    ("II.2", 180, 180, -45, 45, -7, 0, -3),
    ("II.3", 180, 180, 39.8, -39.8, -8, -2.5, 6),
    ("III.1", 180, 180, 48, -48, -3, 3, 1),
    ("III.2", 180, 180, 11.3, -11.3, -5, 3, 1),
    ("IV.2", 180, 180, -45, 45, -3, -1, -4),
    ("IV.2", 180, 180, 0, -48, -1, -2, 4),
    ("IV.1", 180, 180, 26.6, -26.6, 5, 1, 0),
    ("IV.2", 180, 180, 26.6, -26.6, -5, 1, 1),
    ("IV.2", 180, 180, -45, 45, -5, -1, -4),
)


@dataclass(frozen=True, eq=False)
class PaperPose:
    """One row of Table I: the paper's label, the image observations, the 3-D cylinders."""

    row: int
    paper_case: str
    phi_deg: tuple[float, float, float, float]
    offset_m: tuple[float, float, float]
    a: Cylinder
    b: Cylinder


def axis_from_views(phi_i_deg: float, phi_j_deg: float) -> np.ndarray:
    """Unit direction (sign arbitrary) of a line seen at ``phi`` from the vertical in both
    cameras (see the module docstring)."""
    pi, pj = math.radians(phi_i_deg), math.radians(phi_j_deg)
    d = np.array([math.sin(pi) * math.cos(pj), math.cos(pi) * math.sin(pj), math.cos(pi) * math.cos(pj)])
    if np.linalg.norm(d) < 1e-9:
        d = np.array([math.sin(pi), math.sin(pj), 0.0])
    return d / np.linalg.norm(d)


def _oriented(d: np.ndarray, up: bool) -> np.ndarray:
    if abs(d[2]) > 1e-12:
        return d if (d[2] > 0) == up else -d
    return d


def paper_poses() -> list[PaperPose]:
    """The 14 poses of Table I as (a, b) cylinders in metres, rig frame."""
    poses = []
    for row, (case, pai, paj, pbi, pbj, du_i, dv_i, du_j) in enumerate(TABLE_I, start=1):
        da = _oriented(axis_from_views(pai, paj), up=False)
        db = _oriented(axis_from_views(pbi, pbj), up=True)
        offset = (du_i * 1e-3, du_j * 1e-3, dv_i * 1e-3)
        poses.append(
            PaperPose(
                row=row,
                paper_case=case,
                phi_deg=(pai, paj, pbi, pbj),
                offset_m=(du_i * 1e-3, dv_i * 1e-3, du_j * 1e-3),
                a=Cylinder(np.zeros(3), da, math.inf, DIAMETER_A),
                b=Cylinder(np.array(offset), db, math.inf, DIAMETER_B),
            )
        )
    return poses
