"""The decision cycle, observation in → action out, against the number of demonstrations.

One robot in beacon homing holding k stored demonstrations (k = 100 and 1000 by default),
measured three ways, each on the same demonstrations (``scale_bench.choose_demos``: states
of the beacon world labelled by the oracle):

- ``decide``: ``CBALearner.decide`` alone on one state, in this process, fitted by the
  robot's own learner factory (the cost benchmarks/learner_bench.py measures on
  ball-sorting colours, here on beacon homing's ten features);
- ``agent``: ``RobotAgent.handle`` of one encoded observation on a ``MemoryTransport``, in
  this process: key parsing, decoding, the state vector, the decision, the shared-state
  update, the action command and the status message, encoded and put (no network);
- ``zenoh``: the whole robot process (``flexmlfd robot``) with the world, a router and a
  probe, as in benchmarks/scale_bench.py: the arrival of the action at the probe minus
  the arrival of the observation it names (``ActionCommand.obs_seq``), both stamped in
  the probe's zenoh callback.

Baseline in the same run: the bare process of scale_bench.py (zenoh session, inbox, codec,
a fixed action; no agent, no learner), so the over-zenoh cost of the agent and the learner
shows as a ratio. The over-zenoh runs are at ``--speed 10`` by default: a robot decides
once per action (0.5 simulated seconds), so at real time a p99 would need minutes; a
decision's wall-clock cost does not depend on the speed factor (the deadline, one
observation period, shrinks to 25 ms). Episodes last 5 simulated seconds (``EPISODE``):
a robot that is not confident waits, since no hub answers, until the next episode puts
it back in the middle.

``decide`` and ``agent`` are also measured at 30, 300 and 3000 demonstrations for the plot
of cost against data (docs/img/performance_decision.png, with learner_bench's curve from
benchmarks/results/learner.json when it exists).

Run ``python benchmarks/decision_bench.py`` (``--quick``: a few seconds). Prints rich tables
and writes benchmarks/results/decision.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (
    REPO,
    RESULTS_DIR,
    LoadWatch,
    console,
    fmt,
    fmt_ratio,
    machine_info,
    percentiles_us,
    ratio,
    table,
    write_json,
)
from scale_bench import (
    DemoChoice,
    FleetConfig,
    choose_demos,
    run_fleet,
    write_scenario,
)

from protocol.errors import FlexmlfdError
from protocol.keys import Keys
from protocol.messages import ActionDone, Observation, encode
from protocol.scenario import Scenario
from protocol.transport import MemoryTransport
from robot_agent.background import BackgroundLearner
from robot_agent.core import RobotAgent
from robot_agent.node import RobotConfig, make_learner_factory
from robot_agent.store import DemoStore

RESULTS = RESULTS_DIR / "decision.json"
PLOT = REPO / "docs" / "img" / "performance_decision.png"
LEARNER_RESULTS = RESULTS_DIR / "learner.json"
SEED = 1
#: Simulated seconds of an episode (beacon3.toml: 120). A robot that is not confident
#: waits (no hub answers it) until the next episode moves it; short episodes keep the
#: one robot deciding for most of the window (0.5 s of wall time at speed 10).
EPISODE = 5.0


def in_process(sc: Scenario, choice: DemoChoice, queries: int, seed: int) -> dict[str, Any]:
    """decide() alone and RobotAgent.handle(observation) on the first robot's sample."""
    rid = sc.robot_ids[0]
    X, y = choice.for_robot(0)
    make = make_learner_factory(RobotConfig(sc, rid, sc.network_config()))
    t0 = time.perf_counter()
    learner = make().fit(X, y)
    fit_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    states = choice.pool_x[rng.integers(0, len(choice.pool_y), queries)]
    clock = time.perf_counter_ns
    decide_ns = []
    autonomous = 0
    for x in states:
        t = clock()
        d = learner.decide(x)
        decide_ns.append(clock() - t)
        autonomous += d.autonomous

    spec = sc.robot(rid)
    names = sc.state_names(rid)
    with tempfile.TemporaryDirectory() as tmp:
        store = DemoStore(Path(tmp) / "robot.sqlite", names)
        for k, (x, action) in enumerate(zip(X, y, strict=True)):
            store.add(f"d{k}", "request", action, tuple(x), 0.0, k + 1)
        background = BackgroundLearner(make, fit_in="thread")
        agent = RobotAgent(
            spec,
            sc.stop,
            Keys(sc.session),
            MemoryTransport(),
            store,
            background,
            teammates=spec.team(sc.robot_ids),
            learning=sc.learning,
            predecessors=sc.predecessors(rid),
        )
        try:
            acted_ns, asked_ns = _agent_cycles(agent, names, states)
        finally:
            background.close()
            store.close()
    return {
        "demos": len(y),
        "fit_s": fit_s,
        "autonomous_share": autonomous / queries,
        "decide": percentiles_us(np.asarray(decide_ns) / 1e9),
        "agent": percentiles_us(np.asarray(acted_ns) / 1e9),
        "agent_no_action": percentiles_us(np.asarray(asked_ns) / 1e9),
    }


