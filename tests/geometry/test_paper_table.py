"""The explanations of Table I in ``daemon.geometry.paper_poses`` hold up: every figure they
quote is recomputed here from the table's numbers, and checked to appear in the text."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import daemon.geometry.paper_poses as pp
from daemon.geometry import Cylinder, separation
from daemon.geometry.paper_poses import DIAMETER_A, DIAMETER_B, TABLE_I, paper_poses
from tests.geometry.reference import reference

DOC = " ".join(pp.__doc__.split())  # the docstring with its line breaks folded
RB = DIAMETER_B / 2.0


def mm(x: float, digits: int = 2) -> str:
    return f"{x * 1e3:.{digits}f} mm"


def row(n: int) -> tuple[str, float, float, float, float, float, float, float]:
    return TABLE_I[n - 1]


# A camera convention: which way each image u and v axis points in the world, the sense in
# which each angle is measured, and whether camera i looks along y (u = x) or along x.
Convention = tuple[int, int, int, int, int, int, bool]
CONVENTIONS: list[Convention] = [
    (*signs, swap) for signs in itertools.product((1, -1), repeat=6) for swap in (False, True)
]
OURS: Convention = (1, 1, 1, 1, 1, 1, False)


def reconstruct(n: int, conv: Convention) -> tuple[Cylinder, Cylinder]:
    """Row ``n`` in 3-D under ``conv`` ``(u_i, v_i, sense_i, u_j, v_j, sense_j, swap)``:
    a line at ``phi`` from the vertical in a view has image direction
    ``(sin(sense phi), cos(sense phi))``; its 3-D direction is fixed by its two projections.
    Written from the paper's definitions, not from ``paper_poses``. Rows whose lines are
    vertical or tilted in both views only (rows 5-14)."""
    _, pai, paj, pbi, pbj, du_i, dv_i, du_j = row(n)
    u_i, v_i, s_i, u_j, v_j, s_j, swap = conv
    xi, xj = (np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])) if swap else (
        np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))  # fmt: skip
    z = np.array([0.0, 0.0, 1.0])

    def line(phi_i: float, phi_j: float) -> np.ndarray:
        ui, vi = math.sin(math.radians(s_i * phi_i)), math.cos(math.radians(s_i * phi_i))
        uj, vj = math.sin(math.radians(s_j * phi_j)), math.cos(math.radians(s_j * phi_j))
        # d . x_i / d . z = (u_i ui) / (v_i vi) in view i, likewise in view j
        d = (u_i * ui / (v_i * vi)) * xi + (u_j * uj / (v_j * vj)) * xj + z
        return d / np.linalg.norm(d)

    da, db = line(pai, paj), line(pbi, pbj)
    da = -da if da[2] > 0 else da  # a's disk is its top face: d_a points down into a
    db = db if db[2] > 0 else -db  # b's disk is its bottom face: d_b points up into b
    dc = (u_i * du_i * 1e-3) * xi + (u_j * du_j * 1e-3) * xj + (v_i * dv_i * 1e-3) * z
    return (
        Cylinder(np.zeros(3), da, math.inf, DIAMETER_A),
        Cylinder(dc, db, math.inf, DIAMETER_B),
    )


def conditions(a: Cylinder, b: Cylinder) -> dict[str, float]:
    """The quantities the paper's conditions compare (section III): depth ``h`` of b's disk
    centre below a's disk plane, ``(D_b/2) sin theta``, ``s_0``, ``s_1`` and ``xi``."""
    dc = b.base - a.base
    c = float(a.axis @ b.axis)
    h = float(dc @ a.axis)
    sin_t = math.sqrt(max(0.0, 1.0 - c * c))
    p0 = dc - h * a.axis
    pdb_raw = b.axis - c * a.axis
    pdb = pdb_raw / np.linalg.norm(pdb_raw)
    p1 = p0 - (h / c) * pdb_raw  # where b's axis line meets a's disk plane
    return {
        "h": h,
        "rb_sin": RB * sin_t,
        "s0": float(p0 @ pdb),
        "s1": float(p1 @ pdb),
        "xi": float(np.linalg.norm(p0) - np.linalg.norm(p1)),
        "lateral": float(np.linalg.norm(p0)),
    }


