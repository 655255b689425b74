"""Request throughput of the teacher hub, with a teacher that answers at once.

A real ``HubCore``, built by ``teacher_hub.node.build_hub`` from a scenario of N robots,
runs in its own process on the loop of ``teacher_hub.node.run`` (liveliness, recovery of
open requests, an inbox drained on the main thread). Its teacher answers every queued
request as soon as it is handled: it picks with the scenario's selection function
(``hub.select()``, random as in the paper), asks the oracle, and calls
``hub.demonstrate``; the loop runs it after every batch of samples (and on every clock
tick, like the scripted teacher).

Simulated robots, spread over ``--loaders`` processes, speak the protocol as
robot_agent/core.py does: each declares its liveliness token and its request queryable,
then in a closed loop opens a request (``Request`` open, then a ``Status``), and when the
demonstration arrives decodes it, acknowledges it (``DemoAck`` stored), closes the
request (``answered``), publishes a ``Status`` and at once opens the next request. The
first loader also publishes the world clock at 20 Hz. So every robot always has one
request open and the hub is saturated.

Baseline, in the same run with the same processes, robots and message sizes: bare zenoh.
The robots put raw payloads of the encoded sizes on the same keys in the same pattern,
and an echo process (zenoh callbacks → one queue → main thread, the hub's shape without
the project's code) answers every opened request with a payload of a demonstration's
size.

Figures, over a ``--duration`` window after ``--warmup`` seconds: requests answered per
second (acknowledged demonstrations at the hub), queue latency at the hub (request
arrival in the zenoh callback → demonstration put), the robot's round trip (request
send → demonstration decoded, same process clock), and the hub's CPU per request.

Run ``python benchmarks/hub_bench.py`` (``--quick`` for a few seconds). Prints a table
and writes benchmarks/results/hub.json.
"""

from __future__ import annotations

import argparse
import heapq
import queue
import random
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (
    RESULTS_DIR,
    Children,
    LoadWatch,
    bench_config,
    console,
    fmt,
    fmt_ratio,
    free_port,
    machine_info,
    percentiles_us,
    process_cpu_s,
    profiled,
    ratio,
    read_result,
    report_child,
    send_line,
    session_name,
    signal_ready,
    table,
    wait_ready,
    write_json,
)

from protocol.channel import Outbox, Rejections
from protocol.keys import Keys
from protocol.messages import (
    Clock,
    DemoAck,
    Demonstration,
    Message,
    Request,
    Status,
    encode,
)
from protocol.scenario import Scenario, scenario_from_dict
from protocol.transport import ZenohTransport
from world_sim.tasks.ballsort.world import DEFAULT_RULES

RESULTS = RESULTS_DIR / "hub.json"
FEATURES = ("R", "G", "B")
ACTIONS = ("SortLeft", "SortRight", "PassRamp", "Wait", "Leave")
STATE = (201.37, 44.21, 39.84)
TRUTH = {"head": "red", "station": 0, "queue": ["red", "blue"], "rule": DEFAULT_RULES[0]}
CLOCK_PERIOD = 0.05  # the world's default clock period (sim seconds; speed 1)
DRAIN = 1.0  # seconds after the window for the last answers to land
BARE = struct.Struct("<B")  # bare payload header: 1 = a request opened


def robot_ids(n: int) -> list[str]:
    return [f"r{i:03d}" for i in range(n)]


def make_scenario(n: int, session: str, data_dir: str) -> Scenario:
    robot = {"features": {"o": list(FEATURES)}, "actions": {"p": list(ACTIONS)}}
    return scenario_from_dict(
        {
            "name": "hubbench",
            "session": session,
            "data_dir": data_dir,
            "robots": [{"id": rid, **robot} for rid in robot_ids(n)],
            "teacher": {
                "kind": "scripted",
                "oracle": "world_sim.tasks.ballsort.oracles:task1",
                "selection": "random",
            },
            "stop": {"max_sim_time": 1e9},
        }
    )


# -- the messages a robot sends (robot_agent/core.py) ----------------------------------------


def request_msg(request_id: int, open_: bool, opened_at: float) -> Request:
    reason = "low_confidence" if open_ else "answered"
    return Request(
        request_id, open_, reason, FEATURES, STATE, ACTIONS, "SortLeft", 0.4273, opened_at
    )


