"""The viewer bridge (deploy/viewer.py): its config, its core fed in process, and the
`flexmlfd view` process attached to a live session over real zenoh, read back from the
.rrd it saved."""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import msgpack
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from deploy.cli import build_parser
from deploy.launcher import LaunchConfig, plan_children, wait_for_port
from deploy.viewer import DELIVERY_TYPES, ViewerBridge, ViewerConfig
from protocol.errors import ConfigError
from protocol.keys import Keys
from protocol.messages import (
    PROTOCOL_VERSION,
    Clock,
    CommMessage,
    DemoAck,
    DemoEdit,
    Demonstration,
    EditAck,
    Observation,
    Request,
    SharedUpdate,
    Status,
    TeacherStatus,
    WorldSnapshot,
    encode,
)
from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from tests.fixtures.processes import REPO, exit_code, free_port, wait_until
from tests.fixtures.rerun import RERUN, Rows, read_rrd, scalars, texts
from world_sim.tasks.ballsort.world import BallSortParams, BallSortWorld

TASK1 = REPO / "world_sim/tasks/ballsort/scenarios/task1.toml"


def _read(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


# -- config -----------------------------------------------------------------------------------


@pytest.fixture
def scenario(session_name):
    return load_scenario(TASK1, session=session_name)


def _net(scenario, **kw) -> SessionConfig:
    return SessionConfig(session=scenario.session, multicast=False, **kw)


def test_config_defaults(scenario, tmp_path):
    cfg = ViewerConfig(scenario, _net(scenario), save=str(tmp_path / "x.rrd"))
    assert cfg.recording_id == f"flexmlfd-{scenario.session}"
    assert ViewerConfig(
        scenario, _net(scenario), serve=True, recording_id="shared"
    ).recording_id == ("shared")


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({}, "save"),  # no output at all
        ({"save": "out.txt"}, "save"),
        ({"rerun_url": "http://localhost:9876"}, "rerun_url"),
        ({"serve": True, "grpc_port": 0}, "grpc_port"),
        ({"serve": True, "web_port": 70000}, "web_port"),
        ({"serve": True, "spawn": True}, "spawn"),
        ({"save": "a.rrd", "traffic_period": 0.0}, "traffic_period"),
        ({"save": "a.rrd", "traffic_period": float("nan")}, "traffic_period"),
        ({"save": "a.rrd", "fetch_timeout": -1.0}, "fetch_timeout"),
        ({"save": "a.rrd", "hub_ids": ()}, "hub_ids"),
        ({"save": "a.rrd", "hub_ids": ("hub/*",)}, "hub_ids"),
        ({"save": "a.rrd", "recording_id": "x" * 300}, "recording_id"),
    ],
)
def test_config_rejects_bad_fields_by_name(scenario, changes, field):
    with pytest.raises(ConfigError) as err:
        ViewerConfig(scenario, _net(scenario), **changes)
    assert err.value.field == field


def test_config_rejects_another_sessions_network(scenario):
    with pytest.raises(ConfigError) as err:
        ViewerConfig(scenario, SessionConfig(session="other"), save="a.rrd")
    assert err.value.field == "network"


def test_up_view_starts_the_bridge_as_an_optional_child(scenario):
    cfg = LaunchConfig(scenario, ["task1.toml", "--session", scenario.session], view="serve")
    (view,) = [c for c in plan_children(cfg) if c.name == "view"]
    assert view.optional
    argv = view.argv[view.argv.index("view") :]
    assert argv[1:4] == ["task1.toml", "--session", scenario.session]
    assert argv[4:6] == ["--wait", "30"]  # the router is up: only a loaded start waits
    assert argv[6:] == ["--save", str(scenario.data_path / "session.rrd"), "--serve"]
    names = [c.name for c in plan_children(cfg)]
    assert names.index("view") < names.index("world")  # attached before the clock starts
    assert "view" not in [c.name for c in plan_children(LaunchConfig(scenario, []))]
    with pytest.raises(ConfigError) as err:
        LaunchConfig(scenario, [], view="projector")
    assert err.value.field == "view"


