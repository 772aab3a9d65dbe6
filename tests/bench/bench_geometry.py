"""Cylinder distance benchmark: microrig ``separation`` / ``separation_batch`` beside coal and
python-fcl on the same poses, timed per query and scored against the independent reference
(tests/geometry/reference.py).

Families: the paper's eleven cases (the poses of tests/geometry/test_cases.py, jittered), random
finite pairs, overlapping pairs, each degenerate family (perpendicular, parallel, antiparallel,
coaxial, facing disks, coplanar disks, touching, near-touch 1e-9..1e4 D) and each hard family
(near-parallel 1e-9..1e-1 rad, thin disk on a rod, tilted facing caps).

Libraries get semi-infinite bodies as cylinders ``LONG`` long, centred at C0 + (L/2) d; that is
exact for a pose when the reference's closest points (or, for overlaps, a depth << LONG) lie
within LONG of the bases, which is checked and reported.

Timings: per pair the best of ``REPS`` calls (query only: shapes and transforms are built
beforehand, a fresh result object per call as the libraries require), then median, p99 and
mean over the pairs, in microseconds, on this (noisy, shared) machine. Errors are in units of
D (the larger diameter of the pair); coal's tolerances are absolute (1e-6 m by default, i.e.
1e-3 D at these 1 mm parts).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

import numpy as np

from daemon.geometry import Cylinder, separation, separation_batch
from tests.bench.record import figure
from tests.geometry.ref_poses import (
    DEGENERATE_FAMILIES,
    HARD_FAMILIES,
    SCALE,
    Pose,
    degenerate_pair,
    hard_pair,
    overlapping_pair,
    random_pair,
    unit,
)
from tests.geometry.reference import Reference, orthonormal_frame, reference, solid, surface_distance
from tests.geometry.test_cases import CASE_POSES
from tests.geometry.test_cases import A as PAPER_A

LONG = 0.1  # m: stand-in length for semi-infinite bodies (100 D; every pose here is within 30 mm)
REPS = 5
QUICK = os.environ.get("MICRORIG_BENCH_QUICK") == "1"
N_PAPER, N_FINITE, N_OVERLAP, N_DEGENERATE = (8, 30, 20, 40) if QUICK else (30, 200, 150, 300)


# ---------------------------------------------------------------------------------- poses
def _families(rng: np.random.Generator) -> dict[str, list[tuple[Pose, Pose]]]:
    fams: dict[str, list[tuple[Pose, Pose]]] = {}
    for name, (b, _, _) in CASE_POSES.items():
        label = name.split(" ")[0]
        for _ in range(N_PAPER):
            base = np.asarray(b.base) + rng.normal(scale=0.02 * SCALE, size=3)
            jit = Pose(base, b.axis, b.length, b.diameter)
            fams.setdefault(f"paper {label}", []).append((PAPER_A, jit))
    fams["finite, random"] = [random_pair(rng, True, True) for _ in range(N_FINITE)]
    fams["overlapping"] = [
        overlapping_pair(rng, bool(rng.random() < 0.5), bool(rng.random() < 0.5)) for _ in range(N_OVERLAP)
    ]
    per = max(4, N_DEGENERATE // len(DEGENERATE_FAMILIES))
    for fam in DEGENERATE_FAMILIES:
        chosen: list[tuple[Pose, Pose]] = []
        while len(chosen) < per:
            a, b = degenerate_pair(rng, fam, bool(rng.random() < 0.5), bool(rng.random() < 0.5))
            if np.linalg.norm(np.asarray(b.base) - np.asarray(a.base)) < 0.03:  # keep the stand-in exact
                chosen.append((a, b))
        fams[f"deg {fam}"] = chosen
    for fam in HARD_FAMILIES:
        fams[f"hard {fam}"] = [
            hard_pair(rng, fam, bool(rng.random() < 0.5), bool(rng.random() < 0.5)) for _ in range(per)
        ]
    return fams


def _standin_exact(a: Pose, b: Pose, ref: Reference) -> bool:
    """True when LONG-long stand-ins have the same answer as the semi-infinite bodies."""
    if ref.signed_distance <= 0:
        return ref.penetration < 0.25 * LONG
    for p, x in ((a, ref.point_a), (b, ref.point_b)):
        t = float((np.asarray(x) - np.asarray(p.base)) @ unit(p.axis))
        if math.isinf(p.length) and t > 0.5 * LONG:
            return False
    return True


def _rotation(d: np.ndarray) -> np.ndarray:
    u, v = orthonormal_frame(d)
    return np.column_stack([u, v, d])  # columns: body x, y, z(=axis); det +1


def _centred(p: Pose) -> tuple[float, float, np.ndarray, np.ndarray]:
    d = unit(p.axis)
    length = LONG if math.isinf(p.length) else p.length
    return 0.5 * p.diameter, length, _rotation(d), np.asarray(p.base, float) + 0.5 * length * d


# ------------------------------------------------------------------------------- methods
Answer = tuple[float, np.ndarray, np.ndarray]  # signed distance, point on a, point on b


def _microrig(pairs: list[tuple[Pose, Pose]]) -> tuple[list[Callable[[], object]], Callable]:
    cyl = [
        (Cylinder(a.base, a.axis, a.length, a.diameter), Cylinder(b.base, b.axis, b.length, b.diameter))
        for a, b in pairs
    ]
    calls = [lambda ca=ca, cb=cb: separation(ca, cb) for ca, cb in cyl]

    def answer(out) -> Answer:  # noqa: ANN001
        sd = out.distance if out.penetration == 0 else -out.penetration
        return sd, np.asarray(out.point_a), np.asarray(out.point_b)

    return calls, answer


def _coal(pairs: list[tuple[Pose, Pose]], tight: bool) -> tuple[list[Callable[[], object]], Callable]:
    import coal

    req = coal.DistanceRequest()
    if tight:
        req.gjk_tolerance = 1e-10
        req.gjk_max_iterations = 1000
        req.epa_tolerance = 1e-8
        req.epa_max_iterations = 1000
    calls = []
    for a, b in pairs:
        ra, la, Ra, ta = _centred(a)
        rb, lb, Rb, tb = _centred(b)
        ga, gb = coal.Cylinder(ra, la), coal.Cylinder(rb, lb)
        fa, fb = coal.Transform3s(Ra, ta), coal.Transform3s(Rb, tb)

        def call(ga=ga, gb=gb, fa=fa, fb=fb):  # noqa: ANN001, ANN202
            res = coal.DistanceResult()
            d = coal.distance(ga, fa, gb, fb, req, res)
            return d, res

        calls.append(call)

    def answer(out) -> Answer:  # noqa: ANN001
        d, res = out
        return float(d), np.asarray(res.getNearestPoint1()), np.asarray(res.getNearestPoint2())

    return calls, answer


def _fcl(pairs: list[tuple[Pose, Pose]]) -> tuple[list[Callable[[], object]], Callable]:
    import fcl

    req = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
    calls = []
    for a, b in pairs:
        ra, la, Ra, ta = _centred(a)
        rb, lb, Rb, tb = _centred(b)
        oa = fcl.CollisionObject(fcl.Cylinder(ra, la), fcl.Transform(Ra, ta))
        ob = fcl.CollisionObject(fcl.Cylinder(rb, lb), fcl.Transform(Rb, tb))

        def call(oa=oa, ob=ob):  # noqa: ANN001, ANN202
            res = fcl.DistanceResult()
            d = fcl.distance(oa, ob, req, res)
            return d, res

        calls.append(call)

    def answer(out) -> Answer:  # noqa: ANN001
        d, res = out
        return float(d), np.asarray(res.nearest_points[0]), np.asarray(res.nearest_points[1])

    return calls, answer


_FAILED: Answer = (math.nan, np.full(3, math.nan), np.full(3, math.nan))


def _full(p: Pose) -> str:
    return f"({list(map(float, p.base))}, {list(map(float, p.axis))}, {p.length!r}, {p.diameter!r})"


def _time(calls: list[Callable[[], object]]) -> tuple[np.ndarray, list[object]]:
    """Best of REPS wall times per call (µs) and the last result of each call."""
    times = np.empty(len(calls))
    outs: list[object] = []
    clock = time.perf_counter_ns
    for i, call in enumerate(calls):
        best = math.inf
        for _ in range(REPS):
            t0 = clock()
            try:
                out = call()
            except Exception as err:  # noqa: BLE001 - a library failure is a result here
                out = err
            best = min(best, clock() - t0)
        times[i] = best / 1e3
        outs.append(out)
    return times, outs


# ---------------------------------------------------------------------------------- scoring
def _score(pairs, refs, answers: list[Answer]) -> dict[str, float]:  # noqa: ANN001
    """Largest errors in units of D (max diameter of the pair)."""
    dist_err = pen_err = wit_err = 0.0
    false_pen = missed = bad = 0
    worst = (0.0, None)
    for (a, b), ref, (sd, pa, pb) in zip(pairs, refs, answers, strict=True):
        D = max(a.diameter, b.diameter)
        if not (math.isfinite(sd) and np.all(np.isfinite(pa)) and np.all(np.isfinite(pb))):
            bad += 1
            continue
        if ref.signed_distance > 1e-9 * D:
            e = abs(max(sd, 0.0) - ref.distance) / D
            if sd < 0:
                false_pen += 1
            w = (
                max(
                    surface_distance(solid(a), pa)[0],
                    surface_distance(solid(b), pb)[0],
                    abs(np.linalg.norm(pb - pa) - ref.distance),
                )
                / D
            )
            dist_err = max(dist_err, e)
            wit_err = max(wit_err, w)
            if e > worst[0]:
                worst = (e, (a, b))
        elif ref.signed_distance < -1e-9 * D:
            if sd > 0:
                missed += 1
            e = abs(-min(sd, 0.0) - ref.penetration) / D
            pen_err = max(pen_err, e)
            if e > worst[0]:
                worst = (e, (a, b))
    return {
        "dist": dist_err,
        "witness": wit_err,
        "pen": pen_err,
        "false_pen": false_pen,
        "missed": missed,
        "bad": bad,
        "worst": worst,
    }


FIELDS = ("base", "axis", "length", "diameter")


def _batch_per_pair(pairs: list[tuple[Pose, Pose]]) -> float:
    cols = [np.array([getattr(p[k], f) for p in pairs]) for k in (0, 1) for f in FIELDS]
    best = math.inf
    for _ in range(REPS):
        t0 = time.perf_counter()
        separation_batch(*cols)
        best = min(best, time.perf_counter() - t0)
    return best / len(pairs) * 1e6


def _batch_rate(pairs: list[tuple[Pose, Pose]], m: int) -> float:
    """Pairs/s of one ``separation_batch`` call over ``m`` pairs cycled from ``pairs`` (best of
    3; nan when ``pairs`` is empty)."""
    if not pairs:
        return math.nan
    idx = np.arange(m) % len(pairs)
    cols = [np.array([getattr(pairs[i][k], f) for i in idx]) for k in (0, 1) for f in FIELDS]
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        separation_batch(*cols)
        best = min(best, time.perf_counter() - t0)
    return m / best


def _split_rates(pairs: list[tuple[Pose, Pose]], overlap: list[bool]) -> str:
    """Batch pairs/s of the family's separated and overlapping pairs, each tiled to M pairs."""
    m = 2_000 if QUICK else 20_000
    sep = [p for p, o in zip(pairs, overlap, strict=True) if not o]
    ovl = [p for p, o in zip(pairs, overlap, strict=True) if o]
    rates = [_batch_rate(sep, m), _batch_rate(ovl, m)]
    return "  ".join(
        f"{what} {'-' if math.isnan(r) else f'{r / 1e6:.2f}'} M/s"
        for what, r in zip(("apart", "overlapping"), rates, strict=True)
    )