def status_msg(mode: str, decision_id: int, n_demos: int, sent: dict[str, int]) -> Status:
    return Status(
        *(mode, FEATURES, STATE, "SortLeft", "SortLeft", decision_id, n_demos),
        *("low_confidence", 0.4273, 0.7, 3.2, 18.0, 1, n_demos, 0, decision_id, 0, False),
        sent,
        0,
    )


def ack_msg(demo: Demonstration, n_demos: int) -> DemoAck:
    return DemoAck(demo.demo_id, demo.kind, True, "", demo.action, STATE, n_demos)


def sizes() -> dict[str, int]:
    """Encoded bytes of each message in a cycle (the bare baseline sends these sizes)."""
    sent = {"request": 2000, "status": 4000, "ack": 1000}
    examples: dict[str, tuple[Message, str]] = {
        "request": (request_msg(1000, True, 123.45), "r000"),
        "status": (status_msg("waiting", 1000, 1000, sent), "r000"),
        "ack": (
            ack_msg(Demonstration("hub-1a2b3c4d-1000", "request", "SortLeft", 1000, 0), 1000),
            "r000",
        ),
        "demo": (Demonstration("hub-1a2b3c4d-1000", "request", "SortLeft", 1000, 0), "hub"),
        "clock": (Clock(1.0, 1, 0), "world"),
    }
    return {k: len(encode(m, src, 5000, 123.45)) for k, (m, src) in examples.items()}


class StampedInbox:
    """The nodes' Inbox (a ``queue.Queue`` fed by zenoh callbacks), with arrival times."""

    def __init__(self) -> None:
        self._q: queue.Queue[tuple[str, bytes, float]] = queue.Queue()

    def push(self, key: str, payload: bytes) -> None:
        self._q.put((key, payload, time.monotonic()))

    def get(self, timeout: float) -> tuple[str, bytes, float] | None:
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def drain(self, limit: int = 1000) -> list[tuple[str, bytes, float]]:
        out = []
        while len(out) < limit:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                break
        return out


class Window:
    """The measurement window, given by the orchestrator on stdin: ``GO <start> <end>``."""

    def __init__(self) -> None:
        self.go = threading.Event()
        self.start = self.end = float("inf")

    def read_from_stdin(self, background: bool) -> None:
        def read() -> None:
            line = sys.stdin.readline().split()
            if line and line[0] == "GO":
                self.start, self.end = float(line[1]), float(line[2])
            else:  # the orchestrator went away: stop now
                self.start = self.end = time.monotonic()
            self.go.set()

        if background:
            threading.Thread(target=read, name="stdin", daemon=True).start()
        else:
            read()


