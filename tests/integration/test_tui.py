"""The human teacher's terminal UI (teacher_hub/tui.py) against real robot processes.

Router, world and robots run as subprocesses over zenoh on loopback; the UI's hub runs in
the test process on its own zenoh session and is driven by key presses only (Textual's
pilot, headless; and a real terminal in tmux). The test plays the person: it reads what a
teacher sees (the selected robot's request and the world's ground truth, which the UI
shows) and presses the key of the action the task's rules give.
"""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from protocol.keys import Keys
from protocol.messages import Status, decode
from protocol.scenario import Scenario, load_scenario
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from teacher_hub.client import AttachedRuntime, TeacherClientConfig
from teacher_hub.node import HubConfig, HubConflictError, HubRuntime
from teacher_hub.tui import RECENT_KEPT, HelpScreen, HumanTeacher, TeacherApp
from teacher_hub.views import Phase
from tests.fixtures.processes import REPO, Processes, exit_code, free_port, jsonl_rows, wait_until
from tests.fixtures.tmux import Tmux, read_task1_request
from world_sim.tasks.ballsort.oracles import task1
from world_sim.tasks.ballsort.world import DEFAULT_RULES

pytestmark = pytest.mark.integration

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"
SPEED = 20
SIZE = (150, 45)
Rule = Callable[[str, dict, dict], str]


@dataclass
class Fleet:
    """Router, robots (and world) of one session, started as CLI subprocesses."""

    processes: Processes
    session: str
    endpoint: str
    data: Path
    speed: float

    @property
    def args(self) -> list[str]:
        return [
            "--session",
            self.session,
            "--speed",
            str(self.speed),
            "--data-dir",
            str(self.data),
            "--connect",
            self.endpoint,
            "--no-multicast",
        ]

    def scenario(self) -> Scenario:
        return load_scenario(TASK1, session=self.session, speed=self.speed, data_dir=str(self.data))

    def hub_config(self, hub_id: str = "hub") -> HubConfig:
        net = SessionConfig(session=self.session, connect=(self.endpoint,), multicast=False)
        return HubConfig(self.scenario(), net, hub_id=hub_id, teacher="tui")

    def start_world(self) -> None:
        self.processes.start("world", "world", TASK1, *self.args)

    def log(self, name: str) -> str:
        return self.processes.log(name)


def start_fleet(
    processes: Processes, tmp_path: Path, session: str, *, world: bool, speed: float = SPEED
) -> Fleet:
    port = free_port()
    fleet = Fleet(processes, session, f"tcp/127.0.0.1:{port}", tmp_path / "run", speed)
    processes.start("router", "router", "--listen", fleet.endpoint, "--no-multicast")
    for rid in ("A", "B"):
        processes.start(f"robot-{rid}", "robot", TASK1, "--id", rid, *fleet.args)
    if world:
        fleet.start_world()
    return fleet


@pytest.fixture
def keys_without_idle_wait(monkeypatch):
    """Textual's pilot waits after each key until the process looks idle (CPU time stops
    advancing), for at most 1 s. A process with a zenoh session is never idle (zenoh's
    threads receive the session's traffic), so every key would cost 2 s. The key still
    goes through the driver and the bindings; the pilot still waits until the screen has
    processed it."""

    async def settle(*_args, **_kwargs) -> None:
        await asyncio.sleep(0)
        await asyncio.sleep(0)

    monkeypatch.setattr("textual.app.wait_for_idle", settle)
    monkeypatch.setattr("textual.pilot.wait_for_idle", settle)