def test_cli_parses_view_and_up_view():
    parser = build_parser()
    args = parser.parse_args(["view", "s.toml", "--save", "x.rrd", "--connect", "tcp/h:7447"])
    assert (args.save, args.serve, args.spawn, args.connect) == (
        "x.rrd",
        False,
        False,
        ["tcp/h:7447"],
    )
    assert parser.parse_args(["up", "s.toml", "--view"]).view == "save"
    assert parser.parse_args(["up", "s.toml", "--view", "spawn"]).view == "spawn"
    assert parser.parse_args(["up", "s.toml"]).view is None


# -- the core, in process -----------------------------------------------------------------------


def _status(**changes: Any) -> Status:
    fields: dict[str, Any] = {
        "mode": "autonomous",
        "features": ("R", "G", "B"),
        "state": (200.0, 40.0, 40.0),
        "proposed": "SortLeft",
        "action": "SortLeft",
        "decision_id": 3,
        "policy_size": 4,
        "reason": "confident",
        "confidence": 0.9,
        "confidence_threshold": 0.7,
        "distance": 5.0,
        "distance_threshold": 20.0,
        "episode": 1,
        "n_demos": 4,
        "n_corrections": 1,
        "n_requests": 5,
        "clean_episodes": 0,
        "learned": False,
        "sent": {"status": 1, "act": 3},
        "rejected": 0,
    }
    fields.update(changes)
    return Status(**fields)


class _Recorder:
    """A bridge logging into a memory recording, read back through an .rrd file."""

    def __init__(self, scenario, path: Path) -> None:
        self.rec = rr.RecordingStream("flexmlfd-test", recording_id="unit")
        self.memory = self.rec.memory_recording()
        self.bridge = ViewerBridge(scenario, self.rec)
        self.keys = Keys(scenario.session)
        self.path = path

    def put(self, key: str, body, sender: str, seq: int, t: float) -> None:
        self.bridge.handle(key, encode(body, sender, seq, t))

    def read(self) -> tuple[Rows, dict[str, dict[str, Any]]]:
        self.bridge.finish()
        self.rec.flush()
        self.path.write_bytes(self.memory.drain_as_bytes())
        return read_rrd(self.path)


def test_bridge_draws_world_robots_teacher_and_counts_traffic(scenario, tmp_path):
    r = _Recorder(scenario, tmp_path / "unit.rrd")
    k = r.keys
    world = BallSortWorld(BallSortParams(seed=3), ("A", "B"))
    for _ in range(120):
        world.step()
    snap = WorldSnapshot("ballsort", world.episode, world.snapshot())
    r.put(k.clock, Clock(1.0, 1, 0), "world", 1, 2.0)
    r.put(k.snapshot, snap, "world", 2, 2.0)
    r.put(k.status("A"), _status(), "A", 1, 2.1)
    opened = Request(7, True, "low_confidence", ("R",), (1.0,), ("SortLeft",), "Wait", 0.2, 2.2)
    r.put(k.request("A"), opened, "A", 2, 2.2)
    r.put(k.demo("A"), Demonstration("d1", "request", "SortLeft", 7, 0), "hub", 1, 3.0)
    r.put(k.ack("A"), DemoAck("d1", "request", True, "", "SortLeft", (1.0,), 5), "A", 3, 3.1)
    closed = Request(7, False, "answered", ("R",), (1.0,), ("SortLeft",), "Wait", 0.2, 2.2)
    r.put(k.request("A"), closed, "A", 4, 3.7)
    teacher = TeacherStatus("scripted", "A", ("B",), 0.25, 1, 0, "learning")
    r.put(k.teacher("hub"), teacher, "hub", 2, 3.8)
    r.put(k.shared("A", "holding"), SharedUpdate("holding", 1.0), "A", 5, 4.0)
    r.put(k.comm("B", "TellEmpty"), CommMessage("TellEmpty", {"Empty": 1.0}, 1), "B", 1, 4.1)
    r.bridge.on_presence(k.robot_token("B"), True)
    rows, static = r.read()

    balls = rows["/world/balls"][-1][1]
    assert len(balls["Points2D:positions"]) == len(world.snapshot()["balls"]) > 0
    assert len(rows["/world/ramps"][-1][1]["LineStrips2D:strips"]) == 2
    bins = rows["/world/bins/counts"][-1][1]["Points2D:labels"]
    assert len(bins) == 4 and all(label.startswith("r") for label in bins)
    assert rows["/world/stations"][-1][1]["Points2D:labels"][0].startswith("A: ")
    assert scalars(rows, "/robots/A/confidence/value") == [[0.9]]
    assert scalars(rows, "/robots/A/distance/threshold") == [[20.0]]
    assert scalars(rows, "/robots/A/counts") == [[4.0, 1.0, 5.0]]
    assert rows["/robots/A/confidence/value"][0][0] == pytest.approx(2.1)  # the sender's time
    assert scalars(rows, "/teacher/waits/A") == [[pytest.approx(1.5)]]
    assert scalars(rows, "/teacher/hub/queue") == [[1.0]]
    events = texts(rows, "/log/events")
    assert any("A requests a demonstration #7" in e for e in events)
    assert any("teacher -> A: demonstration SortLeft for request #7" in e for e in events)
    assert any("A stored demonstration SortLeft" in e for e in events)
    assert any("answered after 1.50 s" in e for e in events)
    assert "robot B online" in events
    assert "A shares holding = 1" in events and "B communicates TellEmpty (Empty=1)" in events
    assert scalars(rows, "/robots/A/shared/holding") == [[1.0]]
    assert "**A** autonomous" in rows["/robots/A/state"][0][1]["TextDocument:text"][0]
    assert static["/robots/A/delivery"]["SeriesLines:names"][:2] == [
        "status sent",
        "status received",
    ]
    assert r.bridge.internal_errors == 0
    t = r.bridge.traffic
    assert t.by_key["robot/A/request"] == 2 and t.by_key["world/snapshot"] == 1
    assert t.by_type["status"] == 1 and t.rejected == 0
    assert scalars(rows, "/traffic/count/key/robot/A/request")[-1] == [2.0]
    assert scalars(rows, "/traffic/count/type/request")[-1] == [2.0]


