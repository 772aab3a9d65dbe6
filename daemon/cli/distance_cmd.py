"""``microrig distance ...``: the distance between the paper's poses (owned by the geometry work)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:  # noqa: SLF001
    parser = sub.add_parser("distance", help="distance between cylinder poses")
    parser.set_defaults(func=lambda args: parser.print_help() or 2)
