"""Entry point of the ``microrig`` console script.

Each subcommand group lives in its own module under :mod:`daemon.cli` and exposes
``register(subparsers)``, which adds its parsers and sets ``func`` on them; ``func(args)``
returns the process exit code. A module is imported only when listed here.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that add subcommands, in the order they appear in ``microrig --help``.
COMMAND_MODULES: tuple[str, ...] = (
    "daemon.cli.distance_cmd",
    "daemon.cli.simulate_cmd",
    "daemon.cli.config_cmd",
    "daemon.cli.run_cmd",
    "daemon.cli.client_cmd",
    "daemon.cli.replay_cmd",
    "daemon.cli.devices_cmd",
    "daemon.cli.vision_cmd",
    "daemon.cli.calibrate_cmd",
)


class CliError(Exception):
    """A failure to report as one clear line (no traceback) with a non-zero exit code."""

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="microrig",
        description="Control daemon of the microscope micro-assembly rig.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CliError as err:
        print(f"microrig {args.command}: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print(f"microrig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
