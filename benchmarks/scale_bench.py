"""How many robot processes one machine runs in real time: beacon homing, deadlines, memory.

For each robot count N a whole session runs as separate OS processes, as ``flexmlfd up``
starts them: the project's router (``flexmlfd router``, ``tcp/127.0.0.1:<port>``,
multicast off), the world (``flexmlfd world``, kind beacon) and N robots (``flexmlfd
robot``), all zenoh clients of the router (``--zenoh-mode``), from a per-N variant of
world_sim/tasks/beacon/scenarios/beacon3.toml (``count = N``, speed 1.0, learners with ``fit_in =
"pool"``: one fitting process for the fleet, its memory counted per robot; episodes of
``EPISODE_TIMEOUT`` = 30 s instead of 120 s; no hub, unless ``--teach`` starts one with
the scenario's scripted teacher, so that robots ask, are answered and re-learn during
the window). Before a
robot starts, its SQLite store is filled with demonstrations (``DemoStore.add``): states
from the beacon world run in this process with N robots driven by the oracle
(``world_sim.tasks.beacon.oracle:beacon_homing``, with a few random actions for variety),
each labelled by the oracle (see ``choose_demos`` for how the samples are chosen). A
robot reloads them at start and fits (``RobotAgent._restore``),
so it decides on its own; one that is not confident opens a request and, with no hub,
waits (re-deciding on every observation): those are counted apart.

A probe process (a zenoh peer on the same router) subscribes to ``robot/*/obs``,
``robot/*/act``, ``robot/*/act/done``, ``robot/*/request`` and ``robot/*/status`` and
stamps every sample with ``time.monotonic()`` in the zenoh callback. A decision's latency
is the arrival of the action command minus the arrival of the observation it was taken
on (``ActionCommand.obs_seq`` is that observation's envelope ``seq``): observation in →
action out, seen from outside the robot (the action crosses one zenoh hop more than the
observation; an action that reaches the probe before its observation does gives a
negative latency). A deadline is met when that is within the scenario's decision period
(the world's ``obs_period``, 0.25 s: the next observation is due then); the stricter
100 ms bound is reported beside it. The world is in real time when the simulated time of
the observations advances at the wall clock's pace (real-time factor ≥ 0.98). A robot
count *holds* when ≥ 99 % of deadlines are met in real time and no process died.

Also measured, because it turned out to matter: a robot decides on the first observation
taken after its last action ended (the world sends one right after ``act/done``); when
it decides on a later one, it lost time before the decision that the latency above does
not show. The *first-obs* latency runs from the first observation it could have used;
its met share is the stricter verdict (``holds_first_obs``).

Memory per robot process: RSS, and USS and PSS from psutil's ``memory_full_info`` (RSS
counts the shared library pages of numpy, scikit-learn and zenoh in full in every
process; PSS shares them out; USS is what stopping the process would free).

Baseline, in the same run for each N: N bare processes (``--role bare``) with the robot's
shape minus the agent and the learner: a zenoh session on the same router, the robot's
liveliness token, subscriptions to its obs and act/done through ``ZenohTransport`` and an
``Inbox`` drained on the main thread, the project's codec, and a fixed action (Forward)
sent on the first observation after each action ended. So the cost of the agent and the
learner shows as a ratio (latency, CPU and memory).

Run ``python benchmarks/scale_bench.py`` (``--quick``: 2 robots for 5 s). Prints rich
tables and writes benchmarks/results/scale.json and docs/img/performance_scale.png;
``--profile`` also records one robot and the world with py-spy at the largest N.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from protocol.channel import Outbox, Rejections  # noqa: E402
from protocol.keys import KeyKind, Keys  # noqa: E402
from protocol.messages import ActionCommand, ActionDone, Observation  # noqa: E402
from protocol.runtime import stop_on_signals  # noqa: E402
from protocol.session import SessionConfig  # noqa: E402
from protocol.transport import Inbox, ZenohTransport  # noqa: E402

BARE_ACTION = "Forward"


def network(args: argparse.Namespace) -> SessionConfig:
    """A benchmark child's zenoh session, as the scenario's network gives the robots:
    the run's router on loopback, multicast off."""
    return SessionConfig(
        session=args.session, mode=args.zenoh_mode, connect=(args.endpoint,), multicast=False
    )


# -- bare robot process ----------------------------------------------------------------------


def run_bare(args: argparse.Namespace) -> None:
    """A robot process without the agent: obs in, a fixed action out (see the docstring).

    It runs before this module imports anything heavier than the protocol (numpy, rich,
    scikit-learn through robot_agent), so its memory is the floor a robot is compared to."""
    stop = stop_on_signals()
    keys = Keys(args.session)
    rid = args.id
    inbox = Inbox()
    acting = False
    done_time = -math.inf
    decision = 0
    now = 0.0
    rejections = Rejections(f"bare {rid}")
    with ZenohTransport(network(args)) as transport:
        out = Outbox(transport, rid, lambda: now)
        handles = [transport.subscribe(k, inbox.push) for k in (keys.obs(rid), keys.act_done(rid))]
        handles.append(transport.declare_token(keys.robot_token(rid)))
        while not stop.is_set():
            item = inbox.get(timeout=0.1)
            if item is None:
                continue
            key, payload = item
            parsed = rejections.parse(keys, key)
            if parsed is None:
                continue
            if parsed.kind is KeyKind.ACT_DONE:
                env = rejections.decode(key, payload, ActionDone)
                if env is not None:
                    acting, done_time, now = False, env.time, max(now, env.time)
                continue
            env = rejections.decode(key, payload, Observation)
            if env is None:
                continue
            now = max(now, env.time)
            if not acting and env.time >= done_time:
                decision += 1
                acting = True
                out.send(keys.act(rid), ActionCommand(BARE_ACTION, decision, "autonomous", env.seq))
        for h in handles:
            h.close()