async def wait_for(pilot, cond: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        await pilot.pause(0.02)
    return cond()


def colour_seen(state: dict[str, float]) -> str:
    """The ball a person reads off the robot's R, G, B readings on screen."""
    r, g, b = state["R"], state["G"], state["B"]
    if r + g + b == 0:
        return "none"
    if b > r:
        return "blue"
    return "yellow" if g > 120 else "red"


async def answer_next(pilot, app: TeacherApp, rule: Rule = task1) -> str | None:
    """Tab to the next request (suggested order) and press the key of the right action
    for the state the request shows (what an answer labels), as a person reads it."""
    if not app.order():
        return None
    await pilot.press("tab")
    rid = app.selected
    truth = app.hub.truth.get(rid)
    asked = app.hub.robots[rid].request
    pending = app.hub.pending.get(rid)
    if pending is None or not truth or rid in app.teacher.paused or asked is None:
        return None
    if asked.request_id != pending.request_id:
        return None
    state = dict(zip(asked.features, asked.state, strict=True))
    seen = {**truth, "head": colour_seen(state)}
    action = rule(rid, seen, state)
    await pilot.press(str(app.actions[rid].index(action) + 1))
    return action


async def correct_mistakes(pilot, app: TeacherApp, seen: set[tuple[str, int]]) -> None:
    """Watch autonomous actions as a person would, and correct the wrong ones: select the
    robot, c, ← back to that decision, the right action's key. "Wrong" is the hub's
    oracle verdict on the world's truth for the observation the robot decided on."""
    if not app.hub.corrections_enabled:
        return
    for rid in app.robot_ids:
        for done in list(app.teacher.recent.get(rid, ())):
            key = (rid, done.decision_id)
            verdict = app.teacher.verdicts.get(key)
            if key in seen or verdict is None or verdict.right_action in (None, verdict.action):
                continue
            seen.add(key)
            state = app.hub.robots[rid].decision_states.get(done.decision_id)
            if state is None or (sum(state.values()) == 0) != (verdict.right_action == "Wait"):
                continue  # the truth is not what the robot saw (a ball was arriving)
            await select(pilot, app, rid)
            await pilot.press("c")
            for _ in range(12):
                if app.correcting is None or app.correcting[1].decision_id <= done.decision_id:
                    break
                await pilot.press("left")
            if app.correcting is None or app.correcting[1].decision_id != done.decision_id:
                await pilot.press("escape")
                continue
            await pilot.press(str(app.actions[rid].index(verdict.right_action) + 1))


async def teach_until(
    pilot,
    app: TeacherApp,
    done: Callable[[], bool],
    timeout: float,
    rule: Rule = task1,
    corrections: set[tuple[str, int]] | None = None,
) -> None:
    """Answer requests (and, given ``corrections``, correct mistakes) until ``done``."""
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, f"not done after {timeout} s: {app.messages[-5:]}"
        if corrections is not None:
            await correct_mistakes(pilot, app, corrections)
        await answer_next(pilot, app, rule)
        await pilot.pause(0.02)


async def select(pilot, app: TeacherApp, rid: str) -> None:
    for _ in app.robot_ids:
        if app.selected == rid:
            return
        await pilot.press("down")
    assert app.selected == rid


@pytest.fixture
def runtimes():
    """Hubs opened by a test; any still open at the end is closed (its zenoh session too)."""
    opened: list[HubRuntime] = []

    def open_hub(cfg: HubConfig) -> HubRuntime:
        opened.append(HubRuntime(cfg))
        return opened[-1]

    yield open_hub
    for runtime in opened:
        runtime.close()


def acked_demos(app: TeacherApp) -> int:
    return sum(v.demos for v in app.hub.robots.values())


def test_teach_task1_to_completion_by_keys_detach_and_reattach(
    tmp_path, session_name, processes, keys_without_idle_wait, runtimes
):
    """A hub that starts after the robots asked learns their requests; the teacher teaches
    by keys, quits mid-session (robots keep waiting), a new hub recovers the same requests
    and teaches to the end; a second hub on the session is refused; nothing is lost or
    answered twice."""
    fleet = start_fleet(processes, tmp_path, session_name, world=True)
    for rid in ("A", "B"):
        assert wait_until(lambda r=rid: "request 1 opened" in fleet.log(f"robot-{r}"), 180), (
            fleet.log(f"robot-{rid}")
        )

    first = runtimes(fleet.hub_config())
    assert {rid: r.request_id for rid, r in first.hub.pending.items()} == {"A": 1, "B": 1}
    with pytest.raises(HubConflictError, match="already serves session"):
        runtimes(fleet.hub_config("second"))

    async def first_teacher() -> dict[str, int]:
        app = TeacherApp(first)
        async with app.run_test(size=SIZE) as pilot:
            await teach_until(pilot, app, lambda: acked_demos(app) >= 3, 120, corrections=set())
            # stop answering: the next request waits
            assert await wait_for(pilot, lambda: bool(app.hub.pending), 60)
            held = {rid: r.request_id for rid, r in app.hub.pending.items()}
            assert app.is_running
            await pilot.press("q")
        assert app.return_value is not None and app.return_value["teacher"]["kind"] == "tui"
        return held

    held = asyncio.run(first_teacher())
    s1 = first.close()
    assert json.loads(fleet.hub_config().summary_file.read_text()) == s1
    assert s1["phase"] == Phase.LEARNING and s1["teacher"]["requests_answered"] >= 3

    second = runtimes(fleet.hub_config())  # reattach: the robots kept waiting
    recovered = {rid: r.request_id for rid, r in second.hub.pending.items()}
    assert recovered, "the new hub recovered no pending request"
    for rid, request_id in held.items():
        withdrawn = f"request {request_id} closed (withdrawn)" in fleet.log(f"robot-{rid}")
        assert recovered.get(rid) == request_id or withdrawn, (held, recovered)
    assert second.recovered == len(recovered)

    async def second_teacher() -> None:
        app = TeacherApp(second)
        async with app.run_test(size=SIZE) as pilot:
            done = lambda: app.hub.phase == Phase.DONE  # noqa: E731
            await teach_until(pilot, app, done, 150, corrections=set())
            assert "session is complete" in " ".join(m for _, m in app.messages)
            await pilot.press("q")

    asyncio.run(second_teacher())
    s2 = second.close()
    assert json.loads(fleet.hub_config().summary_file.read_text()) == s2
    assert s2["phase"] == Phase.DONE and s2["teacher"]["kind"] == "tui"
    # every answer was stored once, or refused (withdrawn in flight), or is still in flight
    acked = sum(r["demonstrations"] for r in s2["robots"].values())
    refused = sum(r["refused"] for r in s2["robots"].values())
    in_flight = s2["teacher"]["unacknowledged"]
    assert acked <= s2["teacher"]["requests_answered"] <= acked + refused + in_flight
    assert 0 < s2["teacher"]["busy_share"] < 1
    for rid, r in s2["robots"].items():
        assert r["learned"], (rid, r)
        ev = r["autonomous"]["evaluating"]
        assert ev["ok"] + ev["wrong"] >= 10 and ev["accuracy"] >= 0.95, (rid, ev)
        # what the robot stored is what the two hubs saw acknowledged (plus what was still
        # in flight when the first hub quit): nothing lost, nothing stored twice
        late = s1["teacher"]["unacknowledged"]
        both = s1["robots"][rid]["demonstrations"] + r["demonstrations"]
        assert both <= r["robot_reported_demos"] <= both + late, (rid, r, late)
        fixed = s1["robots"][rid]["corrections"] + r["corrections"]
        assert fixed <= r["robot_reported_corrections"] <= fixed + late
    # every label was stored with the state it was given for: the one the request showed
    for rid in ("A", "B"):
        station = fleet.scenario().robot_ids.index(rid)
        for demo in stored_demos(fleet, rid):
            if demo.kind != "request":
                continue
            seen = {"station": station, "rule": DEFAULT_RULES[station]}
            state = dict(zip(("R", "G", "B"), demo.state, strict=True))
            seen["head"] = colour_seen(state)
            assert demo.action == task1(rid, seen, state), (rid, demo)


def stored_demos(fleet, rid: str) -> list:
    """A robot's store, read from its SQLite file."""
    from robot_agent.store import DemoStore

    sc = fleet.scenario()
    store = DemoStore(sc.data_path / f"robot-{rid}.sqlite", sc.state_names(rid))
    try:
        return store.all()
    finally:
        store.close()


def stored_history(fleet, rid: str) -> list:
    """Every row of a robot's store, forgotten ones too."""
    from robot_agent.store import read_history

    return read_history(fleet.scenario().data_path / f"robot-{rid}.sqlite")


def _poisoned(rid: str, truth: dict, state: dict) -> str:
    """A teacher who gets one rule wrong: robot A is shown to sort yellow balls left (as
    its red ones), so it soon does that on its own, and the oracle calls it wrong."""
    if rid == "A" and truth["head"] == "yellow":
        return "SortLeft"
    return task1(rid, truth, state)


def test_bad_keys_pause_and_correcting_a_wrong_action(
    tmp_path, session_name, processes, keys_without_idle_wait, runtimes
):
    """Keys that do not apply say so and change nothing; a paused robot's request is held;
    a wrong autonomous action is corrected with c, ← and an action key."""
    fleet = start_fleet(processes, tmp_path, session_name, world=False)
    for rid in ("A", "B"):
        assert wait_until(lambda r=rid: f"robot {r} up" in fleet.log(f"robot-{r}"), 180)
    runtime = runtimes(fleet.hub_config())

    async def teacher() -> None:
        app = TeacherApp(runtime)
        async with app.run_test(size=SIZE) as pilot:
            hub = app.hub
            assert await wait_for(pilot, lambda: all(v.online for v in hub.robots.values()), 30)
            assert app.selected == "A" and not hub.pending
            for key, expected in [
                ("1", "robot A has no open request"),
                ("9", "robot A has no action 9"),
                ("0", "robot A has no action 0"),
                ("c", "robot A has made no autonomous decision to correct"),
                ("tab", "no pending requests"),
                ("left", "after c"),
            ]:
                await pilot.press(key)
                assert expected in app.last_message, (key, app.last_message)
                assert app.is_running and app.correcting is None
            await pilot.press("question_mark")
            assert isinstance(app.screen, HelpScreen)
            await pilot.press("escape")
            assert not isinstance(app.screen, HelpScreen) and app.is_running

            await select(pilot, app, "B")
            await pilot.press("p")
            assert "robot B paused" in app.last_message and "B" in app.teacher.paused
            fleet.start_world()  # exec'd at once: no zenoh state is forked
            assert await wait_for(pilot, lambda: "B" in hub.pending, 60)
            assert app.order()[-1].robot_id == "B", "a paused robot's request is not suggested"
            await pilot.press("1")
            assert "robot B is paused" in app.last_message and "B" in hub.pending
            await pilot.press("p")
            assert "robot B resumed" in app.last_message

            def wrong_action():
                for a in reversed(app.teacher.recent.get("A", ())):
                    v = app.teacher.verdicts.get(("A", a.decision_id))
                    if v and v.right_action and v.right_action != v.action:
                        return a
                return None

            await teach_until(pilot, app, lambda: wrong_action() is not None, 150, _poisoned)
            wrong = wrong_action()
            right = app.teacher.verdicts[("A", wrong.decision_id)].right_action
            await select(pilot, app, "A")
            await pilot.press("c")
            assert app.correcting is not None and app.correcting[0] == "A"
            # the robot goes on acting while the teacher steps back to the wrong action
            for _ in range(RECENT_KEPT):
                if app.correcting[1].decision_id <= wrong.decision_id:
                    break
                await pilot.press("left")
            assert app.correcting[1].decision_id == wrong.decision_id, app.correcting
            await pilot.press("9")  # not an action: the correction stays armed
            assert "no action 9" in app.last_message and app.correcting is not None
            await pilot.press(str(app.actions["A"].index(right) + 1))
            assert app.correcting is None
            assert f"decision #{wrong.decision_id}: {wrong.action} → {right}" in app.last_message
            view = hub.robots["A"]
            assert await wait_for(
                pilot, lambda: view.corrections == 1 and view.status.n_corrections == 1, 30
            ), app.messages[-5:]
            await pilot.press("c")
            await pilot.press(str(app.actions["A"].index(app.correcting[1].action) + 1))
            assert "nothing to correct" in app.last_message
            assert app.is_running
            await pilot.press("q")

    asyncio.run(teacher())
    summary = runtime.close()
    assert summary["robots"]["A"]["corrections"] == 1
    assert summary["robots"]["A"]["robot_reported_corrections"] == 1


def test_tui_in_a_real_terminal(tmp_path, session_name, processes):
    """In tmux: the UI starts, lists the robots, and a demonstration key is accepted."""
    tmux = Tmux(f"flexmlfd-{session_name}")
    fleet = start_fleet(processes, tmp_path, session_name, world=True, speed=1)
    summary = tmp_path / "tui-summary.json"
    hub = [sys.executable, "-m", "deploy.cli", "hub", TASK1, "--teacher", "tui"]
    hub += [*fleet.args, "--summary", str(summary), "--quiet"]
    # COLUMNS/LINES of the test's environment would override the terminal's size
    env = "env -u COLUMNS -u LINES TERM=xterm-256color"
    command = f"cd {REPO} && {env} {' '.join(hub)}; echo HUB-EXITED $?; sleep 60"
    try:
        tmux("new-session", "-d", "-s", tmux.target, "-x", "150", "-y", "45", command)
        tmux.wait_for(r"robot\s+mode", 60)
        tmux.wait_for(r"▶ +A ", 10)
        tmux.wait_for(r"│\s+B\s+(offline|starting|waiting|autonomous)\s", 10)
        # robot A is selected: read its request the way a person would, and its ball
        shown = read_task1_request(tmux, robot="A", timeout=90)
        rid, request, action = shown.robot, shown.request_id, shown.right
        key = str(fleet.scenario().robot(rid).actions.names.index(action) + 1)
        tmux("send-keys", "-t", tmux.target, key)
        tmux.wait_for(rf"demonstrated {action} to {rid} \(request #{request}", 20)
        # a second hub (here the scripted teacher) on the same session is refused
        second = subprocess.Popen(
            [sys.executable, "-m", "deploy.cli", "hub", TASK1, "--id", "other", *fleet.args],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            output, _ = second.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            second.kill()
            output, _ = second.communicate()
            pytest.fail(f"the second hub did not exit:\n{output}")
        assert second.returncode == 2, output
        assert "another teacher hub (hub) already serves session" in output
        tmux("send-keys", "-t", tmux.target, "q")
        tmux.wait_for("HUB-EXITED 0", 30)
    finally:
        tmux.kill()
    result = json.loads(summary.read_text())
    assert result["teacher"]["kind"] == "tui"
    assert result["robots"][rid]["demonstrations"] == 1


class StatusProbe:
    """The robots' latest status, heard on the session as any client would."""

    def __init__(self, fleet: Fleet) -> None:
        net = SessionConfig(session=fleet.session, connect=(fleet.endpoint,), multicast=False)
        self.transport = ZenohTransport(net)
        self.latest: dict[str, Status] = {}
        keys = Keys(fleet.session)
        self._sub = self.transport.subscribe(keys.all_robots("status"), self._on_status)

    def _on_status(self, key: str, payload: bytes) -> None:
        env = decode(payload, Status)
        self.latest[env.sender] = env.body  # type: ignore[assignment]

    def close(self) -> None:
        self._sub.close()
        self.transport.close()


def _tmux_hub(tmux: Tmux, fleet: Fleet, summary: Path) -> None:
    hub = [sys.executable, "-m", "deploy.cli", "hub", TASK1, "--teacher", "tui"]
    hub += [*fleet.args, "--summary", str(summary), "--quiet"]
    # COLUMNS/LINES of the test's environment would override the terminal's size
    env = "env -u COLUMNS -u LINES TERM=xterm-256color"
    command = f"cd {REPO} && {env} {' '.join(hub)}; echo HUB-EXITED $?; sleep 60"
    tmux("new-session", "-d", "-s", tmux.target, "-x", "150", "-y", "45", command)
    tmux.wait_for(r"robot\s+mode", 60)


def _give_a_wrong_label(tmux: Tmux, fleet: Fleet, rid: str) -> str:
    """Read robot ``rid``'s request and its ball off the screen, as a person would, and
    press the key of an action the task's rules do not give; returns that action."""
    shown = read_task1_request(tmux, robot=rid, timeout=90)
    names = fleet.scenario().robot(rid).actions.names
    wrong = next(a for a in names if a != shown.right)
    tmux("send-keys", "-t", tmux.target, str(names.index(wrong) + 1))
    tmux.wait_for(rf"demonstrated {wrong} to {rid} \(request #{shown.request_id}", 20)
    return wrong


def _cli(fleet: Fleet, action: str, *args: str) -> str:
    res = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "demos", action, TASK1, *args, *fleet.args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout


def test_a_wrong_label_is_found_in_the_demonstrations_panel_and_forgotten(
    tmp_path, session_name, processes
):
    """In tmux, as a person: a wrong label given by key is found in robot A's
    demonstrations panel and forgotten there; the robot's store keeps it as history and
    its policy leaves it out. Then the same for robot B through ``flexmlfd demos``
    against the live robot."""
    tmux = Tmux(f"flexmlfd-{session_name}")
    fleet = start_fleet(processes, tmp_path, session_name, world=True, speed=1)
    probe = StatusProbe(fleet)
    try:
        _tmux_hub(tmux, fleet, tmp_path / "tui-summary.json")
        wrong = _give_a_wrong_label(tmux, fleet, "A")
        assert wait_until(lambda: [d.action for d in stored_demos(fleet, "A")] == [wrong], 20)
        tmux("send-keys", "-t", tmux.target, "d")
        tmux.wait_for("demonstrations of robot A", 10)
        tmux.wait_for(rf"▶ 1\s+request\s+{wrong}\s+[\d.]+\s+hub\s+R=", 10)
        tmux("send-keys", "-t", tmux.target, "f")
        tmux.wait_for(r"forgot #1 of robot A; it learns from 0", 20)
        tmux.wait_for(rf"1\s+request\s+{wrong}\s+.*forgotten", 10)
        (row,) = stored_history(fleet, "A")
        assert (row.action, row.edited) == (wrong, "forgotten") and not stored_demos(fleet, "A")
        assert wait_until(
            lambda: (s := probe.latest.get("A")) is not None and s.n_demos == 0 == s.policy_size,
            30,
        ), probe.latest.get("A")
        tmux("send-keys", "-t", tmux.target, "Escape")
        tmux("send-keys", "-t", tmux.target, "Down")
        wrong_b = _give_a_wrong_label(tmux, fleet, "B")
        assert wait_until(lambda: len(stored_demos(fleet, "B")) == 1, 20)
        listed = _cli(fleet, "list", "--robot", "B")
        assert re.search(rf"^B #1 request {wrong_b} t=[\d.]+ by hub  R=", listed, re.M), listed
        out = _cli(fleet, "forget", "1", "--robot", "B")
        assert "B #1: forgotten; robot B learns from 0" in out, out
        assert [d.edited for d in stored_history(fleet, "B")] == ["forgotten"]
        assert wait_until(
            lambda: (s := probe.latest.get("B")) is not None and s.n_demos == 0 == s.policy_size,
            30,
        ), probe.latest.get("B")
        assert "[forgotten]" in _cli(fleet, "list", "--robot", "B")
        tmux("send-keys", "-t", tmux.target, "q")
        tmux.wait_for("HUB-EXITED 0", 30)
    finally:
        tmux.kill()
        probe.close()


# -- small pieces, no processes ---------------------------------------------------------------


def test_a_person_attached_to_a_hub_teaches_through_the_same_screen(
    tmp_path, session_name, processes, keys_without_idle_wait
):
    """The terminal UI as a teacher attached to a hub that has none of its own, beside a
    scripted teacher attached the same way: the hub offers the person one request at a
    time; x passes one back, which goes to the other teacher; the person teaches Task 1
    by keys to the end of the evaluation, and the hub's summary has their figures."""
    fleet = start_fleet(processes, tmp_path, session_name, world=True)
    hub = processes.start("hub", "hub", TASK1, "--teacher", "none", "--quiet", *fleet.args)
    processes.start("sam", "teacher", TASK1, "--name", "sam", *fleet.args)
    net = SessionConfig(session=session_name, connect=(fleet.endpoint,), multicast=False)
    cfg = TeacherClientConfig(fleet.scenario(), net, "pat")
    runtime = AttachedRuntime(cfg, HumanTeacher())
    decisions = fleet.data / "decisions.jsonl"

    def rows(kind: str) -> list[dict]:
        return [r for r in jsonl_rows(decisions) if r["kind"] == kind]

    async def person() -> tuple[dict, dict]:
        app = TeacherApp(runtime)
        async with app.run_test(size=SIZE) as pilot:
            outcomes = app.hub.outcomes  # type: ignore[attr-defined]
            while not outcomes.get("passed"):  # a pass may cross the robot's withdrawal
                assert await wait_for(pilot, lambda: bool(app.order()), 120), app.messages[-5:]
                passed = app.order()[0]
                await select(pilot, app, passed.robot_id)
                ended = sum(outcomes.values())
                await pilot.press("x")
                assert "passed robot" in app.last_message, app.last_message
                assert app.hub.pending.get(passed.robot_id) is None
                assert await wait_for(pilot, lambda e=ended: sum(outcomes.values()) > e, 30)
            await pilot.press("d")  # the demonstrations panel is the hub's
            assert "only the hub may forget or relabel" in app.last_message

            await teach_until(pilot, app, lambda: app.runtime.client.done, 400)
            assert all(v.status and v.status.learned for v in app.hub.robots.values())
            head = str(app.query_one("#head").render())
            assert "pat, attached to hub hub" in head, head
            await pilot.press("q")
        assert app.return_value is not None
        return app.return_value, {"rid": passed.robot_id, "request_id": passed.request_id}

    try:
        mine, passed = asyncio.run(person())
    finally:
        runtime.close()
    assert mine["teacher"] == "pat" and mine["model"] == "person"
    assert mine["offers_closed"]["passed"] == 1 and mine["answers"] >= 2
    (row,) = rows("offer/passed")
    assert (row["robot"], row["request_id"], row["teacher"]) == (*passed.values(), "pat")
    assert exit_code(hub, 300) == 0, processes.log("hub")
    answered = [(r["robot"], r["request_id"], r["teacher"]) for r in rows("offer/answered")]
    once = [(rid, req) for rid, req, _ in answered]
    assert len(once) == len(set(once)), "a request was answered twice"
    assert (*passed.values(), "pat") not in answered  # passed back: sam's, or withdrawn
    by_pat = sum(1 for *_, t in answered if t == "pat")
    teachers = json.loads((fleet.data / "summary.json").read_text())["teachers"]
    assert teachers["pat"]["answers"] == by_pat and teachers["pat"]["passes"] == 1
    assert teachers["sam"]["answers"] == len(answered) - by_pat > 0
    # a reply sent as its robot withdrew the request is refused, and counted so
    assert by_pat <= mine["answers"] <= by_pat + teachers["pat"]["refused"]


def test_teacher_choice_overrides_the_scenario(tmp_path):
    from protocol.errors import ConfigError
    from protocol.transport import MemoryTransport
    from teacher_hub.node import build_hub
    from teacher_hub.scripted import ScriptedTeacher

    sc = load_scenario(TASK1, data_dir=str(tmp_path))
    net = SessionConfig(session=sc.session)
    assert HubConfig(sc, net).teacher_kind == "scripted"
    for kind, teacher in (("scripted", ScriptedTeacher), ("tui", type(None)), ("none", type(None))):
        hub = build_hub(HubConfig(sc, net, teacher=kind), MemoryTransport())
        assert isinstance(hub.teacher, teacher) and hub.teacher_kind == kind
        assert hub.summary()["teacher"]["kind"] == kind
    with pytest.raises(ConfigError, match="teacher: must be one of scripted, tui, none"):
        HubConfig(sc, net, teacher="psychic")


def test_suggested_order_follows_the_selection_function():
    import numpy as np

    from teacher_hub.selection import PendingRequest, RoundRobin, fifo, random_choice
    from teacher_hub.tui import suggested_order

    queue = [PendingRequest(r, 1, t, t, 0.5) for r, t in (("C", 3.0), ("A", 1.0), ("B", 2.0))]
    rng = np.random.default_rng(0)
    assert [r.robot_id for r in suggested_order(queue, fifo, rng)] == ["A", "B", "C"]
    shuffled = [r.robot_id for r in suggested_order(queue, random_choice, rng)]
    assert sorted(shuffled) == ["A", "B", "C"]
    turns = RoundRobin()
    turns([queue[1]], rng)  # A was served last
    for _ in range(2):  # looking ahead does not change whose turn it is
        assert [r.robot_id for r in suggested_order(queue, turns, rng)] == ["B", "C", "A"]


def test_a_second_hub_is_refused_on_the_same_bus():
    from protocol.keys import Keys
    from protocol.transport import MemoryBus, MemoryTransport
    from teacher_hub.node import refuse_second_hub

    bus = MemoryBus()
    keys = Keys("s1")
    refuse_second_hub(MemoryTransport(bus), keys, grace=0.2, probe=0.0)  # nobody there
    token = MemoryTransport(bus).declare_token(keys.hub_token("first"))
    with pytest.raises(HubConflictError, match=r"another teacher hub \(first\) already serves"):
        refuse_second_hub(MemoryTransport(bus), keys, grace=0.2, probe=0.0)
    refuse_second_hub(MemoryTransport(bus), Keys("s2"), grace=0.2, probe=0.0)  # other session
    token.close()
    refuse_second_hub(MemoryTransport(bus), keys, grace=0.2, probe=0.0)
