"""Where a robot fits (``learner.fit_in``): memory per robot with its fitting, and fit time.

For each mode, N robot-like processes start as ``flexmlfd robot`` builds its learner
(``make_learner_factory`` of Task 2 shared, robot A, ``BackgroundLearner(fit_in=...)``,
zenoh imported), wait until the fitting side is ready, then each submits the same kind
of dataset (300 states of 5 features, 3 actions, its own seed) ``--fits`` times, one
after the other, all robots at once: the fit time is submit → new policy current, as a
robot sees it. Memory is the RSS of every process that fits for the fleet (the robots,
their workers and multiprocessing's resource trackers, or the host's pool), summed and
divided by N, after the fits, with the policy current; PSS beside it shares library
pages out.

Baseline: ``process``, one worker per robot (the tasks' default), in the same run. The
pool of each run is the run's own (``FLEXMLFD_FIT_POOL``), stopped at its end.

Run ``python benchmarks/fit_bench.py`` (``--robots 2,8``, ``--fits 5``; ``--quick``: 2
robots, 2 fits). Prints a rich table and writes benchmarks/results/fit.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import psutil

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from _common import (  # noqa: E402
    RESULTS_DIR,
    console,
    fmt,
    fmt_ratio,
    machine_info,
    percentiles,
    ratio,
    table,
    write_json,
)

from robot_agent.fit_pool import POOL_ENV  # noqa: E402

MODES = ("process", "pool", "thread")
MB = 2**20
TIMEOUT = 300.0

ROBOT = """
import json, sys, time
import numpy as np
import zenoh  # noqa: F401  (a robot has it)
from protocol.scenario import load_scenario
from robot_agent.background import BackgroundLearner
from robot_agent.node import RobotConfig, make_learner_factory

mode, fits, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
sc = load_scenario("world_sim/tasks/ballsort/scenarios/task2-shared.toml")
make = make_learner_factory(RobotConfig(sc, "A", sc.network_config()))
rng = np.random.default_rng(seed)
X = np.vstack([rng.normal(c, 5.0, (100, 5)) for c in (0.0, 120.0, 240.0)])
y = [a for a in ("Wait", "SortLeft", "PassRamp") for _ in range(100)]
with BackgroundLearner(make, fit_in=mode) as bg:
    bg.wait_ready(120)
    print("READY", flush=True)
    sys.stdin.readline()
    times = []
    for _ in range(fits):
        t = time.perf_counter()
        assert bg.wait_for(bg.submit(X, y), 120), bg.last_error
        times.append(time.perf_counter() - t)
    bg.current.decide(X[0])
    print(json.dumps(times), flush=True)
    sys.stdin.readline()
"""


def _tree(pids: list[int], pool: str) -> list[psutil.Process]:
    """The robots, their descendants, and the pool at ``pool`` (it may have outlived the
    robot that started it, in another run; not here)."""
    found: dict[int, psutil.Process] = {}
    for pid in pids:
        p = psutil.Process(pid)
        found[pid] = p
        for c in p.children(recursive=True):
            found[c.pid] = c
    for p in psutil.process_iter(["cmdline"]):
        if pool in (p.info["cmdline"] or []):
            found[p.pid] = p
    return list(found.values())


def run_mode(mode: str, n: int, fits: int) -> dict[str, Any]:
    home = tempfile.mkdtemp(prefix="fitbench-")
    pool = str(Path(home) / "pool.sock")
    env = {**os.environ, POOL_ENV: pool, "PYTHONPATH": str(REPO)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", ROBOT, mode, str(fits), str(i)],
            cwd=REPO,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        for i in range(n)
    ]
    try:
        for p in procs:
            if p.stdout.readline().strip() != "READY":
                raise RuntimeError(f"{mode}: a robot did not start")
        for p in procs:
            p.stdin.write("\n")
            p.stdin.flush()
        times = [t for p in procs for t in json.loads(p.stdout.readline())]
        tree = _tree([p.pid for p in procs], pool)
        robots = [psutil.Process(p.pid).memory_info().rss / MB for p in procs]
        rss = sum(q.memory_info().rss for q in tree) / MB
        pss = sum(q.memory_full_info().pss for q in tree) / MB
        for p in procs:
            p.stdin.write("\n")
            p.stdin.flush()
            p.wait(TIMEOUT)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for q in psutil.process_iter(["cmdline"]):
            if pool in (q.info["cmdline"] or []):
                q.terminate()
    return {
        "mode": mode,
        "robots": n,
        "fits_per_robot": fits,
        "fit": percentiles(times, "ms"),
        "processes": len(tree),
        "robot_rss_mb": float(np.mean(robots)),
        "rss_mb_per_robot_with_fitting": rss / n,
        "pss_mb_per_robot_with_fitting": pss / n,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 robots, 2 fits (smoke test)")
    parser.add_argument("--robots", default=None, help="robot counts (default 2,8)")
    parser.add_argument("--fits", type=int, default=None, help="fits per robot (default 5)")
    parser.add_argument("--out", type=Path, default=RESULTS_DIR / "fit.json")
    args = parser.parse_args()
    counts = [int(x) for x in (args.robots or ("2" if args.quick else "2,8")).split(",")]
    fits = args.fits or (2 if args.quick else 5)
    con = console()
    runs = []
    for n in counts:
        for mode in MODES:
            con.log(f"{n} robots, fit_in {mode} ...")
            runs.append(run_mode(mode, n, fits))
    rows = []
    for r in runs:
        base = next(b for b in runs if b["robots"] == r["robots"] and b["mode"] == "process")
        per_robot = r["rss_mb_per_robot_with_fitting"]
        rows.append(
            (
                str(r["robots"]),
                r["mode"],
                str(r["processes"]),
                fmt(r["fit"]["p50_ms"]),
                fmt(r["fit"]["p90_ms"]),
                fmt_ratio(ratio(r["fit"]["p50_ms"], base["fit"]["p50_ms"])),
                fmt(r["robot_rss_mb"], 1),
                fmt(per_robot, 1),
                fmt(r["pss_mb_per_robot_with_fitting"], 1),
                fmt_ratio(ratio(per_robot, base["rss_mb_per_robot_with_fitting"])),
            )
        )
    columns = (
        *("N", "fit_in", "processes", "fit p50 ms", "fit p90 ms", "p50 ratio"),
        *("robot RSS", "RSS/robot+fit", "PSS/robot+fit", "RSS ratio"),
    )
    title = (
        f"Fitting {fits} times 300 states per robot, all robots at once; memory in MB;"
        " ratio = this mode / process (one worker per robot) at the same N"
    )
    con.print(table(title, columns, rows))
    report = {
        "benchmark": "fit",
        "quick": args.quick,
        "command": "python benchmarks/fit_bench.py " + " ".join(sys.argv[1:]),
        "machine": machine_info(),
        "runs": runs,
    }
    con.print(f"wrote {write_json(args.out, report)}")


if __name__ == "__main__":
    main()
