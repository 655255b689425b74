"""A robot SIGKILLed in the middle of learning loses no acknowledged demonstration and
resumes with the same policy (real processes, real zenoh, real SQLite file)."""

from __future__ import annotations

import json
import signal
import time

import psutil
import pytest

from deploy.launcher import wait_for_port
from protocol.keys import Keys
from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from tests.fixtures.durability import (
    Recorder,
    assert_same_decisions,
    offline_policy,
    stored_demo_ids,
    uses_sklearn,
)
from tests.fixtures.processes import exit_code, free_port, wait_until

pytestmark = pytest.mark.integration

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"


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
    assert wait_for_port(endpoint, time.monotonic() + 30), processes.log("router")
    rec = Recorder(keys)
    probe_net = SessionConfig(session=session_name, connect=(endpoint,), multicast=False)
    # the probe subscribes before any robot starts: it must see every acknowledgement
    with ZenohTransport(probe_net) as probe:
        probe.subscribe(keys.all_robots("ack"), rec)
        probe.subscribe(keys.all_robots("status"), rec)
        robot_a = processes.start("robot-A", "robot", TASK1, "--id", "A", *common, *net)
        robot_b = processes.start("robot-B", "robot", TASK1, "--id", "B", *common, *net)
        hub = processes.start(
            "hub", "hub", TASK1, *common, *net, "--summary", str(tmp_path / "s.json")
        )
        processes.start("world", "world", TASK1, *common, *net)
        # Kill A mid-learning: once its 2nd demonstration is acknowledged and it has
        # decided with a policy (Task 1 takes 4 per robot: the 4th ends its learning).
        assert wait_until(lambda: _mid_learning(rec), 120, interval=0.001), processes.log("hub")
        robot_a.send_signal(signal.SIGKILL)
        robot_a.wait(10)
        with rec.lock:
            acked_before = list(rec.acked["A"])
            status_before = list(rec.status["A"])
        # a robot that fits in its worker process decides without scikit-learn loaded
        children = psutil.Process(robot_b.pid).children()  # its fit worker, a resource tracker
        assert any(uses_sklearn(c.pid) for c in children), "no fit worker with scikit-learn"
        assert not uses_sklearn(robot_b.pid), "the robot process loaded scikit-learn"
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


def _mid_learning(rec: Recorder) -> bool:
    with rec.lock:
        return len(rec.acked["A"]) >= 2 and any(s.policy_size > 0 for s in rec.status["A"])


def _wait_log(processes, name: str, needle: str, timeout: float = 60) -> str:
    assert wait_until(lambda: needle in processes.log(name), timeout), processes.log(name)
    return processes.log(name)
