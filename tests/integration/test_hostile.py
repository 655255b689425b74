"""Well-formed but hostile messages over real processes: while a Task 1 session learns
(`flexmlfd up`, five processes, zenoh on loopback), more than 10,000 valid messages that
attack a process's limits, its clock, its sender rules and its memory are published.
Each is rejected or refused and counted by the process it targets (the counts are exact),
nobody crashes or is restarted, nothing outside the declared ranges is stored, the hub's
memory stays within a stated cap, and the session still learns to completion."""

from __future__ import annotations

import json
import re
import sqlite3
from collections import Counter
from pathlib import Path

import pytest
import zenoh

from protocol.keys import Keys
from protocol.messages import (
    MAX_STR,
    ActionDone,
    ActionTruth,
    Clock,
    Demonstration,
    GroundTruth,
    Message,
    Observation,
    Status,
    encode,
)
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from tests.fixtures.faults import child
from tests.fixtures.processes import REPO, exit_code, free_port, wait_until

pytestmark = pytest.mark.integration

TASK1 = REPO / "world_sim/tasks/ballsort/scenarios/task1.toml"
# The hub's resident memory may grow at most this much: what its inbox may hold by design
# (64 MiB, protocol.transport.Inbox) and 16 MB of allocator slack. A flood decodes 30
# truth maps of 4000 robots (about 2.4 MB of Python objects each, freed at once), and
# how much of that the allocator keeps depends on timing: 2.5 to 47 MB across runs on
# this machine. A table the flood could grow (3000 made-up robots, 4000 truths) is
# ruled out by the exact counts below and by tests/unit/test_hostile.py (the hub keeps
# state for the scenario's robots only), not by this figure.
HUB_RSS_GROWTH_CAP_MB = 64.0 + 16.0
GOOD = {"R": 200.0, "G": 40.0, "B": 30.0}


def _status(features: tuple[str, ...], state: tuple[float, ...]) -> Status:
    return Status(
        "autonomous", features, state, "Wait", "Wait", 1, 1, "confident",
        0.9, 0.5, 0.1, 1.0, 1, 1, 0, 1, 0, False, {}, 0,
    )  # fmt: skip


Attack = tuple[str, str, str, Message, tuple[str, ...], float]


def attacks(keys: Keys) -> list[Attack]:
    """(case, key, sender, message, counted by, envelope time): every case of the issue
    and the sender rules, each with the counters that must count it (every receiver)."""
    out: list[Attack] = []

    def add(case: str, n: int, key: str, sender: str, msg: Message, counters, t=0.0):
        counters = (counters,) if isinstance(counters, str) else tuple(counters)
        out.extend((case, key, sender, msg, counters, t) for _ in range(n))

    long_name = "X" * MAX_STR  # the refusal quotes it: 256 + the text around it
    for i, r in enumerate("AB"):
        add("1-long-action", 400, keys.demo(r), "hub", Demonstration(f"h-{i}", "request",
            long_name, 1, 0), f"refused-{r}")  # fmt: skip
        add("3-huge-reading", 600, keys.obs(r), "world", Observation({**GOOD, "R": 1e300}, 1),
            f"robot-{r}")  # fmt: skip
        add("3-beyond-range", 400, keys.obs(r), "world", Observation({**GOOD, "B": 300.0}, 1),
            f"robot-{r}")  # fmt: skip
        add("5-forged-time", 500, keys.obs(r), "world", Observation(GOOD, 1), f"robot-{r}",
            1e300)  # fmt: skip
        done = ActionDone("Wait", 1, "autonomous", True, "", 0.0, True)
        mate = "B" if r == "A" else "A"
        add("sender-act-done", 400, keys.act_done(r), mate, done, (f"robot-{r}", "hub"))
        add("sender-demo", 400, keys.demo(r), "world",
            Demonstration(f"w-{i}", "request", "Wait", 1, 0), f"robot-{r}")  # fmt: skip
        add("2-mismatched-status", 500, keys.status(r), r,
            _status(("R", "G", "B"), (1.0,)), "hub")  # fmt: skip
        add("sender-act-truth", 300, keys.act_truth(r), r,
            ActionTruth(1, {"head": "red"}), "hub")  # fmt: skip
    add("6-clock-not-world", 500, keys.clock, "A", Clock(1.0, 1, 0), "hub", 1e9)
    add("6-clock-too-far", 500, keys.clock, "world", Clock(1.0, 1, 0), "hub", 1e9)
    add("sender-truth", 100, keys.ground_truth, "A", GroundTruth({"A": {"head": "red"}}), "hub")
    for i in range(3000):
        add("7-made-up-robots", 1, keys.status(f"x{i}"), f"x{i}", _status((), ()), "hub")
    many = GroundTruth({f"r{i}": {"head": "red", "queue": ["red"] * 4} for i in range(4000)})
    add("7-truth-for-everyone", 30, keys.ground_truth, "world", many, ())  # kept: A, B only
    return out


