"""The figures a bench run records, for ``python -m tests.bench --json PATH``: each bench
module calls :func:`figure` beside what it prints; the runner (``tests/bench/__main__.py``) sets
the bench being run, so every figure carries the command that reproduces it, and writes the
whole run as one JSON document (:func:`document`). docs/gen_performance.py reads that document
(:data:`SCHEMA` names its version) and writes the Performance page from it."""

from __future__ import annotations

import math
import os
import platform
import subprocess
from dataclasses import asdict, dataclass, field
from pathlib import Path

SCHEMA = "microrig-bench/1"
ROOT = Path(__file__).resolve().parents[2]
#: Environment variables that change what a bench measures: a figure's command names those set.
BENCH_ENV = ("MICRORIG_BENCH_QUICK", "MICRORIG_BENCH_LOOP_S", "MICRORIG_BENCH_RENDER_S")


@dataclass(frozen=True)
class Figure:
    """One measured figure. ``value`` is None when the run could not measure it (NaN)."""

    bench: str
    name: str
    value: float | None
    unit: str
    command: str
    detail: str = ""


@dataclass
class BenchRun:
    """One bench module's run: how long it took and whether it finished."""

    name: str
    command: str
    seconds: float = 0.0
    error: str | None = None


@dataclass
class _State:
    head: dict[str, object] = field(default_factory=dict)  # what the run started on (begin())
    current: BenchRun | None = None
    runs: list[BenchRun] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)


_STATE = _State()


def _command(*args: str) -> str:
    env = [f"{k}={os.environ[k]}" for k in BENCH_ENV if os.environ.get(k)]
    return " ".join([*env, ".venv/bin/python -m tests.bench", *args])


def bench_command(name: str) -> str:
    """The shell command that runs bench ``name`` alone with this run's settings."""
    return _command(name.removeprefix("bench_"))


def start(name: str) -> BenchRun:
    run = BenchRun(name.removeprefix("bench_"), bench_command(name))
    _STATE.current = run
    _STATE.runs.append(run)
    return run


def figure(name: str, value: float, unit: str, detail: str = "") -> float:
    """Record one figure of the bench being run (outside a run: nothing recorded). Returns
    ``value`` so that a bench can record and print in one line."""
    run = _STATE.current
    if run is not None:
        v = float(value)
        kept = v if math.isfinite(v) else None
        _STATE.figures.append(Figure(run.name, name, kept, unit, run.command, detail))
    return value


def _git(*args: str) -> str:
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, object]:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    return {
        "cpu_model": _cpu_model(),
        "cores": os.cpu_count() or 0,
        "system": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "load_1min": round(load[0], 2),
    }


def begin(date: str, argv: list[str]) -> None:
    """Note what the run starts on: date, commit (HEAD may move during a long run), load."""
    _STATE.head = {
        "date": date,
        "commit": _git("rev-parse", "--short", "HEAD"),
        "dirty": bool(_git("status", "--porcelain", "--untracked-files=no")),
        "load": os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan,
        "command": _command(*argv),
    }


def document() -> dict[str, object]:
    """The run so far as JSON-ready data (schema :data:`SCHEMA`); :func:`begin` first."""
    head = _STATE.head
    info = machine()
    info["load_1min_start"], info["load_1min_end"] = round(float(head["load"]), 2), info.pop("load_1min")
    return {
        "schema": SCHEMA,
        "date": head["date"],
        "commit": head["commit"],
        "dirty": head["dirty"],
        "machine": info,
        "command": head["command"],
        "benches": [asdict(r) for r in _STATE.runs],
        "figures": [asdict(f) for f in _STATE.figures],
    }
