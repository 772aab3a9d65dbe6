"""``microrig simulate paper|experiment|monte-carlo``: the controller in the simulated world.

* ``paper``: section V-A (500 steps of 0.1 s, the paper's gains, r = 0.5 mm, D_a = 4 mm,
  D_b = 5 mm); ``--disturbed`` pushes b toward a at 0.5 s and 1.5 s, ``--noise`` adds white
  measurement noise (10 um, 2 mrad).
* ``experiment``: section V-B (985 um parts, r = 700 um, 50 Hz for 20 s, fixed postures).
* ``monte-carlo``: N random start/goal pairs around a with K bodies, all stepped together.

Scenario details (coordinate mapping, lengths, disturbances) are in
:mod:`sim_backends.world_scenarios` and :mod:`sim_backends.montecarlo`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from daemon.cli.main import CliError


def register(sub: argparse._SubParsersAction) -> None:  # noqa: SLF001
    parser = sub.add_parser("simulate", help="run the controller in the simulated world")
    inner = parser.add_subparsers(dest="scenario", metavar="SCENARIO", required=True)

    paper = inner.add_parser("paper", help="section V-A: 500 steps of 0.1 s around a 4 mm body")
    paper.add_argument("--disturbed", action="store_true", help="two pushes toward a at 0.5 s and 1.5 s")
    paper.add_argument("--noise", action="store_true", help="white measurement noise (10 um, 2 mrad)")
    paper.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    _outputs(paper)
    paper.set_defaults(func=_run_paper)

    exp = inner.add_parser("experiment", help="section V-B: 985 um parts at 50 Hz for 20 s")
    exp.add_argument("--no-noise", action="store_true", help="ideal vision (default: 1 um, 1 mrad)")
    exp.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    _outputs(exp)
    exp.set_defaults(func=_run_experiment)

    mc = inner.add_parser("monte-carlo", help="many random start/goal pairs, stepped as arrays")
    mc.add_argument("--runs", type=_positive_int, default=1000, help="number of runs (default 1000)")
    mc.add_argument("--bodies", type=int, choices=(2, 3, 4), default=2, help="K bodies: a, b, K-2 more")
    mc.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    mc.add_argument("--json", type=Path, metavar="PATH", help="write the figures as JSON ('-': stdout)")
    mc.set_defaults(func=_run_monte_carlo)


def _outputs(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, metavar="PATH", help="write the figures as JSON ('-': stdout)")
    parser.add_argument(
        "--plot", type=Path, metavar="PATH", help="write a PNG figure (cf. the paper's Fig. 10)"
    )


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from err
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {value}")
    return value


STDOUT = Path("-")


def _check_writable(*paths: Path | None) -> None:
    """Fail before a long run, not after it, when an output cannot be written."""
    for path in paths:
        if path is not None and path != STDOUT and not path.parent.is_dir():
            raise CliError(f"cannot write {path}: directory {path.parent} does not exist")


def _write_json(path: Path | None, data: dict[str, Any]) -> None:
    if path is None:
        return
    text = json.dumps(data, indent=2, sort_keys=True) + "\n"
    if path == STDOUT:
        sys.stdout.write(text)
        return
    try:
        path.write_text(text)
    except OSError as err:
        raise CliError(f"cannot write {path}: {err.strerror or err}") from err


def _print_summary(data: dict[str, Any], json_path: Path | None = None) -> None:
    """For a person: SI figures in the units of the scale (um, ms, deg), 4 significant figures.
    Not when the JSON goes to stdout (``--json -``): stdout is the JSON's alone."""
    if json_path == STDOUT:
        return
    for key in sorted(data):
        print(f"{key:32s} {human_value(key, data[key])}")


