"""Benchmark of the CBA learner: decision latency, re-learn cost, control-loop jitter.

Run ``python benchmarks/learner_bench.py`` (``--quick`` for a short run). Prints rich
tables and writes benchmarks/results/learner.json. Targets: ``decide`` p99 < 1 ms at
1000 points; 100 Hz tick lateness p99 < 5 ms while a re-learn runs in the background
(up to 20,000 demonstrations); a whole re-learn within 2x ``SVC(probability=True).fit``.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import sklearn
from rich.console import Console
from rich.table import Table

from robot_agent.background import FIT_MODES, BackgroundLearner
from robot_agent.learner import CBALearner, boundary_thresholds, build_distance_index

RESULTS = Path(__file__).resolve().parent / "results" / "learner.json"
DECIDE_P99_TARGET_MS = 1.0
JITTER_P99_TARGET_MS = 5.0


def rgb_dataset(n: int, seed: int) -> tuple[np.ndarray, list[str]]:
    """Noisy mean-RGB readings of 2-4 ball colours, one action each, plus Wait at (0, 0, 0)."""
    rng = np.random.default_rng(seed)
    k = 2 + seed % 3  # colours; with Wait 3-5 actions
    colours = rng.uniform(30, 230, (k, 3))
    label = rng.integers(0, k, n)
    X = colours[label] + rng.normal(0, 12, (n, 3))
    empty = rng.random(n) < 0.1  # an empty queue reads (0, 0, 0) exactly
    X[empty] = 0.0
    y = ["Wait" if e else f"Action{c}" for e, c in zip(empty, label, strict=True)]
    return np.clip(X, 0, 255), y


def beacon_dataset(n: int, seed: int) -> tuple[np.ndarray, list[str]]:
    """Beacon-homing states (docs/method.md §10): distance (mm, 4000 out of view) and
    angle (rad, 1.8 out of view) of three beacons, mybeacon, n1..n3; actions by the
    teacher's rule, simplified: turn to, drive to and stop at the nearest beacon in view
    that is not full (m = 2), search when none is."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(100, 3000, (n, 3))
    a = rng.uniform(-1.2, 1.2, (n, 3))
    hidden = rng.random((n, 3)) < 0.3
    d[hidden], a[hidden] = 4000.0, 1.8
    counts = rng.integers(0, 3, (n, 3)).astype(float)
    mine = np.full(n, -1.0)
    y = []
    for i in range(n):
        free = [b for b in range(3) if not hidden[i, b] and counts[i, b] < 2]
        if not free:
            y.append("Search")
            continue
        b = min(free, key=lambda k: d[i, k])
        if d[i, b] < 300:
            mine[i] = b + 1
            y.append("Stop")
        elif abs(a[i, b]) > 0.2:
            y.append("Left" if a[i, b] > 0 else "Right")
        else:
            y.append("Forward")
    return np.column_stack([d, a, mine, counts]), y


FEATURE_SETS = {"ball sorting (3)": rgb_dataset, "beacon (10)": beacon_dataset}
RELEARN_RATIO_TARGET = 2.0


def relearn_vs_svc(sizes: list[int], repeats: int) -> list[dict[str, Any]]:
    """A whole re-learn (``CBALearner("svm").fit``: classifier, calibration, thresholds)
    beside ``SVC(probability=True).fit`` on the same standardised data, in one run."""
    from sklearn.svm import SVC

    rows = []
    for name, make in FEATURE_SETS.items():
        for n in sizes:
            X, y = make(n, seed=n)
            ours, _ = fit_time("svm", X, y, repeats)
            Xs = (X - X.mean(axis=0)) / np.where(X.std(axis=0) > 0, X.std(axis=0), 1.0)
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                SVC(probability=True, random_state=0).fit(Xs, y)
                times.append(time.perf_counter() - t0)
            bare = float(np.median(times))
            rows.append({"features": name, "n": n, "relearn_s": ours, "svc_probability_s": bare})
    return rows


