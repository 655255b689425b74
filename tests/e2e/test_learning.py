"""Real processes over real zenoh sessions on loopback: the whole Task 1 run."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import tomllib
from pathlib import Path

import msgpack
import pytest

from protocol.keys import Keys
from protocol.messages import PROTOCOL_VERSION, Clock, encode
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from tests.fixtures.learning import assert_learned
from tests.fixtures.processes import REPO, exit_code, free_port, wait_until

pytestmark = pytest.mark.integration

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"
# Task 2's pass-to-the-idle-teammate states are rare, so a robot that passed the learned
# test may still err in a few evaluation actions. Over real processes at 4fcae55 (40
# robot-runs, docs/results.md) the scores were 0.88-1.0, median 1.0; a bar of 0.90 would
# fail about one run in twenty. A livelock scores far lower (0.57 in Task 3, below).
TASK2_ACCURACY_BAR = 0.85


def _garbage() -> list[bytes]:
    """One of each kind of bad payload."""
    return [
        b"",
        b"\x93\x01\x02",  # msgpack, but not a map
        msgpack.packb(
            {"v": PROTOCOL_VERSION + 1, "t": "obs", "src": "x", "seq": 1, "time": 0.0, "body": {}}
        ),
        msgpack.packb(
            {"v": PROTOCOL_VERSION, "t": "demo", "src": "x", "seq": 1, "time": 0.0, "body": {}}
        ),
        encode(Clock(1.0, 1, 0), "world", 1, 0.0),  # valid, but the wrong type for any robot key
    ]


def test_up_learns_task1_and_survives_malformed_messages(tmp_path, session_name, processes):
    """`flexmlfd up` runs the five processes; garbage on every key is rejected and counted
    by its receiver, nobody dies, and both robots learn Task 1."""
    port = free_port()
    data = tmp_path / "run"
    up = processes.up("up", TASK1, session=session_name, data_dir=data, port=port, timeout=400)
    keys = Keys(session_name)
    net = SessionConfig(session=session_name, connect=(f"tcp/127.0.0.1:{port}",), multicast=False)
    assert wait_until(lambda: "robot-A.log" in str(list((data / "logs").glob("*"))), 30)
    assert wait_until(lambda: "running at speed" in _read(data / "logs/world.log"), 60)
    # robot A hears obs, demo and act/done; the hub hears act/done too (it watches
    # autonomous actions), and its own keys; the world hears act.
    to_robot_a = [keys.obs("A"), keys.demo("A"), keys.act_done("A")]
    to_hub = [keys.request("A"), keys.status("B"), keys.ack("B"), keys.clock, keys.snapshot]
    to_world = [keys.act("A"), keys.act("B")]
    with ZenohTransport(net) as probe:
        for key in to_robot_a + to_hub + to_world:
            pub = probe.session.declare_publisher(key)
            assert wait_until(lambda p=pub: p.matching_status.matching, 20), f"nobody on {key}"
            for payload in _garbage():
                pub.put(payload)
            pub.undeclare()
        probe.put(keys.root + "/robot/A/bogus", b"x")  # nobody subscribes: nothing to count
        assert exit_code(up, 420) == 0, processes.log("up")
    summary = json.loads((data / "summary.json").read_text())
    assert_learned(summary)
    n = len(_garbage())
    assert summary["robots"]["A"]["rejected"] == len(to_robot_a) * n
    assert summary["robots"]["B"]["rejected"] == 0
    # the last garbage item is a well-formed clock: on the clock key it is (rightly) accepted
    assert summary["hub_rejected"] == (len(to_hub) + 1) * n - 1
    assert summary["world_rejected"] == len(to_world) * n
    assert "rejected message" in _read(data / "logs/robot-A.log")
    out = processes.log("up")
    assert "learning time" in out and "messages sent" in out


def _read(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def test_processes_started_by_hand_find_each_other(tmp_path, session_name, processes):
    """As in the README: router, two robots, hub and world started separately, each told
    only where the router is."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    scenario = tmp_path / "quick.toml"
    text = (REPO / TASK1).read_text()
    text = text.replace("clean_episodes = 3", "clean_episodes = 2")
    scenario.write_text(text)
    quick = tomllib.loads(scenario.read_text())
    assert quick["stop"]["clean_episodes"] == 2
    # the scenario's own setting (task1.toml says why): a robot that withdraws at once
    # could ask about one colour forever, never answered (CI, 2026-12-14)
    assert [r["withdraw_after"] for r in quick["robots"]] == [2.0, 2.0]
    common = ["--session", session_name, "--speed", "20", "--data-dir", str(tmp_path / "d")]
    net = ["--connect", endpoint, "--no-multicast"]
    processes.start("router", "router", "--listen", endpoint, "--no-multicast")
    processes.start("robot-A", "robot", str(scenario), "--id", "A", *common, *net)
    processes.start("robot-B", "robot", str(scenario), "--id", "B", *common, *net)
    summary_path = tmp_path / "summary.json"
    hub = processes.start(
        "hub", "hub", str(scenario), *common, *net, "--summary", str(summary_path)
    )
    processes.start("world", "world", str(scenario), *common, *net)
    assert exit_code(hub, 400) == 0, processes.log("hub")
    summary = json.loads(summary_path.read_text())
    assert_learned(summary)
    hub_log = processes.log("hub")
    assert "robot A online" in hub_log and "robot B online" in hub_log
    assert "Summary" in hub_log or "learning time" in hub_log