def human_value(key: str, value: Any) -> str:
    """One summary figure as a person reads it: ``final_position_error_m`` 1.07e-05 -> '10.7 um'."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return str(value)
    units = (("_m_s", 1e6, "um/s"), ("_m", 1e6, "um"), ("_s", 1.0, "s"), ("_rad", 180 / math.pi, "deg"),
             ("_hz", 1.0, "Hz"))
    for suffix, scale, unit in units:
        if key.endswith(suffix):
            return f"{value * scale:.4g} {unit}"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _run_paper(args: argparse.Namespace) -> int:
    from sim_backends.world_scenarios import paper_scenario, run_scenario

    _check_writable(args.json, args.plot)
    scenario = paper_scenario(noise=args.noise, seed=args.seed)
    trace, summary = run_scenario(scenario, disturbed=args.disturbed)
    summary["noise"] = bool(args.noise)
    return _finish(args, scenario, trace, summary)


def _run_experiment(args: argparse.Namespace) -> int:
    from sim_backends.world_scenarios import experiment_scenario, run_scenario

    _check_writable(args.json, args.plot)
    scenario = experiment_scenario(noise=not args.no_noise, seed=args.seed)
    trace, summary = run_scenario(scenario)
    summary["noise"] = not args.no_noise
    return _finish(args, scenario, trace, summary)


def _finish(args: argparse.Namespace, scenario: Any, trace: Any, summary: dict[str, Any]) -> int:
    _write_json(args.json, summary)
    if args.plot is not None:
        _plot(args.plot, scenario, trace)
    _print_summary(summary, args.json)
    return 1 if summary["collided"] else 0


def _plot(path: Path, scenario: Any, trace: Any) -> None:
    """Fig. 10 in spirit: (a) b's disk-centre path projected on a's disk plane with a's
    circle and the margin; (c) a side view (cf. Fig. 12c); (b) clearance vs time with the
    margin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = scenario.obstacles[0].cylinders[0]
    # a's disk plane: basis perpendicular to a's axis (the platform frame's x, y when vertical)
    d = a.axis
    e1 = np.cross(d, [0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.cross(d, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e1, d)
    states = np.array(trace.state)
    rel = states[:, :3] - a.base
    u, v = rel @ e1 * 1e3, rel @ e2 * 1e3
    fig, (ax1, ax3, ax2) = plt.subplots(1, 3, figsize=(16, 4.8))
    theta = np.linspace(0, 2 * np.pi, 200)
    ra = a.radius * 1e3
    rm = ra + scenario.gains.margin * 1e3
    ax1.fill(ra * np.cos(theta), ra * np.sin(theta), color="0.8", label="a (disk)")
    ax1.plot(rm * np.cos(theta), rm * np.sin(theta), "k:", lw=0.8, label="a + margin r")
    start, goal = scenario.start[:3] - a.base, scenario.goal[:3] - a.base
    ax1.plot(
        [start @ e1 * 1e3, goal @ e1 * 1e3],
        [start @ e2 * 1e3, goal @ e2 * 1e3],
        "r--",
        lw=0.8,
        label="straight path",
    )
    ax1.plot(u, v, "m.-", ms=2, lw=0.8, label="C0_b (controlled)")
    ax1.plot(u[0], v[0], "ks", label="start")
    ax1.plot(goal @ e1 * 1e3, goal @ e2 * 1e3, "b*", ms=10, label="goal")
    ax1.set_aspect("equal")
    ax1.set_xlabel("on a's disk plane, e1 (mm)")
    ax1.set_ylabel("e2 (mm)")
    ax1.legend(fontsize=7, loc="best")
    ax1.set_title(f"{scenario.name}: trajectory projected on a's disk plane")
    # (c) side view (cf. Fig. 12c): across a's axis along the start->goal direction, and height
    travel = (goal - start) - np.dot(goal - start, d) * d
    h = travel / np.linalg.norm(travel) if np.linalg.norm(travel) > 1e-12 else e1
    side, up = rel @ h * 1e3, -(rel @ d) * 1e3
    ax3.fill(
        [-ra, ra, ra, -ra],
        [0.0, 0.0, min(up.min(), 0.0) - 1.0, min(up.min(), 0.0) - 1.0],
        color="0.8",
        label="a (side)",
    )
    ax3.plot(
        [start @ h * 1e3, goal @ h * 1e3],
        [-(start @ d) * 1e3, -(goal @ d) * 1e3],
        "r--",
        lw=0.8,
        label="straight path",
    )
    ax3.plot(side, up, "m.-", ms=2, lw=0.8, label="C0_b (controlled)")
    ax3.plot(side[0], up[0], "ks")
    ax3.plot(goal @ h * 1e3, -(goal @ d) * 1e3, "b*", ms=10)
    ax3.set_aspect("equal")
    ax3.set_xlabel("across a's axis, toward the goal (mm)")
    ax3.set_ylabel("height above a's disk (mm)")
    ax3.legend(fontsize=7, loc="best")
    ax3.set_title("side view")
    t = np.array(trace.t)
    ax2.plot(t, np.array(trace.clearance) * 1e3, label="clearance (true)")
    ax2.axhline(scenario.gains.margin * 1e3, color="k", ls="--", lw=0.8, label="margin r")
    ax2.axhline(0.0, color="r", lw=0.8)
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("distance between a and b (mm)")
    ax2.legend(fontsize=8)
    ax2.set_title("distance vs time")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except OSError as err:
        raise CliError(f"cannot write {path}: {err.strerror or err}") from err
    finally:
        plt.close(fig)


def _run_monte_carlo(args: argparse.Namespace) -> int:
    from sim_backends.montecarlo import MonteCarloConfig, run_monte_carlo

    _check_writable(args.json)
    progress = None
    if sys.stderr.isatty():

        def progress(done: int, total: int, step: int) -> None:
            width = 30
            filled = int(width * done / max(total, 1))
            bar = "#" * filled + "-" * (width - filled)
            sys.stderr.write(f"\r[{bar}] {done}/{total} runs finished, step {step}")
            sys.stderr.flush()

    config = MonteCarloConfig(runs=args.runs, bodies=args.bodies, seed=args.seed)
    result = run_monte_carlo(config, progress=progress)
    if progress is not None:
        sys.stderr.write("\n")
    _write_json(args.json, result)
    _print_summary(result, args.json)
    return 1 if result["collisions"] else 0