def percentiles_us(samples_ns: list[int]) -> tuple[float, float]:
    a = np.asarray(samples_ns) / 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def latency(learner: CBALearner, X: np.ndarray, n_queries: int, seed: int) -> dict[str, float]:
    """decide() and the bare single-row predict_proba interleaved in one loop, then
    decide() alone (no sklearn call between two decisions to evict the caches)."""
    rng = np.random.default_rng(seed)
    states = X[rng.integers(0, len(X), n_queries)] + rng.normal(0, 4, (n_queries, 3))
    scaled = (states - learner.mean_) / learner.scale_
    clf = learner.classifier_
    ours: list[int] = []
    bare: list[int] = []
    alone: list[int] = []
    clock = time.perf_counter_ns
    for i in range(n_queries):
        t0 = clock()
        learner.decide(states[i])
        t1 = clock()
        clf.predict_proba(scaled[i : i + 1])
        t2 = clock()
        ours.append(t1 - t0)
        bare.append(t2 - t1)
    for i in range(n_queries):
        t0 = clock()
        learner.decide(states[i])
        alone.append(clock() - t0)
    d50, d99 = percentiles_us(ours)
    b50, b99 = percentiles_us(bare)
    a50, a99 = percentiles_us(alone)
    return {
        "decide_p50_us": d50,
        "decide_p99_us": d99,
        "sklearn_p50_us": b50,
        "sklearn_p99_us": b99,
        "decide_alone_p50_us": a50,
        "decide_alone_p99_us": a99,
    }


def threshold_time(learner: CBALearner, X: np.ndarray, y: list[str], repeats: int) -> float:
    """Seconds for the thresholds alone: KD-tree + mean NN distance + boundary statistic.

    The out-of-fold probabilities they start from are the cross-validation fits, which
    are part of the re-learn time, not of this.
    """
    Xd = X / learner.distance_scale_
    # the classifier and its thresholds are fitted without the label noise it set aside
    y_idx = np.searchsorted(learner.classes_, np.array(y)[~learner.label_noise_])
    names = tuple(str(c) for c in learner.classes_)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        build_distance_index(Xd)
        boundary_thresholds(learner.oof_proba_, y_idx, names, 0.7)
        best = min(best, time.perf_counter() - t0)
    return best


def fit_time(kind: str, X: np.ndarray, y: list[str], repeats: int) -> tuple[float, CBALearner]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        learner = CBALearner(kind, random_state=0).fit(X, y)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), learner


def ticks(
    n_ticks: int, learner: CBALearner, states: np.ndarray, bg: BackgroundLearner | None, data: Any
) -> tuple[list[float], int, int]:
    """A 100 Hz loop that sleeps until each tick, then decides; returns each wake-up's
    lateness (s), the ticks skipped after an overrun, and the re-learns submitted.

    With ``bg`` a new re-learn is submitted whenever the previous one has finished, so
    one is running for (nearly) the whole loop.
    """
    period = 0.01
    late: list[float] = []
    missed = submitted = 0
    next_tick = time.perf_counter() + period
    for i in range(n_ticks):
        pause = next_tick - time.perf_counter()
        if pause > 0:
            time.sleep(pause)
        late.append(time.perf_counter() - next_tick)
        learner.decide(states[i % len(states)])
        if bg is not None and not bg.busy:
            bg.submit(*data)
            submitted += 1
        next_tick += period
        now = time.perf_counter()
        while next_tick <= now:  # a real controller skips the ticks it overran
            next_tick += period
            missed += 1
    return late, missed, submitted


def summary(late: list[float], missed: int) -> dict[str, float]:
    ms = np.asarray(late) * 1e3
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "ticks": len(ms),
        "missed": missed,
    }


