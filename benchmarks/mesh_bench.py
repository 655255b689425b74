"""The fleet spread over hosts: N robot processes on H hosts, one zenoh router each.

Each host is a network namespace (``tests/fixtures/netns.py``: a veth link to a bridge,
an address on one backbone LAN, nothing shared but the kernel), so every message between
hosts crosses a real interface and two routers. Layout:

- *hub host*: the hub's router, the world (beacon homing) and the hub with the
  scenario's fast scripted teacher;
- *robot hosts* 1..H: a router that connects to the hub host's router, and N/H robot
  processes (``flexmlfd robot``), zenoh clients of their own host's router, whose fits
  go to that host's own fit pool (``fit_in = "pool"``, one pool per host).

The scenario is world_sim/tasks/beacon/scenarios/beacon3.toml with N robots, own
policies, the beacons' "at" radius widened for m = ceil(N/3) robots per beacon
(``deploy.scaling.variant``, as ``flexmlfd scale`` runs it) and ``stop.max_sim_time`` =
``--window``: the run ends when every robot learned or the window ran out, whichever
comes first.

Measured in the same run:

- *start-up*: from the first robot started to the world running (it waits for every
  robot's liveliness token);
- *teacher load*: requests the hub received, answers, the teacher's busy share, the
  robots' time spent waiting for an answer;
- *request latency across the mesh*: a probe sender on every host sends a beacon
  ``Request`` through the project's path (``Outbox``, ``ZenohTransport``) every
  ``PROBE_PERIOD`` to a receiver on the hub host (``Inbox``, ``Rejections.decode``), in
  a session of its own so that no robot or hub sees it; one-way latency is the
  receiver's ``time.monotonic()`` minus the sender's stamp (one clock: every namespace
  shares the kernel's). The baseline is the hub host's own sender: one router, no mesh;
- *per-host CPU and memory*: every process in a host's namespace (``ip netns pids``,
  the fit pool included), sampled every ``SAMPLE_PERIOD``: CPU share of one core over
  the learning window, RSS peak and mean, RSS per robot.

Needs root (``ip netns``). ``python benchmarks/mesh_bench.py`` runs 100 robots on 4
hosts; ``--robots 20 --hosts 2`` is the reduced form that tests/e2e/test_mesh.py runs,
``--quick`` a 20 s smoke run with 4 robots on 2 hosts.
Writes benchmarks/results/mesh.json and docs/img/performance_mesh.png (``--plot``).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
import tomllib
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
for entry in (REPO, REPO / "benchmarks"):
    if str(entry) not in sys.path:
        sys.path.insert(0, str(entry))

import numpy as np  # noqa: E402
import psutil  # noqa: E402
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

from deploy.scaling import variant  # noqa: E402
from protocol.channel import Outbox, Rejections  # noqa: E402
from protocol.keys import Keys  # noqa: E402
from protocol.messages import Request  # noqa: E402
from protocol.runtime import stop_on_signals  # noqa: E402
from protocol.scenario import load_scenario  # noqa: E402
from protocol.session import SessionConfig  # noqa: E402
from protocol.transport import Inbox, ZenohTransport  # noqa: E402
from robot_agent.fit_pool import POOL_ENV  # noqa: E402
from tests.fixtures.netns import Host, Lab, NetnsError, ip  # noqa: E402
from tests.fixtures.processes import wait_until  # noqa: E402

RESULTS = RESULTS_DIR / "mesh.json"
PLOT = REPO / "docs/img/performance_mesh.png"
BASE = REPO / "world_sim/tasks/beacon/scenarios/beacon3.toml"
ZENOH = REPO / "deploy/zenoh"
FLEXMLFD = Path(sys.executable).parent / "flexmlfd"
PORT = 7447  # each host is its own namespace: the default port never clashes
SUBNET = "10.78.0"
PROBE_PERIOD = 0.05  # seconds between probe requests from one host
PROBE_WARMUP = 20  # first samples per sender left out (session and route set-up)
CDF_POINTS = 101  # quantiles of each sender's latency kept for the plot
SAMPLE_PERIOD = 2.0  # seconds between CPU and memory samples of every host
HUB_HOST = "hub"
SIGNALLED = ("hub", "probe-recv")  # the processes this script may stop with SIGINT
STOPPED_BY_SIGINT = (130, -signal.SIGINT)  # their exit codes when it did
FEATURES = ("d1", "d2", "d3", "a1", "a2", "a3", "mybeacon", "n1", "n2", "n3")
ACTIONS = ("Forward", "Left", "Right", "Search", "Stop")


# -- probe processes -------------------------------------------------------------------------


def _probe_network(args: argparse.Namespace) -> SessionConfig:
    return SessionConfig(
        session=args.session, mode="client", connect=(args.endpoint,), multicast=False
    )


def run_sender(args: argparse.Namespace) -> None:
    """A beacon robot's request through the project's path, every PROBE_PERIOD."""
    stop = stop_on_signals()
    keys = Keys(args.session)
    with ZenohTransport(_probe_network(args)) as transport:
        out = Outbox(transport, args.name, time.monotonic)
        i = 0
        while not stop.wait(PROBE_PERIOD):
            i += 1
            state = (812.0 + i % 9, 4000.0, 1530.5, 0.21, 1.8, -0.33, -1.0, 1.0, 0.0, 2.0)
            msg = Request(i, True, "low_confidence", FEATURES, state, ACTIONS, "Left", 0.41, i)
            out.send(keys.request(args.name), msg)


def run_receiver(args: argparse.Namespace) -> None:
    """One-way latency per sender until SIGINT, then the samples as JSON in --result."""
    stop = stop_on_signals()
    keys = Keys(args.session)
    inbox = Inbox()
    rejections = Rejections("mesh probe")
    latency: dict[str, list[float]] = defaultdict(list)
    with ZenohTransport(_probe_network(args)) as transport:
        handle = transport.subscribe(keys.all_robots("request"), inbox.push)
        while not stop.is_set():
            item = inbox.get(timeout=0.1)
            if item is None:
                continue
            key, payload = item
            parsed = rejections.parse(keys, key)
            env = rejections.decode(key, payload, Request) if parsed else None
            if env is not None and env.seq > PROBE_WARMUP:
                latency[parsed.owner].append(time.monotonic() - env.time)
        handle.close()
    Path(args.result).write_text(json.dumps({"latency": latency, "rejected": rejections.count}))


# -- the fleet -------------------------------------------------------------------------------


@dataclass(frozen=True)
class MeshConfig:
    robots: int = 100
    hosts: int = 4
    window: float = 600.0  # simulated seconds of learning at most
    speed: float = 1.0
    teachers: int = 1  # the hub's scripted teacher, and teachers - 1 attached ones
    out: Path = RESULTS
    work: Path = Path("/tmp/flexmlfd-mesh")

    def __post_init__(self) -> None:
        if self.hosts < 1 or self.robots < self.hosts:
            raise SystemExit(f"need robots >= hosts >= 1, got {self.robots} and {self.hosts}")
        if self.window <= 0 or self.speed <= 0 or self.teachers < 1:
            raise SystemExit("window and speed must be > 0, teachers >= 1")


def write_scenario(cfg: MeshConfig, session: str) -> Path:
    import tomli_w

    data = variant(tomllib.loads(BASE.read_text()), cfg.robots, "synchronous", "", cfg.window)
    data.update(name=f"mesh{cfg.robots}", session=session, speed=cfg.speed)
    data["data_dir"] = str(cfg.work / "data")
    (robots,) = data["robots"]
    robots["learner"] = {**robots.get("learner", {}), "fit_in": "pool"}
    path = cfg.work / "scenario.toml"
    path.write_text(tomli_w.dumps(data))
    return path


class HostWatch:
    """CPU seconds and RSS of every process in each host's namespace, sampled in a thread.

    A process's CPU counts up to its last sample: one that exits keeps what it used."""

    def __init__(self, hosts: dict[str, Host], skip: set[int]) -> None:
        self.hosts, self.skip = hosts, skip
        self.samples: list[dict[str, Any]] = []
        self._cpu: dict[str, dict[int, float]] = {name: {} for name in hosts}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="host-watch", daemon=True)
        self.t0 = time.monotonic()  # samples' times count from here

    def start(self) -> HostWatch:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def _loop(self) -> None:
        while True:
            self.sample(time.monotonic() - self.t0)
            if self._stop.wait(SAMPLE_PERIOD):
                return

    def sample(self, t: float) -> None:
        row: dict[str, Any] = {"t": t}
        for name, host in self.hosts.items():
            try:
                pids = [int(p) for p in ip("netns", "pids", host.ns).split()]
                pids = [p for p in pids if p not in self.skip]
            except NetnsError:  # the namespace went away at the end
                continue
            rss = 0.0
            for pid in pids:
                stat = _proc_stat(pid)
                if stat is not None:
                    self._cpu[name][pid] = stat[0]
                    rss += stat[1]
            row[name] = {"procs": len(pids), "rss_mb": rss, "cpu_s": sum(self._cpu[name].values())}
        self.samples.append(row)