def _agent_cycles(
    agent: RobotAgent, names: tuple[str, ...], states: np.ndarray
) -> tuple[list[int], list[int]]:
    """Feed one observation per state (each action ended before the next one); the wall
    time of each ``handle`` that decided: with an action out, and without (asked)."""
    sensors = agent.assembler.sensor_features
    index = [names.index(f) for f in sensors]
    obs_key, done_key = agent.keys.obs(agent.rid), agent.keys.act_done(agent.rid)
    acted: list[int] = []
    asked: list[int] = []
    clock = time.perf_counter_ns
    now = 0.0
    for seq, x in enumerate(states, start=1):
        now += 0.5
        values = {f: float(x[i]) for f, i in zip(sensors, index, strict=True)}
        payload = encode(Observation(values, 1), "world", 2 * seq, now)
        t = clock()
        agent.handle(obs_key, payload)
        dt = clock() - t
        cmd = agent.acting
        if cmd is None:
            asked.append(dt)
            continue
        acted.append(dt)
        done = ActionDone(cmd.action, cmd.decision_id, cmd.mode, True, "", now, True)
        agent.handle(done_key, encode(done, "world", 2 * seq + 1, now))
    return acted, asked


def over_zenoh(kind: str, demos: int, args: argparse.Namespace, say: Any) -> dict[str, Any] | None:
    cfg = FleetConfig(
        robots=1,
        kind=kind,
        duration=args.duration,
        warmup=args.warmup,
        demos=demos,
        speed=args.speed,
        seed=SEED,
        episode_timeout=EPISODE,
    )
    try:
        return run_fleet(cfg, say)
    except (RuntimeError, FlexmlfdError) as exc:
        say(f"[red]{kind} at {demos} demonstrations: {exc}")
        return None