class Snapshot:
    """Counters and CPU time at the first loop turn inside the window and after it."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.count: list[int] = []
        self.cpu: list[float] = []

    def take(self, count: int) -> None:
        self.t.append(time.monotonic())
        self.count.append(count)
        self.cpu.append(process_cpu_s())

    def step(self, window: Window, count: Any) -> bool:
        """Snapshot at the window's start and end (``count()`` is read then); True once
        the window and the drain after it are over."""
        now = time.monotonic()
        due = (window.start, window.end)
        if len(self.t) < 2 and now >= due[len(self.t)]:
            self.take(count())
        return now >= window.end + DRAIN

    def result(self) -> dict[str, float]:
        if len(self.t) < 2:
            return {"wall_s": 0.0, "count": 0, "cpu_s": 0.0}
        return {
            "wall_s": self.t[1] - self.t[0],
            "count": self.count[1] - self.count[0],
            "cpu_s": self.cpu[1] - self.cpu[0],
        }


# -- the hub process -------------------------------------------------------------------------


class TimedTransport(ZenohTransport):
    """ZenohTransport that notes when each demonstration put returned."""

    def __init__(self, config: Any) -> None:
        super().__init__(config)
        self.demo_put_at = 0.0

    def put(self, key: str, payload: bytes, *, reliable: bool = True) -> None:
        super().put(key, payload, reliable=reliable)
        if key.endswith("/demo"):
            self.demo_put_at = time.monotonic()


class InstantTeacher:
    """A teacher frontend that answers every queued request the moment it is called."""

    serving_robot = ""

    def __init__(self, arrivals: dict[str, float], window: Window, transport: TimedTransport):
        self.arrivals = arrivals  # robot id -> arrival time of its latest request sample
        self.window = window
        self.transport = transport
        self.latencies: list[float] = []

    def tick(self, hub: Any) -> None:
        while (req := hub.select()) is not None:
            rid = req.robot_id
            action = hub.oracle(rid, TRUTH, hub.robots[rid].state_dict())
            hub.demonstrate(rid, req.request_id, action)
            arrived = self.arrivals.get(rid)
            if arrived is not None and self.window.start <= arrived < self.window.end:
                self.latencies.append(self.transport.demo_put_at - arrived)

    def on_request_closed(self, hub: Any, robot_id: str, request_id: int) -> None:
        pass

    def on_autonomous_action(self, *args: Any) -> None:
        pass

    def on_taught_action(self, *args: Any) -> None:
        pass


def run_hub(args: argparse.Namespace) -> None:
    from teacher_hub.node import HubConfig, build_hub

    n = args.robots
    window = Window()
    with tempfile.TemporaryDirectory() as tmp:
        sc = make_scenario(n, args.session, tmp)
        net = bench_config(args.session, connect=(args.endpoint,))
        with TimedTransport(net) as transport:
            hub = build_hub(HubConfig(sc, net), transport)
            arrivals: dict[str, float] = {}
            teacher = InstantTeacher(arrivals, window, transport)
            hub.teacher = teacher
            inbox = StampedInbox()
            handles = [transport.subscribe(k, inbox.push) for k in hub.subscriptions()]
            liveliness: queue.Queue[tuple[str, bool]] = queue.Queue()
            hub.attach(lambda key, alive: liveliness.put((key, alive)))
            hub.recover_requests()
            signal_ready()
            window.read_from_stdin(background=True)
            online_reported = False
            snap = Snapshot()

            def demos() -> int:
                return sum(v.demos for v in hub.robots.values())

            def handle(item: tuple[str, bytes, float]) -> None:
                key, payload, arrived = item
                if key.endswith("/request"):
                    arrivals[key.rsplit("/", 2)[1]] = arrived
                hub.handle(key, payload)

            while not snap.step(window, demos):
                came_online = []
                while not liveliness.empty():  # as teacher_hub/node.py run
                    key, alive = liveliness.get_nowait()
                    if hub.on_liveliness(key, alive):
                        came_online.append(key.rsplit("/", 1)[-1])
                for rid in came_online:
                    hub.recover_requests(rid, timeout=1.0)
                if not online_reported and all(v.online for v in hub.robots.values()):
                    signal_ready("ONLINE")
                    online_reported = True
                item = inbox.get(timeout=0.05)
                if item is not None:
                    handle(item)
                    for more in inbox.drain(1000):
                        handle(more)
                    teacher.tick(hub)  # the instant teacher answers what was just queued
            summary = hub.summary()
            hub.close()
            for h in handles:
                h.close()
    report_child(
        {
            "window": snap.result(),
            "latency": teacher.latencies,
            "rejected": hub.rejections.count,
            "unacknowledged": summary["teacher"]["unacknowledged"],
            "answered": summary["teacher"]["requests_answered"],
            "queue_max": summary["teacher"]["queue_max"],
            "sent": dict(hub.out.sent),
        }
    )


def run_echo(args: argparse.Namespace) -> None:
    """The baseline server: bare zenoh, the hub's shape (callbacks → queue → main thread)."""
    import zenoh

    n = args.robots
    keys = Keys(args.session)
    size = sizes()
    window = Window()
    reply = bytes(size["demo"])
    with ZenohTransport(bench_config(args.session, connect=(args.endpoint,))) as transport:
        session = transport.session
        block = zenoh.CongestionControl.BLOCK
        publishers = {
            rid: session.declare_publisher(keys.demo(rid), congestion_control=block)
            for rid in robot_ids(n)
        }
        inbox = StampedInbox()
        online: set[str] = set()
        alive_lock = threading.Lock()

        def on_sample(sample: Any) -> None:
            inbox.push(str(sample.key_expr), sample.payload.to_bytes())

        def on_token(sample: Any) -> None:
            with alive_lock:
                online.add(str(sample.key_expr).rsplit("/", 1)[-1])

        subs = [
            session.declare_subscriber(keys.all_robots(s), on_sample)
            for s in ("request", "status", "act/done", "ack")
        ]
        subs += [session.declare_subscriber(k, on_sample) for k in (keys.clock, keys.snapshot)]
        subs.append(
            session.liveliness().declare_subscriber(keys.all_robot_tokens, on_token, history=True)
        )
        token = session.liveliness().declare_token(keys.hub_token("hub"))
        signal_ready()
        window.read_from_stdin(background=True)
        online_reported = False
        snap = Snapshot()
        got: Counter[str] = Counter()
        latencies: list[float] = []
        while not snap.step(window, lambda: got["ack"]):
            if not online_reported and len(online) >= n:
                signal_ready("ONLINE")
                online_reported = True
            item = inbox.get(timeout=0.05)
            batch = [item, *inbox.drain(1000)] if item is not None else []
            for key, payload, arrived in batch:
                if key.endswith("/request"):
                    if payload[0] == 1:
                        publishers[key.rsplit("/", 2)[1]].put(reply)
                        if window.start <= arrived < window.end:
                            latencies.append(time.monotonic() - arrived)
                elif key.endswith("/ack"):
                    got["ack"] += 1
        token.undeclare()
        for s in subs:
            s.undeclare()
        for p in publishers.values():
            p.undeclare()
    report_child(
        {
            "window": snap.result(),
            "latency": latencies,
            "rejected": 0,
            "unacknowledged": 0,
            "answered": got["ack"],
            "queue_max": 0,
            "sent": {"demo": got["ack"]},
        }
    )


