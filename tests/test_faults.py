"""Faults over real processes and real zenoh (docs/faults.md): a robot, the hub, the world
and the router SIGKILLed mid-session, and one robot's host partitioned away for longer
than the zenoh lease. In every case the session still learns Task 1 to completion and
every demonstration the hub saw acknowledged is in the robot's database (the count is
printed). Each test starts `flexmlfd up` (with its restart policy) or, for the
partition, processes in network namespaces (tests/netns.py).

A test-side probe records the traffic that the assertions are about: requests,
demonstrations, acknowledgements, action commands and completions, status, clock and
liveliness. It is opened after the processes are spawned (never fork zenoh)."""

from __future__ import annotations

import json
import re
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import psutil
import pytest

from deploy.launcher import RestartPolicy
from protocol.errors import ConfigError, FlexmlfdError
from protocol.keys import KeyKind, Keys
from protocol.messages import (
    ActionCommand,
    ActionDone,
    Clock,
    DemoAck,
    Demonstration,
    Request,
    Status,
    decode,
)
from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from tests.conftest import REPO, Processes, exit_code, free_port, wait_until
from tests.test_durability import assert_same_decisions, offline_policy

pytestmark = pytest.mark.integration

TASK1 = REPO / "world_sim/tasks/ballsort/scenarios/task1.toml"
ROBOTS = ("A", "B")
SPEED = 20


# -- scenario and processes -----------------------------------------------------------------


def quick_task1(tmp_path: Path, mode: str = "peer") -> Path:
    """Task 1, shortened: two clean episodes to learn, one to evaluate."""
    text = TASK1.read_text()
    for old, new in (
        ("clean_episodes = 3", "clean_episodes = 2"),
        ("eval_episodes = 2", "eval_episodes = 1"),
        ("router = true", f'router = true\nmode = "{mode}"'),
    ):
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / f"task1-quick-{mode}.toml"
    path.write_text(text)
    return path


def up(
    processes: Processes,
    scenario: Path,
    session: str,
    data: Path,
    port: int,
    *,
    speed: float = SPEED,
    restart: str = "robot",
    backoff: float = 0.5,
    max_restarts: int = 3,
) -> subprocess.Popen:
    return processes.up(
        "up",
        str(scenario),
        session=session,
        data_dir=data,
        port=port,
        speed=speed,
        timeout=400,
        extra=(
            "--restart",
            restart,
            "--restart-backoff",
            str(backoff),
            "--max-restarts",
            str(max_restarts),
        ),
    )


def child(up_proc: subprocess.Popen, name: str) -> psutil.Process | None:
    """The launcher's live child process ``name`` (robot-A, hub, world, router), if any."""
    try:
        kids = psutil.Process(up_proc.pid).children()
    except psutil.NoSuchProcess:
        return None
    for kid in kids:
        try:
            cmd = kid.cmdline()
        except psutil.Error:
            continue
        if len(cmd) < 4 or cmd[1:3] != ["-m", "deploy.cli"]:
            continue
        role = cmd[3]
        if role == "robot" and "--id" in cmd:
            role = f"robot-{cmd[cmd.index('--id') + 1]}"
        if role == name and kid.status() != psutil.STATUS_ZOMBIE:
            return kid
    return None


def sigkill(proc: psutil.Process) -> float:
    """Kill ``proc``, wait until it is gone; returns the (monotonic) time of the kill."""
    at = time.monotonic()
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    return at


