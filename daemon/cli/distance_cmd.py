"""``microrig distance ...``: cylinder distances from the command line.

* ``microrig distance paper [--json]``: the 14 poses of the paper's Table I (reconstructed as
  documented in :mod:`daemon.geometry.paper_poses`), per pose the paper's case, ours, the
  distance and the distance vector.
* ``microrig distance between --a SPEC --b SPEC [--json]``: one ad-hoc pair. ``SPEC`` is
  ``"base; axis; length; diameter"``, e.g. ``"0 0 0 mm; 0 0 -1; inf; 985 um"``: base a vector
  with one unit, axis three numbers (any length, normalised), length a quantity or ``inf``
  (semi-infinite), diameter a quantity. Bare numbers are SI (metres).
* ``microrig distance contours [--case I.1 ... IV.2] [--plot PATH] [--json PATH|-] [--grid N]
  [--half-width Q]``: the paper's Fig. 9 for the Table I rows the paper labels with those
  cases (default all 14): per row, b's contours on a's disk plane and the distance map as b
  moves parallel to that plane (:mod:`daemon.geometry.contours`). ``--plot`` writes one PNG,
  one panel per row; ``--json`` the grids (SI), ``-`` for stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from daemon.cli.main import CliError
from daemon.cli.quantities import quantity
from daemon.geometry import PAPER_CASES, Cylinder, Separation, separation
from daemon.geometry.paper_poses import paper_poses
from daemon.units import LENGTH, UnitError, parse_quantity, parse_vector

STDOUT = Path("-")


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


def _cmd_contours(args: argparse.Namespace) -> int:
    from daemon.geometry.contours import distance_map, map_record

    cases = set(args.case or PAPER_CASES)
    poses = [p for p in paper_poses() if p.paper_case in cases]
    for path in (args.plot, args.json):
        if path is not None and path != STDOUT and not path.parent.is_dir():
            raise CliError(f"cannot write {path}: directory {path.parent} does not exist", 2)
    if args.plot is None and args.json is None:
        raise CliError("distance contours: give --plot PATH and/or --json PATH|-", 2)
    maps = [distance_map(p, args.half_width, args.grid) for p in poses]
    if args.plot is not None:
        from daemon.geometry.contours_plot import plot_maps

        try:
            plot_maps(maps, args.plot)
        except OSError as err:
            raise CliError(f"cannot write {args.plot}: {err.strerror or err}") from err
    if args.json is not None:
        doc = {
            "figure": "Fig. 9",
            "map": "distance from a to b, b's disk centre moved parallel to a's disk plane "
            "(height and axes kept); grids [iy][ix]",
            "half_width_m": args.half_width,
            "grid": args.grid,
            "panels": [map_record(m) for m in maps],
        }
        text = json.dumps(doc) + "\n"
        if args.json == STDOUT:
            sys.stdout.write(text)
        else:
            try:
                args.json.write_text(text)
            except OSError as err:
                raise CliError(f"cannot write {args.json}: {err.strerror or err}") from err
    if args.json != STDOUT:
        for m in maps:
            print(
                f"row {m.pose.row:>2} paper {m.pose.paper_case:<5} ours {m.pose_case:<12} "
                f"distance {m.pose_distance_m * 1e3:6.3f} mm, map {float(m.distance_m.min()) * 1e3:.3f}"
                f"..{float(m.distance_m.max()) * 1e3:.3f} mm"
            )
        if args.plot is not None:
            print(f"wrote {args.plot} ({len(maps)} panels)")
    return 0


def _grid_points(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 2 <= n <= 1001:
        raise argparse.ArgumentTypeError(f"expected 2 to 1001 points per side, got {n}")
    return n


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
    contours = dsub.add_parser("contours", help="the paper's Fig. 9: per-case distance maps")
    contours.add_argument(
        "--case",
        nargs="+",
        choices=PAPER_CASES,
        metavar="CASE",
        help="paper cases (I.1 ... IV.2) whose Table I rows to draw (default: all)",
    )
    contours.add_argument("--plot", type=Path, metavar="PATH", help="write one PNG, a panel per row")
    contours.add_argument("--json", type=Path, metavar="PATH|-", help="write the grids (SI); - for stdout")
    contours.add_argument(
        "--grid", type=_grid_points, default=121, metavar="N", help="grid points per side (default 121)"
    )
    contours.add_argument(
        "--half-width",
        type=quantity(LENGTH, positive=True),
        default=12e-3,
        metavar="Q",
        help="half side of the mapped square on a's disk plane (default 12 mm)",
    )
    contours.set_defaults(func=_cmd_contours)
