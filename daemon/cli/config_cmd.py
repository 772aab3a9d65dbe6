"""``microrig config check [PATH]`` and ``microrig config show [PATH]``: validate a rig
configuration (no PATH: the embedded default) and print a one-line summary, or the resolved
values in SI units as JSON."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

from daemon.cli.main import CliError
from daemon.config import ConfigError, load_config


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("config", help="check or show a rig configuration")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    check = actions.add_parser(
        "check", help="validate a configuration file (exit 1 naming the key if invalid)"
    )
    check.add_argument("path", nargs="?", help="TOML file (default: the embedded simulated rig)")
    check.set_defaults(func=_check)
    show = actions.add_parser("show", help="print the validated configuration in SI units as JSON")
    show.add_argument("path", nargs="?", help="TOML file (default: the embedded simulated rig)")
    show.set_defaults(func=_show)


def _load(args: argparse.Namespace):
    try:
        return load_config(args.path)
    except ConfigError as err:
        raise CliError(str(err), exit_code=1) from None


def _check(args: argparse.Namespace) -> int:
    config = _load(args)
    kind = "simulated" if config.is_simulated else "hardware"
    print(
        f"{config.source}: OK: rig {config.rig_name!r} ({kind}), {len(config.cameras)} cameras, "
        f"{len(config.stages)} stage controllers, axes {', '.join(config.axes)}, "
        f"bodies {', '.join(config.bodies)}"
    )
    return 0


def _show(args: argparse.Namespace) -> int:
    print(json.dumps(_jsonable(dataclasses.asdict(_load(args))), indent=2))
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
