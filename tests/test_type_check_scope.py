"""The strict type check of ``make lint`` (issue 17) covers daemon/ports.py and every module that
imports it: the ``files`` of pyproject's ``[tool.mypy]`` are exactly those, so a new user of the
ports is checked from its first commit (or this test names it)."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("daemon", "drivers", "calibration", "sim_backends")
PORTS = "daemon.ports"


def _module(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports_ports(path: Path) -> bool:
    module = _module(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            if any(alias.name == PORTS or alias.name.startswith(PORTS + ".") for alias in node.names):
                return True
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, one level up per extra dot
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            if base == PORTS or base.startswith(PORTS + "."):
                return True
            if base == "daemon" and any(alias.name == "ports" for alias in node.names):
                return True
    return False


def test_mypy_checks_the_ports_and_every_module_that_imports_them() -> None:
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["mypy"]
    assert config["strict"] is True
    listed = set(config["files"])
    users = {
        path.relative_to(REPO).as_posix()
        for package in PACKAGES
        for path in sorted((REPO / package).rglob("*.py"))
        if _imports_ports(path)
    }
    assert "daemon/ports.py" in listed
    missing = sorted(users - listed)
    assert not missing, f"import daemon.ports but are not in pyproject's [tool.mypy] files: {missing}"