def _proc_stat(pid: int) -> tuple[float, float] | None:
    """(CPU seconds, RSS in MB) of a process, None if it is gone."""
    try:
        proc = psutil.Process(pid)
        with proc.oneshot():
            cpu = proc.cpu_times()
            return cpu.user + cpu.system, proc.memory_info().rss / 2**20
    except psutil.Error:
        return None


def _log(logs: Path, name: str) -> str:
    path = logs / f"{name}.log"
    return path.read_text(errors="replace") if path.exists() else ""


def run_mesh(cfg: MeshConfig, say=print) -> dict[str, Any]:
    """One run of the layout in the module docstring; the report as a dict."""
    shutil.rmtree(cfg.work, ignore_errors=True)
    logs = cfg.work / "logs"
    logs.mkdir(parents=True)
    session = f"mesh{cfg.robots}"
    scenario_path = write_scenario(cfg, session)
    sc = load_scenario(scenario_path)
    rids = list(sc.robot_ids)
    summary_path = cfg.work / "summary.json"
    probe_path = cfg.work / "probe.json"
    names = [f"host-{k + 1}" for k in range(cfg.hosts)]
    placement = {name: rids[k :: cfg.hosts] for k, name in enumerate(names)}

    with Lab() as lab:
        lab.lan("backbone", SUBNET)
        hub_host = lab.host(HUB_HOST, "backbone")
        hosts = {HUB_HOST: hub_host} | {name: lab.host(name, "backbone") for name in names}
        procs: dict[str, subprocess.Popen] = {}

        def start(name: str, host: Host, *argv: str, env: str = "") -> subprocess.Popen:
            cmd = (["env", env] if env else []) + list(argv)
            procs[name] = host.popen(name, *cmd, log=logs / f"{name}.log", cwd=REPO)
            return procs[name]

        def router(name: str, host: Host, connect: str = "") -> None:
            args = ["router", "--zenoh-config", str(ZENOH / "mesh/router-2.json5")]
            args += ["--no-multicast", "--listen", f"tcp/{host.ip}:{PORT}"]
            args += ["--connect", connect] if connect else []
            start(name, host, str(FLEXMLFD), *args)
            if not wait_until(lambda: host.can_connect(host.ip, PORT), 30, 0.2):
                raise RuntimeError(f"{name} does not listen:\n{_log(logs, name)}")

        def client(name: str, host: Host, command: str, *args: str, env: str = "") -> None:
            net = ["--mode", "client", "--connect", f"tcp/{host.ip}:{PORT}", "--no-multicast"]
            net += ["--zenoh-config", str(ZENOH / "client.json5"), "--wait", "60"]
            start(name, host, str(FLEXMLFD), command, str(scenario_path), *net, *args, env=env)

        def probe(name: str, host: Host, role: str, *args: str) -> None:
            argv = [sys.executable, str(Path(__file__).resolve()), "--role", role]
            argv += ["--session", f"{session}-probe", "--endpoint", f"tcp/{host.ip}:{PORT}"]
            start(name, host, *argv, *args)

        router("router-hub", hub_host)
        for name in names:
            router(f"router-{name}", hosts[name], connect=f"tcp/{hub_host.ip}:{PORT}")
        probe("probe-recv", hub_host, "recv", "--result", str(probe_path))
        for name, host in hosts.items():
            probe(f"probe-{name}", host, "send", "--name", name)
        # the probes are the benchmark's, not the fleet's: their CPU and memory are left out
        watch = HostWatch(hosts, skip={p.pid for n, p in procs.items() if n.startswith("probe")})
        watch.start()

        say(f"starting {cfg.robots} robots on {cfg.hosts} hosts")
        t0 = time.monotonic()
        for name in names:
            pool = f"{POOL_ENV}={cfg.work / f'pool-{name}.sock'}"
            for rid in placement[name]:
                client(f"robot-{rid}", hosts[name], "robot", "--id", rid, env=pool)
        client("hub", hub_host, "hub", "--quiet", "--summary", str(summary_path))
        for i in range(2, cfg.teachers + 1):
            seed = ("--teacher-seed", str(i))
            client(f"teacher-t{i}", hub_host, "teacher", "--name", f"t{i}", *seed)
        client("world", hub_host, "world")
        started = wait_until(lambda: "running at speed" in _log(logs, "world"), 300, 0.2)
        ready_s = time.monotonic() - t0
        if not started:
            raise RuntimeError(f"the world never started:\n{_log(logs, 'world')[-2000:]}")
        say(f"all robots ready in {ready_s:.1f} s; learning for at most {cfg.window:g} sim s")
        window_t0 = time.monotonic()

        # the hub ends the run when every robot learned and was evaluated; the world
        # when the window is over (the hub then stops on a signal, writing its summary)
        def over() -> bool:
            return procs["hub"].poll() is not None or procs["world"].poll() is not None

        finished = wait_until(over, 3 * cfg.window / cfg.speed + 300, 1.0)
        window_s = time.monotonic() - window_t0
        hub_stopped_itself = wait_until(lambda: procs["hub"].poll() is not None, 10, 0.2)
        if not hub_stopped_itself:
            procs["hub"].send_signal(signal.SIGINT)
            procs["hub"].wait(60)
        watch.stop()
        tx = {name: sum(host.tx_bytes().values()) for name, host in hosts.items()}
        procs["probe-recv"].send_signal(signal.SIGINT)
        procs["probe-recv"].wait(30)
        died = {n: p.returncode for n, p in procs.items() if p.poll() not in (None, 0)}
        died = {n: rc for n, rc in died.items() if not (n in SIGNALLED and rc in STOPPED_BY_SIGINT)}
        tracebacks = sorted(name for name in procs if "Traceback" in _log(logs, name))
        stopped_at = re.search(r"world stopped at t=([0-9.]+)", _log(logs, "world"))
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    probe_data = json.loads(probe_path.read_text()) if probe_path.exists() else {"latency": {}}
    return report_of(
        cfg,
        summary,
        probe_data,
        watch.samples,
        placement,
        ready_s,
        window_s,
        finished,
        tx,
        died,
        tracebacks,
        window_t0 - watch.t0,
    ) | {
        "hub_stopped_itself": hub_stopped_itself,
        "world_stopped_at": float(stopped_at[1]) if stopped_at else None,
    }