# -- the simulated robots --------------------------------------------------------------------


class SimRobot:
    """One robot's side of the request conversation (robot_agent/core.py, no learning)."""

    def __init__(self, rid: str, keys: Keys, transport: ZenohTransport, bare: bool) -> None:
        self.rid = rid
        self.keys = keys
        self.transport = transport
        self.bare = bare
        self.out = Outbox(transport, rid, self.sim_time)
        self.request_id = 0
        self.decision_id = 0
        self.n_demos = 0
        self.opened_at = 0.0  # wall (monotonic) time the open request was sent
        self.payload: bytes | None = None  # the open request, for the queryable
        self.done = 0

    @staticmethod
    def sim_time() -> float:
        return time.monotonic()

    def attach(self) -> list[Any]:
        t = self.transport
        return [
            t.declare_queryable(self.keys.request(self.rid), self._answer_query),
            t.declare_token(self.keys.robot_token(self.rid)),
        ]

    def _answer_query(self, _selector: str) -> list[tuple[str, bytes]]:
        payload = self.payload
        return [(self.keys.request(self.rid), payload)] if payload is not None else []


class Loader:
    """Several simulated robots on one zenoh session, in one process, on one thread."""

    def __init__(self, args: argparse.Namespace, transport: ZenohTransport) -> None:
        self.args = args
        self.keys = Keys(args.session)
        self.transport = transport
        self.bare = args.mode == "bare"
        ids = robot_ids(args.robots)[args.index :: args.loaders]
        self.robots = {rid: SimRobot(rid, self.keys, transport, self.bare) for rid in ids}
        self.rejections = Rejections("bench-loader")
        self.size = sizes()
        self.window = Window()
        self.latencies: list[float] = []
        self.clock_out = Outbox(transport, "world", time.monotonic)
        self.clock_seq = 0
        self.think = args.think_ms / 1e3
        self.rng = random.Random(args.index)
        self.due: list[tuple[float, str]] = []  # (time, robot id) of requests to open

    def schedule(self, r: SimRobot, now: float, first: bool = False) -> None:
        """Open the robot's next request: at once, or after a think time (jittered ±50%)."""
        if self.think <= 0:
            self.open_request(r)
        else:
            pause = self.think * (self.rng.random() if first else self.rng.uniform(0.5, 1.5))
            heapq.heappush(self.due, (now + pause, r.rid))

    def open_due(self, now: float) -> float:
        """Open the requests that are due; returns seconds until the next one."""
        while self.due and self.due[0][0] <= now:
            _, rid = heapq.heappop(self.due)
            self.open_request(self.robots[rid])
        return self.due[0][0] - now if self.due else 1.0

    def _bare(self, kind: str, opened: bool = False) -> bytes:
        buf = bytearray(self.size[kind])
        BARE.pack_into(buf, 0, 1 if opened else 0)
        return bytes(buf)

    def open_request(self, r: SimRobot) -> None:
        r.request_id += 1
        r.decision_id += 1
        r.opened_at = time.monotonic()
        k = self.keys
        if self.bare:
            self.transport.put(k.request(r.rid), self._bare("request", opened=True))
            self.transport.put(k.status(r.rid), self._bare("status"), reliable=False)
            return
        msg = request_msg(r.request_id, True, r.opened_at)
        r.payload = encode(msg, r.rid, 0, r.opened_at)  # the queryable's copy, as the robot
        r.out.send(k.request(r.rid), msg)
        self.status(r, "waiting")

    def status(self, r: SimRobot, mode: str) -> None:
        sent = dict(r.out.sent) | {"status": r.out.sent["status"] + 1}
        r.out.send(
            self.keys.status(r.rid),
            status_msg(mode, r.decision_id, r.n_demos, sent),
            reliable=False,
        )

    def on_demo(self, key: str, payload: bytes) -> None:
        rid = key.rsplit("/", 2)[1]
        r = self.robots.get(rid)
        if r is None:
            return
        k = self.keys
        if self.bare:
            t = time.monotonic()
            self.transport.put(k.ack(rid), self._bare("ack"))
            self.transport.put(k.request(rid), self._bare("request"))
            self.transport.put(k.status(rid), self._bare("status"), reliable=False)
        else:
            env = self.rejections.decode(key, payload, Demonstration)
            if env is None:
                return
            t = time.monotonic()
            demo = env.body
            assert isinstance(demo, Demonstration)
            if demo.kind != "request" or demo.request_id != r.request_id:
                return
            r.n_demos += 1
            r.out.send(k.ack(rid), ack_msg(demo, r.n_demos))
            r.payload = None
            r.out.send(k.request(rid), request_msg(r.request_id, False, r.opened_at))
            self.status(r, "taught")
        if self.window.start <= r.opened_at < self.window.end:
            self.latencies.append(t - r.opened_at)
            r.done += 1
        if (now := time.monotonic()) < self.window.end:
            self.schedule(r, now)

    def tick_clock(self, now: float) -> None:
        self.clock_seq += 1
        if self.bare:
            self.transport.put(self.keys.clock, self._bare("clock"), reliable=False)
        else:
            self.clock_out.send(self.keys.clock, Clock(1.0, 1, 0), reliable=False)