def test_bad_scenario_field_fails_with_its_name(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        (REPO / TASK1).read_text().replace('selection = "random"', 'selection = "psychic"')
    )
    res = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "check", str(bad)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert "teacher.selection" in res.stderr and "psychic" in res.stderr


# Task 3 (sort red, then blue, then yellow) is judged over whole sorting episodes. Over
# real processes (docs/results.md: 15 trials of the three representations, 2026-12-14)
# learned robots scored 0.88-1.0, median 1.0; the errors left delay the sort (a Wait or
# a pass too many) and the episode still ends. The bar sits below that spread and far
# above a livelock: 0.57 in the CI run in which a stale told PassCount stopped combined.
TASK3_ACCURACY_BAR = 0.80
TASK3_SCENARIOS = ["task3-shared", "task3-comm", "task3-combined"]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("scenario", "accuracy_bar", "kind"),
    [
        ("task2-shared", TASK2_ACCURACY_BAR, "shared"),
        ("task2-comm", TASK2_ACCURACY_BAR, "comm"),
        # IncSortColor is a communication action in every Task 3 representation
        *[(name, TASK3_ACCURACY_BAR, "comm") for name in TASK3_SCENARIOS],
    ],
)
def test_collaboration_tasks_learn_over_real_processes(
    tmp_path, session_name, processes, scenario, accuracy_bar, kind
):
    """Tasks 2 and 3: both robots learn (short form), then act right on fresh episodes,
    and the robots coordinated by the representation's messages."""
    data = tmp_path / "run"
    up = processes.up(
        "up",
        f"world_sim/tasks/ballsort/scenarios/{scenario}.toml",
        session=session_name,
        data_dir=data,
        port=free_port(),
        timeout=900,
    )
    assert exit_code(up, 920) == 0, processes.log("up")
    summary = json.loads((data / "summary.json").read_text())
    assert_learned(summary, accuracy_bar)
    for rid, r in summary["robots"].items():
        assert r["messages_sent"].get(kind, 0) > 0, f"{rid} sent no {kind} message"


@pytest.mark.slow
def test_a_ring_of_three_stations_with_four_colours_learns(tmp_path, session_name, processes):
    """Ball sorting generalised: three robots on a ring, four colours, each robot's rule
    set in the shipped scenario; all three learn and sort fresh balls right."""
    data = tmp_path / "run"
    ring = "world_sim/tasks/ballsort/scenarios/ring3-4colours.toml"
    up = processes.up(
        "up", ring, session=session_name, data_dir=data, port=free_port(), timeout=400
    )
    assert exit_code(up, 420) == 0, processes.log("up")
    summary = json.loads((data / "summary.json").read_text())
    assert set(summary["robots"]) == {"A", "B", "C"}
    assert_learned(summary)


@pytest.mark.slow
def test_wrong_labels_the_teacher_sees_carried_out_are_relabelled(
    tmp_path, session_name, processes
):
    """Task 1 with a teacher that presses a wrong key on every other answer: each wrong
    label the robot carries out while the teacher watches comes back as a relabel edit in
    the robot's SQLite store, the same number the summary counts, and both robots learn."""
    data = tmp_path / "run"
    up = processes.up(
        "up",
        TASK1,
        session=session_name,
        data_dir=data,
        port=free_port(),
        extra=("--mistake-rate", "0.5"),
    )
    assert exit_code(up, 420) == 0, processes.log("up")
    summary = json.loads((data / "summary.json").read_text())
    assert_learned(summary)
    assert summary["teacher"]["wrong_labels"] >= 2
    repaired = 0
    for rid, r in summary["robots"].items():
        with sqlite3.connect(data / f"robot-{rid}.sqlite") as db:
            edits = db.execute(
                "SELECT e.old_action, e.new_action, d.kind FROM edits e"
                " JOIN demos d ON d.demo_id = e.demo_id WHERE e.op = 'relabel'"
            ).fetchall()
        assert len(edits) == r["wrong_labels_repaired"] <= r["wrong_labels_stored"]
        assert all(old != new and kind == "request" for old, new, kind in edits), edits
        repaired += len(edits)
    assert repaired == summary["teacher"]["repairs"] >= 1
