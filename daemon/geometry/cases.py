"""Case labels of a separation: ``CASE_LABELS[case_id]``.

Notation (the paper's): ``a`` is the reference body, ``b`` the other; ``C0`` the centre of a
body's end disk, ``d`` its unit axis into the body, ``D`` its diameter; ``dC = C0_b - C0_a``;
``c = d_a . d_b``; ``theta`` the acute angle between the axes (``sin theta = sqrt(1 - c^2)``);
``h = dC . d_a`` the depth of b's disk centre below a's disk plane (the projection plane;
``d_a`` points into ``a``, so ``h > 0`` is "below"). On that plane: ``p dC0`` the projection
of ``dC``; ``p d_b`` the unit projection of ``d_b``; ``p dC1 = p dC0 - (h / c) (d_b - c d_a)``
the point ``C1_b`` where b's axis line meets the plane; ``s_k = p dCk . p d_b``.

Paper cases: two semi-infinite cylinders, apart (decided by the paper's conditions, in order)

====== ============================================================ ==========================
label  condition                                                    closest features
====== ============================================================ ==========================
I.1    ``|c| <= 1e-12`` (perpendicular) and the nearest point of b's b's shell - a's disk face
       projected half-axis to ``C0_a`` is within ``D_a/2``
I.2    perpendicular, the foot of the perpendicular from ``C0_a`` on a's rim/shell - b's shell
       b's projected axis lies on its half-axis (``s_0 < 0``)
I.3    perpendicular, foot beyond b's disk, ``h >= 0`` (not above)  a's shell/rim - b's rim
I.4    other perpendicular poses                                    disk - disk
II.1   ``h > (D_b/2) sin theta`` (b's disk wholly below the plane)  shell - shell
       and ``s_0 s_1 <= 0`` (foot between ``p C0_b`` and ``p C1_b``)
II.2   below, ``xi = |p dC0| - |p dC1| <= 0``                       b's rim - a's shell
II.3   other below poses                                            a's rim - b's shell
III.1  ``h < -(D_b/2) sin theta`` (wholly above) and ``s_0 > 0``    disk - disk
       (``C0_a`` behind b's lean)
III.2  other above poses                                            a's disk/rim - b's shell
IV.1   ``|h| <= (D_b/2) sin theta`` (b's disk crosses the plane) and  b's disk - a's disk
       ``C0_a`` lies "below the vectors v_i": beyond the normal lines
       of b's projected rim at both chord ends ``q_1, q_2``, on the
       side of the arc above the plane (the text before eq. 46)
IV.2   other crossing poses                                         as below the plane
====== ============================================================ ==========================

For these eleven the kernel computes with the paper's construction for the case (closed
forms for I.1, I.2, I.3, II.1; iterations to ~1 ulp for the others; see
:mod:`daemon.geometry._kernel`), certifies it by the separating-axis bound and otherwise falls
back to one general exact algorithm, so a mislabelled boundary pose still gets the right
answer. Every other label comes from the general algorithm.

Our labels, finite cylinders apart (first token a's feature, second b's; "disk" = the interior
of an end face, "rim" = a circle border, "shell" = the lateral surface):
``F.shell-shell``, ``F.rim-disk``, ``F.disk-rim``, ``F.rim-shell``, ``F.shell-rim``,
``F.rim-rim``. Any pair with a finite cylinder gets these.

Overlapping (or touching with zero penetration) pairs, named by the family of the minimum
translation normal ``n`` (b moves along ``n`` by ``penetration``):
``P.disk-a`` (``n = +-d_a``), ``P.disk-b`` (``n = +-d_b``), ``P.shell-shell``
(``n = +-d_a x d_b``), ``P.shell-rim`` (``n . d_a = 0``), ``P.rim-shell`` (``n . d_b = 0``),
``P.rim-rim`` (general ``n``).
"""

from __future__ import annotations

CASE_LABELS: tuple[str, ...] = (
    "I.1",
    "I.2",
    "I.3",
    "I.4",
    "II.1",
    "II.2",
    "II.3",
    "III.1",
    "III.2",
    "IV.1",
    "IV.2",
    "F.shell-shell",
    "F.rim-disk",
    "F.disk-rim",
    "F.rim-shell",
    "F.shell-rim",
    "F.rim-rim",
    "P.disk-a",
    "P.disk-b",
    "P.shell-shell",
    "P.shell-rim",
    "P.rim-shell",
    "P.rim-rim",
)

PAPER_CASES: tuple[str, ...] = CASE_LABELS[:11]
"""The eleven labels of the paper (two semi-infinite cylinders, apart)."""

CASE_IDS: dict[str, int] = {label: i for i, label in enumerate(CASE_LABELS)}