def run_loader(args: argparse.Namespace) -> None:
    with ZenohTransport(bench_config(args.session, connect=(args.endpoint,))) as transport:
        loader = Loader(args, transport)
        demos: queue.Queue[tuple[str, bytes]] = queue.Queue()
        handles = []
        for r in loader.robots.values():
            handles += r.attach()
            handles.append(
                transport.subscribe(loader.keys.demo(r.rid), lambda k, p: demos.put((k, p)))
            )
        signal_ready()
        loader.window.read_from_stdin(background=False)
        cpu0 = process_cpu_s()
        start = time.monotonic()
        for r in loader.robots.values():
            loader.schedule(r, start, first=True)
        next_clock = start
        end = loader.window.end + DRAIN
        while (now := time.monotonic()) < end:
            if args.index == 0 and now >= next_clock:
                loader.tick_clock(now)
                next_clock += CLOCK_PERIOD
            wait = loader.open_due(now) if now < loader.window.end else 0.01
            try:
                key, payload = demos.get(timeout=max(0.0, min(0.01, wait)))
            except queue.Empty:
                continue
            loader.on_demo(key, payload)
        cpu = process_cpu_s() - cpu0
        for h in handles:
            h.close()
    report_child(
        {
            "latency": loader.latencies,
            "done": {rid: r.done for rid, r in loader.robots.items()},
            "cpu_s": cpu,
            "rejected": loader.rejections.count,
        }
    )


# -- orchestration ---------------------------------------------------------------------------


def run_case(
    args: argparse.Namespace, children: Children, endpoint: str, n: int, think_ms: float, mode: str
):
    script = str(Path(__file__).resolve())
    session = session_name("hub")
    common = ["--session", session, "--endpoint", endpoint, "--robots", str(n)]
    server_role = "hub" if mode == "project" else "echo"
    profile = ["--profile", str(args.profile)] if args.profile else []
    server = children.start(
        [script, "--role", server_role, *common, *profile], stdin=subprocess.PIPE
    )
    wait_ready(server)
    loaders = [
        children.start(
            [
                *(script, "--role", "loader", *common, "--mode", mode),
                *("--think-ms", str(think_ms)),
                *("--loaders", str(args.loaders), "--index", str(i)),
            ],
            stdin=subprocess.PIPE,
        )
        for i in range(args.loaders)
    ]
    for p in loaders:
        wait_ready(p)
    wait_ready(server, "ONLINE")
    start = time.monotonic() + 0.1 + args.warmup
    end = start + args.duration
    for p in (server, *loaders):
        send_line(p, f"GO {start} {end}")
    budget = args.warmup + args.duration + DRAIN + 30
    robot_results = [read_result(p, timeout=budget) for p in loaders]
    hub = read_result(server, timeout=budget)
    return hub, robot_results


