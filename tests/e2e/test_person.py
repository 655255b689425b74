"""People teach Task 1 through the real terminal UI, in tmux, taking 5 s for every
answer: both robots learn, and every label a robot stored is the one given for the
state that was on screen when it was given. One person at the hub's own screen; then
two people, each at a terminal UI attached to the hub as a teacher, beside a scripted
teacher attached the same way: every request is answered exactly once.

The test plays each person with nothing but the screen: Tab to the next request, read
the robot, the request's number and the state it shows (R, G, B) and the robot's
station, think for 5 s (the screen keeps redrawing; the ball may move on meanwhile),
then press the key of the action the task's rules give for the state it read. It
records what it read and pressed; at the end it reads the robots' SQLite stores.
"""

from __future__ import annotations

import json
import re
import sqlite3
import sys
import threading
import time
from pathlib import Path

import pytest

from protocol.scenario import Scenario, load_scenario
from robot_agent.store import DemoStore
from tests.fixtures.processes import REPO, exit_code, free_port, jsonl_rows, wait_until
from tests.fixtures.tmux import Tmux
from world_sim.tasks.ballsort.oracles import task1
from world_sim.tasks.ballsort.world import DEFAULT_RULES

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(1500)]

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"
LAG = 5.0  # wall seconds a person takes for every answer
SHOWN = re.compile(
    r"robot (?P<rid>[AB]) ─.*?state\s+R = (?P<R>[\d.]+)\s+G = (?P<G>[\d.]+)\s+B = (?P<B>[\d.]+)"
    r".*?request\s+#(?P<req>\d+) open.*?station=(?P<station>\d)",
    re.S,
)
QUEUED = re.compile(r"\b1\s+[AB]\s+#\d+\s+[\d.]+ s")  # the first row of the request queue
OFFERED_OR_DONE = rf"phase (evaluating|done)|{QUEUED.pattern}"
ROUNDING = 0.006  # the screen shows two decimals


def _selected(screen: str) -> str:
    """The robot the screen's detail panel is about (the one Tab selected)."""
    m = re.search(r"robot ([AB]) ─", screen)
    return m.group(1) if m else ""


def colour_read(r: float, g: float, b: float) -> str:
    """The ball a person reads off the R, G, B values on screen."""
    if r + g + b == 0:
        return "none"
    if b > r:
        return "blue"
    return "yellow" if g > 120 else "red"


def teach_by_screen(tmux: Tmux, sc: Scenario, given: list[dict], timeout: float) -> None:
    """One person at one terminal UI until the screen says every robot has learned: Tab
    to a request, read it, think LAG seconds, press the key. ``given`` collects what the
    person read and pressed (acknowledged or not)."""
    deadline = time.monotonic() + timeout
    while not re.search(r"phase (evaluating|done)", tmux.screen()):
        assert time.monotonic() < deadline, tmux.screen()
        if not QUEUED.search(tmux.screen()):  # nothing offered now: look again shortly
            wait_until(lambda: re.search(OFFERED_OR_DONE, tmux.screen()) is not None, 10, 0.2)
            continue
        before = tmux.screen()
        tmux("send-keys", "-t", tmux.target, "Tab")
        # the screen redraws ten times a second: read it once it shows the new choice
        wait_until(lambda b=before: _selected(tmux.screen()) != _selected(b), 2)
        shown = SHOWN.search(tmux.screen())
        if shown is None:
            continue
        rid, req = shown["rid"], int(shown["req"])
        state = tuple(float(shown[c]) for c in "RGB")
        station = int(shown["station"])
        truth = {"station": station, "rule": DEFAULT_RULES[station]}
        action = task1(rid, {**truth, "head": colour_read(*state)}, {})
        think_until = time.monotonic() + LAG
        wait_until(lambda t=think_until: time.monotonic() >= t, LAG + 1, interval=0.25)
        still = SHOWN.search(tmux.screen())
        if still is None or (still["rid"], int(still["req"])) != (rid, req):
            continue  # answered meanwhile, withdrawn, or another request selected
        key = str(sc.robot(rid).actions.names.index(action) + 1)
        tmux("send-keys", "-t", tmux.target, key)
        given.append({"robot": rid, "request": req, "state": state, "action": action})
        # a request withdrawn between the last look and the key press is refused
        # ("no longer open", or "has no open request" when the robot has none left)
        tmux.wait_for(
            rf"demonstrated {action} to {rid} \(request #{req}|no longer open|look again"
            rf"|robot {rid} has no open request|is not offered to you",
            20,
        )


def assert_labels_match_the_screen(stored: list, given: list[dict], rid: str) -> int:
    """Every stored label is the one given for a state that was on screen; returns how
    many were checked."""
    mine = [g for g in given if g["robot"] == rid]
    for demo in stored:
        match = [
            g
            for g in mine
            if all(abs(a - b) <= ROUNDING for a, b in zip(g["state"], demo.state, strict=True))
        ]
        assert match, f"robot {rid} stored {demo} for no state that was on screen"
        assert demo.action in {g["action"] for g in match}, (rid, demo, match)
    return len(stored)


