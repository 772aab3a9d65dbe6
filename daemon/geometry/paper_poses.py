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

With this reading 10 of the 14 rows get the paper's label from the paper's conditions
(``microrig distance paper`` marks the other four; ``tests/geometry/test_paper_table.py``
recomputes every figure below):

* Row 6 (II.2): ``dv_i = 0`` puts b's disk centre in a's disk plane (``h = 0``), a crossing,
  so the paper's own conditions give IV.x, not II.x; C0_a lies beyond the rim normals at both
  chord ends, so it is IV.1 under either reading of IV.1's condition (row 12).
* Rows 8 (III.1) and 9 (III.2) contradict each other under every sign convention. Both have a
  standing a, b's disk 3 mm above a's (``|h| = 3 mm``, more than ``(D_b/2) sin theta`` =
  2.11 mm and 0.68 mm: wholly above, or wholly below if the image v axis points down), b's
  angles of opposite sign in the two views and equal size (48/-48, 11.3/-11.3) and the same
  offset signs with ``|du_i| > |du_j|`` ((-3, 1) and (-5, 1)). III.1 and III.2 differ only in
  the sign of ``s_0 = p dC0 . p d_b``. A convention (which way each image u and v axis points,
  the sense of each angle, which camera looks along x, which way d_b points) gives
  ``p dC0 = (g_i du_i, g_j du_j)`` and ``p d_b`` along ``(g_i f_i tan phi_i, g_j f_j tan phi_j)``
  with signs ``g, f = +-1``, so ``s_0`` is proportional to ``f_i tan(48) (-3 - f_i f_j)`` in row 8
  and to ``f_i tan(11.3) (-5 - f_i f_j)`` in row 9: the same sign (negative in ours) whatever
  the convention. No convention gives row 8 III.1 and row 9 III.2; ours gives both III.2.
* Row 11 (IV.2): the angles 0 deg and -48 deg do give a valid line, ``d_b = (0, -0.743,
  0.669)`` (vertical in camera i, leaning 48 deg in camera j). But the pose overlaps: b's disk
  centre is 4.12 mm from a's axis (radii sum 4.5 mm) and 2.00 mm below a's disk, and the
  shortest translation that separates the bodies is 2.47 mm; the paper's eleven cases are for
  bodies apart. By the paper's conditions it is "below" (``h = 2.00 mm > (D_b/2) sin theta =
  1.86 mm``; II.3 there), not a crossing.
* Row 12 (IV.1) comes out IV.2. The paper prints IV.1's condition (before eq. 46) with a union,
  "C0_a below v_1 **or** below v_2": beyond the rim normal at either chord end. We read it as
  both ends (C0_a in the normal fan of the above-plane arc, where the closest point of b is on
  its disk). Row 12 is beyond one end only; so are rows 10 and 14, which the paper labels IV.2
  (row 13 is beyond neither). The union reading would make rows 10, 12 and 14 IV.1, one row
  right and two wrong; the both-ends reading gets rows 10 and 14 right and row 12 wrong, so we
  keep it (the paper's camera orientation or handedness may differ from ours).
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
