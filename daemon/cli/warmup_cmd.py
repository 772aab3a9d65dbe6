"""``microrig warmup``: compile every numba kernel into the cache ahead of the first start.

A cold cache costs the daemon ~2 min of start-up on a 2-core PC (issue 14 §1); warm, seconds.
The cache is numba's: ``$NUMBA_CACHE_DIR`` when set (the unit sets it to the service's
``CacheDirectory``; ``install.sh`` runs this command as the service user with the same value),
else ``__pycache__`` next to the sources. Warming runs the code paths that use the kernels,
with the argument types the daemon uses, since numba compiles (and caches) per signature:

1. geometry: the scalar, paper-path, general-path, batch and body entry points on the paper's
   Table I poses;
2. the renderer of the simulated cameras, in this process;
3. the simulated daemon itself for about a second (no telemetry, no recording): vision,
   control, the loop, and the render worker processes (they share the cache through the
   environment).

Then every ``@njit`` dispatcher of :data:`KERNEL_MODULES` is checked for at least one compiled
signature: one that is not was never reached, and the command fails naming it (so a new
kernel cannot silently stay cold).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
from contextlib import redirect_stdout
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from daemon.cli.main import CliError

#: Every module with ``@njit(cache=True)`` kernels (tests/deploy/test_warmup.py checks the list
#: against the sources).
KERNEL_MODULES: tuple[str, ...] = (
    "daemon.geometry._kernel",
    "daemon.control._kernel",
    "daemon.vision._extract_kernel",
    "daemon.vision.edges",
    "sim_backends.render",
)


#: Kernels no code path of the package calls (only tests and the bench do, with their own
#: argument types): there is no daemon signature to compile them for. Any other cold kernel
#: fails the warm-up.
NOT_CALLED_BY_THE_PACKAGE: frozenset[str] = frozenset(
    {
        "daemon.geometry._kernel.solve_batch",  # separation_batch uses its own entry point
        "daemon.vision.edges.falling_crossings",
        "daemon.vision.edges.linear_crossings",
        "daemon.vision.edges.sample_bilinear",
        "sim_backends.render._ellipse_distance",
    }
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "warmup",
        help="compile every numba kernel into the cache ($NUMBA_CACHE_DIR), so the daemon starts in seconds",
    )
    p.add_argument("--json", action="store_true", help="print the outcome as JSON on stdout")
    p.set_defaults(func=warmup)


@dataclass(frozen=True)
class Step:
    name: str
    seconds: float


@dataclass(frozen=True)
class KernelCount:
    module: str
    kernels: int
    compiled: int  # with a signature of their own (called from Python)
    from_cache: int  # of those, loaded from the cache (nothing compiled in this run)
    cold: tuple[str, ...]  # neither called from Python nor from a kernel that was


def warmup(args: argparse.Namespace) -> int:
    steps: list[Step] = []
    for name, fn in (
        ("geometry", _geometry),
        ("renderer", _renderer),
        ("simulated daemon, 1 s", _daemon),
    ):
        _say(args, f"warming {name} ...")
        t0 = time.monotonic()
        fn()
        steps.append(Step(name, time.monotonic() - t0))
    reached = _reached(KERNEL_MODULES)
    counts = [_count(m, reached) for m in KERNEL_MODULES]
    cache = _cache_dir()
    outcome = {
        "cache_dir": cache,
        "steps": [asdict(s) for s in steps],
        "modules": [asdict(c) for c in counts],
        "kernels": sum(c.kernels for c in counts),
        "warm": sum(c.kernels - len(c.cold) for c in counts),
        "entry_points": sum(c.compiled for c in counts),
        "loaded_from_cache": sum(c.from_cache for c in counts),
        "cold": [f"{c.module}.{n}" for c in counts for n in c.cold],
    }
    unexpected = [name for name in outcome["cold"] if name not in NOT_CALLED_BY_THE_PACKAGE]
    if args.json:
        print(json.dumps(outcome, indent=2))
    else:
        took = ", ".join(f"{s.name} {s.seconds:.1f} s" for s in steps)
        print(
            f"microrig warmup: {outcome['warm']} of {outcome['kernels']} kernels warm in {cache} "
            f"({outcome['entry_points']} entry points, {outcome['loaded_from_cache']} already cached); {took}"
        )
    if unexpected:
        raise CliError(f"kernels never reached by the warm-up: {', '.join(unexpected)}")
    return 0


def _say(args: argparse.Namespace, message: str) -> None:
    if not args.json and sys.stderr.isatty():
        print(f"microrig warmup: {message}", file=sys.stderr, flush=True)


def _cache_dir() -> str:
    from numba.core import config

    return config.CACHE_DIR or os.environ.get("NUMBA_CACHE_DIR") or "__pycache__ next to the sources"


# --- the steps --------------------------------------------------------------------------------


def _geometry() -> None:
    from daemon.geometry import (
        Body,
        body_separations,
        body_separations_arrays,
        separation,
        separation_arrays,
        separation_batch,
    )
    from daemon.geometry.paper_poses import paper_poses
    from daemon.geometry.separation import separation_path

    poses = paper_poses()
    for pose in poses:
        separation(pose.a, pose.b)
        separation_arrays(*(getattr(pose.a, f) for f in _FIELDS), *(getattr(pose.b, f) for f in _FIELDS))
        separation_path(pose.a, pose.b, paper=True)
        separation_path(pose.a, pose.b, paper=False)
    a, b = [p.a for p in poses], [p.b for p in poses]

    def col(cyls: list, attr: str) -> np.ndarray:
        return np.array([getattr(c, attr) for c in cyls], dtype=float)

    separation_batch(*(col(a, f) for f in _FIELDS), *(col(b, f) for f in _FIELDS))
    body_separations([Body("a", (poses[0].a,)), Body("b", (poses[0].b, poses[1].b))])
    cyls = [poses[0].a, poses[0].b, poses[1].b]
    body_separations_arrays(np.array([0, 1, 1]), *(col(cyls, f) for f in _FIELDS))


_FIELDS = ("base", "axis", "length", "diameter")


def _renderer() -> None:
    from daemon.geometry.paper_poses import paper_poses
    from daemon.vision.camera_model import default_rig_cameras
    from sim_backends.render import render

    pose = paper_poses()[0]
    for camera in default_rig_cameras():
        render([pose.a, pose.b], camera, (0, 0, 64, 64), np.random.default_rng(0))


def _daemon() -> None:
    from daemon.cli.run_cmd import ServeOptions, serve
    from daemon.config import load_config

    with redirect_stdout(sys.stderr):  # stdout carries only the outcome (--json)
        serve(load_config(None), ServeOptions(duration_s=1.0, telemetry=False))


# --- the check --------------------------------------------------------------------------------


def _count(module_name: str, reached: set[int]) -> KernelCount:
    module = importlib.import_module(module_name)
    dispatchers = {n: d for n, d in vars(module).items() if _is_dispatcher(d) and d.__module__ == module_name}
    cold = tuple(sorted(n for n, d in dispatchers.items() if id(d) not in reached))
    compiled = sum(1 for d in dispatchers.values() if d.signatures)
    from_cache = sum(1 for d in dispatchers.values() if d.signatures and not _misses(d))
    return KernelCount(module_name, len(dispatchers), compiled, from_cache, cold)


def _reached(module_names: tuple[str, ...]) -> set[int]:
    """Ids of the dispatchers that are warm: those with a compiled signature (called from
    Python) and, transitively, every kernel their code calls by global name (compiled into the
    caller and cached with it: a caller loaded from the cache never compiles them on its own)."""
    todo = [
        d
        for m in module_names
        for d in vars(importlib.import_module(m)).values()
        if _is_dispatcher(d) and d.signatures
    ]
    seen: set[int] = set()
    while todo:
        d = todo.pop()
        if id(d) in seen:
            continue
        seen.add(id(d))
        code, scope = d.py_func.__code__, d.py_func.__globals__
        names = set(code.co_names)
        for const in code.co_consts:  # nested functions' names too
            if hasattr(const, "co_names"):
                names.update(const.co_names)
        todo.extend(scope[n] for n in names if _is_dispatcher(scope.get(n)))
    return seen


def _is_dispatcher(obj: object) -> bool:
    """An ``@njit(cache=True)`` function (uncached ones would compile at every start anyway)."""
    from numba.core.caching import NullCache
    from numba.core.dispatcher import Dispatcher

    return isinstance(obj, Dispatcher) and not isinstance(getattr(obj, "_cache", None), NullCache | None)


def _misses(dispatcher: Any) -> int:
    stats = getattr(dispatcher, "stats", None)
    return sum(getattr(stats, "cache_misses", {}).values()) if stats is not None else 0