def _host_figures(
    samples: list[dict[str, Any]], name: str, robots: int, t_from: float
) -> dict[str, Any]:
    rows = [s[name] | {"t": s["t"]} for s in samples if name in s]
    during = [r for r in rows if r["t"] >= t_from] or rows
    cpu = (during[-1]["cpu_s"] - during[0]["cpu_s"]) / max(1e-9, during[-1]["t"] - during[0]["t"])
    rss = [r["rss_mb"] for r in during]
    return {
        "robots": robots,
        "procs_max": max(r["procs"] for r in rows),
        "cpu_share": cpu,  # of one core, over the learning window
        "rss_peak_mb": max(rss),
        "rss_mean_mb": statistics.fmean(rss),
        "rss_per_robot_mb": max(rss) / robots if robots else None,
    }


def report_of(
    cfg: MeshConfig,
    summary: dict[str, Any],
    probe_data: dict[str, Any],
    samples: list[dict[str, Any]],
    placement: dict[str, list[str]],
    ready_s: float,
    window_s: float,
    finished: bool,
    tx: dict[str, int],
    died: dict[str, int],
    tracebacks: list[str],
    window_from: float,
) -> dict[str, Any]:
    robots = summary.get("robots", {})
    host_of = {rid: host for host, ids in placement.items() for rid in ids}
    teachers = summary.get("teachers", {})
    demos = [r["demonstrations"] + r["corrections"] for r in robots.values()]
    requests = sum(r["requests"] for r in robots.values())
    sim_time = summary.get("sim_time", 0.0)
    latency = {}
    for sender, values in probe_data["latency"].items():
        cdf = np.quantile(np.asarray(values) * 1e3, np.linspace(0, 1, CDF_POINTS)) if values else []
        latency[sender] = percentiles(values, "ms") | {"cdf_ms": list(map(float, cdf))}
    baseline = latency.get(HUB_HOST, {})
    for sender, stats in latency.items():
        if baseline and sender != HUB_HOST:
            stats["p50_ratio"] = ratio(stats["p50_ms"], baseline["p50_ms"])
            stats["p99_ratio"] = ratio(stats["p99_ms"], baseline["p99_ms"])
    per_host_robots = {host: len(ids) for host, ids in placement.items()} | {HUB_HOST: 0}
    hosts = {
        name: _host_figures(samples, name, per_host_robots[name], window_from)
        | {"tx_bytes": tx.get(name, 0)}
        for name in per_host_robots
    }
    for name, figures in hosts.items():
        ids = placement.get(name, [])
        figures["learned"] = sum(robots.get(r, {}).get("learned", False) for r in ids)
        figures["demos"] = sum(robots[r]["demonstrations"] for r in ids if r in robots)
    lost = {
        rid: (r["demonstrations"], r["robot_reported_demos"])
        for rid, r in robots.items()
        if r["demonstrations"] != r["robot_reported_demos"]
    }
    return {
        "machine": machine_info(),
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(cfg).items()},
        "ready_s": ready_s,
        "window_from_s": window_from,
        "window_wall_s": window_s,
        "ended_in_time": finished,
        "phase": summary.get("phase"),
        "sim_time": sim_time,
        "robots_online": len(robots),
        "robots_learned": sum(r["learned"] for r in robots.values()),
        "learning_time": summary.get("learning_time"),
        "demos_total": sum(demos),
        "demos_per_robot": statistics.fmean(demos) if demos else None,
        "requests_total": requests,
        "requests_per_wall_s": requests / window_s if window_s else None,
        "teachers": teachers,
        "answers": sum(t.get("answers", 0) for t in teachers.values()),
        "corrections": sum(t.get("corrections", 0) for t in teachers.values()),
        "waiting_share": (
            statistics.fmean(r.get("waiting_time", 0.0) for r in robots.values()) / sim_time
            if robots and sim_time
            else None
        ),
        "demos_not_stored": lost,
        "rejected": sum(r["rejected"] for r in robots.values()) + summary.get("hub_rejected", 0),
        "latency": latency,
        "probe_rejected": probe_data.get("rejected", 0),
        "hosts": hosts,
        "host_of": host_of,
        "samples": samples,
        "died": died,
        "tracebacks": tracebacks,
    }


