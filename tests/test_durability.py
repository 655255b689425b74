"""A robot SIGKILLed in the middle of learning loses no acknowledged demonstration and
resumes with the same policy (real processes, real zenoh, real SQLite file)."""

from __future__ import annotations

import json
import signal
import sqlite3
import threading
from pathlib import Path

import numpy as np
import pytest

from protocol.keys import KeyKind, Keys
from protocol.messages import DemoAck, Status, decode
from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from robot_agent.node import RobotConfig, make_learner_factory
from tests.conftest import exit_code, free_port, wait_until

pytestmark = pytest.mark.integration

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"


class Recorder:
    """Test-side subscriber: every acknowledgement and status, by robot."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self.acked: dict[str, list[str]] = {"A": [], "B": []}
        self.status: dict[str, list[Status]] = {"A": [], "B": []}
        self.lock = threading.Lock()

    def __call__(self, key: str, payload: bytes) -> None:
        parsed = self.keys.parse(key)
        body = decode(payload).body
        with self.lock:
            if parsed.kind is KeyKind.ACK and isinstance(body, DemoAck) and body.stored:
                self.acked[parsed.owner].append(body.demo_id)
            elif parsed.kind is KeyKind.STATUS and isinstance(body, Status):
                self.status[parsed.owner].append(body)


def stored_demo_ids(db: Path) -> list[str]:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as conn:
        return [r[0] for r in conn.execute("SELECT demo_id FROM demos ORDER BY seq")]


def offline_policy(db: Path, scenario, rid: str, first: int | None = None):
    """The policy a robot process fits from this database (or its first ``first`` rows)."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as conn:
        rows = conn.execute("SELECT state, action FROM demos ORDER BY seq").fetchall()
    rows = rows[:first] if first is not None else rows
    X = np.array([json.loads(s) for s, _ in rows])
    y = [a for _, a in rows]
    cfg = RobotConfig(scenario, rid, SessionConfig(session=scenario.session))
    return make_learner_factory(cfg)().fit(X, y), len(rows)


def assert_same_decisions(statuses: list[Status], policy, size: int) -> int:
    """Every logged decision made by a policy of ``size`` demos is the offline one's."""
    checked = 0
    for s in statuses:
        if s.policy_size != size or not s.state:
            continue
        d = policy.decide(np.array(s.state))
        assert (d.action or "", d.reason.value) == (s.proposed, s.reason), s
        assert d.confidence == pytest.approx(s.confidence, abs=1e-9)
        checked += 1
    return checked


def test_sigkill_mid_learning_loses_nothing_and_resumes_the_same_policy(
    tmp_path, session_name, processes
):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    data = tmp_path / "d"
    common = ["--session", session_name, "--speed", "10", "--data-dir", str(data)]
    net = ["--connect", endpoint, "--no-multicast"]
    scenario = load_scenario(TASK1, session=session_name, data_dir=str(data))
    db = data / "robot-A.sqlite"
    keys = Keys(session_name)

    processes.start("router", "router", "--listen", endpoint, "--no-multicast")
    robot_a = processes.start("robot-A", "robot", TASK1, "--id", "A", *common, *net)
    processes.start("robot-B", "robot", TASK1, "--id", "B", *common, *net)
    hub = processes.start("hub", "hub", TASK1, *common, *net, "--summary", str(tmp_path / "s.json"))
    processes.start("world", "world", TASK1, *common, *net)

    rec = Recorder(keys)
    probe_net = SessionConfig(session=session_name, connect=(endpoint,), multicast=False)
    with ZenohTransport(probe_net) as probe:
        probe.subscribe(keys.all_robots("ack"), rec)
        probe.subscribe(keys.all_robots("status"), rec)
        # Kill A the moment its 4th demonstration is acknowledged, mid-learning.
        assert wait_until(lambda: len(rec.acked["A"]) >= 4, 120, interval=0.001)
        robot_a.send_signal(signal.SIGKILL)
        robot_a.wait(10)
        with rec.lock:
            acked_before = list(rec.acked["A"])
            status_before = list(rec.status["A"])
        on_disk = stored_demo_ids(db)
        missing = set(acked_before) - set(on_disk)
        assert not missing, f"acknowledged but not stored: {missing}"
        print(f"killed A after {len(acked_before)} acks; {len(on_disk)} demos on disk")

        # Every decision A logged before it died is the one the stored data gives.
        sizes = sorted({s.policy_size for s in status_before if s.policy_size > 0})
        assert sizes, "A made no decision with a policy before it was killed"
        for k in sizes:
            policy_k, _ = offline_policy(db, scenario, "A", first=k)
            expected = sum(1 for s in status_before if s.policy_size == k and s.state)
            assert assert_same_decisions(status_before, policy_k, k) == expected
        policy, size = offline_policy(db, scenario, "A")

        n_status = len(status_before)
        processes.start("robot-A-again", "robot", TASK1, "--id", "A", *common, *net)
        assert "restored" in _wait_log(processes, "robot-A-again", "restored")
        # The restarted robot decides with the restored policy at once: same decisions.
        assert wait_until(
            lambda: any(s.policy_size == size for s in rec.status["A"][n_status:]), 60
        )
        with rec.lock:
            after = [s for s in rec.status["A"][n_status:] if s.policy_size == size]
        assert assert_same_decisions(after, policy, size) >= 1

        # Learning goes on to completion; nothing acknowledged is ever lost.
        assert exit_code(hub, 400) == 0, processes.log("hub")
        with rec.lock:
            acked_all = list(rec.acked["A"])
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["robots"]["A"]["learned"] and summary["robots"]["B"]["learned"]
    final = stored_demo_ids(db)
    assert set(acked_all) <= set(final)
    assert len(final) == len(set(final)), "no demonstration stored twice"
    hub_count = summary["robots"]["A"]["demonstrations"] + summary["robots"]["A"]["corrections"]
    assert hub_count <= len(final)
    print(f"A: {len(acked_all)} acknowledged, {len(final)} on disk, hub counted {hub_count}")


def _wait_log(processes, name: str, needle: str, timeout: float = 60) -> str:
    assert wait_until(lambda: needle in processes.log(name), timeout), processes.log(name)
    return processes.log(name)
