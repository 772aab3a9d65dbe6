"""``microrig config check [PATH]``, ``microrig config show [PATH]`` and ``microrig config keys``:
validate a rig configuration (no PATH: the embedded default) and print a one-line summary (or
every problem, one ``file:line: key: message`` line each), the resolved values in SI units as
JSON, or the reference of every checked key (unit, plausible range, default, meaning)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

from daemon.cli.main import CliError
from daemon.config import ConfigError, load_config
from daemon.config_keys import reference
from daemon.config_schema import GROUND_TRUTH, Problem, RigConfig
from daemon.toml_lines import key_lines, line_of


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("config", help="check or show a rig configuration, list its keys")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    check = actions.add_parser(
        "check", help="validate a configuration file (exit 1 listing every problem, with its line)"
    )
    check.add_argument("path", nargs="?", help="TOML file (default: the embedded simulated rig)")
    check.add_argument(
        "--json", action="store_true", help="print the outcome as JSON on stdout (problems included)"
    )
    check.set_defaults(func=_check)
    show = actions.add_parser("show", help="print the validated configuration in SI units as JSON")
    show.add_argument("path", nargs="?", help="TOML file (default: the embedded simulated rig)")
    show.set_defaults(func=_show)
    keys = actions.add_parser("keys", help="list every checked key: unit, plausible range, default")
    keys.add_argument("--json", action="store_true", help="print the list as JSON on stdout")
    keys.set_defaults(func=_keys)


def _load(args: argparse.Namespace, simulator: bool = False):
    try:
        config = load_config(args.path)
        if simulator and (problems := simulator_problems(config)):
            raise ConfigError.of(problems)
        return config
    except ConfigError as err:
        raise CliError(str(err), exit_code=1) from None


def simulator_problems(config: RigConfig) -> list[Problem]:
    """What the simulated rig would refuse at start that :mod:`daemon.config` cannot see (it may
    not import the simulator): with ``calibration = "ground-truth"`` the cameras are the
    simulator's own models, so there must be one per camera and each ROI must fit its sensor.
    Here, in the composition root, ``config check`` runs it; ``run`` may too."""
    if not config.is_simulated or config.calibration != GROUND_TRUTH:
        return []
    from daemon.vision.calibration_file import load_calibration
    from sim_backends.sim_rig import TRUTH_FILE

    truth = load_calibration(TRUTH_FILE).camera_models()
    try:
        lines = key_lines(Path(config.source).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError):
        lines = {}
    problems = []
    for k, (name, camera) in enumerate(config.cameras.items()):
        if k >= len(truth):  # the simulator pairs cameras with its models in order
            path: tuple[str, ...] = ("cameras", name)
            message = f"the simulated rig has {len(truth)} camera models; this is camera {k + 1}"
        elif camera.roi is not None and (
            camera.roi[0] + camera.roi[2] > truth[k].width or camera.roi[1] + camera.roi[3] > truth[k].height
        ):
            x, y, w, h = camera.roi
            path = ("cameras", name, "roi")
            message = (
                f"ROI {w}x{h}+{x}+{y} leaves the {truth[k].width}x{truth[k].height} sensor of the simulated "
                f"camera (x + width <= {truth[k].width}, y + height <= {truth[k].height})"
            )
        else:
            continue
        problems.append(Problem(config.source, ".".join(path), message, line_of(lines, path)))
    return problems


def _check(args: argparse.Namespace) -> int:
    if args.json:
        return _check_json(args)
    config = _load(args, simulator=True)
    kind = "simulated" if config.is_simulated else "hardware"
    print(
        f"{config.source}: OK: rig {config.rig_name!r} ({kind}), {len(config.cameras)} cameras, "
        f"{len(config.stages)} stage controllers, axes {', '.join(config.axes)}, "
        f"bodies {', '.join(config.bodies)}"
    )
    return 0


def _check_json(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.path)
        if problems := simulator_problems(config):
            raise ConfigError.of(problems)
    except ConfigError as err:
        # An error of the file as a whole (unreadable) has no per-key problems: one without a key.
        problems = [dataclasses.asdict(p) for p in err.problems] or [
            {"source": str(args.path), "key": "", "message": str(err), "line": None}
        ]
        print(json.dumps({"ok": False, "problems": problems}, indent=2))
        return 1
    summary = {
        "ok": True,
        "source": config.source,
        "rig": config.rig_name,
        "simulated": config.is_simulated,
        "cameras": list(config.cameras),
        "stages": list(config.stages),
        "axes": list(config.axes),
        "bodies": list(config.bodies),
    }
    print(json.dumps(summary, indent=2))
    return 0


def _show(args: argparse.Namespace) -> int:
    print(json.dumps(_jsonable(dataclasses.asdict(_load(args))), indent=2))
    return 0


def _keys(args: argparse.Namespace) -> int:
    rows = reference()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        print(f"{r['key']}\n    {r['unit']}; {r['range']}; default {r['default']}\n    {r['doc']}")
    return 0


def _jsonable(value: object) -> object:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
