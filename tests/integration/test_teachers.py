"""Several teachers attached to one hub over real processes (``flexmlfd teacher``).

A hub with no frontend of its own brokers a Task 1 fleet's requests to two attached
scripted teachers; one, slow to answer, is killed while it holds a request, and that
request goes to the other and is answered. Every request is answered at most once
(the hub's log of offers and the robots' stores agree), and the fleet learns.
"""

from __future__ import annotations

import json
import signal
import sqlite3
import time
from pathlib import Path

import pytest

from tests.fixtures.processes import exit_code, free_port, jsonl_rows, wait_until

pytestmark = pytest.mark.integration

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"
LEASE = 10.0  # zenoh's default liveliness lease (s): a lost teacher is noticed within it


def _stored_requests(db: Path) -> int:
    with sqlite3.connect(db) as con:
        return con.execute("SELECT COUNT(*) FROM demos WHERE kind = 'request'").fetchone()[0]


def test_two_attached_teachers_and_a_killed_one_gives_its_request_back(
    tmp_path, session_name, processes
):
    data, port = tmp_path / "run", free_port()
    up = processes.up(
        "up",
        TASK1,
        session=session_name,
        data_dir=data,
        port=port,
        timeout=300,
        extra=("--teacher", "none"),
    )
    assert wait_until(lambda: "started world" in processes.log("up"), 60), processes.log("up")
    common = ("--speed", "20", "--session", session_name, "--data-dir", str(data))
    common += ("--router-endpoint", f"tcp/127.0.0.1:{port}")
    hub = processes.start("hub", "hub", TASK1, "--teacher", "none", "--quiet", *common)
    # bob reads the same scenario but takes 30 s to answer: it is killed holding a request
    slow = tmp_path / "slow-teacher.toml"
    text = Path(TASK1).read_text()
    slow.write_text(
        text.replace(
            "[teacher]\n", '[teacher]\nresponse_time = { kind = "constant", value = 30 }\n'
        )
    )
    ann = processes.start("ann", "teacher", TASK1, "--name", "ann", *common)
    bob = processes.start("bob", "teacher", str(slow), "--name", "bob", *common)
    decisions = data / "decisions.jsonl"

    def offered_to(name: str) -> list[dict]:
        return [r for r in jsonl_rows(decisions) if r["kind"] == "offer" and r["teacher"] == name]

    assert wait_until(lambda: offered_to("bob"), 90), processes.log("hub")
    held = offered_to("bob")[0]
    bob.send_signal(signal.SIGKILL)
    killed_at = time.monotonic()

    def reoffered() -> bool:
        return any(
            r["robot"] == held["robot"] and r["request_id"] == held["request_id"]
            for r in offered_to("ann")
        )

    assert wait_until(reoffered, LEASE), processes.log("hub")
    assert time.monotonic() - killed_at <= LEASE
    assert exit_code(hub, 200) == 0, processes.log("hub")
    assert exit_code(up, 60) == 0, processes.log("up")
    assert exit_code(ann, 30) == 0, processes.log("ann")

    rows = jsonl_rows(decisions)
    answered = [
        (r["robot"], r["request_id"], r["teacher"]) for r in rows if r["kind"] == "offer/answered"
    ]
    once = [(rid, req) for rid, req, _ in answered]
    assert len(once) == len(set(once)), "a request was answered twice"
    assert (held["robot"], held["request_id"], "ann") in answered
    assert not any(t == "bob" for _, _, t in answered)  # bob answered nothing before it died
    summary = json.loads((data / "summary.json").read_text())
    stored = {rid: _stored_requests(data / f"robot-{rid}.sqlite") for rid in summary["robots"]}
    assert sum(stored.values()) == len(answered) == summary["teachers"]["ann"]["answers"]
    for rid, r in summary["robots"].items():
        assert r["learned"], f"robot {rid} did not learn: {r}"
        assert r["demonstrations"] == stored[rid]
    teachers = summary["teachers"]
    assert set(teachers) == {"ann", "bob"}
    assert teachers["bob"]["returned"] == 1 and not teachers["bob"]["online"]
    assert teachers["ann"]["busy_share"] > 0
    # the one refusal an attached teacher may meet: its answer crossed the robot's
    # withdrawal of the request (the robot stored nothing for it)
    refusals = [line for line in processes.log("hub").splitlines() if "refused ann's" in line]
    assert len(refusals) == teachers["ann"]["refused"], refusals
    assert all("is not open (answered or withdrawn)" in line for line in refusals), refusals
    assert teachers["ann"]["return_on_effort"] > 0
    log_hub = processes.log("hub")
    assert "teacher bob left" in log_hub
    assert f"request {held['request_id']} of {held['robot']} goes back to the queue" in log_hub