def summarise(
    n: int, think_ms: float, mode: str, hub: dict[str, Any], robots: list[dict[str, Any]]
):
    w = hub["window"]
    rtt = [x for r in robots for x in r["latency"]]
    done = {rid: c for r in robots for rid, c in r["done"].items()}
    per_s = w["count"] / w["wall_s"] if w["wall_s"] > 0 else float("nan")
    return {
        "robots": n,
        "think_ms": think_ms,
        "mode": mode,
        "requests_per_s": per_s,
        "window_s": w["wall_s"],
        "answered_in_window": w["count"],
        "hub_queue_latency": percentiles_us(hub["latency"]),
        "robot_round_trip": percentiles_us(rtt),
        "hub_cpu_share": w["cpu_s"] / w["wall_s"] if w["wall_s"] > 0 else float("nan"),
        "hub_cpu_us_per_request": w["cpu_s"] / w["count"] * 1e6 if w["count"] else float("nan"),
        "loader_cpu_s": [r["cpu_s"] for r in robots],
        "per_robot_done_min": min(done.values()) if done else 0,
        "per_robot_done_max": max(done.values()) if done else 0,
        "hub_rejected": hub["rejected"],
        "robot_rejected": sum(r["rejected"] for r in robots),
        "hub_unacknowledged_at_end": hub["unacknowledged"],
        "hub_messages_sent": hub["sent"],
    }