def test_our_convention_is_paper_poses() -> None:
    # The general reconstruction above, at our convention, is the module's (rows 5-14).
    for pose in paper_poses()[4:]:
        a, b = reconstruct(pose.row, OURS)
        assert np.allclose(a.axis, pose.a.axis, atol=1e-15) and np.allclose(b.axis, pose.b.axis, atol=1e-15)
        assert np.allclose(b.base, pose.b.base, atol=1e-18)


def test_row_11_is_a_valid_line_below_the_plane_and_overlapping() -> None:
    _, _, _, pbi, pbj, _, _, _ = row(11)
    a, b = reconstruct(11, OURS)
    # The line seen at 0 deg in camera i and -48 deg in camera j (from the vertical).
    assert np.allclose(b.axis, [0.0, -0.743, 0.669], atol=5e-4)
    assert "d_b = (0, -0.743, 0.669)" in DOC
    # Valid: projected back into each view it makes the table's angles.
    assert math.degrees(math.atan2(b.axis[0], b.axis[2])) == pytest.approx(pbi, abs=1e-12)
    assert math.degrees(math.atan2(b.axis[1], b.axis[2])) == pytest.approx(pbj, abs=1e-12)
    cond = conditions(a, b)
    # "Below": b's disk wholly under a's disk plane, not crossing it.
    assert cond["h"] > cond["rb_sin"]
    assert f"h = {mm(cond['h'])} > (D_b/2) sin theta = {mm(cond['rb_sin'])}" in DOC
    assert mm(cond["h"]) == "2.00 mm" and mm(cond["rb_sin"]) == "1.86 mm"
    # Among the "below" cases the conditions pick II.3 (foot not between, xi > 0).
    assert cond["s0"] * cond["s1"] > 0.0 and cond["xi"] > 0.0
    assert "II.3 there" in DOC
    # It overlaps: the independent reference finds a common point and the depth.
    ref = reference(a, b)
    assert ref.certified and ref.penetration > 0.0
    sep = separation(a, b)
    assert sep.penetration == pytest.approx(ref.penetration, rel=1e-6)
    assert f"separates the bodies is {mm(ref.penetration)}" in DOC
    assert mm(ref.penetration) == "2.47 mm"
    assert f"{mm(cond['lateral'])} from a's axis (radii sum {mm(RB + DIAMETER_A / 2, 1)})" in DOC


def test_rows_8_and_9_contradict_under_every_convention() -> None:
    labels = set()
    for conv in CONVENTIONS:
        c8, c9 = (conditions(*reconstruct(n, conv)) for n in (8, 9))
        # Wholly on one side of a's disk plane, the same side in both rows.
        for c in (c8, c9):
            assert abs(c["h"]) > c["rb_sin"]
        assert math.copysign(1.0, c8["h"]) == math.copysign(1.0, c9["h"])
        # The one thing that tells III.1 from III.2 has the same sign in both rows.
        assert c8["s0"] * c9["s0"] > 0.0
        l8, l9 = (separation(*reconstruct(n, conv)).case for n in (8, 9))
        if c8["h"] < 0.0:  # above: III.1 and III.2 are told apart by s_0 alone
            assert l8 == l9 and l8 in ("III.1", "III.2")
        else:  # the image v axis pointing down puts both below: neither is III.x
            assert not l8.startswith("III") and not l9.startswith("III")
        labels.add((l8, l9))
    assert ("III.1", "III.2") not in labels
    assert {("III.1", "III.1"), ("III.2", "III.2")} <= labels  # both signs of s_0 occur
    assert "No convention gives row 8 III.1 and row 9 III.2; ours gives both III.2" in DOC
    ours8, ours9 = (conditions(*reconstruct(n, OURS)) for n in (8, 9))
    assert ours8["s0"] < 0.0 and ours9["s0"] < 0.0
    assert f"{mm(ours8['rb_sin'])} and {mm(ours9['rb_sin'])}" in DOC
    assert f"``|h| = {mm(-ours8['h'], 0)}``" in DOC and ours8["h"] == pytest.approx(ours9["h"])


