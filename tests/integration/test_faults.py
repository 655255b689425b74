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
from collections.abc import Callable
from pathlib import Path

import psutil
import pytest

from deploy.launcher import RestartPolicy
from protocol.errors import ConfigError
from protocol.keys import KeyKind, Keys
from protocol.messages import (
    ActionCommand,
    DemoEdit,
    EditAck,
    Status,
    decode,
)
from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from robot_agent.store import read_history
from tests.fixtures.durability import assert_same_decisions, offline_policy
from tests.fixtures.faults import (
    LEASE_MS,
    ROBOTS,
    SPEED,
    TOTAL,
    Logs,
    Probe,
    Recording,
    account,
    assert_completed_and_consistent,
    child,
    fault_configs,
    probe_net,
    quick_task1,
    read,
    sigkill,
    stored,
    switch_port,
    until,
    up,
)
from tests.fixtures.processes import REPO, exit_code, free_port, wait_until

pytestmark = pytest.mark.integration


# -- scenario and processes -----------------------------------------------------------------


@pytest.fixture(scope="module", autouse=True)
def _print_total(request):
    """After all fault tests: how many acknowledged demonstrations, and how many of them
    are in the robots' databases."""
    yield
    if TOTAL["acknowledged"]:
        line = (
            f"fault tests: {TOTAL['present']} of {TOTAL['acknowledged']} acknowledged "
            f"demonstrations are in the robots' databases ({TOTAL['stored']} stored in all)"
        )
        reporter = request.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.write_line("")
            reporter.write_line(line)
        else:
            print(line)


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
        # the first hub may be killed before it logged anything (it can start after the
        # robots asked): read only what the restarted one wrote
        restarted_log = lambda: hub_log().partition("restart 1:")[2]  # noqa: E731
        until(lambda: "hub hub up" in restarted_log(), 60, "the new hub", hub_log)
        recovered_at = time.monotonic()
        assert re.search(r"hub hub up; recovered 2 pending request\(s\)", restarted_log()), (
            hub_log()
        )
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


@pytest.mark.parametrize("mode", ["client", pytest.param("peer", marks=pytest.mark.slow)])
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


def test_partitioned_robot_waits_and_rejoins(tmp_path, session_name):
    """Robot A runs on its own host (network namespace); everything else on another.
    Mid-learning, A's link is cut silently (its switch port leaves the bridge: no reset,
    no error, packets just vanish) for three zenoh leases. A is alone, so it gets no
    observations: it waits, stays alive, stores nothing and loses nothing; the router
    and hub declare it gone after the lease while robot B keeps learning. When the link
    returns, A reconnects by itself, the hub sees it online again and the session
    learns to completion."""
    from tests.fixtures.netns import Lab, ip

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
            f"from tests.fixtures.faults import record; "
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


# -- an edit whose sender dies before the acknowledgement -------------------------------------


class EditProbe:
    """Edits to robot A and its acknowledgements, heard on the session (zenoh's thread)."""

    def __init__(self, keys: Keys, net: SessionConfig) -> None:
        self.lock = threading.Lock()
        self.edits: list[DemoEdit] = []
        self.acks: list[EditAck] = []
        self.status: Status | None = None
        self.transport = ZenohTransport(net)
        self.transport.subscribe(keys.edit("A"), self._on_sample)
        self.transport.subscribe(keys.edit_ack("A"), self._on_sample)
        self.transport.subscribe(keys.status("A"), self._on_sample)

    def _on_sample(self, _key: str, payload: bytes) -> None:
        body = decode(payload).body
        with self.lock:
            if isinstance(body, DemoEdit):
                self.edits.append(body)
            elif isinstance(body, EditAck):
                self.acks.append(body)
            elif isinstance(body, Status):
                self.status = body

    def acked(self, edit_id: str) -> list[EditAck]:
        with self.lock:
            return [a for a in self.acks if a.edit_id == edit_id]

    def close(self) -> None:
        self.transport.close()


def _edit_rows(db: Path, demo_id: str) -> list[tuple[str, str]]:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as conn:
        q = "SELECT edit_id, op FROM edits WHERE demo_id = ?"
        return conn.execute(q, (demo_id,)).fetchall()