def _stored_states(db: Path) -> list[list[float]]:
    with sqlite3.connect(db) as conn:
        return [json.loads(row[0]) for row in conn.execute("SELECT state FROM demos")]


def test_hostile_messages_are_counted_and_the_session_still_learns(
    tmp_path, session_name, processes
):
    port = free_port()
    data = tmp_path / "run"
    up = processes.up(
        "up", str(TASK1), session=session_name, data_dir=data, port=port, speed=10, timeout=500
    )
    keys = Keys(session_name)
    plan = attacks(keys)
    assert len(plan) >= 10_000
    expected = Counter(c for *_rest, counters, _t in plan for c in counters)
    assert wait_until(lambda: "running at speed" in _read(data / "logs/world.log"), 90), (
        processes.log("up")
    )
    hub, world = child(up, "hub"), child(up, "world")
    assert hub is not None and world is not None
    rss_before = hub.memory_info().rss / 2**20
    net = SessionConfig(session=session_name, connect=(f"tcp/127.0.0.1:{port}",), multicast=False)
    # The world is paused from the first hostile message until the hub and the robots
    # have counted the last: otherwise the session could end with the flood's tail still
    # in flight, and a finished hub counts nothing more (a CI run's hub saw 6496 of 6500).
    # A process logs its 1st-10th and every 100th rejection; the pause (about 2 s) is
    # well within zenoh's 10 s lease.
    logs = {c: data / f"logs/{c}.log" for c in ("hub", "robot-A", "robot-B")}
    assert all(expected[c] % 100 == 0 for c in logs), expected
    with ZenohTransport(net) as probe:
        pubs: dict[str, zenoh.Publisher] = {}
        world.suspend()
        try:
            for case, key, sender, msg, _counter, t in plan:
                pub = pubs.get(key)
                if pub is None:
                    pub = pubs[key] = probe.session.declare_publisher(
                        key, congestion_control=zenoh.CongestionControl.BLOCK
                    )
                    assert wait_until(lambda p=pub: p.matching_status.matching, 30), (case, key)
                pub.put(encode(msg, sender, 1, t))
            for c, log_file in logs.items():
                last = f"rejected message #{expected[c]} "
                assert wait_until(lambda f=log_file, s=last: s in _read(f), 60), (c, last)
        finally:
            world.resume()
        assert up.poll() is None, "the session ended before every message was counted"
        rss_after = hub.memory_info().rss / 2**20
        assert exit_code(up, 520) == 0, processes.log("up")
        for pub in pubs.values():
            pub.undeclare()
    print(f"{len(plan)} hostile messages: {dict(Counter(c for c, *_ in plan))}")
    print(f"hub RSS {rss_before:.1f} MB before, {rss_after:.1f} MB after the flood")
    assert rss_after - rss_before <= HUB_RSS_GROWTH_CAP_MB

    summary = json.loads((data / "summary.json").read_text())
    assert summary["phase"] == "done", summary
    assert summary["hub_inbox_dropped"] == 0  # the flood fit the hub's bounded inbox
    counted = {"hub": summary["hub_rejected"]}
    for rid, r in summary["robots"].items():
        assert r["learned"], (rid, r)
        counted[f"robot-{rid}"] = r["rejected"]
        counted[f"refused-{rid}"] = r["robot_refused"]
    # the hub's own answer to a request withdrawn as it was sent is refused as well:
    # a real refusal, not a hostile one, and the hub logs each (one line per ack)
    hub_log = _read(data / "logs/hub.log")
    for rid in summary["robots"]:
        stale = len(re.findall(rf"robot {rid} refused hub-\S+: request \d+ is not open", hub_log))
        counted[f"refused-{rid}"] -= stale
    print(f"counted {counted}")
    assert counted == dict(expected)
    out = processes.log("up")
    assert "restart" not in out and "exited" not in out, out  # nobody died
    for name in ("robot-A", "robot-B", "hub", "world", "router"):
        assert "Traceback" not in _read(data / f"logs/{name}.log"), name
    for rid in "AB":
        states = _stored_states(data / f"robot-{rid}.sqlite")
        assert states and all(0.0 <= x <= 255.0 for state in states for x in state), rid


def _read(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""
