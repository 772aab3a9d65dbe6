"""``python -m tests.soak --duration S [--seed N] [--json PATH]``: run the soak, print its
report with PASS/FAIL per goal, exit 1 when a goal fails (2 when the soak itself broke)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from tests.soak.harness import SoakOptions, SoakReport, run_soak


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.soak", description=__doc__)
    p.add_argument("--duration", type=float, required=True, help="real-time seconds to run")
    p.add_argument("--seed", type=int, default=0, help="seeds goals and faults (default 0)")
    p.add_argument("--json", type=Path, help="also write the report as JSON here")
    p.add_argument("--fault-every", type=float, default=6.0, help="mean seconds between faults (6)")
    p.add_argument("--no-telemetry", action="store_true", help="no zenoh telemetry server")
    p.add_argument(
        "--cameras",
        choices=("rendered", "truth"),
        default="rendered",
        help="the sim rig's cameras: rendered frames + daemon.vision (default), or ground truth",
    )
    p.add_argument(
        "--keep-emulator-logs",
        action="store_true",
        help="do not trim the emulators' log of received commands (shows its growth in RSS)",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log the daemon's warnings")
    args = p.parse_args(argv)
    if not args.duration >= 20:
        p.error("--duration: at least 20 s (the memory figures need samples after warm-up)")
    logging.basicConfig(level=logging.WARNING if args.verbose else logging.CRITICAL, format="%(message)s")
    options = SoakOptions(
        duration_s=args.duration,
        seed=args.seed,
        fault_every_s=args.fault_every,
        telemetry=not args.no_telemetry,
        keep_emulator_logs=args.keep_emulator_logs,
        cameras=args.cameras,
        rss_interval_s=1.0 if args.duration < 120 else 2.0,
    )
    print(
        f"soak: {args.duration:g} s, seed {args.seed}, a fault every ~{args.fault_every:g} s, "
        f"{args.cameras} cameras",
        flush=True,
    )
    try:
        report = run_soak(options)
    except RuntimeError as err:
        print(f"soak: broke off: {err}", file=sys.stderr)
        return 2
    print(format_report(report))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report.to_json_dict(), indent=2) + "\n")
    return 0 if report.passed else 1


def format_report(r: SoakReport) -> str:
    c, p, m = r.compute_ms, r.period_ms, r.memory

    def um(x: float | None) -> str:
        return "n/a" if x is None else f"{x * 1e6:.1f} um"

    lines = [
        f"ran {r.duration_s:.1f} s: {r.cycles} cycles of {r.period_s * 1e3:g} ms, "
        f"{r.overruns} overruns; {r.realtime}",
        f"compute: p50 {c['p50']:.2f} ms, p99 {c['p99']:.2f} ms, p99.9 {c['p99.9']:.2f} ms, "
        f"max {c['max']:.2f} ms",
        f"period: mean {p['mean']:.3f} ms, std {p['std']:.3f} ms; |jitter| p99 {p['jitter_p99']:.2f} ms, "
        f"p99.9 {p['jitter_p99.9']:.2f} ms, max {p['jitter_max']:.2f} ms",
        f"late cycles (period > 1.5 x nominal): {r.late_count}" + (", the worst:" if r.late_cycles else ""),
    ]
    for x in r.late_cycles:
        lines.append(
            f"  t={x['t_s']:.1f} s period {x['period_ms']:.1f} ms (compute {x['compute_ms']:.2f} ms), "
            f"{x['mode']}, during {x['during_fault'] or 'no injected fault'}"
            + (f", gc pause {x['gc_pause_ms']:.0f} ms" if x["gc_pause_ms"] else "")
        )
    g = r.gc_pauses
    lines += [
        f"gc pauses > 5 ms: {g['count']:.0f} (generation 2: {g['gen2']:.0f}), max {g['max_ms']:.1f} ms",
        f"goals: {r.goals_given} given, {r.goals_reached} reached, {r.goals_timed_out} timed out, "
        f"{r.goals_refused} random picks refused by the controller",
        f"faults: {sum(f.survived for f in r.faults)}/{len(r.faults)} survived "
        f"({r.unprovoked} skipped: not provokable at that moment)",
    ]
    for kind, (n, ok) in sorted(r.faults_by_kind.items()):
        lines.append(f"  {kind:26s} {ok}/{n}")
    for f in r.faults:
        if not f.survived:
            lines.append(f"  FAILED t={f.t_s:.1f} s {f.kind} ({f.detail}): {f.note}")
    if r.spontaneous_holds:
        lines.append(f"holds nobody injected: {len(r.spontaneous_holds)}")
        lines += [f"  {h}" for h in r.spontaneous_holds[:10]]
    if r.stuck_holds:
        lines.append(f"stuck in hold (no resume ended it within the recovery timeout): {len(r.stuck_holds)}")
        lines += [f"  {h}" for h in r.stuck_holds[:10]]
    lines += [
        f"collisions: {r.collisions} cycles; min measured gap {um(r.min_measured_gap_m)}, "
        f"min true gap {um(r.min_true_gap_m)}",
        f"memory (after {m.warmup_s:g} s warm-up, {m.samples} samples): "
        f"RSS {m.start_mb:.1f} -> {m.end_mb:.1f} MB; slope {m.slope_mb_per_h:+.2f} MB/h, "
        f"max-min {m.spread_mb:.2f} MB; {r.malloc}",
    ]
    if r.emulator_lines_trimmed:
        lines.append(
            f"  (trimmed {r.emulator_lines_trimmed} lines of the emulators' received-command logs: "
            "test-double memory, not the daemon's)"
        )
    if r.telemetry_published is not None:
        lines.append(f"telemetry: {r.telemetry_published} snapshots published over zenoh")
    lines.append("goals:")
    for name, ok in r.goals.items():
        lines.append(f"  {'PASS' if ok else 'FAIL'}  {name}")
    lines.append("PASS" if r.passed else "FAIL")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