def plot(report: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 6.0))

    def pair(n: list[int], p50: list[float], p99: list[float], colour: str, what: str) -> None:
        ax.plot(n, p50, "o-", color=colour, label=f"{what} p50")
        ax.plot(n, p99, "s--", color=colour, label=f"{what} p99")

    learner = report.get("learner_bench") or []
    if learner:
        pair(
            [r["n"] for r in learner],
            [r["decide_p50_us"] for r in learner],
            [r["decide_p99_us"] for r in learner],
            "tab:gray",
            "decide, ball sorting (learner_bench)",
        )
    ip = report["in_process"]
    for key, colour in (("decide", "tab:green"), ("agent", "tab:blue")):
        n = [r["demos"] for r in ip]
        pair(n, [r[key]["p50_us"] for r in ip], [r[key]["p99_us"] for r in ip], colour, key)
    zr = [r for r in report["over_zenoh"] if r["kind"] == "robot"]
    if zr:
        pair(
            [r["demos"]["per_robot"] for r in zr],
            [r["latency"]["p50_ms"] * 1e3 for r in zr],
            [r["latency"]["p99_ms"] * 1e3 for r in zr],
            "tab:red",
            "robot process over zenoh",
        )
    bare = next((r for r in report["over_zenoh"] if r["kind"] == "bare"), None)
    if bare:
        for stat, ls in (("p50", "-"), ("p99", "--")):
            ax.axhline(
                bare["latency"][f"{stat}_ms"] * 1e3,
                color="tab:orange",
                lw=0.8,
                ls=ls,
                label=f"bare process over zenoh {stat}",
            )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("stored demonstrations")
    ax.set_ylabel("µs per decision")
    ax.set_title("Decision cost against data (beacon homing unless marked)")
    ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.15))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def learner_curve() -> list[dict[str, Any]]:
    """learner_bench's decide latencies (SVM, ball sorting; decide alone in a loop, as
    measured here), if it has been run."""
    try:
        rows = json.loads(LEARNER_RESULTS.read_text())["latency_fit_thresholds"]
    except (OSError, ValueError, KeyError):
        return []
    return [
        {
            "n": r["n"],
            "decide_p50_us": r["decide_alone_p50_us"],
            "decide_p99_us": r["decide_alone_p99_us"],
        }
        for r in rows
        if r.get("classifier") == "svm"
    ]


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few seconds (smoke test)")
    parser.add_argument("--demos", type=_ints, default=None, help="over zenoh (default 100,1000)")
    parser.add_argument(
        "--in-process",
        type=_ints,
        default=None,
        help="in process (default 30,100,300,1000,3000, and every --demos)",
    )
    parser.add_argument("--queries", type=int, default=None, help="in-process decisions each")
    parser.add_argument("--duration", type=float, default=None, help="window seconds per run")
    parser.add_argument("--warmup", type=float, default=None, help="seconds before the window")
    parser.add_argument("--speed", type=float, default=10.0, help="simulation speed (zenoh runs)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON result file")
    parser.add_argument(
        "--plot", type=Path, default=None, help=f"PNG to write (default {PLOT}; none with --quick)"
    )
    parser.add_argument(
        "--replot",
        type=Path,
        default=None,
        metavar="JSON",
        help="only redraw the plot from a result",
    )
    args = parser.parse_args()
    if args.replot is not None:  # (with learner_bench's curve as it is now)
        report = {**json.loads(args.replot.read_text()), "learner_bench": learner_curve()}
        print(f"wrote {plot(report, args.plot or PLOT)}")
        return
    zenoh_sizes = args.demos or ([100] if args.quick else [100, 1000])
    process_sizes = sorted(
        set(args.in_process or ([30, 100] if args.quick else [30, 100, 300, 1000, 3000]))
        | set(zenoh_sizes)
    )
    queries = args.queries or (300 if args.quick else 3000)
    args.duration = args.duration or (5.0 if args.quick else 60.0)
    args.warmup = args.warmup if args.warmup is not None else (2.0 if args.quick else 5.0)
    plot_path = args.plot or (None if args.quick else PLOT)
    con = console()
    machine = machine_info()
    watch = LoadWatch()

    with tempfile.TemporaryDirectory() as tmp:  # the one-robot scenario, for the pool
        sc = write_scenario(
            *(Path(tmp) / "s.toml", 1, "decisionbench", Path(tmp), "tcp/127.0.0.1:1"),
            args.speed,
            episode_timeout=EPISODE,  # as the robot's run: the same pool, the same demos
        )
        ip = []
        for k in process_sizes:
            ip.append(in_process(sc, choose_demos(sc, k, SEED), queries, seed=k))
            r = ip[-1]
            con.log(
                f"in process, {r['demos']} demonstrations: decide p50"
                f" {r['decide']['p50_us']:.0f} µs, agent p50 {r['agent']['p50_us']:.0f} µs"
            )
    zenoh = []
    for k in zenoh_sizes:
        r = over_zenoh("robot", k, args, con.log)
        if r is not None:
            zenoh.append(r)
    bare = over_zenoh("bare", 0, args, con.log)
    if bare is not None:
        zenoh.append(bare)
    load = watch.stop()

    rows = []
    comparisons = []
    robots = [x for x in zenoh if x["kind"] == "robot"]
    for r in ip:
        z = next((x for x in robots if x["demos"]["per_robot"] == r["demos"]), None)
        zp50 = z["latency"]["p50_ms"] * 1e3 if z else math.nan
        zp99 = z["latency"]["p99_ms"] * 1e3 if z else math.nan
        bp50 = bare["latency"]["p50_ms"] * 1e3 if bare and z else math.nan
        bp99 = bare["latency"]["p99_ms"] * 1e3 if bare and z else math.nan
        if z:
            comparisons.append(
                {
                    "demos": r["demos"],
                    "zenoh_p50_us": zp50,
                    "zenoh_p99_us": zp99,
                    "bare_p50_us": bp50,
                    "bare_p99_us": bp99,
                    "ratio_p50": ratio(zp50, bp50),
                    "ratio_p99": ratio(zp99, bp99),
                    "decisions": z["decisions"],
                    "met_deadline": z["met_deadline"],
                    "deadline_ms": z["deadline_s"] * 1e3,
                    "load_average": z["load_average"],
                }
            )
        rows.append(
            (
                str(r["demos"]),
                fmt(r["decide"]["p50_us"]),
                fmt(r["decide"]["p99_us"]),
                fmt(r["agent"]["p50_us"]),
                fmt(r["agent"]["p99_us"]),
                fmt(zp50),
                fmt(zp99),
                fmt(bp50),
                fmt(bp99),
                fmt_ratio(ratio(zp50, bp50)),
                fmt_ratio(ratio(zp99, bp99)),
                str(z["decisions"]) if z else "",
                f"{z['met_deadline']:.2%}" if z else "",
                f"{z['load_average']['window_start']:.1f}→{z['load_average']['window_end']:.1f}"
                if z
                else "",
                f"{r['autonomous_share']:.0%}",
                f"{r['fit_s']:.2f}",
            )
        )
    deadline = zenoh[0]["deadline_s"] * 1e3 if zenoh else math.nan
    title = (
        f"Decision cycle, observation in → action out, one beacon-homing robot, µs: in"
        f" process (decide alone; RobotAgent.handle), and over zenoh at speed {args.speed:g}"
        f" ({args.duration:.0f} s windows, deadline {deadline:.0f} ms) against the bare"
        " process; ratio = robot / bare"
    )
    columns = (
        *("demos", "decide p50", "decide p99", "agent p50", "agent p99", "zenoh p50"),
        *("zenoh p99", "bare p50", "bare p99", "p50 ratio", "p99 ratio", "decisions"),
        *("met", "load avg", "autonomous", "fit s"),
    )
    con.print(table(title, columns, rows))
    con.print(
        "decide = CBALearner.decide(state); agent = RobotAgent.handle(observation) with a"
        " decision and an action out (MemoryTransport); zenoh = observation arrival → action"
        " arrival at a probe process, robot process with its world and router; bare = the"
        " same without agent and learner; autonomous = the policy's confident share on pool"
        " states; load avg = 1-minute load average at the window's start and end."
    )
    report = {
        "benchmark": "decision",
        "quick": args.quick,
        "command": "python benchmarks/decision_bench.py " + " ".join(sys.argv[1:]),
        "machine": machine,
        "load": load,
        "method": {
            "speed": args.speed,
            "duration_s": args.duration,
            "warmup_s": args.warmup,
            "queries": queries,
            "decide": "CBALearner.decide on pool states, robot's learner factory",
            "agent": "RobotAgent.handle(obs) on MemoryTransport, decisions with an action",
            "zenoh": "scale_bench.run_fleet with 1 robot: probe act arrival - obs arrival",
        },
        "in_process": ip,
        "over_zenoh": zenoh,
        "comparisons": comparisons,
        "learner_bench": learner_curve(),
    }
    con.print(f"wrote {write_json(args.out, report)}")
    if plot_path is not None:
        con.print(f"wrote {plot(report, plot_path)}")


if __name__ == "__main__":
    main()