def _fleet(processes, session_name: str, data: Path) -> list[str]:
    """Router, world and both robots of Task 1 at real time; returns the session's args."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ["--session", session_name, "--data-dir", str(data), "--connect", endpoint]
    args += ["--no-multicast"]
    processes.start("router", "router", "--listen", endpoint, "--no-multicast")
    for rid in ("A", "B"):
        processes.start(f"robot-{rid}", "robot", TASK1, "--id", rid, *args)
    processes.start("world", "world", TASK1, *args)
    return args


def _in_terminal(argv: list[str]) -> str:
    # COLUMNS/LINES of the test's environment would override the terminal's size
    return f"cd {REPO} && env -u COLUMNS -u LINES TERM=xterm-256color {' '.join(argv)}"


def test_a_person_with_a_5_s_lag_teaches_task1_through_the_terminal(
    tmp_path, session_name, processes
):
    data = tmp_path / "run"
    args = _fleet(processes, session_name, data)
    tmux = Tmux(f"flexmlfd-{session_name}")
    summary = tmp_path / "summary.json"
    hub = [sys.executable, "-m", "deploy.cli", "hub", TASK1, "--teacher", "tui", *args]
    hub += ["--summary", str(summary), "--quiet"]
    given: list[dict] = []
    sc = load_scenario(TASK1, session=session_name, data_dir=str(data))
    try:
        tmux("new-session", "-d", "-s", tmux.target, "-x", "150", "-y", "45", _in_terminal(hub))
        tmux.wait_for(r"robot\s+mode", 60)
        teach_by_screen(tmux, sc, given, 1200)
        tmux.wait_for(r"learned 2/2", 10)
        tmux("send-keys", "-t", tmux.target, "q")
        assert wait_until(summary.exists, 30)
    finally:
        tmux.kill()
    checked = 0
    for rid in ("A", "B"):
        store = DemoStore(Path(data) / f"robot-{rid}.sqlite", sc.state_names(rid))
        try:
            stored = [d for d in store.all() if d.kind == "request"]
        finally:
            store.close()
        # the person corrects nothing here: each of the robot's four situations (no
        # ball, and each colour) was taught on screen, by request
        assert len({d.action for d in stored}) == 4, (rid, stored)
        checked += assert_labels_match_the_screen(stored, given, rid)
    assert checked >= 8, checked


def test_two_people_and_a_scripted_teacher_attached_to_one_hub_answer_each_request_once(
    tmp_path, session_name, processes
):
    """A hub with no frontend of its own brokers Task 1's requests to three teachers
    attached over the network: two people at terminal UIs in tmux (5 s a reply) and the
    scripted teacher. Every request is answered exactly once (the hub's log of offers and
    the robots' stores agree), each person's labels are those of the states on their
    screen, the fleet learns, and every teacher's figures are in the summary."""
    data = tmp_path / "run"
    args = _fleet(processes, session_name, data)
    hub = processes.start("hub", "hub", TASK1, "--teacher", "none", "--quiet", *args)
    processes.start("cat", "teacher", TASK1, "--name", "cat", *args)
    sc = load_scenario(TASK1, session=session_name, data_dir=str(data))
    server = f"flexmlfd-{session_name}"
    people = {name: Tmux(server, name) for name in ("ann", "bob")}
    given: dict[str, list[dict]] = {name: [] for name in people}
    failures: list[BaseException] = []

    def person(name: str) -> None:
        try:
            teach_by_screen(people[name], sc, given[name], 1200)
        except BaseException as exc:  # reported by the main thread
            failures.append(exc)

    try:
        for name, tmux in people.items():
            argv = [sys.executable, "-m", "deploy.cli", "teacher", TASK1, "--name", name]
            argv += ["--tui", *args]
            window = ("-x", "150", "-y", "45", _in_terminal(argv))
            tmux("new-session", "-d", "-s", name, *window)
            tmux.wait_for(r"robot\s+mode", 60)
        threads = [threading.Thread(target=person, args=(n,)) for n in people]
        for t in threads:
            t.start()
        for t in threads:
            t.join(1300)
        assert not failures, failures[0]
        for tmux in people.values():
            tmux("send-keys", "-t", tmux.target, "q")  # cat answers what is left
        assert exit_code(hub, 600) == 0, processes.log("hub")
    finally:
        people["ann"].kill()

    rows = jsonl_rows(data / "decisions.jsonl")
    answered = [
        (r["robot"], r["request_id"], r["teacher"]) for r in rows if r["kind"] == "offer/answered"
    ]
    once = [(rid, req) for rid, req, _ in answered]
    assert len(once) == len(set(once)), "a request was answered twice"
    summary = json.loads((data / "summary.json").read_text())
    teachers = summary["teachers"]
    for name in ("ann", "bob", "cat"):
        mine = [a for a in answered if a[2] == name]
        assert mine and teachers[name]["answers"] == len(mine), (name, teachers)
        assert teachers[name]["busy_share"] > 0
        # the one refusal a teacher may meet: its answer crossed the robot's withdrawal
        refusals = [
            line for line in processes.log("hub").splitlines() if f"refused {name}'s" in line
        ]
        assert len(refusals) == teachers[name]["refused"], refusals
        assert all("is not open (answered or withdrawn)" in line for line in refusals), refusals
    for rid, r in summary["robots"].items():
        assert r["learned"], f"robot {rid} did not learn: {r}"
        with sqlite3.connect(data / f"robot-{rid}.sqlite") as con:
            stored = con.execute(
                "SELECT teacher FROM demos WHERE kind = 'request' AND forgotten_by IS NULL"
            ).fetchall()
        assert len(stored) == sum(1 for a in answered if a[0] == rid) == r["demonstrations"]
        store = DemoStore(data / f"robot-{rid}.sqlite", sc.state_names(rid))
        try:
            demos = [d for d in store.all() if d.kind == "request"]
        finally:
            store.close()
        # what each person answered (the hub's log) is stored with the state on their screen
        for name in people:
            theirs = {req for r, req, t in answered if r == rid and t == name}
            for g in given[name]:
                if g["robot"] != rid or g["request"] not in theirs:
                    continue
                assert any(
                    d.action == g["action"]
                    and all(
                        abs(a - b) <= ROUNDING for a, b in zip(g["state"], d.state, strict=True)
                    )
                    for d in demos
                ), (name, g, demos)
