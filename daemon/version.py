"""The daemon's version: the installed package's, plus the git commit when run from a checkout.

``microrig --version`` prints it, ``status`` replies carry it and every recording stores it in its
metadata (``microrig_version``), so a figure or a recording can be traced to the code that made it.
"""

from __future__ import annotations

import functools
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path


@functools.cache
def version_string() -> str:
    """``0.1.0`` from the installed metadata, plus ``(git abc1234[-dirty])`` in a checkout.
    Computed once per process (it may run git: never call it first on the loop thread)."""
    try:
        text = version("microrig")
    except PackageNotFoundError:
        text = "unknown (not installed)"
    commit = _git_commit(Path(__file__).resolve().parents[1])
    return f"{text} (git {commit})" if commit else text


def _git_commit(repo: Path) -> str | None:
    """The checkout's commit, or None outside a checkout or without git (never raises)."""
    if not (repo / ".git").exists():
        return None
    try:
        out = subprocess.run(
            ["git", "-C", str(repo), "describe", "--always", "--dirty", "--abbrev=10"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None