def _demos_cli(scenario: str, args: list[str], *cli: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "deploy.cli", "demos", cli[0], scenario, *cli[1:], *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_a_forget_whose_sender_dies_before_the_ack_is_applied_whole_or_not_at_all(
    tmp_path, session_name, processes
):
    """The sender of a forget (``flexmlfd demos forget``, with the hub's identity) is
    SIGKILLed once its edit is on the wire and before the robot's acknowledgement can
    reach it: robot A is paused (SIGSTOP) from before the edit is sent until after the
    sender is dead, so the window is certain. Then either the robot resumes and applies
    the edit, commits, refits and acknowledges (to nobody), or the robot is killed while
    paused and the edit was never applied. After the restarts the store, the robot's
    counts and a new listing agree: applied whole, or not at all; a forget applied once
    is refused the second time."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    data = tmp_path / "run"
    args = ["--session", session_name, "--speed", str(SPEED), "--data-dir", str(data)]
    args += ["--connect", endpoint, "--no-multicast"]
    # clients of one router: the router holds the edit for the paused robot (a peer's
    # direct link to a stopped process never completes its handshake)
    scenario = str(quick_task1(tmp_path, mode="client"))
    processes.start("router", "router", "--listen", endpoint, "--no-multicast")
    for rid in ROBOTS:
        processes.start(f"robot-{rid}", "robot", scenario, "--id", rid, *args)
    processes.start("world", "world", scenario, *args)
    processes.start("hub", "hub", scenario, *args, "--no-exit")
    db = data / "robot-A.sqlite"
    net = SessionConfig(session=session_name, connect=(endpoint,), multicast=False)
    probe = EditProbe(Keys(session_name), net)
    try:
        assert wait_until(lambda: db.exists() and len(stored(db)) >= 4, 240), processes.log("hub")
        processes.procs["hub"].send_signal(signal.SIGINT)  # quiet: nothing else edits A now
        assert exit_code(processes.procs["hub"], 30) == 0, processes.log("hub")
        first, second = stored(db)[:2]

        def forget_while_paused(demo_id: str, name: str) -> tuple[psutil.Process, DemoEdit]:
            """Pause robot A, send the forget, kill its sender once the edit is seen."""
            robot = psutil.Process(processes.procs["robot-A"].pid)
            seen = len(probe.edits)
            robot.suspend()
            sender = processes.start(name, "demos", "forget", scenario, demo_id, "--robot", "A",
                                     *args)  # fmt: skip
            try:
                assert wait_until(lambda: len(probe.edits) > seen, 60), processes.log(name)
            finally:
                sender.kill()
                sender.wait(10)
            edit = probe.edits[-1]
            assert edit.demo_id == demo_id and not probe.acked(edit.edit_id)
            return robot, edit

        # 1: the robot resumes and applies it: committed, acknowledged, refitted
        robot, edit = forget_while_paused(first, "forget-1")
        robot.resume()
        assert wait_until(lambda: probe.acked(edit.edit_id), 30)
        assert all(a.applied for a in probe.acked(edit.edit_id))
        assert _edit_rows(db, first) == [(edit.edit_id, "forget")]
        assert read_history(db)[0].edited == "forgotten"
        active = sum(d.edited != "forgotten" for d in read_history(db))
        assert wait_until(
            lambda: probe.status is not None and probe.status.policy_size == active, 30
        ), probe.status
        listed = _demos_cli(scenario, args, "list", "--robot", "A")
        assert re.search(r"^A #1 .*\[forgotten\]$", listed.stdout, re.M), listed
        again = _demos_cli(scenario, args, "forget", "1", "--robot", "A")
        assert again.returncode == 2 and "is forgotten" in again.stderr, again.stderr
        assert _edit_rows(db, first) == [(edit.edit_id, "forget")]  # applied once

        # 2: the robot is killed while the edit waits for it: never applied
        robot, lost = forget_while_paused(second, "forget-2")
        robot.kill()
        robot.wait(10)
        assert _edit_rows(db, second) == [] and read_history(db)[1].edited == ""
        processes.start("robot-A-2", "robot", scenario, "--id", "A", *args)
        assert wait_until(lambda: "robot A up" in processes.log("robot-A-2"), 120)
        listed = _demos_cli(scenario, args, "list", "--robot", "A")
        assert re.search(r"^A #2 (?!.*forgotten).*$", listed.stdout, re.M), listed.stdout
        assert not probe.acked(lost.edit_id)
        done = _demos_cli(scenario, args, "forget", "2", "--robot", "A")
        assert done.returncode == 0 and "A #2: forgotten" in done.stdout, done.stderr
        assert [op for _, op in _edit_rows(db, second)] == ["forget"]
        assert [d.edited for d in read_history(db)][:2] == ["forgotten", "forgotten"]
    finally:
        probe.close()