def child_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of the child roles (probe and bare); the orchestrator passes them."""
    parser.add_argument("--role", choices=("main", "probe", "bare"), default="main")
    parser.add_argument("--session", default="")
    parser.add_argument("--endpoint", default="")
    parser.add_argument("--id", default="")
    parser.add_argument("--expect", type=int, default=0, help="robots the probe waits for")
    parser.add_argument("--startup-timeout", type=float, default=120.0)
    parser.add_argument(
        "--zenoh-mode",
        choices=("peer", "client"),
        default="client",
        help="zenoh mode of every process but the router (the scenario's default: client)",
    )


if __name__ == "__main__" and sys.argv[1:3] == ["--role", "bare"]:
    bare_parser = argparse.ArgumentParser()
    child_arguments(bare_parser)
    run_bare(bare_parser.parse_args())
    sys.exit(0)

# the orchestrator and the probe (never the bare baseline) from here on
import contextlib  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import queue  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
from collections import Counter, defaultdict  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from concurrent.futures import ThreadPoolExecutor  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (  # noqa: E402
    RESULTS_DIR,
    Children,
    LoadWatch,
    console,
    fmt,
    fmt_ratio,
    free_port,
    machine_info,
    percentiles,
    process_cpu_s,
    ratio,
    report_child,
    send_line,
    session_name,
    signal_ready,
    table,
    write_json,
)

from protocol.errors import FlexmlfdError  # noqa: E402
from protocol.messages import Request, Status  # noqa: E402
from protocol.scenario import Scenario, load_scenario  # noqa: E402
from robot_agent.fit_pool import POOL_ENV  # noqa: E402
from robot_agent.node import RobotConfig, make_learner_factory  # noqa: E402
from robot_agent.store import DemoStore  # noqa: E402
from world_sim.tasks.beacon.oracle import beacon_homing  # noqa: E402
from world_sim.tasks.beacon.world import ACTIONS, BEACON_IDS, BeaconParams, BeaconWorld  # noqa: E402

RESULTS = RESULTS_DIR / "scale.json"
PLOT = REPO / "docs" / "img" / "performance_scale.png"
BASE_SCENARIO = REPO / "world_sim/tasks/beacon/scenarios/beacon3.toml"
DEADLINE_MET_TARGET = 0.99
STRICT_BOUND_S = 0.100
REAL_TIME_MIN = 0.98  # real-time factor the world must keep
EXPLORE = 0.1  # share of random actions while generating demonstration states
CANDIDATES = 8  # demonstration samples tried per robot count (see choose_demos)
#: Simulated seconds before an episode ends unsolved and the robots start again in the
#: middle (beacon3.toml: 120). Shorter, so that a robot stuck waiting on a request (no hub
#: answers) is moved and decides again within a measurement window.
EPISODE_TIMEOUT = 30.0
KINDS = ("robot", "bare")
PROFILE_RATE = 100  # py-spy samples per second
PROFILED = 3  # robot processes sampled with py-spy (merged)
RSS_TARGET_MB = 100  # per robot, its fitting included (issue: half the memory per robot)
STARTUP_TARGET_S = 20.0  # 50 robots ready
ROBOTS_TARGET = 50


# -- the scenario and its demonstrations -----------------------------------------------------


def write_scenario(
    path: Path,
    n: int,
    session: str,
    data_dir: Path,
    endpoint: str,
    speed: float,
    mode: str = "client",
    episode_timeout: float = 0.0,
    fit_in: str = "pool",
) -> Scenario:
    """beacon3.toml with N robots, this run's session, data directory and router, at
    ``speed``, every learner fitting where ``fit_in`` says, and no end before the run is
    stopped; ``episode_timeout`` (simulated seconds) replaces the scenario's unless 0."""
    import tomli_w

    data = tomllib.loads(BASE_SCENARIO.read_text())
    data.update(name=f"scale{n}", session=session, speed=speed, data_dir=str(data_dir))
    data["network"] = {
        "router": True,
        "router_listen": endpoint,
        "multicast": False,
        "mode": mode,
    }
    (robots,) = data["robots"]
    robots["count"] = n
    robots["learner"] = {**robots.get("learner", {}), "fit_in": fit_in}
    data["stop"] = {**data.get("stop", {}), "max_sim_time": 1e6}
    if episode_timeout:
        world = data.setdefault("world", {})
        world["params"] = {**world.get("params", {}), "episode_timeout": episode_timeout}
    path.write_text(tomli_w.dumps(data))
    return load_scenario(path)


def demo_pool(scenario: Scenario, decisions: int, seed: int) -> tuple[np.ndarray, list[str]]:
    """States and the oracle's labels from the beacon world with the scenario's robots,
    each robot driven by the oracle (``EXPLORE`` random actions), at every decision a
    robot would take: ``decisions`` in all, in the robots' state-vector order."""
    ids = scenario.robot_ids
    world = BeaconWorld(BeaconParams(seed=seed, **dict(scenario.world.params)), ids)
    rng = np.random.default_rng(seed)
    names = scenario.state_names(ids[0])  # identical robots: one order for all
    states: list[tuple[float, ...]] = []
    labels: list[str] = []
    while len(labels) < decisions:
        for rid in ids:
            if world.is_busy(rid):
                continue
            truth = world.truth(rid)
            values = dict(world.observe(rid))
            mine = truth["mybeacon"]
            for b in BEACON_IDS:  # teammates at beacon b: everyone there but this robot
                values[f"n{b}"] = float(truth["occupancy"][str(b)] - (mine == b))
            answer = beacon_homing(rid, truth, values)  # an action, or acceptable ones
            action = answer if isinstance(answer, str) else answer[0]  # the one demonstrated
            states.append(tuple(float(values[f]) for f in names))
            labels.append(action)
            if rng.random() < EXPLORE:
                action = ACTIONS[int(rng.integers(len(ACTIONS)))]
            world.start_action(rid, action)
        world.step()
    return np.array(states), labels


@dataclass(frozen=True)
class DemoChoice:
    """Demonstration samples for a scenario's robots, taken from one pool of states."""

    pool_x: np.ndarray
    pool_y: list[str]
    kept: list[tuple[float, np.ndarray]]  # (autonomous share, pool indices), best first
    info: dict[str, Any]

    def for_robot(self, i: int) -> tuple[np.ndarray, list[str]]:
        chosen = self.kept[i % len(self.kept)][1]
        return self.pool_x[chosen], [self.pool_y[j] for j in chosen]


