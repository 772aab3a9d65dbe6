"""The Performance page (docs/performance.md), written from a bench run's JSON (docs/bench.json,
``python -m tests.bench --json``; its schema is tests/bench/record.py) and, when there is one,
the latest soak report (docs/soak.json, ``python -m tests.soak --json``). The page is never
edited by hand: ``make bench`` runs the benches and then this script, so the table is always
the last run and older figures live only in git history.

``python docs/gen_performance.py [BENCH_JSON [OUT]]`` writes the page (default docs/bench.json
to docs/performance.md); ``--check`` exits 1 when the JSON breaks the schema or the page on disk
is not what the JSON gives (tests/docs/test_docs.py runs both checks).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

DOCS = Path(__file__).resolve().parent
BENCH_JSON = DOCS / "bench.json"
SOAK_JSON = DOCS / "soak.json"
PAGE = DOCS / "performance.md"
SCHEMA = "microrig-bench/1"  # = tests.bench.record.SCHEMA (the docs do not import the tests)

#: The keys the page reads, with their JSON types: the schema of tests/bench/record.py.
TOP_KEYS = {"schema": str, "date": str, "commit": str, "dirty": bool, "machine": dict, "command": str,
            "benches": list, "figures": list}
MACHINE_KEYS = {"cpu_model": str, "cores": int, "system": str, "python": str,
                "load_1min_start": (int, float), "load_1min_end": (int, float)}
BENCH_KEYS = {"name": str, "command": str, "seconds": (int, float), "error": (str, type(None))}
FIGURE_KEYS = {"bench": str, "name": str, "value": (int, float, type(None)), "unit": str, "command": str,
               "detail": str}


class BenchJsonError(ValueError):
    """The bench JSON is not what the page reads; the message names the file and the field."""


def _check_keys(obj: Any, keys: dict[str, Any], where: str) -> list[str]:
    if not isinstance(obj, dict):
        return [f"{where}: expected an object, got {type(obj).__name__}"]
    problems = [f"{where}.{k}: missing" for k in keys if k not in obj]
    problems += [f"{where}.{k}: unknown key" for k in obj if k not in keys]
    for k, kind in keys.items():
        if k not in obj:
            continue
        if not isinstance(obj[k], kind) or isinstance(obj[k], bool) and kind is not bool:
            problems.append(f"{where}.{k}: expected {getattr(kind, '__name__', kind)}, got {obj[k]!r}")
    return problems


def problems(doc: Any) -> list[str]:
    """Everything in a bench document that the page cannot read or that breaks the contract:
    every figure names the command that reproduces it, and belongs to a bench of the run."""
    found = _check_keys(doc, TOP_KEYS, "bench")
    if found:
        return found
    if doc["schema"] != SCHEMA:
        found.append(f"bench.schema: {doc['schema']!r}, this page reads {SCHEMA!r}")
    found += _check_keys(doc["machine"], MACHINE_KEYS, "bench.machine")
    names = set()
    for i, run in enumerate(doc["benches"]):
        found += _check_keys(run, BENCH_KEYS, f"bench.benches[{i}]")
        if isinstance(run, dict):
            names.add(run.get("name"))
    if not doc["figures"]:
        found.append("bench.figures: empty")
    for i, fig in enumerate(doc["figures"]):
        where = f"bench.figures[{i}]"
        more = _check_keys(fig, FIGURE_KEYS, where)
        found += more
        if more:
            continue
        if "tests.bench" not in fig["command"] or fig["bench"] not in fig["command"]:
            found.append(f"{where}.command: {fig['command']!r} does not run bench {fig['bench']!r}")
        if fig["bench"] not in names:
            found.append(f"{where}.bench: {fig['bench']!r} is not one of the run's benches")
        if not fig["name"].strip() or not fig["unit"].strip():
            found.append(f"{where}: empty name or unit")
    return found


def load(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise BenchJsonError(f"{path}: {err}") from err
    found = problems(doc)
    if found:
        raise BenchJsonError(f"{path}: " + "; ".join(found))
    return doc


def value_text(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "not measured"
    a = abs(value)
    if float(value).is_integer() and a < 1e6:
        return f"{int(value):,}".replace(",", " ")
    for limit, fmt in ((1000, ",.0f"), (100, ".1f"), (1, ".2f"), (0.01, ".3f")):
        if a >= limit:
            return format(value, fmt).replace(",", " ")
    return f"{value:.2e}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _soak_section(soak: dict[str, Any] | None) -> list[str]:
    lines = [
        "## Soak",
        "",
        "The soak runs the daemon as `microrig run` assembles it, on the rendered simulated rig, with",
        "random goals and a random fault every ~6 s, and judges: no overrun at p99.9, no collision,",
        "memory flat, every fault survived, never stuck in hold. It writes its report as JSON:",
        "",
        "```sh",
        "make soak DURATION=3600      # = .venv/bin/python -m tests.soak --duration 3600",
        ".venv/bin/python -m tests.soak --duration 3600 --seed 0 --json docs/soak.json",
        "```",
        "",
        "`tests/reliability/test_soak_short.py` runs a 35 s soak in `make test`. Run the hour on a",
        "quiet machine: a busy one overruns, and the soak reports it.",
        "",
    ]
    if soak is None:
        return [*lines, "No soak report is checked in (`docs/soak.json`): run the command above.", ""]
    c, p, m = soak["compute_ms"], soak["period_ms"], soak["memory"]
    faults = soak["faults"]
    gap = soak.get("min_true_gap_m")
    opts = soak["options"]
    rows = [
        ("verdict", "PASS" if soak["passed"] else "FAIL"),
        *((f"goal: {k}", "pass" if v else "FAIL") for k, v in soak["goals"].items()),
        ("run", f"{soak['duration_s']:.0f} s, seed {opts['seed']}, {opts['cameras']} cameras"),
        ("cycles, overruns", f"{soak['cycles']}, {soak['overruns']}"),
        ("compute per cycle", f"p50 {c['p50']:.2f} ms, p99.9 {c['p99.9']:.2f} ms, max {c['max']:.2f} ms"),
        ("period", f"{p['mean']:.3f} ± {p['std']:.3f} ms"),
        ("faults survived", f"{sum(f['survived'] for f in faults)}/{len(faults)}"),
        ("goals reached", f"{soak['goals_reached']} of {soak['goals_given']}"),
        ("closest true gap", "n/a" if gap is None else f"{gap * 1e6:.1f} µm"),
        ("memory", f"RSS slope {m['slope_mb_per_h']:+.2f} MB/h, spread {m['spread_mb']:.2f} MB"),
    ]
    lines += ["Latest report (`docs/soak.json`):", "", "| | |", "|---|---|"]
    lines += [f"| {_cell(k)} | {_cell(v)} |" for k, v in rows]
    return [*lines, ""]


def page(doc: dict[str, Any], soak: dict[str, Any] | None = None) -> str:
    m = doc["machine"]
    dirty = " with uncommitted changes" if doc["dirty"] else ""
    lines = [
        "# Performance",
        "",
        "<!-- Written by docs/gen_performance.py from docs/bench.json (`make bench`); do not edit. -->",
        "",
        "The figures of the last bench run, each with the command that reproduces it. Benchmarks",
        "report numbers and never fail a build on timing; older figures are in git history.",
        "",
        f"- **date:** {doc['date']}",
        f"- **commit:** `{doc['commit']}`{dirty}",
        f"- **machine:** {m['cpu_model']}, {m['cores']} cores, {m['system']}, Python {m['python']}; "
        f"load average (1 min) {m['load_1min_start']:g} at the start, {m['load_1min_end']:g} at the end",
        f"- **run:** `{doc['command']}`",
        "",
        "A load average above the number of cores means other jobs shared the machine: the timing",
        "figures are then worse than on a quiet one, and more so on a rig PC with more cores.",
        "",
    ]
    failed = [r for r in doc["benches"] if r["error"]]
    if failed:
        lines += ["Benches that raised (their figures are missing or partial):", ""]
        lines += [f"- `{r['name']}`: {_cell(r['error'])}" for r in failed]
        lines.append("")
    lines += ["| bench | figure | value | conditions | reproduce |", "|---|---|---|---|---|"]
    for f in doc["figures"]:
        value = value_text(f["value"])
        unit = f" {f['unit']}" if f["value"] is not None else ""
        lines.append(
            f"| {f['bench']} | {_cell(f['name'])} | {value}{unit} | {_cell(f['detail'])} | `{f['command']}` |"
        )
    took = ", ".join(f"{r['name']} {r['seconds']:.0f} s" for r in doc["benches"])
    lines += [
        "",
        f"Time per bench in this run: {took}.",
        "",
        "## Running the benches",
        "",
        "```sh",
        "make bench                  # all benches -> docs/bench.json and this page",
        "make bench JSON=out/b.json  # the same run, JSON elsewhere, this page untouched",
        ".venv/bin/python -m tests.bench geometry loop --json -   # some benches, JSON to stdout",
        "```",
        "",
        "`make bench` sets `MICRORIG_BENCH_QUICK=1` (fewer poses in the geometry and paper-path",
        "benches) so that a run takes minutes; `make bench QUICK=0` runs the full sizes. The loop",
        "bench runs 60 s; `MICRORIG_BENCH_LOOP_S=600` gives the 10-minute figure. Each figure's",
        "command above carries the settings it was measured with.",
        "",
        *_soak_section(soak),
        "## When the figures are worse",
        "",
        "Stale-frame holds and overruns on a busy machine are expected: the loop holds rather than act",
        "on old data. On the rig PC: nothing else heavy running, `realtime: yes` in `microrig status`",
        "(SCHED_FIFO granted; the service has `LimitRTPRIO=40`), a warm numba cache (`microrig warmup`).",
    ]
    return "\n".join(lines) + "\n"


def build(bench_json: Path = BENCH_JSON, soak_json: Path = SOAK_JSON) -> str:
    soak = json.loads(soak_json.read_text()) if soak_json.exists() else None
    return page(load(bench_json), soak)


def main(argv: list[str]) -> int:
    if argv == ["--check"]:
        try:
            text = build()
        except BenchJsonError as err:
            print(f"gen_performance: {err}", file=sys.stderr)
            return 1
        if PAGE.read_text() != text:
            print(f"gen_performance: {PAGE} is not what {BENCH_JSON} gives: run "
                  f"`python docs/gen_performance.py`", file=sys.stderr)
            return 1
        return 0
    if len(argv) > 2 or any(a.startswith("-") for a in argv):
        print("usage: python docs/gen_performance.py [--check | BENCH_JSON [OUT]]", file=sys.stderr)
        return 2
    src = Path(argv[0]) if argv else BENCH_JSON
    out = Path(argv[1]) if len(argv) > 1 else PAGE
    try:
        out.write_text(build(src))
    except BenchJsonError as err:
        print(f"gen_performance: {err}", file=sys.stderr)
        return 1
    print(f"gen_performance: wrote {out} from {src}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