def label(n: int, think_ms: float) -> str:
    return f"{n} robots" + (f", {think_ms:g} ms pause" if think_ms else ", saturating")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few seconds (smoke test)")
    parser.add_argument(
        "--robots", default=None, help="robot counts of the saturating cases (default 10,25,50)"
    )
    parser.add_argument(
        "--paced",
        default=None,
        metavar="N:MS,...",
        help="paced cases: N robots pausing MS ms between a demonstration and their next"
        " request (default 1:20, one robot asking about 50 times a second, and 50:100, ten"
        " requests a second per robot)",
    )
    parser.add_argument("--think-ms", type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument("--loaders", type=int, default=2, help="robot simulator processes")
    parser.add_argument("--duration", type=float, default=None, help="window seconds")
    parser.add_argument("--warmup", type=float, default=None, help="seconds before the window")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON result file")
    parser.add_argument(
        "--profile",
        type=Path,
        default=None,
        metavar="DIR",
        help="run the hub under pyinstrument and write its report to DIR",
    )
    parser.add_argument("--role", choices=("main", "hub", "echo", "loader"), default="main")
    parser.add_argument("--mode", choices=("bare", "project"), default="project")
    parser.add_argument("--session", default="")
    parser.add_argument("--endpoint", default="")
    parser.add_argument("--index", type=int, default=0)
    args = parser.parse_args()
    if args.role == "main":
        default_saturating = "10" if args.quick else "10,25,50"
        saturating = args.robots if args.robots is not None else default_saturating
        paced = args.paced if args.paced is not None else ("10:20" if args.quick else "1:20,50:100")
        plan = [(int(x), 0.0) for x in saturating.split(",") if x]
        for item in filter(None, paced.split(",")):
            n, ms = item.split(":")
            plan.append((int(n), float(ms)))
        args.duration = args.duration or (1.5 if args.quick else 5.0)
        args.warmup = args.warmup if args.warmup is not None else (0.5 if args.quick else 1.0)
    else:
        args.robots = int(args.robots)
    if args.role == "hub":
        with profiled(args.profile, f"hub-{args.robots}"):
            run_hub(args)
        return
    if args.role == "echo":
        run_echo(args)
        return
    if args.role == "loader":
        run_loader(args)
        return

    con = console()
    machine = machine_info()
    watch = LoadWatch()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cases: list[dict[str, Any]] = []
    with Children() as children:
        children.router(port)
        for n, think in plan:
            for mode in ("bare", "project"):
                hub, robots = run_case(args, children, endpoint, n, think, mode)
                cases.append(summarise(n, think, mode, hub, robots))
                c = cases[-1]
                con.log(f"{label(n, think)}, {mode}: {c['requests_per_s']:.0f} requests/s")
    load = watch.stop()

    rows = []
    comparisons = []
    for n, think in plan:
        case = [c for c in cases if (c["robots"], c["think_ms"]) == (n, think)]
        b = next(c for c in case if c["mode"] == "bare")
        p = next(c for c in case if c["mode"] == "project")
        comp = {
            "robots": n,
            "think_ms": think,
            "throughput_ratio": ratio(p["requests_per_s"], b["requests_per_s"]),
            "hub_latency_ratio_p50": ratio(
                p["hub_queue_latency"]["p50_us"], b["hub_queue_latency"]["p50_us"]
            ),
            "hub_latency_ratio_p99": ratio(
                p["hub_queue_latency"]["p99_us"], b["hub_queue_latency"]["p99_us"]
            ),
            "round_trip_ratio_p50": ratio(
                p["robot_round_trip"]["p50_us"], b["robot_round_trip"]["p50_us"]
            ),
            "round_trip_ratio_p99": ratio(
                p["robot_round_trip"]["p99_us"], b["robot_round_trip"]["p99_us"]
            ),
            "cpu_per_request_ratio": ratio(
                p["hub_cpu_us_per_request"], b["hub_cpu_us_per_request"]
            ),
        }
        comparisons.append(comp)
        for c, r in ((p, comp), (b, None)):
            rows.append(
                (
                    str(n),
                    f"{think:g}",
                    "hub (ours)" if c is p else "bare echo",
                    fmt(c["requests_per_s"]),
                    fmt_ratio(r["throughput_ratio"]) if r else "",
                    fmt(c["hub_queue_latency"]["p50_us"]),
                    fmt(c["hub_queue_latency"]["p99_us"]),
                    fmt_ratio(r["hub_latency_ratio_p99"]) if r else "",
                    fmt(c["robot_round_trip"]["p50_us"]),
                    fmt_ratio(r["round_trip_ratio_p50"]) if r else "",
                    fmt(c["robot_round_trip"]["p99_us"]),
                    fmt_ratio(r["round_trip_ratio_p99"]) if r else "",
                    f"{c['hub_cpu_share']:.0%}",
                    fmt(c["hub_cpu_us_per_request"]),
                    fmt_ratio(r["cpu_per_request_ratio"]) if r else "",
                    f"{c['per_robot_done_min']}-{c['per_robot_done_max']}",
                )
            )
    title = (
        f"Hub throughput, teacher answering at once, vs a bare zenoh echo ({args.loaders} robot"
        f" processes, {args.duration:.1f} s windows; load average"
        f" {load['load_average_before']:.2f} → {load['load_average_after']:.2f}, machine CPU"
        f" busy {load['machine_cpu_busy_share']:.0%} of {machine['cpus']})"
    )
    columns = (
        *("robots", "pause ms", "server", "requests/s", "ratio", "queue p50 µs"),
        *("queue p99 µs", "p99 ratio"),
        *("round trip p50 µs", "p50 ratio", "round trip p99 µs", "p99 ratio", "hub CPU"),
        *("hub CPU µs/request", "ratio", "served per robot"),
    )
    con.print(table(title, columns, rows))
    con.print(
        "queue = request arrival at the hub → demonstration put; round trip = robot sends"
        " the request → decodes the demonstration; pause = a robot's wait between a"
        " demonstration and its next request (0: saturating); ratios are ours / bare."
    )
    report = {
        "benchmark": "hub",
        "quick": args.quick,
        "machine": machine,
        "load": load,
        "method": {
            "loaders": args.loaders,
            "duration_s": args.duration,
            "warmup_s": args.warmup,
            "payload_bytes": sizes(),
            "per_cycle": "robot: request(open) + status; hub: demo; robot: ack, request"
            "(answered), status; then the next request at once",
            "hub": "HubCore from build_hub on teacher_hub/node.py's loop, teacher answering"
            " every queued request after each batch",
            "bare": "same robots and sizes as raw bytes; echo: zenoh callbacks -> queue ->"
            " main thread -> put",
        },
        "cases": cases,
        "comparisons": comparisons,
    }
    con.print(f"wrote {write_json(args.out, report)}")


if __name__ == "__main__":
    main()
