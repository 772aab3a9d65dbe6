"""The paper's own path inside the geometry kernel: per paper case, how often it answers
(certified) versus falls back to the general method, the largest difference between the two
answers, and the per-call time of ``separation`` with the paper path and with the general
method forced (same poses, same process).

Poses: tests/geometry/test_core_paper_path.py's generator (b around a, random rigid motion,
half of them perpendicular), in the paper's setting (b's axis pointing away from a's body,
d_a . d_b <= 0) and, separately, with b's axis flipped into a's side (outside the paper's
setting, where its constructions need not apply and the fallback answers).
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter, defaultdict

import numpy as np

from daemon.geometry import PAPER_CASES, Cylinder
from daemon.geometry import _kernel as k
from daemon.geometry.separation import separation_path
from tests.bench.record import figure
from tests.geometry.test_core_paper_path import _pose

QUICK = os.environ.get("MICRORIG_BENCH_QUICK") == "1"
N_POSES = 6000 if QUICK else 40000
N_TIMED = 40 if QUICK else 200  # poses per case timed
REPS = 5


def _best_of(call, reps: int = REPS) -> float:  # noqa: ANN001
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - t0)
    return best


def _flip(b: Cylinder) -> Cylinder:
    return Cylinder(b.base, -b.axis, b.length, b.diameter)


def main() -> None:
    rng = np.random.default_rng(7)
    separation_path(*_pose(rng))  # compile / load the cache before timing
    for setting in ("paper setting (d_a.d_b <= 0)", "b's axis flipped (d_a.d_b >= 0)"):
        paths: dict[str, Counter] = defaultdict(Counter)
        worst: dict[str, float] = defaultdict(float)
        timed: dict[str, list[tuple[Cylinder, Cylinder]]] = defaultdict(list)
        for _ in range(N_POSES):
            a, b = _pose(rng)
            if setting.startswith("b's") and abs(float(np.dot(a.axis, b.axis))) > 1e-9:
                b = _flip(b)
            sep, path = separation_path(a, b)
            if sep.case not in PAPER_CASES:
                continue
            paths[sep.case][path] += 1
            gen, _ = separation_path(a, b, paper=False)
            err = abs(sep.distance - gen.distance) / max(a.diameter, b.diameter)
            worst[sep.case] = max(worst[sep.case], err)
            if len(timed[sep.case]) < N_TIMED:
                timed[sep.case].append((a, b))
        print(f"\n{setting}: {N_POSES} random poses")
        print(
            f"{'case':6} {'n':>6} {'paper':>6} {'fallbk':>6} {'paper %':>8} {'|paper-gen|/D':>14}"
            f" {'paper us':>9} {'general us':>10}"
        )
        tot = Counter()
        times_p: list[float] = []
        times_g: list[float] = []
        for case in PAPER_CASES:
            c = paths[case]
            n = sum(c.values())
            tot.update(c)
            poses = [(a._packed, b._packed) for a, b in timed[case]]  # noqa: SLF001
            t_paper = [_best_of(lambda a=a, b=b: k.solve_one_status(*a, *b, True)) for a, b in poses]
            t_gen = [_best_of(lambda a=a, b=b: k.solve_one_status(*a, *b, False)) for a, b in poses]
            med_p = 1e6 * float(np.median(t_paper)) if poses else math.nan
            med_g = 1e6 * float(np.median(t_gen)) if poses else math.nan
            if setting.startswith("paper"):
                times_p.extend(t_paper)
                times_g.extend(t_gen)
            print(
                f"{case:6} {n:6d} {c['paper']:6d} {c['fallback']:6d} "
                f"{100.0 * c['paper'] / max(n, 1):7.2f}% {worst[case]:14.2e} {med_p:9.2f} {med_g:10.2f}"
            )
        n = sum(tot.values())
        share = 100.0 * tot["paper"] / max(n, 1)
        low = min(PAPER_CASES, key=lambda c: paths[c]["paper"] / max(sum(paths[c].values()), 1))
        low_share = 100.0 * paths[low]["paper"] / max(sum(paths[low].values()), 1)
        figure(f"paper path taken, {setting}", share, "%",
               f"{n} paper-case poses of {N_POSES}; lowest case {low} {low_share:.2f} %")
        print(f"{'all':6} {n:6d} {tot['paper']:6d} {tot['fallback']:6d} {share:7.2f}%")
        if times_p:
            figure("kernel call, paper path (median over the cases' poses)",
                   1e6 * float(np.median(times_p)), "µs",
                   f"general method forced: {1e6 * float(np.median(times_g)):.2f} µs")