@pytest.mark.parametrize("f_i, f_j", list(itertools.product((1, -1), repeat=2)))
def test_rows_8_and_9_s0_formula(f_i: int, f_j: int) -> None:
    # The docstring's s_0 in closed form: f_i tan(48)(-3 - f_i f_j) vs f_i tan(11.3)(-5 - f_i f_j),
    # checked against the reconstruction (f = v-axis sign x angle sense of each camera).
    conv: Convention = (1, f_i, 1, 1, f_j, 1, False)
    for n, phi, du in ((8, 48.0, -3.0), (9, 11.3, -5.0)):
        a, b = reconstruct(n, conv)
        c = conditions(a, b)
        pdb_h = math.hypot(math.tan(math.radians(phi)), math.tan(math.radians(phi)))
        closed = f_i * math.tan(math.radians(phi)) * (du - f_i * f_j) * 1e-3 / pdb_h
        assert c["s0"] == pytest.approx(closed, rel=1e-12)
    assert "f_i tan(48) (-3 - f_i f_j)" in DOC and "f_i tan(11.3) (-5 - f_i f_j)" in DOC


def beyond_rim_normals(a: Cylinder, b: Cylinder) -> tuple[bool, bool]:
    """IV.1's test at each chord end (b's disk crossing a's disk plane): is C0_a beyond the
    normal line of b's projected rim there, on the side of the rim arc above the plane?"""
    c = float(a.axis @ b.axis)
    h = float((b.base - a.base) @ a.axis)
    e2 = np.cross(a.axis, b.axis)
    e2 /= np.linalg.norm(e2)
    e1 = a.axis - c * b.axis  # in b's disk plane, pointing down into a's side
    e1 /= np.linalg.norm(e1)
    sin_t = math.sqrt(1.0 - c * c)
    alpha0 = math.acos(-h / (RB * sin_t))  # rim depth h + r_b sin(theta) cos(alpha) = 0

    def flat(v: np.ndarray) -> np.ndarray:
        return v - (v @ a.axis) * a.axis

    ends = []
    for sgn in (1.0, -1.0):
        al = sgn * alpha0
        q = flat(b.base - a.base + RB * (math.cos(al) * e1 + math.sin(al) * e2))
        towards_arc = sgn * flat(RB * (-math.sin(al) * e1 + math.cos(al) * e2))
        ends.append(bool((flat(a.base - a.base) - q) @ towards_arc > 0.0))
    return ends[0], ends[1]


def test_row_12_union_versus_both_ends() -> None:
    poses = {p.row: p for p in paper_poses()}
    crossing = {}
    for n, pose in poses.items():
        cond = conditions(pose.a, pose.b) if abs(pose.a.axis @ pose.b.axis) > 1e-12 else None
        if cond is not None and abs(cond["h"]) <= cond["rb_sin"] and separation(pose.a, pose.b).distance > 0:
            crossing[n] = beyond_rim_normals(pose.a, pose.b)
    assert set(crossing) == {6, 10, 12, 13, 14}
    one_end = {n for n, ends in crossing.items() if sum(ends) == 1}
    assert one_end == {10, 12, 14}
    assert sum(crossing[13]) == 0 and sum(crossing[6]) == 2
    union = {n for n, ends in crossing.items() if any(ends)}
    both = {n for n, ends in crossing.items() if all(ends)}
    paper_iv1 = {n for n in crossing if poses[n].paper_case == "IV.1"}
    paper_iv2 = {n for n in crossing if poses[n].paper_case == "IV.2"}
    # Union ("either end", as printed): row 12 right, rows 10 and 14 wrong.
    assert union & paper_iv1 == {12} and union & paper_iv2 == {10, 14}
    # Both ends (ours): rows 10, 13, 14 right, row 12 wrong.
    assert paper_iv2 - both == {10, 13, 14} and paper_iv1 - both == {12}
    # The kernel's labels are the both-ends reading.
    for n in crossing:
        assert separation(poses[n].a, poses[n].b).case == ("IV.1" if n in both else "IV.2")
    assert "Row 12 is beyond one end only; so are rows 10 and 14" in DOC
    assert "(row 13 is beyond neither)" in DOC
    assert "at both chord ends, so it is IV.1 under either reading" in DOC