# -- output ----------------------------------------------------------------------------------


def print_report(report: dict[str, Any]) -> None:
    con = console()
    busy = [t.get("busy_share", 0.0) for t in report["teachers"].values()] or [0.0]
    con.print(
        f"{report['robots_online']} robots online, {report['robots_learned']} learned; "
        f"ready in {report['ready_s']:.1f} s; {report['sim_time']:.0f} sim s in "
        f"{report['window_wall_s']:.0f} wall s (phase {report['phase']})"
    )
    con.print(
        f"teacher: {report['requests_total']} requests "
        f"({fmt(report['requests_per_wall_s'] or 0, 1)}/s), {report['answers']} answers, "
        f"{report['corrections']} corrections, {len(busy)} teacher(s) busy "
        f"{', '.join(fmt(100 * b) for b in busy)} %; "
        f"robots waiting {fmt(100 * (report['waiting_share'] or 0))} % of the time; "
        f"{fmt(report['demos_per_robot'] or 0, 1)} demonstrations per robot"
    )
    rows = [
        (
            sender,
            str(s["n"]),
            fmt(s["p50_ms"], 2),
            fmt(s["p99_ms"], 2),
            fmt_ratio(s["p50_ratio"]) if "p50_ratio" in s else "baseline",
            fmt_ratio(s["p99_ratio"]) if "p99_ratio" in s else "baseline",
        )
        for sender, s in sorted(report["latency"].items())
    ]
    con.print(
        table(
            "request latency to the hub host (one way)",
            ["from", "samples", "p50 ms", "p99 ms", "p50 vs one router", "p99 vs one router"],
            rows,
        )
    )
    rows = [
        (
            name,
            str(h["robots"]),
            str(h["learned"]),
            str(h["procs_max"]),
            fmt(100 * h["cpu_share"], 1),
            fmt(h["rss_peak_mb"]),
            fmt(h["rss_per_robot_mb"], 1) if h["rss_per_robot_mb"] else "—",
            fmt(h["tx_bytes"] / 1e6, 1),
        )
        for name, h in report["hosts"].items()
    ]
    con.print(
        table(
            "per host, over the learning window",
            [
                "host",
                "robots",
                "learned",
                "processes",
                "CPU % of a core",
                "RSS peak MB",
                "RSS per robot MB",
                "sent MB",
            ],
            rows,
        )
    )