def test_bridge_shows_malformed_and_unknown_as_events_not_crashes(scenario, tmp_path):
    r = _Recorder(scenario, tmp_path / "unit.rrd")
    k = r.keys
    bad = [
        b"",
        b"\x93\x01\x02",  # msgpack, not a map
        msgpack.packb(
            {
                "v": PROTOCOL_VERSION + 1,
                "t": "status",
                "src": "A",
                "seq": 1,
                "time": 0.0,
                "body": {},
            }
        ),
        encode(Clock(1.0, 1, 0), "world", 1, 0.0),  # well-formed, wrong type for the key
        encode(_status(), "B", 1, 0.0),  # B may not speak for A
        encode(_status(), "A", 2, 1e300),  # a time Rerun cannot represent
    ]
    for payload in bad:
        r.bridge.handle(k.status("A"), payload)
    r.bridge.handle(k.root + "/robot/A/bogus", b"x")  # not a flexmlfd key
    odd = WorldSnapshot("arena", 1, {"beacons": [[0, 1]]})
    r.put(k.snapshot, odd, "world", 2, 5.0)
    broken = WorldSnapshot("ballsort", 1, {"stations": "none"})  # valid msg, bad data
    r.put(k.snapshot, broken, "world", 3, 5.1)
    r.put(k.status("A"), _status(confidence=0.4), "A", 1, 6.0)  # still listening
    rows, _ = r.read()

    assert r.bridge.internal_errors == 0
    t = r.bridge.traffic
    assert t.rejected == len(bad) + 1
    assert t.by_key["robot/A/status"] == len(bad) + 1 and t.by_type["rejected"] == len(bad) + 1
    rejected = [e for e in texts(rows, "/log/events") if e.startswith("rejected message")]
    assert len(rejected) == len(bad) + 1
    assert "on robot/A/status" in rejected[0] and "on robot/A/bogus" in rejected[-1]
    assert any("may not publish for robot 'A'" in e for e in rejected)
    assert len(texts(rows, "/log/rejected")) == len(bad) + 1
    assert scalars(rows, "/viewer/rejected")[-1] == [float(len(bad) + 1)]
    events = texts(rows, "/log/events")
    assert any("world kind 'arena' has no 2D drawing" in e for e in events)
    assert any(e.startswith("cannot show snapshot") for e in events)
    assert "arena" in rows["/world/info"][0][1]["TextDocument:text"][0]
    assert scalars(rows, "/robots/A/confidence/value") == [[0.4]]


# -- real processes over zenoh ------------------------------------------------------------------