def jitter(n: int, kind: str, blocks: int, block_ticks: int, fit_in: str) -> dict[str, Any]:
    """Idle and re-learning blocks alternate, so both see the same background load."""
    X, y = rgb_dataset(n, seed=7)
    learner = CBALearner(kind, random_state=0).fit(X, y)
    rng = np.random.default_rng(1)
    states = X[rng.integers(0, n, 500)] + rng.normal(0, 4, (500, 3))
    idle: list[float] = []
    busy: list[float] = []
    missed = {"idle": 0, "relearning": 0}
    relearns = 0
    make = functools.partial(CBALearner, kind, random_state=0)
    with BackgroundLearner(make, fit_in=fit_in) as bg:
        for _ in range(blocks):
            late, m, _ = ticks(block_ticks, learner, states, None, None)
            idle += late
            missed["idle"] += m
            last = bg.submit(X, y)
            late, m, submitted = ticks(block_ticks, learner, states, bg, (X, y))
            busy += late
            missed["relearning"] += m
            relearns += 1 + submitted
            bg.wait_for(last + submitted, timeout=60.0)  # the next idle block is idle
    return {
        "n": n,
        "classifier": kind,
        "fit_in": fit_in,
        "idle": summary(idle, missed["idle"]),
        "relearning": {**summary(busy, missed["relearning"]), "relearns": relearns},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer samples")
    args = parser.parse_args()
    sizes = [10, 30, 100, 300, 1000] if args.quick else [10, 30, 100, 300, 1000, 3000]
    n_queries = 500 if args.quick else 3000
    blocks, block_ticks = (3, 50) if args.quick else (6, 100)
    console = Console(width=200)
    started = time.perf_counter()

    rows: list[dict[str, Any]] = []
    for kind in ("svm", "gmm"):
        for n in sizes:
            X, y = rgb_dataset(n, seed=n)
            fit_s, learner = fit_time(kind, X, y, repeats=1 if n >= 3000 else 3)
            gc.collect()
            lat = latency(learner, X, n_queries, seed=n)
            thr = threshold_time(learner, X, y, repeats=5)
            rows.append(
                {
                    "classifier": kind,
                    "n": n,
                    "actions": len(learner.classes_),
                    "fit_s": fit_s,
                    "thresholds_s": thr,
                    "thresholds_ns_per_nlogn": thr * 1e9 / (n * math.log2(n)),
                    **lat,
                }
            )
            console.log(f"{kind} n={n} done")

    table = Table(title="CBA learner: decide vs bare scikit-learn predict_proba (one row)")
    for col in (
        "clf",
        "n",
        "actions",
        "decide p50 µs",
        "decide p99 µs",
        "sklearn p50 µs",
        "sklearn p99 µs",
        "p50 ratio",
        "alone p50 µs",
        "alone p99 µs",
        "fit s",
        "thresholds ms",
        "thr ns/(n log n)",
    ):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            r["classifier"],
            str(r["n"]),
            str(r["actions"]),
            f"{r['decide_p50_us']:.0f}",
            f"{r['decide_p99_us']:.0f}",
            f"{r['sklearn_p50_us']:.0f}",
            f"{r['sklearn_p99_us']:.0f}",
            f"{r['sklearn_p50_us'] / r['decide_p50_us']:.1f}x",
            f"{r['decide_alone_p50_us']:.0f}",
            f"{r['decide_alone_p99_us']:.0f}",
            f"{r['fit_s']:.3f}",
            f"{r['thresholds_s'] * 1e3:.2f}",
            f"{r['thresholds_ns_per_nlogn']:.0f}",
        )
    console.print(table)

    relearn_sizes = [100, 1000] if args.quick else [100, 1000, 5000, 20000]
    relearn = relearn_vs_svc(relearn_sizes, repeats=1 if args.quick else 3)
    rt = Table(
        title="re-learn (CBALearner svm: fit, calibration, thresholds) vs SVC(probability=True).fit"
    )
    for col in ("features", "n", "re-learn s", "SVC(probability=True) s", "ratio"):
        rt.add_column(col, justify="right")
    for r in relearn:
        ratio = r["relearn_s"] / r["svc_probability_s"]
        rt.add_row(
            r["features"],
            str(r["n"]),
            f"{r['relearn_s']:.3f}",
            f"{r['svc_probability_s']:.3f}",
            f"{ratio:.2f}x",
        )
    console.print(rt)

    load_before = os.getloadavg()[0]
    configs = [(300, "svm"), (1000, "svm"), (sizes[-1], "svm"), (sizes[-1], "gmm")]
    jitter_runs = [
        jitter(n, kind, blocks, block_ticks, fit_in) for n, kind in configs for fit_in in FIT_MODES
    ]
    if not args.quick:  # the largest re-learn, with the robot's default (a worker process)
        jitter_runs.append(jitter(relearn_sizes[-1], "svm", blocks, block_ticks, "process"))
    load_after = os.getloadavg()[0]
    jt = Table(
        title=f"100 Hz control loop: tick lateness, idle vs re-learning in alternating blocks"
        f" ({blocks}x{block_ticks} ticks each; load average {load_before:.1f} -> {load_after:.1f}"
        f" on {os.cpu_count()} CPUs)"
    )
    jitter_columns = [
        *("clf", "n", "fit in", "idle p50 ms", "idle p99 ms", "idle max ms"),
        *("relearn p50 ms", "relearn p99 ms", "relearn max ms", "missed idle/relearn"),
        "re-learns",
    ]
    for col in jitter_columns:
        jt.add_column(col, justify="right")
    for j in jitter_runs:
        idle, busy = j["idle"], j["relearning"]
        jt.add_row(
            j["classifier"],
            str(j["n"]),
            j["fit_in"],
            f"{idle['p50_ms']:.3f}",
            f"{idle['p99_ms']:.3f}",
            f"{idle['max_ms']:.3f}",
            f"{busy['p50_ms']:.3f}",
            f"{busy['p99_ms']:.3f}",
            f"{busy['max_ms']:.3f}",
            f"{idle['missed']}/{busy['missed']}",
            str(busy["relearns"]),
        )
    console.print(jt)

    at_1000 = [r for r in rows if r["n"] == 1000]
    decide_ok = all(r["decide_p99_us"] / 1e3 < DECIDE_P99_TARGET_MS for r in at_1000)
    # The robot's default is to fit in a separate process; threads are shown beside it.
    default_runs = [j for j in jitter_runs if j["fit_in"] == "process"]
    jitter_ok = all(j["relearning"]["p99_ms"] < JITTER_P99_TARGET_MS for j in default_runs)
    worst_decide = max(r["decide_p99_us"] for r in at_1000) / 1e3
    worst_jitter = max(j["relearning"]["p99_ms"] for j in default_runs)
    worst_ratio = max(r["relearn_s"] / r["svc_probability_s"] for r in relearn)
    relearn_ok = worst_ratio <= RELEARN_RATIO_TARGET
    verdicts = {
        "relearn_within_2x_of_svc_probability": relearn_ok,
        "decide_p99_below_1ms_at_1000": decide_ok,
        "tick_jitter_p99_below_5ms_during_relearn": jitter_ok,
    }
    console.print(
        f"decide p99 at 1000 points: {worst_decide:.3f} ms (target < {DECIDE_P99_TARGET_MS} ms)"
        f" {'[green]PASS' if decide_ok else '[red]FAIL'}"
    )
    console.print(
        f"tick lateness p99 while re-learning (fits in a process): {worst_jitter:.3f} ms"
        f" (target < {JITTER_P99_TARGET_MS} ms) {'[green]PASS' if jitter_ok else '[red]FAIL'}"
    )
    console.print(
        f"re-learn against SVC(probability=True), worst ratio: {worst_ratio:.2f}x"
        f" (target <= {RELEARN_RATIO_TARGET}x) {'[green]PASS' if relearn_ok else '[red]FAIL'}"
    )
    elapsed = time.perf_counter() - started
    console.print(f"total {elapsed:.0f} s")

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "quick": args.quick,
        "machine": {
            "python": platform.python_version(),
            "sklearn": sklearn.__version__,
            "numpy": np.__version__,
            "cpus": os.cpu_count(),
            "switchinterval_s": sys.getswitchinterval(),
        },
        "latency_fit_thresholds": rows,
        "relearn_vs_svc_probability": relearn,
        "tick_jitter": jitter_runs,
        "load_average": {"before_jitter": load_before, "after_jitter": load_after},
        "verdicts": verdicts,
        "elapsed_s": elapsed,
    }
    RESULTS.write_text(json.dumps(report, indent=2))
    console.print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
