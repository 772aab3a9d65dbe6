"""`microrig warmup` (issue 14 §1): it knows every module with cached numba kernels, reaches
every kernel the package calls, and fills the cache named by NUMBA_CACHE_DIR so that the next
process compiles nothing."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from daemon.cli.warmup_cmd import KERNEL_MODULES, NOT_CALLED_BY_THE_PACKAGE

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("daemon", "drivers", "sim_backends", "calibration")


def _warmup(env: dict[str, str]) -> dict:
    result = subprocess.run(
        [sys.executable, "-m", "daemon", "warmup", "--json"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO), **env},
        timeout=1800,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    return json.loads(result.stdout)


def test_every_module_with_cached_kernels_is_warmed():
    found = set()
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            # `@njit(cache=True, ...)` or `name = numba.njit(cache=True, ...)`, in code (not text)
            if re.search(r"^\s*(@|\w+ = )(numba\.)?njit\([^)]*cache\s*=\s*True", path.read_text(), re.M):
                found.add(".".join(path.relative_to(REPO).with_suffix("").parts))
    assert found == set(KERNEL_MODULES)


def test_warmup_reaches_every_kernel_the_package_calls():
    out = _warmup({})
    assert set(out["cold"]) <= NOT_CALLED_BY_THE_PACKAGE, out["cold"]
    assert out["warm"] == out["kernels"] - len(out["cold"]) and out["kernels"] > 50
    assert [s["name"] for s in out["steps"]] == ["geometry", "renderer", "simulated daemon, 1 s"]


@pytest.mark.slow
def test_warmup_fills_numba_cache_dir(tmp_path):
    """Cold: everything compiles into the empty NUMBA_CACHE_DIR. Then a new process loads every
    entry point from it and compiles nothing (what makes the daemon's start take seconds)."""
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    cold = _warmup(env)
    assert cold["cache_dir"] == env["NUMBA_CACHE_DIR"]
    assert cold["loaded_from_cache"] == 0  # nothing there yet: the check below can fail
    assert any((tmp_path / "numba").rglob("*.nbi"))
    warm = _warmup(env)
    assert warm["entry_points"] > 0
    assert warm["loaded_from_cache"] == warm["entry_points"], warm["modules"]
    print(
        "warmup cold "
        + ", ".join(f"{s['name']} {s['seconds']:.1f} s" for s in cold["steps"])
        + "; warm "
        + ", ".join(f"{s['name']} {s['seconds']:.1f} s" for s in warm["steps"])
    )