def _quick_scenario(tmp_path: Path) -> Path:
    """Task 1 with a shorter stop rule (2 clean episodes, 1 evaluation episode)."""
    text = TASK1.read_text()
    text = text.replace("clean_episodes = 3", "clean_episodes = 2")
    text = text.replace("eval_episodes = 2", "eval_episodes = 1")
    path = tmp_path / "quick.toml"
    path.write_text(text)
    return path


def _verify(rrd: Path) -> None:
    res = subprocess.run(
        [str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.integration
@pytest.mark.slow
def test_view_attaches_to_a_running_session_and_records_it(tmp_path, session_name, processes):
    """`flexmlfd up` runs a session; `flexmlfd view`, started once the world runs, saves
    an .rrd with the world, every robot's mind, the demonstrations and traffic counts
    that agree with what the robots report having sent."""
    started = time.monotonic()
    port = free_port()
    data = tmp_path / "run"
    scen = _quick_scenario(tmp_path)
    # at speed 20 the robots learn in about 1.5 s of wall time, before a late viewer is up
    up = processes.up(
        "up", str(scen), session=session_name, data_dir=data, port=port, speed=5, timeout=300
    )
    assert wait_until(lambda: "running at speed" in _read(data / "logs/world.log"), 60)
    rrd = tmp_path / "view.rrd"
    view = processes.start(
        "view",
        "view",
        str(scen),
        "--session",
        session_name,
        "--connect",
        f"tcp/127.0.0.1:{port}",
        "--no-multicast",
        "--save",
        str(rrd),
    )
    assert wait_until(lambda: "viewer attached" in processes.log("view"), 30), processes.log("view")
    assert exit_code(up, 150) == 0, processes.log("up")
    view.send_signal(signal.SIGINT)
    assert exit_code(view, 30) == 0, processes.log("view")
    view_log = processes.log("view")
    assert "Traceback" not in view_log, view_log
    _verify(rrd)

    reader = RrdReader(rrd)
    (recording,) = reader.recordings()
    assert recording.recording_id == f"flexmlfd-{session_name}"
    assert reader.blueprints(), "the default blueprint is saved with the recording"
    rows, static = read_rrd(rrd)
    summary = json.loads((data / "summary.json").read_text())

    # the world
    assert len(rows["/world/balls"]) > 10
    assert all(len(row["Points2D:positions"]) > 0 for _, row in rows["/world/balls"])
    assert len(rows["/world/ramps"][-1][1]["LineStrips2D:strips"]) == 2
    assert rows["/world/bins/counts"] and rows["/world/stations"]
    # every robot's mind
    for rid in ("A", "B"):
        conf = [v for (v,) in scalars(rows, f"/robots/{rid}/confidence/value")]
        thr = [v for (v,) in scalars(rows, f"/robots/{rid}/confidence/threshold")]
        assert len(conf) > 10 and all(0.0 <= v <= 1.0 for v in conf), rid
        assert len(thr) == len(conf) and all(0.0 <= v <= 1.0 for v in thr), rid
        assert scalars(rows, f"/robots/{rid}/distance/value"), rid
        assert rows[f"/robots/{rid}/state"], rid
    # demonstrations, seen as they happened
    events = texts(rows, "/log/events")
    stored = [e for e in events if " stored demonstration " in e]
    assert stored and any(e.startswith("teacher -> ") for e in events)
    assert any("phase learning -> evaluating" in e for e in events)
    assert not any(e.startswith("rejected message") for e in events)
    # ... and read: the decoded demonstrations, and each answered request's life in its table
    demos = [t for rid in ("A", "B") for t in texts(rows, f"/messages/{rid}/demo")]
    assert len(demos) >= len(stored) and all(t.startswith("demo from hub: {") for t in demos)
    for rid in ("A", "B"):
        life = [(row["request_id"][0], row["event"][0], t) for t, row in rows[f"/requests/{rid}"]]
        answered = {i for i, event, _ in life if event == "demonstration"}
        assert answered, rid
        for request_id in answered:  # perhaps opened before the viewer joined; the rest is there
            seen = {event for i, event, _ in life if i == request_id}
            assert {"demonstration", "stored", "closed"} <= seen, (rid, request_id, life)

    # traffic: the bridge's counts against what each robot says it sent
    names = static["/robots/A/delivery"]["SeriesLines:names"]
    assert names == [f"{t} {who}" for t in DELIVERY_TYPES for who in ("sent", "received")]
    for rid in ("A", "B"):
        reported = summary["robots"][rid]["messages_sent"]  # the last status the hub had
        delivery = [
            dict(zip(names, v, strict=True)) for v in scalars(rows, f"/robots/{rid}/delivery")
        ]
        assert delivery, rid
        for row in delivery:
            for t in DELIVERY_TYPES:
                assert row[f"{t} received"] <= row[f"{t} sent"], (rid, t, row)
        # the same status message reached the hub and the viewer: identical counts
        (at_summary,) = [r for r in delivery if r["status sent"] == reported["status"]]
        for t in DELIVERY_TYPES:
            assert at_summary[f"{t} sent"] == reported.get(t, 0), (rid, t)
        first, last = delivery[0], delivery[-1]
        assert 0 < at_summary["status received"] <= reported["status"]
        assert first["status sent"] > 1, "the viewer joined a running session"
        # no status lost since the viewer joined (loopback; allow a little)
        expected = at_summary["status sent"] - first["status sent"] + 1
        assert at_summary["status received"] >= 0.95 * expected, (rid, at_summary, first)
        # the per-key traffic counters agree with the per-robot ones
        final = {
            t: scalars(rows, f"/traffic/count/key/robot/{rid}/{t}")[-1][0]
            for t in ("status", "act", "request")
        }
        assert final["status"] == last["status received"]
        assert 0 < final["act"] <= last["act sent"] + 1  # an act may follow the last status
        assert final["request"] <= last["request sent"] + 1
        acks = scalars(rows, f"/traffic/count/key/robot/{rid}/ack")
        assert (acks[-1][0] if acks else 0) <= reported["ack"]  # no demonstrations after "done"
    status_total = scalars(rows, "/traffic/count/type/status")[-1][0]
    assert status_total == sum(
        scalars(rows, f"/traffic/count/key/robot/{rid}/status")[-1][0] for rid in ("A", "B")
    )
    assert scalars(rows, "/traffic/rate/key/world/snapshot"), "rates per key"
    assert time.monotonic() - started < 90


@pytest.mark.integration
def test_view_logs_a_malformed_message_and_keeps_running(tmp_path, session_name, processes):
    """Garbage on robot/A/status becomes rejected-message events; a valid status sent
    after it is still shown."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rrd = tmp_path / "view.rrd"
    # no router: the probe connects to the viewer itself (peer to peer)
    view = processes.start(
        "view",
        "view",
        str(TASK1),
        "--session",
        session_name,
        "--listen",
        endpoint,
        "--no-multicast",
        "--save",
        str(rrd),
    )
    assert wait_for_port(endpoint, time.monotonic() + 30), processes.log("view")
    assert wait_until(lambda: "viewer attached" in processes.log("view"), 30), processes.log("view")
    keys = Keys(session_name)
    garbage = [
        b"",
        b"\xc1",  # never valid msgpack
        msgpack.packb(
            {"v": PROTOCOL_VERSION, "t": "status", "src": "A", "seq": 1, "time": 0.0, "body": {}}
        ),
        encode(Clock(1.0, 1, 0), "world", 1, 0.0),
    ]
    net = SessionConfig(session=session_name, connect=(endpoint,), multicast=False)
    with ZenohTransport(net) as probe:
        pub = probe.session.declare_publisher(keys.status("A"))
        assert wait_until(lambda: pub.matching_status.matching, 20), "the viewer did not subscribe"
        for payload in garbage:
            pub.put(payload)
        last = f"rejected message #{len(garbage)}"
        assert wait_until(lambda: last in processes.log("view"), 20), processes.log("view")
        assert view.poll() is None
        pub.put(encode(_status(confidence=0.42, sent={"status": 9}), "A", 9, 12.5))
        assert wait_until(lambda: "first message on robot/A/status" in processes.log("view"), 20)
        pub.undeclare()
    view.send_signal(signal.SIGINT)
    assert exit_code(view, 30) == 0, processes.log("view")
    _verify(rrd)
    rows, _ = read_rrd(rrd)
    rejected = [e for e in texts(rows, "/log/events") if e.startswith("rejected message")]
    assert len(rejected) == len(garbage)
    assert all("on robot/A/status" in e for e in rejected)
    assert any("not valid msgpack" in e for e in rejected)
    assert any("not accepted here" in e for e in rejected)
    assert scalars(rows, "/viewer/rejected")[-1] == [float(len(garbage))]
    assert scalars(rows, "/robots/A/confidence/value") == [[0.42]]
    assert rows["/robots/A/confidence/value"][0][0] == pytest.approx(12.5)
    assert scalars(rows, "/traffic/count/key/robot/A/status")[-1] == [float(len(garbage) + 1)]
    assert scalars(rows, "/traffic/count/type/rejected")[-1] == [float(len(garbage))]


def test_bridge_records_every_message_decoded_and_each_requests_life(scenario, tmp_path):
    """Reading the traffic, not only counting it: each message kind's decoded payload under
    messages/<owner>/<kind> (high-rate kinds once per simulated second), and a request's
    opening, its demonstration, the robot's ack and its closing as rows of one table."""
    r = _Recorder(scenario, tmp_path / "unit.rrd")
    k = r.keys
    opened = Request(
        7, True, "low_confidence", ("R", "G"), (1.0, 0.5), ("SortLeft",), "Wait", 0.2, 2.2
    )
    r.put(k.request("A"), opened, "A", 2, 2.2)
    r.put(k.demo("A"), Demonstration("d1", "request", "SortLeft", 7, 0, 2.2), "hub", 1, 3.0)
    r.put(k.ack("A"), DemoAck("d1", "request", True, "", "SortLeft", (1.0, 0.5), 5), "A", 3, 3.1)
    closed = Request(7, False, "answered", ("R", "G"), (1.0, 0.5), ("SortLeft",), "Wait", 0.2, 2.2)
    r.put(k.request("A"), closed, "A", 4, 3.7)
    r.put(k.comm("B", "TellEmpty"), CommMessage("TellEmpty", {"Empty": 1.0}, 1), "B", 1, 4.1)
    # the robot's ack may overtake the hub's demonstration (two publishers, no common order)
    r.put(k.ack("A"), DemoAck("d2", "request", True, "", "Wait", (0.0, 0.0), 6), "A", 6, 4.5)
    r.put(k.demo("A"), Demonstration("d2", "request", "Wait", 8, 0, 4.2), "hub", 3, 4.6)
    r.put(k.edit("A"), DemoEdit("e1", "forget", "d1", ""), "hub", 2, 5.0)
    r.put(k.edit_ack("A"), EditAck("e1", "forget", "d1", True, "", "", 4), "A", 5, 5.2)
    for i in range(40):  # 10 simulated seconds of observations at 4 Hz
        r.put(k.obs("A"), Observation({"R": 200.0 + i}, 1), "world", i + 1, 6.0 + 0.25 * i)
    rows, _ = r.read()

    requests = texts(rows, "/messages/A/request")
    assert len(requests) == 2 and all(t.startswith("request from A: {") for t in requests)
    assert '"request_id": 7' in requests[0] and '"features": ["R", "G"]' in requests[0]
    assert texts(rows, "/messages/A/demo")[0] == (
        'demo from hub: {"demo_id": "d1", "kind": "request", "action": "SortLeft", '
        '"request_id": 7, "decision_id": 0, "seen_at": 2.2}'
    )
    assert '"n_demos": 5' in texts(rows, "/messages/A/ack")[0]
    assert texts(rows, "/messages/B/comm") == [
        'comm from B: {"action": "TellEmpty", "values": {"Empty": 1.0}, "episode": 1}'
    ]
    assert '"op": "forget"' in texts(rows, "/messages/A/edit")[0]
    assert '"applied": true' in texts(rows, "/messages/A/edit/ack")[0]
    sampled = [t for t, _ in rows["/messages/A/obs"]]
    assert len(sampled) == 10 and all(b - a >= 1.0 for a, b in itertools.pairwise(sampled))

    life = rows["/requests/A"]
    assert [(row["request_id"][0], row["event"][0]) for _, row in life] == [
        (7, "opened"),
        (7, "demonstration"),
        (7, "stored"),
        (7, "closed"),
        (8, "demonstration"),
        (8, "stored"),
    ]
    assert texts(rows, "/requests/A")[0] == "#7 opened: low_confidence; proposed Wait; R=1, G=0.5"
    assert life[1][1]["action"] == ["SortLeft"]
    assert texts(rows, "/requests/A")[3] == "#7 closed: answered after 1.50 s"
    assert r.bridge.traffic.rejected == 0 and r.bridge.internal_errors == 0
