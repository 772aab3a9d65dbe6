"""``microrig distance ...``: cylinder distances from the command line.

* ``microrig distance paper [--json]``: the 14 poses of the paper's Table I (reconstructed as
  documented in :mod:`daemon.geometry.paper_poses`), per pose the paper's case, ours, the
  distance and the distance vector.
* ``microrig distance between --a SPEC --b SPEC [--json]``: one ad-hoc pair. ``SPEC`` is
  ``"base; axis; length; diameter"``, e.g. ``"0 0 0 mm; 0 0 -1; inf; 985 um"``: base a vector
  with one unit, axis three numbers (any length, normalised), length a quantity or ``inf``
  (semi-infinite), diameter a quantity. Bare numbers are SI (metres).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from daemon.cli.main import CliError
from daemon.geometry import Cylinder, Separation, separation
from daemon.geometry.paper_poses import paper_poses
from daemon.units import LENGTH, UnitError, parse_quantity, parse_vector


def parse_cylinder(spec: str, where: str) -> Cylinder:
    """``"base; axis; length; diameter"`` -> :class:`Cylinder` (SI). Errors name ``where``
    and the field."""
    parts = [p.strip() for p in spec.split(";")]
    if len(parts) != 4:
        raise CliError(
            f"{where}: expected 'base; axis; length; diameter' (4 fields separated by ';'), "
            f"got {len(parts)} in {spec!r}",
            2,
        )
    base_s, axis_s, length_s, diameter_s = parts
    try:
        base = parse_vector(base_s, LENGTH, 3, f"{where}.base")
        axis_parts = [p for p in axis_s.replace(",", " ").strip("[] ").split() if p]
        if len(axis_parts) != 3:
            raise CliError(f"{where}.axis: expected 3 numbers, got {axis_s!r}", 2)
        try:
            axis = [float(p) for p in axis_parts]
        except ValueError as err:
            raise CliError(f"{where}.axis: expected 3 plain numbers, got {axis_s!r}", 2) from err
        if length_s.lower() in ("inf", "infinite", "semi-infinite"):
            length = math.inf
        else:
            length = parse_quantity(length_s, LENGTH, f"{where}.length")
        diameter = parse_quantity(diameter_s, LENGTH, f"{where}.diameter")
    except UnitError as err:
        raise CliError(str(err), 2) from err
    try:
        return Cylinder(base, axis, length, diameter)
    except ValueError as err:
        raise CliError(f"{where}.{err}", 2) from err


def _record(sep: Separation) -> dict[str, object]:
    return {
        "case": sep.case,
        "distance_m": sep.distance,
        "vector_m": sep.vector.tolist(),
        "point_a_m": sep.point_a.tolist(),
        "point_b_m": sep.point_b.tolist(),
        "normal": sep.normal.tolist(),
        "penetration_m": sep.penetration,
    }


def _um(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x * 1e6:9.2f}" for x in v) + "]"


def _cmd_paper(args: argparse.Namespace) -> int:
    rows = []
    for pose in paper_poses():
        sep = separation(pose.a, pose.b)
        rec = {"row": pose.row, "paper_case": pose.paper_case, **_record(sep)}
        rec["axis_a"] = pose.a.axis.tolist()
        rec["axis_b"] = pose.b.axis.tolist()
        rec["offset_b_minus_a_m"] = pose.b.base.tolist()
        rows.append(rec)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print("Table I poses (D_a = 4 mm, D_b = 5 mm, semi-infinite); distances in um")
    print(f"{'row':>3} {'paper':>6} {'ours':>13} {'distance':>10}  vector (um)")
    for rec in rows:
        mark = "" if rec["paper_case"] == rec["case"] else "  *"
        print(
            f"{rec['row']:>3} {rec['paper_case']:>6} {rec['case']:>13} "
            f"{rec['distance_m'] * 1e6:10.2f}  {_um(np.array(rec['vector_m']))}"
            f"{'' if rec['penetration_m'] == 0 else ' pen %.2f' % (rec['penetration_m'] * 1e6)}"
            f"{mark}"
        )
    agree = sum(r["paper_case"] == r["case"] for r in rows)
    print(f"{agree}/{len(rows)} labels agree with the paper (* = differs, see paper_poses)")
    return 0


def _cmd_between(args: argparse.Namespace) -> int:
    a = parse_cylinder(args.a, "--a")
    b = parse_cylinder(args.b, "--b")
    sep = separation(a, b)
    if args.json:
        print(json.dumps(_record(sep), indent=2))
        return 0
    print(f"case {sep.case}")
    print(f"distance {sep.distance * 1e6:.6f} um")
    print(f"vector {_um(sep.vector)} um (point_b - point_a)")
    print(f"point_a {_um(sep.point_a)} um")
    print(f"point_b {_um(sep.point_b)} um")
    print(f"normal [{', '.join(f'{x:.9f}' for x in sep.normal)}]")
    if sep.penetration > 0.0:
        print(f"penetration {sep.penetration * 1e6:.6f} um (move b along normal)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # noqa: SLF001
    parser = sub.add_parser("distance", help="distance between cylinder poses")
    parser.set_defaults(func=lambda args: parser.print_help() or 2)
    dsub = parser.add_subparsers(dest="distance_command", metavar="SUBCOMMAND")
    paper = dsub.add_parser("paper", help="the poses of the paper's Table I")
    paper.add_argument("--json", action="store_true", help="machine-readable output")
    paper.set_defaults(func=_cmd_paper)
    between = dsub.add_parser("between", help="one pair of cylinders")
    between.add_argument("--a", required=True, help="reference body: 'base; axis; length; diameter'")
    between.add_argument("--b", required=True, help="other body: 'base; axis; length; diameter'")
    between.add_argument("--json", action="store_true", help="machine-readable output")
    between.set_defaults(func=_cmd_between)
