"""``python -m tests.bench [NAME ...] [--json PATH|-]``: runs every ``tests/bench/bench_*.py``
module's ``main()`` in name order (or the NAMEs given, with or without ``bench_``) and prints
its figures. With ``--json`` it also writes the run (date, commit, machine, every figure with
the command that reproduces it; tests/bench/record.py) as JSON to PATH, or to stdout for ``-``
(the human output then goes to stderr). ``make bench`` writes docs/bench.json and the docs'
Performance page from it. Benchmarks report numbers; they never fail on timing, only when a
bench raises (exit 1, after the others ran)."""

from __future__ import annotations

import argparse
import contextlib
import datetime
import importlib
import json
import pkgutil
import sys
import time
import traceback
from pathlib import Path

import tests.bench as package
from tests.bench import record


def _names() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(package.__path__) if m.name.startswith("bench_"))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tests.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("names", nargs="*", metavar="NAME", help="benches to run (default: all)")
    p.add_argument("--json", metavar="PATH", help="write the run as JSON here ('-': stdout)")
    return p


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    names = _names()
    wanted = {n if n.startswith("bench_") else f"bench_{n}" for n in args.names}
    unknown = sorted(wanted - set(names))
    if unknown:
        print(f"tests.bench: no bench {', '.join(unknown)}; there are {', '.join(names)}", file=sys.stderr)
        return 2
    record.begin(datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), argv)
    out = sys.stderr if args.json == "-" else sys.stdout
    failed = False
    with contextlib.redirect_stdout(out):
        for name in names:
            if wanted and name not in wanted:
                continue
            print(f"\n=== {name} ===", flush=True)
            run = record.start(name)
            start = time.perf_counter()
            try:
                importlib.import_module(f"tests.bench.{name}").main()
            except Exception as err:  # noqa: BLE001 - reported in the JSON; the other benches run
                traceback.print_exc()
                run.error = f"{type(err).__name__}: {err}"
                failed = True
            run.seconds = round(time.perf_counter() - start, 1)
            print(f"--- {name}: {run.seconds:.1f} s", flush=True)
            if args.json not in (None, "-"):  # after each bench, so a long run leaves its part
                _write(Path(args.json), record.document())
    if args.json == "-":
        json.dump(record.document(), sys.stdout, indent=1)
        sys.stdout.write("\n")
    return 1 if failed else 0


def _write(path: Path, doc: dict[str, object]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(path)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