def _batch_throughput(rng: np.random.Generator, seeds: list[tuple[Pose, Pose]] | None = None) -> float:
    """Pairs/s of one ``separation_batch`` call over M pairs drawn from ``seeds`` (default: 500
    random pairs, about half of them finite)."""
    m = 20_000 if QUICK else 200_000
    if seeds is None:
        seeds = [random_pair(rng, bool(rng.random() < 0.5), bool(rng.random() < 0.5)) for _ in range(500)]
    idx = rng.integers(0, len(seeds), m)
    cols = [np.array([getattr(seeds[i][k], f) for i in idx]) for k in (0, 1) for f in FIELDS]
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        separation_batch(*cols)
        best = min(best, time.perf_counter() - t0)
    return m / best


def main() -> None:
    rng = np.random.default_rng(20261213)
    fams = _families(rng)
    warm = fams["finite, random"][0]
    separation(
        Cylinder(warm[0].base, warm[0].axis, warm[0].length, warm[0].diameter),
        Cylinder(warm[1].base, warm[1].axis, warm[1].length, warm[1].diameter),
    )
    t0 = time.perf_counter()
    refs = {name: [reference(a, b) for a, b in pairs] for name, pairs in fams.items()}
    n_pairs = sum(len(p) for p in fams.values())
    uncertified = sum(not r.certified for rs in refs.values() for r in rs)
    figure("reference answers not certified", uncertified, "pairs", f"of {n_pairs} pairs")
    print(f"reference: {n_pairs} pairs in {time.perf_counter() - t0:.1f} s; uncertified {uncertified}")
    inexact = sum(
        not _standin_exact(a, b, r) for name in fams for (a, b), r in zip(fams[name], refs[name], strict=True)
    )
    print(f"semi-infinite -> {LONG:g} m stand-in inexact for {inexact} pairs (excluded: none expected)")

    methods = {
        "microrig": lambda p: _microrig(p),
        "coal default": lambda p: _coal(p, False),
        "coal tight": lambda p: _coal(p, True),
        "python-fcl": lambda p: _fcl(p),
    }
    header = (
        f"{'family':<20} {'method':<13} {'n':>4} {'med us':>8} {'p99 us':>8} {'mean us':>8} "
        f"{'dist err/D':>10} {'pts err/D':>10} {'pen err/D':>10} {'false pen':>9} "
        f"{'missed':>6} {'fail':>4}"
    )
    print(header)
    print("-" * len(header))
    overall: dict[str, list[np.ndarray]] = {m: [] for m in methods}
    worst_all: dict[str, tuple[float, object, str]] = {m: (0.0, None, "") for m in methods}
    for name, pairs in fams.items():
        for mname, make in methods.items():
            calls, answer = make(pairs)
            times, outs = _time(calls)
            overall[mname].append(times)
            s = _score(pairs, refs[name], [_FAILED if isinstance(o, Exception) else answer(o) for o in outs])
            for (a, b), o in zip(pairs, outs, strict=True):
                if isinstance(o, Exception):
                    print(f"  {mname} raised {type(o).__name__}: {o} for a={_full(a)} b={_full(b)}")
            if s["worst"][0] > worst_all[mname][0]:
                worst_all[mname] = (s["worst"][0], s["worst"][1], name)
            med, p99 = np.median(times), np.percentile(times, 99)
            print(
                f"{name:<20} {mname:<13} {len(pairs):>4} {med:8.2f} {p99:8.2f} {np.mean(times):8.2f} "
                f"{s['dist']:10.2e} {s['witness']:10.2e} {s['pen']:10.2e} {s['false_pen']:>9} "
                f"{s['missed']:>6} {s['bad']:>4}"
            )
        try:
            overlap = [r.signed_distance < 0.0 for r in refs[name]]
            per_pair = (
                f"{_batch_per_pair(pairs):8.2f}  (batch time / pairs; pairs/s of the batch path: "
                f"{_split_rates(pairs, overlap)})"
            )
        except Exception as err:  # noqa: BLE001 - reported, the table goes on
            per_pair = f"raised {type(err).__name__}: {err}"
        print(f"{name:<20} {'mrig batch':<13} {len(pairs):>4} {'':>8} {'':>8} {per_pair}")
    print("-" * len(header))
    for mname, chunks in overall.items():
        t = np.concatenate(chunks)
        figure(f"one call, {mname} (median over all pairs)", float(np.median(t)), "µs",
               f"{len(t)} pairs, best of {REPS} calls each; p99 {np.percentile(t, 99):.2f} µs")
        print(
            f"all pairs            {mname:<13} {len(t):>4} {np.median(t):8.2f} {np.percentile(t, 99):8.2f} "
            f"{np.mean(t):8.2f}"
        )
    paper = [pair for name, pairs in fams.items() if name.startswith("paper") for pair in pairs]
    mixed = [random_pair(rng, bool(rng.random() < 0.5), bool(rng.random() < 0.5)) for _ in range(500)]
    mixed_refs = [reference(a, b) for a, b in mixed]
    apart = [p for p, r in zip(mixed, mixed_refs, strict=True) if r.signed_distance >= 0.0]
    inside = [p for p, r in zip(mixed, mixed_refs, strict=True) if r.signed_distance < 0.0]
    # Issue 2's goal is 1e6 pairs/s; overlapping pairs alone (the penetration search) aim at 2.5e5.
    for what, seeds, goal in (
        (f"random pairs ({len(inside)} of {len(mixed)} seeds overlapping)", mixed, "1e6"),
        ("paper-case poses (apart)", paper, "1e6"),
        (f"random pairs, apart only ({len(apart)} seeds)", apart, "1e6"),
        (f"random pairs, overlapping only ({len(inside)} seeds)", inside, "2.5e5"),
    ):
        try:
            pairs_s = _batch_throughput(rng, seeds)
            figure(f"`separation_batch` throughput, {what}", pairs_s / 1e6, "M pairs/s", f"goal >= {goal}")
            rate = f"{pairs_s:,.0f} pairs/s"
        except Exception as err:  # noqa: BLE001
            rate = f"raised {type(err).__name__}: {err}"
        print(f"separation_batch throughput, one core, {what}: {rate} (goal >= {goal})")
    mr = np.median(np.concatenate(overall["microrig"]))
    co = np.median(np.concatenate(overall["coal default"]))
    print(
        f"single call median: microrig {mr:.2f} us vs coal default {co:.2f} us (goal: faster) -> "
        f"{'faster' if mr < co else 'SLOWER'} by {co / mr:.2f}x"
    )
    for mname, (err, pair, fam) in worst_all.items():
        figure(f"largest error against the reference, {mname}", err, "D", f"family '{fam}'" if fam else "")
        if pair is not None:
            a, b = pair
            print(
                f"worst {mname}: {err:.3e} D in '{fam}': a=(C0 {np.round(a.base, 9).tolist()}, d "
                f"{np.round(a.axis, 9).tolist()}, L {a.length}, D {a.diameter}) b=(C0 "
                f"{np.round(b.base, 9).tolist()}, d {np.round(b.axis, 9).tolist()}, L {b.length}, "
                f"D {b.diameter})"
            )


if __name__ == "__main__":
    main()