def read(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def stored(db: Path) -> list[str]:
    """Demonstration ids in a robot's database, in order."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as conn:
        return [r[0] for r in conn.execute("SELECT demo_id FROM demos ORDER BY seq")]


# -- the probe ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Seen:
    at: float  # test's monotonic clock
    sim: float  # the envelope's time
    body: Any


class Probe:
    """Records, by robot, what the fault assertions look at (from zenoh's thread)."""

    KINDS = {
        KeyKind.ACK: DemoAck,
        KeyKind.DEMO: Demonstration,
        KeyKind.REQUEST: Request,
        KeyKind.STATUS: Status,
        KeyKind.ACT: ActionCommand,
        KeyKind.ACT_DONE: ActionDone,
    }

    def __init__(self, keys: Keys, net: SessionConfig) -> None:
        self.keys = keys
        self.lock = threading.Lock()
        self.seen: dict[tuple[KeyKind, str], list[Seen]] = defaultdict(list)
        self.clock: list[Seen] = []
        self.tokens: list[tuple[float, str, bool]] = []
        self.transport = ZenohTransport(net)
        for suffix in ("ack", "demo", "request", "status", "act", "act/done"):
            self.transport.subscribe(keys.all_robots(suffix), self._on_sample)
        self.transport.subscribe(keys.clock, self._on_sample)
        for expr in (keys.all_robot_tokens, keys.all_hub_tokens, keys.world_token):
            self.transport.watch_liveliness(expr, self._on_token)

    def close(self) -> None:
        self.transport.close()

    def _on_token(self, key: str, alive: bool) -> None:
        with self.lock:
            self.tokens.append((time.monotonic(), key.removeprefix(self.keys.root + "/"), alive))

    def _on_sample(self, key: str, payload: bytes) -> None:
        try:
            parsed = self.keys.parse(key)
            env = decode(payload)
        except FlexmlfdError:
            return
        seen = Seen(time.monotonic(), env.time, env.body)
        with self.lock:
            if parsed.kind is KeyKind.CLOCK and isinstance(env.body, Clock):
                self.clock.append(seen)
            elif isinstance(env.body, self.KINDS.get(parsed.kind, ())):
                self.seen[(parsed.kind, parsed.owner)].append(seen)

    def get(self, kind: KeyKind, rid: str, since: float = 0.0) -> list[Any]:
        with self.lock:
            return [s.body for s in self.seen[(kind, rid)] if s.at >= since]

    def timed(self, kind: KeyKind, rid: str) -> list[Seen]:
        with self.lock:
            return list(self.seen[(kind, rid)])

    def acked(self, rid: str) -> list[str]:
        """Ids of the demonstrations ``rid`` acknowledged as stored."""
        return [a.demo_id for a in self.get(KeyKind.ACK, rid) if a.stored]

    def n_acked(self) -> int:
        return sum(len(self.acked(r)) for r in ROBOTS)

    def open_request(self, rid: str) -> int | None:
        """The robot's open request id as its request messages tell, or None."""
        reqs = self.get(KeyKind.REQUEST, rid)
        return reqs[-1].request_id if reqs and reqs[-1].open else None

    def token(self, name: str) -> list[tuple[float, bool]]:
        with self.lock:
            return [(t, alive) for t, key, alive in self.tokens if key == name]

    def last_clock(self) -> Seen | None:
        with self.lock:
            return self.clock[-1] if self.clock else None


def probe_net(session: str, port: int, mode: str = "peer") -> SessionConfig:
    return SessionConfig(
        session=session, mode=mode, connect=(f"tcp/127.0.0.1:{port}",), multicast=False
    )


def until(cond: Callable[[], bool], timeout: float, what: str, log: Callable[[], str]) -> None:
    assert wait_until(cond, timeout, interval=0.005), f"timed out waiting for {what}\n{log()}"


class Logs:
    """The launcher's output and its children's logs (DATA_DIR/logs/NAME.log)."""

    def __init__(self, processes: Processes, data: Path) -> None:
        self.processes, self.data = processes, data

    def up(self) -> str:
        return self.processes.log("up")

    def of(self, name: str) -> Callable[[], str]:
        return lambda: read(self.data / "logs" / f"{name}.log")


# -- what every fault test checks at the end ------------------------------------------------

_TOTAL: Counter[str] = Counter()  # over every fault test of this run (issue 8 asks for it)


def account(acked: list[str], on_disk: list[str]) -> None:
    _TOTAL["acknowledged"] += len(acked)
    _TOTAL["present"] += len(set(acked) & set(on_disk))
    _TOTAL["stored"] += len(on_disk)


@pytest.fixture(scope="module", autouse=True)
def _print_total(request):
    """After all fault tests: how many acknowledged demonstrations, and how many of them
    are in the robots' databases."""
    yield
    if _TOTAL["acknowledged"]:
        line = (
            f"fault tests: {_TOTAL['present']} of {_TOTAL['acknowledged']} acknowledged "
            f"demonstrations are in the robots' databases ({_TOTAL['stored']} stored in all)"
        )
        reporter = request.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.write_line("")
            reporter.write_line(line)
        else:
            print(line)


def assert_completed_and_consistent(
    data: Path, probe: Probe, exact: set[str] = frozenset(ROBOTS), one_hub: bool = True
) -> dict:
    """The session learned to completion and nothing acknowledged is lost.

    Every acknowledgement the probe saw is in the robot's database, stored once. For the
    robots in ``exact`` the database holds exactly what was acknowledged and the hub's
    count equals it; for another (its process or its link died with a demonstration in
    flight) the hub's count is a lower bound and the gap is at most what the hub still
    has unacknowledged. (A restarted hub counts only what it sent itself: ``one_hub``
    False leaves its counts to the caller.) Returns the summary."""
    summary = json.loads((data / "summary.json").read_text())
    assert summary["phase"] == "done", summary
    unacked = summary["teacher"]["unacknowledged"]
    for rid in ROBOTS:
        r = summary["robots"][rid]
        assert r["learned"], f"robot {rid} did not learn: {r}"
        on_disk = stored(data / f"robot-{rid}.sqlite")
        acked = probe.acked(rid)
        account(acked, on_disk)
        assert len(on_disk) == len(set(on_disk)), f"{rid}: a demonstration stored twice"
        assert set(acked) <= set(on_disk), (
            f"{rid}: acknowledged, not stored: {set(acked) - set(on_disk)}"
        )
        hub = r["demonstrations"] + r["corrections"]
        robot = r["robot_reported_demos"] + r["robot_reported_corrections"]
        assert robot == len(on_disk), (rid, r, len(on_disk))
        if rid in exact:
            assert set(acked) == set(on_disk), (rid, set(on_disk) - set(acked))
        if one_hub and rid in exact:
            assert hub == len(on_disk), (rid, hub, len(on_disk))
        elif one_hub:
            assert hub <= len(on_disk) <= hub + unacked, (rid, hub, len(on_disk), unacked)
        counted = f"hub counted {hub}" if one_hub else f"the last hub counted {hub}"
        print(
            f"robot {rid}: {len(acked)} acknowledged (probe), {counted}, "
            f"{len(on_disk)} in its database, all acknowledged present: "
            f"{set(acked) <= set(on_disk)}"
        )
    return summary


# -- the restart policy on its own ----------------------------------------------------------


def test_restart_policy_parses_validates_and_backs_off():
    p = RestartPolicy.parse("robot, world", max_restarts=4, backoff=0.5)
    assert p.roles == ("robot", "world") and p.max_restarts == 4
    assert [p.delay(n) for n in (1, 2, 3)] == [0.5, 1.0, 2.0]
    assert RestartPolicy(backoff=20).delay(3) == 30.0  # capped at backoff_max
    assert RestartPolicy.parse("none").roles == () == RestartPolicy.parse("").roles
    with pytest.raises(ConfigError, match="viewer"):
        RestartPolicy.parse("robot,viewer")
    with pytest.raises(ConfigError, match="max_restarts"):
        RestartPolicy(max_restarts=-1)
    with pytest.raises(ConfigError, match="restart_backoff"):
        RestartPolicy(backoff=-1)


# -- 1. a robot SIGKILLed mid-learning ------------------------------------------------------


def test_killed_robot_is_restarted_and_resumes_from_its_database(tmp_path, session_name, processes):
    """SIGKILL robot A after its third acknowledged demonstration: the launcher restarts
    it, it reloads every stored demonstration and decides with the same policy as before
    (checked against a policy fitted offline from its database), and the session learns
    to completion with the hub's counts matching the databases."""
    port, data = free_port(), tmp_path / "run"
    scenario = quick_task1(tmp_path)
    proc = up(processes, scenario, session_name, data, port)
    logs = Logs(processes, data)
    until(lambda: child(proc, "robot-A") is not None, 60, "robot A", logs.up)
    keys = Keys(session_name)
    probe = Probe(keys, probe_net(session_name, port))
    try:
        until(lambda: len(probe.acked("A")) >= 3, 120, "3 demonstrations to A", logs.up)
        first = child(proc, "robot-A")
        killed_at = sigkill(first)
        db = data / "robot-A.sqlite"
        acked_before, on_disk = probe.acked("A"), stored(db)
        assert set(acked_before) <= set(on_disk), "acknowledged before the kill, not stored"
        # (a demonstration stored in the instant before the kill may not be acknowledged)
        assert len(on_disk) - len(acked_before) <= 1

        until(lambda: "restarted robot-A" in processes.log("up"), 60, "a restart", logs.up)
        restarted = child(proc, "robot-A")
        assert restarted is not None and restarted.pid != first.pid
        robot_log = logs.of("robot-A")
        until(lambda: "restored" in robot_log(), 60, "the restore", robot_log)
        restored = int(re.search(r"robot A restored (\d+) demonstrations", robot_log()).group(1))
        assert restored == len(on_disk)

        # the restarted robot decides with the policy its database gives, at once
        sc = load_scenario(str(scenario), session=session_name, data_dir=str(data))
        policy, size = offline_policy(db, sc, "A", first=len(on_disk))

        def after() -> list[Status]:
            return [s for s in probe.get(KeyKind.STATUS, "A", killed_at) if s.policy_size == size]

        until(
            lambda: any(s.state for s in after()),
            60,
            "a decision of the restored policy",
            robot_log,
        )
        assert assert_same_decisions(after(), policy, size) >= 1

        assert exit_code(proc, 400) == 0, processes.log("up")
    finally:
        probe.close()
    out = processes.log("up")
    assert "robot-A killed by SIGKILL; restarting it in 0.5 s (restart 1 of at most 3)" in out
    assert out.count("restarted robot-A") == 1 and "restarted robot-B" not in out
    assert "--- flexmlfd up: restart 1: the previous process killed by SIGKILL ---" in read(
        data / "logs/robot-A.log"
    )
    assert_completed_and_consistent(data, probe, exact={"B"})


def test_launcher_gives_up_after_max_restarts(tmp_path, session_name, processes):
    """A robot that keeps dying is restarted at most --max-restarts times; its next
    death ends the run as a failure, with the reason logged."""
    port, data = free_port(), tmp_path / "run"
    proc = up(processes, quick_task1(tmp_path), session_name, data, port, max_restarts=1)
    logs = Logs(processes, data)
    until(lambda: child(proc, "robot-B") is not None, 60, "robot B", logs.up)
    sigkill(child(proc, "robot-B"))
    until(lambda: "restarted robot-B" in processes.log("up"), 60, "a restart", logs.up)
    until(lambda: child(proc, "robot-B") is not None, 60, "robot B again", logs.up)
    sigkill(child(proc, "robot-B"))
    assert exit_code(proc, 60) == 1, processes.log("up")
    assert (
        "robot-B killed by SIGKILL: giving up after 1 restart(s) (--max-restarts 1)"
        in processes.log("up")
    )


# -- 2. the hub SIGKILLed -------------------------------------------------------------------


def test_killed_hub_is_restarted_and_recovers_the_pending_requests(
    tmp_path, session_name, processes
):
    """The hub is SIGKILLed twice. First while both robots wait for their first
    demonstration: with no data they cannot become confident, so the requests stay open
    through the outage while the robots keep deciding on every observation; the new hub
    recovers exactly those two requests and answers them. Then again mid-learning. The
    session completes; every acknowledgement is in the databases, and the last hub
    counts exactly the demonstrations it sent."""
    port, data = free_port(), tmp_path / "run"
    proc = up(
        processes, quick_task1(tmp_path), session_name, data, port, speed=10, restart="robot,hub"
    )
    logs = Logs(processes, data)
    hub_log = logs.of("hub")
    until(lambda: child(proc, "hub") is not None, 60, "the hub", logs.up)
    keys = Keys(session_name)
    probe = Probe(keys, probe_net(session_name, port))
    try:
        # 1. both robots asked, nobody answered yet: kill the hub
        until(
            lambda: all(probe.open_request(r) is not None for r in ROBOTS),
            120,
            "two requests",
            hub_log,
        )
        hub1 = child(proc, "hub")
        killed_at = sigkill(hub1)
        assert not any(probe.get(KeyKind.DEMO, r) for r in ROBOTS), "a demonstration slipped out"
        open_at_kill = {r: probe.open_request(r) for r in ROBOTS}
        until(lambda: "restarted hub" in processes.log("up"), 60, "the hub's restart", logs.up)
        until(lambda: hub_log().count("recovered") >= 2, 60, "the new hub", hub_log)
        recovered_at = time.monotonic()
        assert re.search(r"hub hub up; recovered 2 pending request\(s\)", hub_log()), hub_log()
        for rid in ROBOTS:
            # the robot kept its request open and kept deciding (status on every change
            # and as a heartbeat) while no hub was there
            during = [
                s.body
                for s in probe.timed(KeyKind.STATUS, rid)
                if killed_at <= s.at <= recovered_at
            ]
            assert len(during) >= 3, (rid, len(during))
            assert all(s.mode == "waiting" and s.reason == "no_data" for s in during), during
            changed = [
                q.body
                for q in probe.timed(KeyKind.REQUEST, rid)
                if killed_at <= q.at <= recovered_at
            ]
            assert not changed, f"{rid}'s request changed while no hub was there: {changed}"
        # the new hub answers the requests it recovered (the robots never sent them again)
        until(
            lambda: all(
                any(
                    not q.open and q.request_id == open_at_kill[r] and q.reason == "answered"
                    for q in probe.get(KeyKind.REQUEST, r)
                )
                for r in ROBOTS
            ),
            60,
            "the recovered requests answered",
            hub_log,
        )
        for rid in ROBOTS:
            assert [q.request_id for q in probe.get(KeyKind.REQUEST, rid) if q.open].count(
                open_at_kill[rid]
            ) == 1, "a request was sent twice"

        # 2. again, mid-learning
        until(lambda: probe.n_acked() >= 5, 120, "5 demonstrations", hub_log)
        sigkill(child(proc, "hub"))
        until(
            lambda: processes.log("up").count("restarted hub") == 2,
            60,
            "the second restart",
            logs.up,
        )
        assert exit_code(proc, 400) == 0, processes.log("up")
    finally:
        probe.close()
    assert "restarted robot" not in processes.log("up")
    summary = assert_completed_and_consistent(data, probe, one_hub=False)
    # demonstration ids name the hub process that sent them; the last hub counts exactly
    # those it sent and saw acknowledged
    hub_of = lambda demo_id: demo_id.rsplit("-", 1)[0]  # noqa: E731
    senders = {hub_of(a) for r in ROBOTS for a in probe.acked(r)}
    assert len(senders) >= 2, senders  # the first hub sent none; the second did
    last_up = max(t for t, alive in probe.token("hub/hub") if alive)
    last = {hub_of(d.demo_id) for r in ROBOTS for d in probe.get(KeyKind.DEMO, r, last_up)}
    assert len(last) <= 1, last
    for rid in ROBOTS:
        mine = [a for a in probe.acked(rid) if hub_of(a) in last]
        r = summary["robots"][rid]
        assert r["demonstrations"] + r["corrections"] == len(mine), (rid, r, len(mine))


# -- 3. the world SIGKILLed -----------------------------------------------------------------


def _unfinished(probe: Probe, rid: str, before: float = float("inf")) -> list[ActionCommand]:
    """Action commands of ``rid`` sent before ``before`` that no act_done answered."""
    done = {d.decision_id for d in probe.get(KeyKind.ACT_DONE, rid)}
    return [
        s.body
        for s in probe.timed(KeyKind.ACT, rid)
        if s.at < before and s.body.decision_id not in done
    ]


def test_killed_world_pauses_the_robots_and_resumes_its_clock(tmp_path, session_name, processes):
    """SIGKILL the world while a robot's action runs. The robots wait (no observations,
    no crash, no restart); the launcher restarts the world, which resumes its clock after
    the last time it published and starts the next episode. An action that was in flight
    is abandoned by its robot (its completion can never come) and nothing is executed or
    reported twice; the session learns to completion."""
    port, data = free_port(), tmp_path / "run"
    proc = up(
        processes, quick_task1(tmp_path), session_name, data, port, restart="robot,world", backoff=1
    )
    logs = Logs(processes, data)
    world_log = logs.of("world")
    until(lambda: child(proc, "world") is not None, 60, "the world", logs.up)
    robots = {r: child(proc, f"robot-{r}") for r in ROBOTS}
    probe = Probe(Keys(session_name), probe_net(session_name, port))
    try:
        until(lambda: probe.n_acked() >= 3, 120, "3 demonstrations", world_log)
        until(lambda: any(_unfinished(probe, r) for r in ROBOTS), 30, "an action", world_log)
        killed_at = sigkill(child(proc, "world"))
        until(lambda: "restarted world" in processes.log("up"), 60, "the restart", logs.up)
        restarted_at = time.monotonic()  # the old world's last clocks have all arrived
        last = [c for c in probe.clock if c.at < restarted_at][-1]
        until(lambda: "resuming the clock" in world_log(), 60, "the new world", world_log)
        m = re.search(r"resuming the clock at t=([\d.]+) with episode (\d+)", world_log())
        resumed_at, episode = float(m.group(1)), int(m.group(2))
        assert resumed_at >= last.sim and episode > last.body.episode, (last, m.group(0))
        until(lambda: probe.last_clock().at > restarted_at, 60, "the clock", world_log)
        first = next(c for c in probe.clock if c.at > restarted_at)
        back_at = first.at
        assert first.sim >= resumed_at >= last.sim and first.body.episode == episode
        # while the world was away the robots did not act (they had nothing to act on)
        for rid in ROBOTS:
            acts = [s for s in probe.timed(KeyKind.ACT, rid) if killed_at + 0.5 < s.at < back_at]
            assert not acts, (rid, acts)
        lost = {r: _unfinished(probe, r, back_at) for r in ROBOTS}
        assert any(lost.values()) and all(len(v) <= 1 for v in lost.values()), lost
        for rid, cmds in lost.items():
            robot_log = logs.of(f"robot-{rid}")
            until(lambda f=robot_log: "the world is back" in f(), 30, "the robot", robot_log)
            if cmds:
                until(
                    lambda f=robot_log: "abandoned its action in flight" in f(),
                    30,
                    "the abandon",
                    robot_log,
                )
        assert exit_code(proc, 400) == 0, processes.log("up")
    finally:
        probe.close()
    assert "restarted robot" not in processes.log("up")
    assert all(p.pid == robots[r].pid for r, p in robots.items())
    for rid in ROBOTS:
        ids = [a.decision_id for a in probe.get(KeyKind.ACT, rid)]
        assert ids == sorted(set(ids)), f"{rid}: an action command sent twice"
        done = [d.decision_id for d in probe.get(KeyKind.ACT_DONE, rid)]
        assert len(done) == len(set(done)), f"{rid}: an action reported done twice"
        unfinished = [c.decision_id for c in _unfinished(probe, rid)]
        # the one lost with the world, and perhaps the one running at shutdown
        allowed = {c.decision_id for c in lost[rid]} | set(ids[-1:])
        assert set(unfinished) <= allowed, (rid, unfinished, allowed)
        # no answer chosen on the dead world's truth was recorded with the new world's
        # state: an empty ramp reads exactly 0, 0, 0 and is only ever shown Wait
        with sqlite3.connect(f"file:{data}/robot-{rid}.sqlite?mode=ro", uri=True) as conn:
            rows = conn.execute("SELECT action, state FROM demos").fetchall()
        empty = {a for a, state in rows if not any(json.loads(state))}
        assert empty <= {"Wait"}, f"{rid} was shown {empty} for an empty ramp"
    assert_completed_and_consistent(data, probe)


# -- 5. the router restarting ---------------------------------------------------------------


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_router_restart_every_process_reconnects(tmp_path, session_name, processes, mode):
    """SIGKILL the router mid-learning; the launcher starts it again on the same port.
    Clients (every message through the router) pause and reconnect; peers (who also
    talk directly once they have met) go on and connect to the new router too. A probe
    that is a client of the router sees every process's token come back, and the
    session learns to completion."""
    port, data = free_port(), tmp_path / "run"
    scenario = quick_task1(tmp_path, mode)
    proc = up(
        processes, scenario, session_name, data, port, speed=10, restart="robot,router", backoff=1
    )
    logs = Logs(processes, data)
    until(lambda: child(proc, "world") is not None, 60, "the world", logs.up)
    probe = Probe(Keys(session_name), probe_net(session_name, port, mode="client"))
    tokens = ("robot/A", "robot/B", "hub/hub", "world/alive")
    try:
        until(lambda: probe.n_acked() >= 3, 120, "3 demonstrations", logs.up)
        old = child(proc, "router")
        killed_at = sigkill(old)
        until(lambda: "restarted router" in processes.log("up"), 60, "the restart", logs.up)
        assert child(proc, "router").pid != old.pid

        def reconnected() -> bool:
            return all(any(t > killed_at and alive for t, alive in probe.token(k)) for k in tokens)

        until(reconnected, 60, "every token through the new router", logs.up)
        for k in tokens:  # each token went away with the old router first
            assert any(t >= killed_at and not alive for t, alive in probe.token(k)), k
        back = max(next(t for t, a in probe.token(k) if t > killed_at and a) for k in tokens)
        print(f"every process reconnected {back - killed_at:.1f} s after the router was killed")
        # and traffic flows through the new router again
        until(
            lambda: all(probe.get(KeyKind.STATUS, r, back) for r in ROBOTS),
            60,
            "status through the new router",
            logs.up,
        )
        assert exit_code(proc, 400) == 0, processes.log("up")
    finally:
        probe.close()
    assert "restarted robot" not in processes.log("up")
    # acknowledgements sent while the probe (a client) was cut off are not in its list,
    # and in client mode the hub may have lost an acknowledgement too: bounds, not equality
    summary = assert_completed_and_consistent(data, probe, exact=set())
    if mode == "peer":  # the robots and the hub never lost their direct links
        for rid in ROBOTS:
            r = summary["robots"][rid]
            assert r["demonstrations"] + r["corrections"] == len(
                stored(data / f"robot-{rid}.sqlite")
            )


# -- 4. a network partition of one robot's host ---------------------------------------------

LEASE_MS = 2000  # zenoh lease for the partition test (default 10 s): a silent link is
# declared dead after it; a killed process is seen at once (TCP reset)


def fault_configs(tmp_path: Path) -> tuple[Path, Path]:
    """Zenoh configs with a short lease and quick reconnection (router, client)."""
    tx = f"transport: {{ link: {{ tx: {{ lease: {LEASE_MS}, keep_alive: 4 }} }} }}"
    scouting = "scouting: { multicast: { enabled: false } }"
    retry = "retry: { period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 }"
    router = tmp_path / "router.json5"
    router.write_text(f'{{ mode: "router", {scouting}, {tx} }}\n')
    client = tmp_path / "client.json5"
    client.write_text(
        f'{{ mode: "client", connect: {{ timeout_ms: 30000, {retry} }}, {scouting}, {tx} }}\n'
    )
    return router, client


def record(session: str, endpoint: str, config: str, out: str) -> None:
    """A probe to run inside a lab host (the test's own namespace cannot reach the lab):
    acknowledgements, requests, status and robot presence, one JSON object a line."""
    from protocol.runtime import stop_on_signals

    stop = stop_on_signals()
    keys = Keys(session)
    lock = threading.Lock()
    sink = Path(out).open("a", buffering=1)  # noqa: SIM115 (closed at the end)

    def write(row: dict) -> None:
        with lock:
            sink.write(json.dumps({"at": time.monotonic(), **row}) + "\n")

    def on_sample(key: str, payload: bytes) -> None:
        try:
            parsed, env = keys.parse(key), decode(payload)
        except FlexmlfdError:
            return
        b, row = env.body, {"kind": parsed.kind.value, "robot": parsed.owner, "sim": env.time}
        if isinstance(b, DemoAck):
            write(row | {"demo_id": b.demo_id, "stored": b.stored})
        elif isinstance(b, Request):
            write(row | {"request_id": b.request_id, "open": b.open, "reason": b.reason})
        elif isinstance(b, Status):
            fields = ("mode", "n_demos", "n_corrections", "n_requests", "learned")
            write(row | {f: getattr(b, f) for f in fields})

    def on_token(key: str, alive: bool) -> None:
        write({"kind": "token", "key": key.removeprefix(keys.root + "/"), "alive": alive})

    net = SessionConfig(
        session=session,
        mode="client",
        connect=(endpoint,),
        multicast=False,
        zenoh_config_file=config,
    )
    with ZenohTransport(net) as transport:
        for suffix in ("ack", "request", "status"):
            transport.subscribe(keys.all_robots(suffix), on_sample)
        transport.watch_liveliness(keys.all_robot_tokens, on_token)
        write({"kind": "ready"})
        while not stop.wait(0.2):
            pass
    sink.close()


class Recording:
    """Reads what :func:`record` writes, incrementally."""

    def __init__(self, path: Path) -> None:
        self.path, self.rows, self._offset = path, [], 0

    def __call__(self, kind: str = "", robot: str = "", since: float = 0.0) -> list[dict]:
        if self.path.exists():
            with self.path.open() as f:
                f.seek(self._offset)
                chunk = f.read()
            complete = chunk[: chunk.rfind("\n") + 1]
            self._offset += len(complete.encode())
            self.rows += [json.loads(line) for line in complete.splitlines()]
        return [
            r
            for r in self.rows
            if (not kind or r["kind"] == kind)
            and (not robot or r.get("robot") == robot)
            and r["at"] >= since
        ]

    def acked(self, rid: str) -> list[str]:
        return [r["demo_id"] for r in self("ack", rid) if r["stored"]]

    def token(self, name: str, alive: bool, since: float = 0.0) -> float | None:
        """When token ``name`` first appeared (or vanished) after ``since``; None if not."""
        rows = self("token", since=since)
        return next((r["at"] for r in rows if r["key"] == name and r["alive"] is alive), None)


def switch_port(lab, host) -> str:
    """The switch-side name of ``host``'s eth0 veth link (its peer's ifindex)."""
    from tests.netns import ip

    index = host.run("cat", "/sys/class/net/eth0/iflink").stdout.strip()
    for line in ip("-n", lab.switch, "-o", "link").splitlines():
        number, name = line.split(":")[:2]
        if number.strip() == index:
            return name.strip().split("@")[0]
    raise AssertionError(f"no switch port for {host.name}")


def test_partitioned_robot_waits_and_rejoins(tmp_path, session_name):
    """Robot A runs on its own host (network namespace); everything else on another.
    Mid-learning, A's link is cut silently (its switch port leaves the bridge: no reset,
    no error, packets just vanish) for three zenoh leases. A is alone, so it gets no
    observations: it waits, stays alive, stores nothing and loses nothing; the router
    and hub declare it gone after the lease while robot B keeps learning. When the link
    returns, A reconnects by itself, the hub sees it online again and the session
    learns to completion."""
    from tests.netns import Lab, ip

    router_cfg, client_cfg = fault_configs(tmp_path)
    logs_dir, data = tmp_path / "logs", tmp_path / "data"
    flexmlfd = Path(sys.executable).parent / "flexmlfd"
    with Lab() as lab:
        lan = lab.lan("lan", "10.79.0")
        core = lab.host("core", "lan")
        host_a = lab.host("robot-A", "lan")
        endpoint = f"tcp/{core.ip}:7447"

        def start(name: str, host, *args: str):
            return host.popen(name, *args, log=logs_dir / f"{name}.log", cwd=REPO)

        def log(name: str) -> Callable[[], str]:
            return lambda: read(logs_dir / f"{name}.log")

        start(
            "router",
            core,
            str(flexmlfd),
            "router",
            "--listen",
            endpoint,
            "--no-multicast",
            "--zenoh-config",
            str(router_cfg),
        )
        assert wait_until(lambda: core.can_connect(core.ip, 7447), 30, 0.2), log("router")()
        common = ["--session", session_name, "--speed", str(SPEED), "--data-dir", str(data)]
        net = ["--mode", "client", "--connect", endpoint, "--no-multicast"]
        net += ["--zenoh-config", str(client_cfg)]
        scenario = str(quick_task1(tmp_path))
        rec_file = tmp_path / "record.jsonl"
        code = (
            f"from tests.test_faults import record; "
            f"record({session_name!r}, {endpoint!r}, {str(client_cfg)!r}, {str(rec_file)!r})"
        )
        start("recorder", core, sys.executable, "-c", code)
        rec = Recording(rec_file)
        assert wait_until(lambda: bool(rec("ready")), 60), log("recorder")()
        robot_a = start(
            "robot-A", host_a, str(flexmlfd), "robot", scenario, "--id", "A", *common, *net
        )
        start("robot-B", core, str(flexmlfd), "robot", scenario, "--id", "B", *common, *net)
        summary_path = tmp_path / "summary.json"
        hub = start(
            "hub",
            core,
            str(flexmlfd),
            "hub",
            scenario,
            *common,
            *net,
            "--quiet",
            "--summary",
            str(summary_path),
        )
        start("world", core, str(flexmlfd), "world", scenario, *common, *net)

        until(lambda: len(rec.acked("A")) >= 3, 120, "3 demonstrations to A", log("hub"))
        assert not any(s["learned"] for s in rec("status", "A")), "A learned too early"
        port = switch_port(lab, host_a)
        cut_at = time.monotonic()
        ip("-n", lab.switch, "link", "set", port, "nomaster")
        # the router sees nothing (no reset); it gives A up after the lease
        until(lambda: rec.token("robot/A", False, cut_at), 30, "A declared gone", log("hub"))
        gone_at = rec.token("robot/A", False, cut_at)
        assert LEASE_MS / 1000 * 0.75 <= gone_at - cut_at <= LEASE_MS / 1000 * 3, gone_at - cut_at
        until(lambda: "robot A offline" in log("hub")(), 30, "the hub to notice", log("hub"))
        db_a = data / "robot-A.sqlite"
        stored_at_cut = stored(db_a)
        # hold the partition for three leases in all; A notices too (its own lease)
        until(lambda: "the world is unreachable" in log("robot-A")(), 30, "A", log("robot-A"))
        assert not wait_until(lambda: robot_a.poll() is not None, 3 * LEASE_MS / 1000 - 1)
        assert stored(db_a) == stored_at_cut, "A stored something while cut off"
        assert rec("status", "B", gone_at + 0.5), "B stopped while A was away"
        assert not rec("status", "A", gone_at + 0.5), "A was heard while cut off"

        restored_at = time.monotonic()
        ip("-n", lab.switch, "link", "set", port, "master", lan.bridge)
        until(lambda: rec.token("robot/A", True, restored_at), 30, "A to rejoin", log("robot-A"))
        back_at = rec.token("robot/A", True, restored_at)
        print(
            f"A declared gone {gone_at - cut_at:.1f} s after the cut, "
            f"back {back_at - restored_at:.1f} s after the repair"
        )
        until(lambda: log("hub")().count("robot A online") >= 2, 30, "hub", log("hub"))
        until(lambda: "the world is back" in log("robot-A")(), 30, "A", log("robot-A"))
        # A comes back as it was: the demonstrations it had, nothing lost, nothing twice
        until(lambda: bool(rec("status", "A", restored_at)), 30, "A's status", log("robot-A"))
        first = rec("status", "A", restored_at)[0]
        assert first["n_demos"] + first["n_corrections"] == len(stored_at_cut), first

        assert exit_code(hub, 400) == 0, log("hub")()
        assert robot_a.poll() is None, "A died"
        for name in ("robot-A", "robot-B", "hub", "world", "router"):
            assert "Traceback" not in log(name)(), log(name)()
        summary = json.loads(summary_path.read_text())
    assert summary["phase"] == "done", summary
    unacked = summary["teacher"]["unacknowledged"]
    for rid in ROBOTS:
        r = summary["robots"][rid]
        assert r["learned"], (rid, r)
        on_disk, acked = stored(data / f"robot-{rid}.sqlite"), rec.acked(rid)
        account(acked, on_disk)
        assert set(acked) <= set(on_disk) and len(set(on_disk)) == len(on_disk)
        hub_count = r["demonstrations"] + r["corrections"]
        assert hub_count <= len(on_disk) <= hub_count + unacked, (rid, hub_count, on_disk)
        if rid == "B":
            assert hub_count == len(on_disk) == len(acked)
        print(
            f"robot {rid}: {len(acked)} acknowledged, hub counted {hub_count}, "
            f"{len(on_disk)} in its database, all acknowledged present"
        )
