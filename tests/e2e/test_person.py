"""A person teaches Task 1 through the real terminal UI, in tmux, taking 5 s for every
answer: both robots learn, and every label a robot stored is the one given for the
state that was on screen when it was given.

The test plays the person with nothing but the screen: Tab to the next request, read
the robot, the request's number and the state it shows (R, G, B) and the robot's
station, think for 5 s (the screen keeps redrawing; the ball may move on meanwhile),
then press the key of the action the task's rules give for the state it read. It
records what it read and pressed; at the end it reads the robots' SQLite stores.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import pytest

from protocol.scenario import load_scenario
from robot_agent.store import DemoStore
from tests.fixtures.processes import REPO, free_port, wait_until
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


def test_a_person_with_a_5_s_lag_teaches_task1_through_the_terminal(
    tmp_path, session_name, processes
):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    data = tmp_path / "run"
    args = ["--session", session_name, "--data-dir", str(data), "--connect", endpoint]
    args += ["--no-multicast"]
    processes.start("router", "router", "--listen", endpoint, "--no-multicast")
    for rid in ("A", "B"):
        processes.start(f"robot-{rid}", "robot", TASK1, "--id", rid, *args)
    processes.start("world", "world", TASK1, *args)
    tmux = Tmux(f"flexmlfd-{session_name}")
    summary = tmp_path / "summary.json"
    hub = [sys.executable, "-m", "deploy.cli", "hub", TASK1, "--teacher", "tui", *args]
    hub += ["--summary", str(summary), "--quiet"]
    command = f"cd {REPO} && env -u COLUMNS -u LINES TERM=xterm-256color {' '.join(hub)}"
    given: list[dict] = []  # what the person read and pressed, acknowledged or not
    try:
        tmux("new-session", "-d", "-s", tmux.target, "-x", "150", "-y", "45", command)
        tmux.wait_for(r"robot\s+mode", 60)
        sc = load_scenario(TASK1, session=session_name, data_dir=str(data))
        deadline = time.monotonic() + 1200
        while not re.search(r"phase (evaluating|done)", tmux.screen()):
            assert time.monotonic() < deadline, tmux.screen()
            if not QUEUED.search(tmux.screen()):
                tmux.wait_for(rf"phase (evaluating|done)|{QUEUED.pattern}", 120)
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
                rf"|robot {rid} has no open request",
                20,
            )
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
        mine = [g for g in given if g["robot"] == rid]
        assert stored, rid
        for demo in stored:
            match = [
                g
                for g in mine
                if all(abs(a - b) <= ROUNDING for a, b in zip(g["state"], demo.state, strict=True))
            ]
            assert match, f"robot {rid} stored {demo} for no state that was on screen"
            assert demo.action in {g["action"] for g in match}, (rid, demo, match)
            checked += 1
    assert checked >= 10, checked