def plot(report: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_cpu, ax_rss, ax_lat) = plt.subplots(1, 3, figsize=(15, 4.2))
    samples = report["samples"]
    color = {name: f"C{i}" for i, name in enumerate(report["hosts"])}
    for ax in (ax_cpu, ax_rss):
        ax.axvline(report["window_from_s"], color="grey", lw=0.8, ls=":")
    for name in report["hosts"]:
        rows = [(s["t"], s[name]) for s in samples if name in s]
        t = np.array([r[0] for r in rows])
        cpu = np.array([r[1]["cpu_s"] for r in rows])
        rss = np.array([r[1]["rss_mb"] for r in rows])
        if len(t) > 1:
            ax_cpu.plot(t[1:], 100 * np.diff(cpu) / np.diff(t), color=color[name], label=name)
        ax_rss.plot(t, rss, color=color[name], label=name)
    ax_cpu.set(xlabel="wall s (dotted: the world starts)", ylabel="CPU, % of one core")
    ax_cpu.set_title("CPU per host (all its processes)")
    ax_rss.set(xlabel="wall s", ylabel="RSS, MB", title="memory per host (all processes)")
    ax_cpu.legend(fontsize=8)
    lat = report["latency"]
    for sender, stats in lat.items():
        label = sender + (" (one router)" if sender == HUB_HOST else "")
        quantiles = np.linspace(0, 1, len(stats["cdf_ms"]))
        ax_lat.plot(stats["cdf_ms"], quantiles, color=color.get(sender), label=label)
    ax_lat.set(
        xscale="log",
        xlabel="one-way latency, ms",
        ylabel="share of requests",
        title="request → hub host across the mesh",
    )
    ax_lat.legend(fontsize=8)
    fig.suptitle(
        f"{report['robots_online']} robots on {len(report['hosts']) - 1} hosts, "
        f"one router each; {report['robots_learned']} learned"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 robots on 2 hosts for 20 s")
    parser.add_argument("--robots", type=int, default=100)
    parser.add_argument("--hosts", type=int, default=4, help="robot hosts (the hub has its own)")
    parser.add_argument("--window", type=float, default=600.0, help="simulated seconds at most")
    parser.add_argument("--speed", type=float, default=1.0, help="simulation speed factor")
    parser.add_argument("--teachers", type=int, default=1, help="scripted teachers")
    parser.add_argument("--work", type=Path, default=Path("/tmp/flexmlfd-mesh"))
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON result file")
    parser.add_argument("--plot", type=Path, default=None, help=f"a figure, e.g. {PLOT}")
    parser.add_argument("--role", choices=("main", "send", "recv"), default="main")
    parser.add_argument("--session", default="")
    parser.add_argument("--endpoint", default="")
    parser.add_argument("--name", default="")
    parser.add_argument("--result", default="")
    args = parser.parse_args()
    if args.role == "send":
        return run_sender(args)
    if args.role == "recv":
        return run_receiver(args)
    if args.quick:
        args.robots, args.hosts, args.window = 4, 2, 20.0
    cfg = MeshConfig(
        args.robots, args.hosts, args.window, args.speed, args.teachers, args.out, args.work
    )
    report = run_mesh(cfg, say=lambda m: console().print(m))
    print_report(report)
    write_json(args.out, report)
    if args.plot:
        plot(report, args.plot)


if __name__ == "__main__":
    main()