def choose_demos(
    scenario: Scenario, per_robot: int, seed: int, candidates: int = CANDIDATES
) -> DemoChoice:
    """``per_robot`` demonstrations for each robot, sampled from a pool of the scenario's
    states (deterministic for a seed).

    CBA's thresholds come from the data, and on beacon homing's noisy bearings how often
    a policy is confident varies a lot from one random sample to the next (from 0.2 to
    0.95 of the pool's states); a robot that is not confident waits, and with no hub it
    may wait for good, which takes it out of the measurement. So ``candidates`` samples
    are fitted here with the robot's own learner, each scored by its autonomous share on
    other pool states, and the robots get the better half, round robin."""
    ids = scenario.robot_ids
    t0 = time.perf_counter()
    pool_x, pool_y = demo_pool(scenario, max(3 * per_robot, 2000), seed)
    generated = time.perf_counter() - t0
    rng = np.random.default_rng(seed + 1)
    size = min(per_robot, len(pool_y))
    make = make_learner_factory(RobotConfig(scenario, ids[0], scenario.network_config()))
    test = rng.choice(len(pool_y), min(400, len(pool_y)), replace=False)
    scored = []
    for _ in range(max(1, candidates)):
        chosen = rng.choice(len(pool_y), size=size, replace=False)
        try:
            learner = make().fit(pool_x[chosen], [pool_y[j] for j in chosen])
        except ValueError:  # a sample with a single action: no policy
            continue
        autonomy = float(np.mean([learner.decide(pool_x[j]).autonomous for j in test]))
        scored.append((autonomy, chosen))
    if not scored:
        raise RuntimeError("no demonstration sample gives a policy")
    scored.sort(key=lambda c: -c[0])
    kept = scored[: max(1, (len(scored) + 1) // 2)]
    info = {
        "per_robot": size,
        "pool": len(pool_y),
        "pool_actions": dict(Counter(pool_y)),
        "candidate_autonomy": [a for a, _ in scored],
        "kept_autonomy": [a for a, _ in kept],
        "generate_s": generated,
        "select_s": time.perf_counter() - t0 - generated,
    }
    return DemoChoice(pool_x, pool_y, kept, info)


def prefill(scenario: Scenario, per_robot: int, seed: int) -> dict[str, Any]:
    """Write each robot's demonstrations (``choose_demos``) into its store, at the
    database path the robot process opens, before the robot starts."""
    choice = choose_demos(scenario, per_robot, seed)
    ids = scenario.robot_ids
    t0 = time.perf_counter()

    def fill(i: int) -> Counter[str]:
        rid = ids[i]
        X, y = choice.for_robot(i)
        store = DemoStore(scenario.data_path / f"robot-{rid}.sqlite", scenario.state_names(rid))
        try:
            for k, (x, action) in enumerate(zip(X, y, strict=True)):
                store.add(f"bench-{rid}-{k}", "request", action, tuple(x), 0.0, k + 1)
        finally:
            store.close()
        return Counter(y)

    with ThreadPoolExecutor(8) as pool:  # sqlite releases the GIL while it syncs
        counts = list(pool.map(fill, range(len(ids))))
    return {
        **choice.info,
        "stored_actions": dict(sum(counts, Counter())),
        "write_s": time.perf_counter() - t0,
    }


# -- probe process ---------------------------------------------------------------------------


@dataclass
class RobotTrace:
    """What the probe knows of one robot: recent observations and its last action's end."""

    obs: dict[int, tuple[float, float]] = field(default_factory=dict)  # seq: arrival, sim t
    done_time: float = -math.inf  # sim time of the last act/done
    asked_since_done: bool = False  # a request was opened after it
    pending: dict[int, tuple[float, bool]] = field(default_factory=dict)  # obs not seen yet

    def decision(self, t_act: float, obs_seq: int, waited: bool) -> tuple[float, float, bool]:
        """(latency from the named observation, from the first usable one, skipped one).

        Usable: taken at or after the last action's end; after a wait (a request was
        open, so the robot re-decided on every observation) only the named one counts."""
        first = obs_seq
        if not waited:
            usable = [s for s, (_, st) in self.obs.items() if st >= self.done_time]
            first = min(usable, default=obs_seq)
        return (t_act - self.obs[obs_seq][0], t_act - self.obs[first][0], first < obs_seq)


def run_probe(args: argparse.Namespace) -> None:
    """Stamp every sample on arrival (zenoh callback → queue → this thread); report every
    decision's latencies, requests, modes and the world's pace as one JSON line."""
    keys = Keys(args.session)
    samples: queue.Queue[tuple[float, str, bytes]] = queue.Queue()
    clock = time.monotonic
    phase = {"window": False, "stop": False}

    def read_stdin() -> None:  # "start", then "stop" (or the orchestrator went away)
        for line in sys.stdin:
            if line.strip() == "start":
                phase["window"] = True
            elif line.strip() == "stop":
                break
        phase["window"] = False
        phase["stop"] = True

    traces: dict[str, RobotTrace] = defaultdict(RobotTrace)
    # per robot and decision: (from the named obs, from the first usable obs, skipped one)
    decisions: dict[str, list[tuple[float, float, bool]]] = defaultdict(list)
    after_wait: Counter[str] = Counter()  # decisions ending a wait (request open)
    requests: Counter[str] = Counter()
    withdrawn: Counter[str] = Counter()
    acks: Counter[str] = Counter()  # demonstrations a robot stored (a hub answered it)
    modes: dict[str, str] = {}
    reordered = dones = 0  # act/done arriving after the observation sent after it
    seen_obs: set[str] = set()
    first_obs: tuple[float, float] | None = None
    last_obs: tuple[float, float] | None = None
    rejections = Rejections("scale-probe")
    with ZenohTransport(network(args)) as transport:

        def on_sample(key: str, payload: bytes) -> None:
            samples.put((clock(), key, payload))

        handles = [
            transport.subscribe(keys.all_robots(suffix), on_sample)
            for suffix in ("obs", "act", "act/done", "request", "status", "ack")
        ]
        threading.Thread(target=read_stdin, daemon=True).start()
        signal_ready()
        flowing = False
        deadline = clock() + args.startup_timeout
        cpu0 = process_cpu_s()
        while not phase["stop"]:
            try:
                t, key, payload = samples.get(timeout=0.1)
            except queue.Empty:
                if not flowing and clock() > deadline:
                    print(f"TIMEOUT {len(seen_obs)}", flush=True)
                    flowing = True
                continue
            parsed = rejections.parse(keys, key)
            if parsed is None:
                continue
            rid, kind = parsed.owner, parsed.kind
            tr = traces[rid]
            window = phase["window"]
            if kind is KeyKind.OBS:
                env = rejections.decode(key, payload, Observation)
                if env is None:
                    continue
                tr.obs[env.seq] = (t, env.time)
                if len(tr.obs) > 64:
                    del tr.obs[min(tr.obs)]
                if env.seq in tr.pending:
                    t_act, waited = tr.pending.pop(env.seq)
                    decisions[rid].append(tr.decision(t_act, env.seq, waited))
                if not flowing:
                    seen_obs.add(rid)
                    if len(seen_obs) >= args.expect:
                        print("FLOWING", flush=True)
                        flowing = True
                if window:
                    first_obs = first_obs or (t, env.time)
                    last_obs = (t, env.time)
            elif kind is KeyKind.ACT:
                env = rejections.decode(key, payload, ActionCommand)
                if env is None:
                    continue
                cmd = env.body
                assert isinstance(cmd, ActionCommand)
                waited, tr.asked_since_done = tr.asked_since_done, False
                if not window:
                    continue
                after_wait[rid] += waited
                if cmd.obs_seq in tr.obs:
                    decisions[rid].append(tr.decision(t, cmd.obs_seq, waited))
                else:  # the probe has not got that observation yet: the robot was faster
                    tr.pending[cmd.obs_seq] = (t, waited)
            elif kind is KeyKind.ACT_DONE:
                env = rejections.decode(key, payload, ActionDone)
                if env is None:
                    continue
                tr.done_time = env.time
                if window:
                    dones += 1
                    # the world sends the observation that follows an action's end after
                    # its act/done: count the times the probe got them the other way round
                    reordered += any(st >= env.time for _, st in tr.obs.values())
            elif kind is KeyKind.REQUEST:
                env = rejections.decode(key, payload, Request)
                if env is None:
                    continue
                req = env.body
                assert isinstance(req, Request)
                if req.open:
                    tr.asked_since_done = True
                if window:
                    (requests if req.open else withdrawn)[rid] += 1
            elif kind is KeyKind.ACK:
                if window:
                    acks[rid] += 1
            elif kind is KeyKind.STATUS:
                env = rejections.decode(key, payload, Status)
                if env is not None:
                    assert isinstance(env.body, Status)
                    modes[rid] = env.body.mode
        cpu = process_cpu_s() - cpu0
        for h in handles:
            h.close()
        info = transport.session.info
        links = {"peers": len(list(info.peers_zid())), "routers": len(list(info.routers_zid()))}
    rtf = math.nan
    if first_obs and last_obs and last_obs[0] > first_obs[0]:
        rtf = (last_obs[1] - first_obs[1]) / (last_obs[0] - first_obs[0])
    report_child(
        {
            "decisions": dict(decisions),
            "lost_obs": {r: len(tr.pending) for r, tr in traces.items() if tr.pending},
            "after_wait": dict(after_wait),
            "requests": dict(requests),
            "withdrawn": dict(withdrawn),
            "acks": dict(acks),
            "modes_at_end": modes,
            "real_time_factor": rtf,
            "done_after_its_obs": [reordered, dones],
            "robots_seen": len(traces),
            "rejected": rejections.count,
            "cpu_s": cpu,
            "links": links,
        }
    )


# -- orchestration ---------------------------------------------------------------------------


class Lines:
    """A child's stdout, line by line, read on a thread (so that waits can time out)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.q: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.q.put(line.rstrip("\n"))
        self.q.put(None)

    def _next(self, deadline: float, what: str) -> str | None:
        try:
            return self.q.get(timeout=max(0.01, deadline - time.monotonic()))
        except queue.Empty:
            raise RuntimeError(f"no {what} from {self.proc.args[1:3]} in time") from None

    def wait_for(self, words: Sequence[str], timeout: float) -> str:
        """The first line that starts with one of ``words``."""
        deadline = time.monotonic() + timeout
        while True:
            line = self._next(deadline, "/".join(words))
            if line is None:
                raise RuntimeError(f"the probe exited ({self.proc.poll()}) before {words}")
            if line.split(" ", 1)[0] in words:
                return line

    def last_json(self, timeout: float) -> dict[str, Any]:
        """The JSON object on the child's last line, once it has exited."""
        last = ""
        deadline = time.monotonic() + timeout
        while (line := self._next(deadline, "report")) is not None:
            last = line if line.strip() else last
        return json.loads(last)


MB = 1024 * 1024


def memory_of(pids: Sequence[int]) -> list[dict[str, float]]:
    """RSS, USS and PSS in MB of each process (USS/PSS where the kernel gives them)."""
    import psutil

    out = []
    for pid in pids:
        try:
            m = psutil.Process(pid).memory_full_info()
        except (psutil.Error, OSError):
            continue
        out.append(
            {
                "rss_mb": m.rss / MB,
                "uss_mb": getattr(m, "uss", math.nan) / MB,
                "pss_mb": getattr(m, "pss", math.nan) / MB,
            }
        )
    return out


def pool_pids(address: Path) -> list[int]:
    """The fit pool serving ``address`` (none with fit_in thread, or before a robot ran)."""
    import psutil

    return [
        p.pid for p in psutil.process_iter(["cmdline"]) if str(address) in (p.info["cmdline"] or [])
    ]


def fitting_pids(address: Path, fleet: Sequence[int]) -> list[int]:
    """What fits for the fleet: its host's pool, and the robots' own children (a worker
    process per robot with fit_in process, and multiprocessing's resource tracker)."""
    import psutil

    kids = []
    for pid in fleet:
        with contextlib.suppress(psutil.Error):
            kids += [c.pid for c in psutil.Process(pid).children(recursive=True)]
    return sorted(set(pool_pids(address)) | set(kids))


def rss_of(pids: Sequence[int]) -> dict[int, float]:
    import psutil

    out = {}
    for pid in pids:
        try:
            out[pid] = psutil.Process(pid).memory_info().rss / MB
        except psutil.Error:
            continue
    return out


def cpu_of(pids: Sequence[int]) -> dict[int, float]:
    out = {}
    for pid in pids:
        try:
            out[pid] = process_cpu_s(pid)
        except OSError:
            continue
    return out


def threads_cpu(pids: Sequence[int]) -> Counter[str]:
    """CPU seconds of the processes' threads, summed by thread name (``/proc/PID/task``):
    the main thread is named after the program, zenoh's runtime threads after their pool."""
    out: Counter[str] = Counter()
    tick = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        try:
            tasks = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tasks:
            try:
                with open(f"/proc/{pid}/task/{tid}/stat") as f:
                    head, _, rest = f.read().rpartition(")")
            except OSError:
                continue
            name = head.split("(", 1)[1].rstrip("0123456789-_ ") or "?"
            fields = rest.split()
            out[name] += (int(fields[11]) + int(fields[12])) / tick
    return out


def py_spy(pid: int, seconds: float, out: Path) -> subprocess.Popen | None:
    """Sample ``pid`` (non-blocking: the process is never paused) into collapsed stacks."""
    exe = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(exe).exists():
        return None
    return subprocess.Popen(
        [
            *(exe, "record", "--pid", str(pid), "--duration", str(max(1, int(seconds)))),
            *("--rate", str(PROFILE_RATE), "--nonblocking", "--format", "raw"),
            *("--output", str(out)),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


#: Leaf frames of a thread that waits (py-spy's --nonblocking sampling cannot always tell
#: an idle thread from a running one): left out of the active samples.
IDLE_LEAVES = ("Condition.wait (", "Event.wait (", "Thread.run (", "_wait_for_tstate_lock (")


def hot_spots(files: Sequence[Path], seconds: float, top: int = 15) -> dict[str, Any]:
    """Self and inclusive shares of the frames in py-spy's collapsed stacks (one file per
    process, merged), over the samples where the thread was not waiting."""
    own: Counter[str] = Counter()
    incl: Counter[str] = Counter()
    total = idle = 0
    for path in files:
        if not path.exists():
            continue
        for line in path.read_text().splitlines():
            stack, _, count = line.rpartition(" ")
            if not stack or not count.isdigit():
                continue
            c = int(count)
            frames = [_short_frame(f) for f in stack.split(";")]
            if frames[-1].startswith(IDLE_LEAVES):
                idle += c
                continue
            total += c
            own[frames[-1]] += c
            for f in set(frames):
                incl[f] += c
    if not total:
        return {"samples": 0}
    per_process = seconds * PROFILE_RATE * max(1, len(files))
    return {
        "processes": len(files),
        "samples": total,
        "idle_samples": idle,
        "cpu_share_of_one_core": total / per_process,
        "self": [(f, c / total) for f, c in own.most_common(top)],
        "inclusive": [(f, c / total) for f, c in incl.most_common(top * 2)],
    }


def _short_frame(frame: str) -> str:
    """``func (path/to/file.py:12)`` → ``func (file.py:12)``, site-packages paths kept
    from the package on."""
    name, _, where = frame.partition(" (")
    path, _, line = where.rstrip(")").rpartition(":")
    short = path.split("site-packages/")[-1] if "site-packages/" in path else Path(path).name
    return f"{name} ({short}:{line})" if path else name


@dataclass(frozen=True)
class FleetConfig:
    robots: int
    kind: str  # "robot" or "bare"
    duration: float
    warmup: float
    demos: int
    speed: float = 1.0
    seed: int = 1
    zenoh_mode: str = "client"  # of every process but the router
    episode_timeout: float = EPISODE_TIMEOUT
    profile_dir: Path | None = None
    startup_timeout: float = 0.0  # 0: 60 s + 8 s per robot
    fit_in: str = "pool"  # the robots' learner.fit_in
    teach: bool = False  # a hub with the scenario's scripted teacher answers requests


def _start_logged(children: Children, argv: list[str], log_path: Path) -> subprocess.Popen:
    """A child whose output goes to its own log file (dozens of robots share a terminal)."""
    with log_path.open("wb") as logf:
        proc = subprocess.Popen(
            [sys.executable, *argv],
            cwd=REPO,
            stdout=logf,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )
    children.procs.append(proc)  # stopped with the others
    return proc


def _tail(path: Path, lines: int = 8) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return ""
    return f"\n--- {path.name} ---\n" + "\n".join(text) if text else ""


def run_fleet(cfg: FleetConfig, say: Callable[[str], None] = lambda _m: None) -> dict[str, Any]:
    """One session of ``cfg.robots`` robot (or bare) processes; its figures."""
    script = str(Path(__file__).resolve())
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = session_name("scale")
    tmp = Path(tempfile.mkdtemp(prefix="flexmlfd-scale-"))
    scenario_path = tmp / "scenario.toml"
    sc = write_scenario(
        scenario_path,
        cfg.robots,
        session,
        tmp / "data",
        endpoint,
        cfg.speed,
        cfg.zenoh_mode,
        cfg.episode_timeout,
        cfg.fit_in,
    )
    # this run's own fit pool (robots started with fit_in = "pool" start it), so that its
    # memory is found and counted, and no pool of an earlier run serves this one
    pool_address = tmp / "fit-pool.sock"
    os.environ[POOL_ENV] = str(pool_address)
    filled: dict[str, Any] = {}
    if cfg.kind == "robot":
        filled = prefill(sc, cfg.demos, cfg.seed)
        kept = filled["kept_autonomy"]
        say(
            f"{cfg.robots} robots: {filled['per_robot']} demonstrations each stored (autonomous"
            f" on {min(kept):.0%}-{max(kept):.0%} of pool states; {filled['generate_s']:.1f} s"
            f" to generate, {filled['select_s']:.1f} s to select, {filled['write_s']:.1f} s"
            " to store)"
        )
    startup_timeout = cfg.startup_timeout or 60.0 + 8.0 * cfg.robots
    logs = tmp / "logs"
    logs.mkdir()
    common = ["--session", session, "--endpoint", endpoint, "--zenoh-mode", cfg.zenoh_mode]
    result: dict[str, Any] = {"robots": cfg.robots, "kind": cfg.kind, "demos": filled}
    watch = LoadWatch()
    try:
        with Children() as children:
            router = children.router(port)
            probe = children.start(
                [
                    *(script, "--role", "probe", *common, "--expect", str(cfg.robots)),
                    *("--startup-timeout", str(startup_timeout)),
                ],
                stdin=subprocess.PIPE,
            )
            lines = Lines(probe)
            lines.wait_for(["READY"], 60)
            t_start = time.monotonic()
            fleet = []
            for rid in sc.robot_ids:
                if cfg.kind == "robot":
                    argv = ["-m", "deploy.cli", "robot", str(scenario_path), "--id", rid]
                    # a hundred robots start at once: give each time to reach the router
                    argv += ["--log-level", "WARNING", "--wait", "120"]
                else:
                    argv = [script, "--role", "bare", *common, "--id", rid]
                fleet.append(_start_logged(children, argv, logs / f"{rid}.log"))
            world_argv = ["-m", "deploy.cli", "world", str(scenario_path), "--wait", "120"]
            world = _start_logged(
                children, [*world_argv, "--log-level", "WARNING"], logs / "world.log"
            )
            hub = None
            if cfg.teach and cfg.kind == "robot":  # the fleet learns during the window
                hub_argv = ["-m", "deploy.cli", "hub", str(scenario_path), "--wait", "120"]
                hub_argv += ["--quiet", "--no-exit", "--log-level", "WARNING"]
                hub = _start_logged(children, hub_argv, logs / "hub.log")
            word = lines.wait_for(["FLOWING", "TIMEOUT"], startup_timeout + 30)
            result["startup_s"] = time.monotonic() - t_start
            if word.startswith("TIMEOUT"):
                tails = "".join(_tail(logs / f"{n}.log") for n in ("world", sc.robot_ids[0]))
                raise RuntimeError(
                    f"only {word.split()[1]} of {cfg.robots} robots got observations in"
                    f" {startup_timeout:.0f} s{tails}"
                )
            say(f"{cfg.robots} {cfg.kind}: observations flowing after {result['startup_s']:.0f} s")
            time.sleep(cfg.warmup)
            pids = {
                "fleet": [p.pid for p in fleet],
                "world": [world.pid],
                "router": [router.pid],
                "probe": [probe.pid],
            }
            load0 = watch.stop()
            watch = LoadWatch()  # the window's own
            cpu0 = {k: cpu_of(v) for k, v in pids.items()}
            threads0 = threads_cpu(pids["fleet"])
            send_line(probe, "start")
            t0 = time.monotonic()
            spies: list[tuple[str, Path, subprocess.Popen | None]] = []
            if cfg.profile_dir is not None:
                cfg.profile_dir.mkdir(parents=True, exist_ok=True)
                profiled = [(f"{cfg.kind}{i}", p.pid) for i, p in enumerate(fleet[:PROFILED])]
                for name, pid in [*profiled, ("world", world.pid)]:
                    out = cfg.profile_dir / f"{cfg.kind}-{cfg.robots}-{name}.txt"
                    spies.append((name, out, py_spy(pid, cfg.duration, out)))
            rss_peak: dict[int, float] = {}
            fit_peak = 0.0  # the fitting processes' RSS summed, at its highest sample
            while (left := cfg.duration - (time.monotonic() - t0)) > 0:
                time.sleep(min(5.0, left))
                for pid, r in rss_of(pids["fleet"]).items():
                    rss_peak[pid] = max(rss_peak.get(pid, 0.0), r)
                fitting = rss_of(fitting_pids(pool_address, pids["fleet"]))
                fit_peak = max(fit_peak, sum(fitting.values()))
            window = time.monotonic() - t0
            cpu1 = {k: cpu_of(v) for k, v in pids.items()}
            threads = threads_cpu(pids["fleet"])
            threads.subtract(threads0)
            result["fleet_threads_cpu_share"] = {
                name: round(c / window / len(fleet), 5) for name, c in threads.most_common(12)
            }
            send_line(probe, "stop")
            load = watch.stop()
            mem = memory_of(pids["fleet"])
            fit_mem = memory_of(fitting_pids(pool_address, pids["fleet"]))
            world_mem = memory_of(pids["world"])
            died = [p.args[-1] for p in fleet if p.poll() is not None]
            if world.poll() is not None:
                died.append("world")
            if hub is not None and hub.poll() is not None:
                died.append("hub")
            probe_out = lines.last_json(60)
            for _name, _out, spy in spies:
                if spy is not None:
                    spy.wait(timeout=cfg.duration + 60)
            for name in (cfg.kind, "world"):
                files = [out for n, out, _ in spies if n.rstrip("0123456789") == name]
                if files:
                    result.setdefault("profile", {})[name] = {
                        "files": [
                            str(f.relative_to(REPO) if f.is_relative_to(REPO) else f) for f in files
                        ],
                        **hot_spots(files, cfg.duration),
                    }
            for p in fleet:  # all at once: each needs a moment to close its session
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
    finally:
        os.environ.pop(POOL_ENV, None)
        for pid in pool_pids(pool_address):  # it would linger after its last robot
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        shutil.rmtree(tmp, ignore_errors=True)
    result["fit_memory"] = _mem_stats(fit_mem)
    result["fit_processes"] = len(fit_mem)
    result["fit_rss_peak_mb"] = fit_peak
    result["taught"] = cfg.teach and cfg.kind == "robot"
    result["memory_per_robot_with_fitting"] = {
        k: (sum(m[k] for m in mem) + sum(m[k] for m in fit_mem)) / cfg.robots
        for k in ("rss_mb", "pss_mb")
    }
    cpu = {k: {pid: cpu1[k][pid] - v for pid, v in cpu0[k].items() if pid in cpu1[k]} for k in cpu0}
    result.update(
        summarise_fleet(
            cfg,
            probe_out,
            mem,
            world_mem,
            rss_peak,
            cpu,
            window,
            sc.world.obs_period / cfg.speed,
            died,
            load0,
            load,
        )
    )
    return result


def _stats_ms(samples: np.ndarray) -> dict[str, float]:
    return percentiles(samples, "ms")


def _mem_stats(mem: Sequence[dict[str, float]]) -> dict[str, float]:
    out: dict[str, float] = {}
    for k in ("rss_mb", "uss_mb", "pss_mb"):
        v = np.array([m[k] for m in mem], dtype=float)
        out[f"{k}_mean"] = float(np.nanmean(v)) if v.size else math.nan
        out[f"{k}_max"] = float(np.nanmax(v)) if v.size else math.nan
    out["pss_mb_total"] = float(np.nansum([m["pss_mb"] for m in mem])) if mem else math.nan
    return out


def summarise_fleet(
    cfg: FleetConfig,
    probe: dict[str, Any],
    mem: list[dict[str, float]],
    world_mem: list[dict[str, float]],
    rss_peak: dict[int, float],
    cpu: dict[str, dict[int, float]],
    window: float,
    deadline_s: float,
    died: list[str],
    load0: dict[str, float],
    load: dict[str, float],
) -> dict[str, Any]:
    per_robot = probe["decisions"]
    rows = np.array([d for ds in per_robot.values() for d in ds], dtype=float).reshape(-1, 3)
    named, first, skipped = rows[:, 0], rows[:, 1], rows[:, 2].astype(bool)
    lost = sum(probe["lost_obs"].values())
    decisions = len(rows) + lost  # one on an observation the probe never got: a miss

    def met(samples: np.ndarray, bound: float) -> float:
        return int((samples <= bound).sum()) / decisions if decisions else math.nan

    fleet_cpu = np.array(list(cpu["fleet"].values()), dtype=float)
    rtf = probe["real_time_factor"]
    in_time = math.isfinite(rtf) and rtf >= REAL_TIME_MIN and not died
    met_deadline = met(named, deadline_s)
    met_first = met(first, deadline_s)
    return {
        "window_s": window,
        "deadline_s": deadline_s,
        "decisions": decisions,
        "decisions_per_s": decisions / window if window > 0 else math.nan,
        "latency": _stats_ms(named),
        "latency_from_first_obs": _stats_ms(first),
        "met_deadline": met_deadline,
        "met_100ms": met(named, STRICT_BOUND_S),
        "met_deadline_first_obs": met_first,
        "met_100ms_first_obs": met(first, STRICT_BOUND_S),
        "skipped_obs": int(skipped.sum()),
        "lost_obs": lost,
        "done_after_its_obs_at_probe": probe["done_after_its_obs"],
        "after_wait": sum(probe["after_wait"].values()),
        "robots_acting": sum(1 for ds in per_robot.values() if ds),
        "robots_waiting_at_end": sum(1 for m in probe["modes_at_end"].values() if m == "waiting"),
        "modes_at_end": dict(Counter(probe["modes_at_end"].values())),
        "requests_opened": sum(probe["requests"].values()),
        "demonstrations_stored": sum(probe["acks"].values()),
        "real_time_factor": rtf,
        "holds": bool(in_time and met_deadline >= DEADLINE_MET_TARGET),
        "holds_first_obs": bool(in_time and met_first >= DEADLINE_MET_TARGET),
        "died": died,
        "memory": _mem_stats(mem),
        "rss_peak_mb_max": max(rss_peak.values()) if rss_peak else math.nan,
        "world_memory": world_mem[0] if world_mem else {},
        "cpu_share": {
            "per_process_mean": float(fleet_cpu.mean()) / window if fleet_cpu.size else math.nan,
            "per_process_max": float(fleet_cpu.max()) / window if fleet_cpu.size else math.nan,
            "fleet_total": float(fleet_cpu.sum()) / window,
            "world": sum(cpu["world"].values()) / window,
            "router": sum(cpu["router"].values()) / window,
            "probe": sum(cpu["probe"].values()) / window,
        },
        "cpu_ms_per_decision": float(fleet_cpu.sum()) / decisions * 1e3 if decisions else math.nan,
        "load_average": {
            "start": load0["load_average_before"],
            "window_start": load0["load_average_after"],
            "window_end": load["load_average_after"],
        },
        "machine_cpu_busy_share": load["machine_cpu_busy_share"],
        "probe_links": probe["links"],
        "probe_rejected": probe["rejected"],
    }


# -- output ----------------------------------------------------------------------------------

COLUMNS = (
    *("N", "procs", "decisions", "p50", "p99", "p99 ratio", "met≤period", "met≤100ms"),
    *("1st-obs p99", "met 1st-obs", "skip/lost", "act/wait", "RT", "CPU/proc", "CPU ratio"),
    *("world CPU", "RSS", "USS", "PSS", "RSS ratio", "RSS/robot+fit", "PSS/robot+fit"),
    *("start s", "load avg", "holds"),
)
NOTE = (
    "Latencies in ms, memory in MB per process (mean over the processes); ratio = robot /"
    " bare. p50/p99/met: from the observation a decision names to its action; 1st-obs: from"
    " the first observation taken after the robot's last action ended; skip/lost: decisions"
    " on a later observation than that / on one the probe never got (a miss); act/wait:"
    " robots with an action in the window / robots waiting on a request at the end (no hub);"
    " RT: simulated / wall seconds of the observations; CPU: share of one core; load avg:"
    " 1-minute load average at the window's start and end; holds: met ≥ 99 % in real time"
    " (and, after the slash, by the 1st-obs latency); RSS/robot+fit: the robots' and their"
    " fit pool's (or workers') memory summed, divided by N; start s: from the first robot"
    " started to observations flowing to every robot."
)


def _pct(x: float) -> str:
    return f"{x:.2%}" if math.isfinite(x) else "—"


def compare(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Robot / bare ratios for every N measured both ways."""
    out = []
    for n in sorted({r["robots"] for r in runs}):
        robot = next((r for r in runs if r["robots"] == n and r["kind"] == "robot"), None)
        bare = next((r for r in runs if r["robots"] == n and r["kind"] == "bare"), None)
        if robot is None or bare is None:
            continue
        lat, blat = robot["latency"], bare["latency"]
        mem, bmem = robot["memory"], bare["memory"]
        out.append(
            {
                "robots": n,
                "latency_ratio_p50": ratio(lat["p50_ms"], blat["p50_ms"]),
                "latency_ratio_p99": ratio(lat["p99_ms"], blat["p99_ms"]),
                "cpu_ratio": ratio(
                    robot["cpu_share"]["per_process_mean"], bare["cpu_share"]["per_process_mean"]
                ),
                "cpu_per_decision_ratio": ratio(
                    robot["cpu_ms_per_decision"], bare["cpu_ms_per_decision"]
                ),
                "rss_ratio": ratio(mem["rss_mb_mean"], bmem["rss_mb_mean"]),
                "uss_ratio": ratio(mem["uss_mb_mean"], bmem["uss_mb_mean"]),
                "pss_ratio": ratio(mem["pss_mb_mean"], bmem["pss_mb_mean"]),
            }
        )
    return out


def rows_of(runs: list[dict[str, Any]], comparisons: list[dict[str, Any]]) -> list[tuple]:
    rows = []
    for r in sorted(runs, key=lambda r: (r["robots"], KINDS.index(r["kind"]))):
        comp = next((c for c in comparisons if c["robots"] == r["robots"]), {})
        mine = r["kind"] == "robot"
        lo = r["load_average"]
        rows.append(
            (
                str(r["robots"]),
                r["kind"],
                str(r["decisions"]),
                fmt(r["latency"]["p50_ms"], 1),
                fmt(r["latency"]["p99_ms"], 1),
                fmt_ratio(comp.get("latency_ratio_p99", math.nan)) if mine else "",
                _pct(r["met_deadline"]),
                _pct(r["met_100ms"]),
                fmt(r["latency_from_first_obs"]["p99_ms"], 1),
                _pct(r["met_deadline_first_obs"]),
                f"{r['skipped_obs']}/{r['lost_obs']}",
                f"{r['robots_acting']}/{r['robots_waiting_at_end']}",
                fmt(r["real_time_factor"], 3),
                f"{r['cpu_share']['per_process_mean']:.1%}",
                fmt_ratio(comp.get("cpu_ratio", math.nan)) if mine else "",
                f"{r['cpu_share']['world']:.0%}",
                fmt(r["memory"]["rss_mb_mean"]),
                fmt(r["memory"]["uss_mb_mean"]),
                fmt(r["memory"]["pss_mb_mean"]),
                fmt_ratio(comp.get("rss_ratio", math.nan)) if mine else "",
                fmt(r["memory_per_robot_with_fitting"]["rss_mb"]),
                fmt(r["memory_per_robot_with_fitting"]["pss_mb"]),
                fmt(r["startup_s"], 1),
                f"{lo['window_start']:.1f}→{lo['window_end']:.1f}",
                ("yes" if r["holds"] else "NO") + ("/yes" if r["holds_first_obs"] else "/NO"),
            )
        )
    return rows


def verdict_of(runs: list[dict[str, Any]]) -> dict[str, Any]:
    robots = sorted((r for r in runs if r["kind"] == "robot"), key=lambda r: r["robots"])
    out: dict[str, Any] = {"target_robots": ROBOTS_TARGET, "target_rss_mb": RSS_TARGET_MB}
    for key, suffix in (("holds", ""), ("holds_first_obs", "_first_obs")):
        holding = [r["robots"] for r in robots if r[key]]
        every = 0  # the largest N such that it and every smaller N measured hold
        for r in robots:
            if not r[key]:
                break
            every = r["robots"]
        out[f"largest_n{suffix}"] = max(holding) if holding else 0
        out[f"largest_n_all_below{suffix}"] = every
    at = next((r for r in robots if r["robots"] == out["largest_n"]), None)
    for k in ("rss", "uss", "pss"):
        out[f"{k}_mb_at_largest"] = at["memory"][f"{k}_mb_mean"] if at else math.nan
    for k in ("rss", "pss"):
        with_fit = at["memory_per_robot_with_fitting"][f"{k}_mb"] if at else math.nan
        out[f"{k}_mb_per_robot_with_fitting_at_largest"] = with_fit
    out["startup_s_at_largest"] = at["startup_s"] if at else math.nan
    out["pass"] = bool(
        out["largest_n"] >= ROBOTS_TARGET
        and out["rss_mb_per_robot_with_fitting_at_largest"] <= RSS_TARGET_MB
        and out["startup_s_at_largest"] <= STARTUP_TARGET_S
    )
    return out


def plot(runs: list[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5.6))
    for kind, colour in (("robot", "tab:blue"), ("bare", "tab:gray")):
        rs = sorted((r for r in runs if r["kind"] == kind), key=lambda r: r["robots"])
        if not rs:
            continue
        n = [r["robots"] for r in rs]
        label = "robot (agent + learner)" if kind == "robot" else "bare (no agent)"
        ax1.plot(n, [r["latency"]["p50_ms"] for r in rs], "o-", color=colour, label=f"{label} p50")
        ax1.plot(n, [r["latency"]["p99_ms"] for r in rs], "s--", color=colour, label=f"{label} p99")
        ax1.plot(
            n,
            [r["latency_from_first_obs"]["p99_ms"] for r in rs],
            "x:",
            color=colour,
            label=f"{label} p99 from first usable obs",
        )
        for key, style in (("rss", "o-"), ("pss", "^:"), ("uss", "v-.")):
            values = [r["memory"][f"{key}_mb_mean"] for r in rs]
            ax2.plot(n, values, style, color=colour, label=f"{kind} {key.upper()}")
    robot_runs = [r for r in runs if r["kind"] == "robot"]
    if robot_runs:
        deadline = robot_runs[0]["deadline_s"] * 1e3
        ax1.axhline(deadline, color="tab:red", lw=0.8, label=f"deadline {deadline:.0f} ms")
        ax1.axhline(STRICT_BOUND_S * 1e3, color="tab:orange", lw=0.8, ls=":", label="100 ms")
    ax1.set_yscale("log")
    ax1.set_xlabel("robot processes on the machine")
    ax1.set_ylabel("observation in → action out (ms)")
    ax1.set_title("Decision latency, beacon homing, real time")
    ax1.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    ax2.axhline(RSS_TARGET_MB, color="tab:red", lw=0.8, label=f"target {RSS_TARGET_MB} MB")
    ax2.set_xlabel("robot processes on the machine")
    ax2.set_ylabel("MB per process")
    ax2.set_title("Memory per process")
    ax2.set_ylim(bottom=0)
    ax2.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def print_profiles(con: Any, runs: list[dict[str, Any]]) -> None:
    for r in runs:
        for name, prof in r.get("profile", {}).items():
            if not prof.get("samples"):
                continue
            for part in ("self", "inclusive"):
                con.print(
                    table(
                        f"py-spy, the {name} process at N={r['robots']} ({r['kind']}),"
                        f" {part} time: {prof['samples']} samples ="
                        f" {prof['cpu_share_of_one_core']:.1%} of one core per process, over"
                        f" {prof['processes']} process(es), waits left out",
                        ("frame", "share of samples"),
                        [(f, f"{s:.1%}") for f, s in prof[part]],
                    )
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 robots for 5 s (smoke test)")
    parser.add_argument(
        "--robots", default=None, help="robot counts, e.g. 10,20 (default 10,20,30,40,50,60)"
    )
    parser.add_argument("--duration", type=float, default=None, help="window seconds per N")
    parser.add_argument("--warmup", type=float, default=None, help="seconds before the window")
    parser.add_argument("--demos", type=int, default=None, help="stored demonstrations per robot")
    parser.add_argument("--speed", type=float, default=1.0, help="simulation speed (1: real time)")
    parser.add_argument("--no-bare", action="store_true", help="skip the bare baseline")
    parser.add_argument(
        "--teach",
        action="store_true",
        help="a hub with the scripted teacher answers the robots' requests: they learn,"
        " and re-learn, during the window",
    )
    parser.add_argument(
        "--fit-in",
        choices=("pool", "thread", "process"),
        default="pool",
        help="where the robots fit (learner.fit_in; default pool: one per host)",
    )
    parser.add_argument(
        "--profile",
        nargs="?",
        const=Path(tempfile.gettempdir()) / "flexmlfd-scale-profiles",
        default=None,
        type=Path,
        metavar="DIR",
        help=f"py-spy {PROFILED} robots and the world at the largest N; the hot spots go to"
        " the JSON, py-spy's collapsed stacks to DIR (default: a directory in /tmp)",
    )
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
    child_arguments(parser)
    args = parser.parse_args()
    if args.replot is not None:
        runs = [r for r in json.loads(args.replot.read_text())["runs"] if "error" not in r]
        print(f"wrote {plot(runs, args.plot or PLOT)}")
        return
    if args.role == "probe":
        run_probe(args)
        return
    if args.role == "bare":  # normally taken before the heavy imports (above)
        run_bare(args)
        return

    counts = [
        int(x) for x in (args.robots or ("2" if args.quick else "10,20,30,40,50,60")).split(",")
    ]
    duration = args.duration or (5.0 if args.quick else 40.0)
    warmup = args.warmup if args.warmup is not None else (2.0 if args.quick else 10.0)
    demos = args.demos or (60 if args.quick else 300)
    plot_path = args.plot or (None if args.quick else PLOT)
    con = console()
    machine = machine_info()
    watch = LoadWatch()
    runs: list[dict[str, Any]] = []
    for n in counts:
        for kind in ("robot",) if args.no_bare else KINDS:
            cfg = FleetConfig(
                robots=n,
                kind=kind,
                duration=duration,
                warmup=warmup,
                demos=demos,
                speed=args.speed,
                zenoh_mode=args.zenoh_mode,
                fit_in=args.fit_in,
                teach=args.teach,
                profile_dir=args.profile if args.profile and n == max(counts) else None,
            )
            try:
                r = run_fleet(cfg, con.log)
            except (RuntimeError, FlexmlfdError) as exc:
                con.log(f"[red]{n} {kind}: {exc}")
                runs.append({"robots": n, "kind": kind, "error": str(exc)})
                continue
            runs.append(r)
            con.log(
                f"{n} {kind}: {r['decisions']} decisions, p99 {r['latency']['p99_ms']:.1f} ms,"
                f" met {_pct(r['met_deadline'])} (from the first usable observation"
                f" {_pct(r['met_deadline_first_obs'])}), real-time {r['real_time_factor']:.3f},"
                f" RSS {r['memory']['rss_mb_mean']:.0f} MB"
                f" ({r['memory_per_robot_with_fitting']['rss_mb']:.0f} with fitting),"
                f" {r['requests_opened']} requests, {r['demonstrations_stored']} demonstrations"
                f" stored, start-up {r['startup_s']:.1f} s, load"
                f" {r['load_average']['window_end']:.1f}"
            )
    load = watch.stop()
    ok = [r for r in runs if "error" not in r]
    comparisons = compare(ok)
    deadline_ms = ok[0]["deadline_s"] * 1e3 if ok else math.nan
    title = (
        f"Robot processes on one machine ({machine['cpus']} CPUs), beacon homing at speed"
        f" {args.speed:g}, {duration:.0f} s windows, {demos} demonstrations per robot:"
        f" decision latency (observation arrival → action arrival at a probe) against a"
        f" deadline of {deadline_ms:.0f} ms (the world's obs_period); ratio = robot / bare"
    )
    con.print(table(title, COLUMNS, rows_of(ok, comparisons)))
    con.print(NOTE)
    verdict = verdict_of(ok)
    con.print(
        f"largest N holding ≥ {DEADLINE_MET_TARGET:.0%} of deadlines in real time:"
        f" {verdict['largest_n']} (every N up to {verdict['largest_n_all_below']} holds;"
        f" counted from the first usable observation: {verdict['largest_n_first_obs']});"
        f" RSS per robot there {fmt(verdict['rss_mb_at_largest'])} MB (PSS"
        f" {fmt(verdict['pss_mb_at_largest'])}, USS {fmt(verdict['uss_mb_at_largest'])}),"
        f" {fmt(verdict['rss_mb_per_robot_with_fitting_at_largest'])} MB with its fitting;"
        f" ready in {fmt(verdict['startup_s_at_largest'], 1)} s; target {ROBOTS_TARGET}"
        f" robots at ≤ {RSS_TARGET_MB} MB each with fitting, ready in ≤ {STARTUP_TARGET_S:.0f} s"
        f" {'[green]PASS' if verdict['pass'] else '[red]FAIL'}"
    )
    print_profiles(con, ok)
    report = {
        "benchmark": "scale",
        "quick": args.quick,
        "command": "python benchmarks/scale_bench.py " + " ".join(sys.argv[1:]),
        "machine": machine,
        "load": load,
        "method": {
            "scenario": str(BASE_SCENARIO.relative_to(REPO)),
            "speed": args.speed,
            "zenoh_mode": args.zenoh_mode,
            "fit_in": args.fit_in,
            "teach": args.teach,
            "duration_s": duration,
            "warmup_s": warmup,
            "demos_per_robot": demos,
            "deadline": "the world's obs_period / speed (the next observation is due then);"
            " also 100 ms",
            "latency": "probe: act arrival - arrival of the obs named by ActionCommand.obs_seq,"
            " both stamped in the probe's zenoh callback",
            "first_obs": "from the first obs taken at or after the robot's last act/done",
            "holds": f"met >= {DEADLINE_MET_TARGET}, real-time factor >= {REAL_TIME_MIN},"
            " no process died",
            "bare": "zenoh session + token + obs/act_done subscriptions via ZenohTransport and"
            f" Inbox + project codec, fixed action {BARE_ACTION}",
            "memory": "psutil memory_full_info at the window's end (rss, uss, pss)",
        },
        "runs": runs,
        "comparisons": comparisons,
        "verdict": verdict,
    }
    con.print(f"wrote {write_json(args.out, report)}")
    if plot_path is not None and ok:
        con.print(f"wrote {plot(ok, plot_path)}")


if __name__ == "__main__":
    main()
