"""A late answer: a robot withdraws a request while a teacher is judging it; the answer
still labels the state the teacher was shown, and is stored without being executed."""

from __future__ import annotations

import sqlite3

from protocol.keys import Keys
from protocol.messages import DemoAck, Demonstration, OfferClosed, decode, encode
from protocol.scenario import load_scenario
from protocol.transport import MemoryTransport
from robot_agent.requests import LATE_ANSWERABLE
from tests.fixtures.harness import MemorySession, attach_teacher, memory_session
from tests.fixtures.paths import BALLSORT

TASK1 = BALLSORT + "task1.toml"


def _acks(session: MemorySession, rid: str) -> list[DemoAck]:
    heard: list[DemoAck] = []
    key = Keys(session.scenario.session).ack(rid)
    MemoryTransport(session.bus).subscribe(key, lambda k, p: heard.append(decode(p).body))
    return heard


def _late(agent, keys: Keys, request_id: int, seen_at: float, n: int, action="Wait") -> None:
    demo = Demonstration(f"late-{n}", "request", action, request_id, 0, seen_at)
    agent.handle(keys.demo(agent.rid), encode(demo, "hub", n, agent.now))


def test_a_withdrawn_request_answered_late_is_stored_once_and_not_executed(tmp_path):
    s = memory_session(tmp_path, with_hub=False)
    agent, keys = s.robots["A"].agent, Keys(s.scenario.session)
    acks = _acks(s, "A")
    try:
        assert s.run_until(lambda: agent.request is not None, 30)
        first = agent.request
        agent.withdraw_request()
        # still unsure (no policy yet): it asks again, and that request stays open
        assert s.run_until(lambda: agent.request is not None, 60)
        second = agent.request
        assert second.request_id != first.request_id
        last_action = agent.last_action
        _late(agent, keys, first.request_id, first.opened_at, 1)
        s.pump()
        (stored,) = s.robots["A"].store.all()
        assert stored.state == first.state and stored.action == "Wait"
        assert stored.episode == first.episode
        assert agent.n_late_answers == 1
        assert agent.request is second, "the open request is not closed by a late answer"
        assert agent.last_action == last_action and agent.acting is None, "nothing executed"
        # answerable once: a second answer to the same request is refused, nothing stored
        _late(agent, keys, first.request_id, first.opened_at, 2, action="SortLeft")
        _late(agent, keys, 10**6, first.opened_at, 3)  # a request the robot never opened
        s.pump()
        assert len(s.robots["A"].store.all()) == 1
        assert [(a.demo_id, a.stored) for a in acks] == [
            ("late-1", True),
            ("late-2", False),
            ("late-3", False),
        ]
        assert all("is not open" in a.error for a in acks[1:])
    finally:
        s.close()


def test_only_the_most_recent_withdrawn_requests_take_a_late_answer(tmp_path):
    s = memory_session(tmp_path, with_hub=False)
    agent, keys = s.robots["A"].agent, Keys(s.scenario.session)
    try:
        withdrawn = []
        for _ in range(LATE_ANSWERABLE + 1):
            assert s.run_until(lambda: agent.request is not None, 300)
            withdrawn.append(agent.request)
            agent.withdraw_request()
        assert set(agent.requests.withdrawn) == {r.request_id for r in withdrawn[1:]}
        _late(agent, keys, withdrawn[0].request_id, withdrawn[0].opened_at, 1)
        _late(agent, keys, withdrawn[-1].request_id, withdrawn[-1].opened_at, 2)
        s.pump()
        assert [d.state for d in s.robots["A"].store.all()] == [withdrawn[-1].state]
    finally:
        s.close()


def _withdrawn_while_judged(tmp_path, answer_withdrawn: bool):
    """A Task 1 session whose scripted teacher has read a request's state when the robot
    withdraws that request; returns the session, the teacher's job and the state."""
    sc = load_scenario(TASK1, data_dir=str(tmp_path), answer_withdrawn=answer_withdrawn)
    s = memory_session(tmp_path, sc)
    hub, teacher = s.hub, s.hub.teacher
    assert s.run_until(lambda: teacher.job is not None and teacher.job.seen is not None, 60)
    job = teacher.job
    agent = s.robots[job.robot_id].agent
    shown = agent.request.state
    agent.withdraw_request()
    s.pump()
    assert hub.pending.get(job.robot_id) is None
    return s, job, shown


def test_the_scripted_teacher_drops_a_withdrawn_request_by_default(tmp_path):
    s, job, _ = _withdrawn_while_judged(tmp_path, answer_withdrawn=False)
    try:
        assert s.hub.teacher.job is not job, "it moved on"
        assert s.run_until(lambda: bool(s.robots[job.robot_id].store.all()), 120)
        assert s.hub.robots[job.robot_id].late_answers == 0
    finally:
        s.close()


def test_the_scripted_teacher_finishes_a_request_withdrawn_after_it_looked(tmp_path):
    s, job, shown = _withdrawn_while_judged(tmp_path, answer_withdrawn=True)
    hub = s.hub
    assert hub is not None
    try:
        assert hub.teacher.job is job, "the teacher goes on judging what it has read"
        assert s.run_until(lambda: hub.robots[job.robot_id].late_answers == 1, 120)
        (stored,) = [d for d in s.robots[job.robot_id].store.all()]
        assert stored.state == shown
        robot = hub.summary()["robots"][job.robot_id]
        assert robot["late_answers"] == 1 and robot["withdrawn_requests"] >= 1
        assert robot["demonstrations"] == 1  # a late answer counts as a demonstration
        assert hub.late.get((job.robot_id, job.request_id)) is None  # answerable once
        assert not hub.demonstrate(job.robot_id, job.request_id, "Wait")
    finally:
        s.close()


def test_an_attached_teacher_may_answer_the_request_it_held_once_it_is_withdrawn(tmp_path):
    session = memory_session(tmp_path, teacher="none")
    ann = attach_teacher(session, "ann")
    bob = attach_teacher(session, "bob")
    keys = Keys(session.scenario.session)
    heard: list = []
    for name in ("ann", "bob"):
        MemoryTransport(session.bus).subscribe(
            keys.offer("hub", name), lambda k, p: heard.append(decode(p).body)
        )
    hub = session.hub
    assert hub is not None
    try:
        assert session.run_until(lambda: bool(ann.desk.pending), max_sim_time=60)
        held = next(iter(ann.desk.pending.values()))
        agent = session.robots[held.robot_id].agent
        agent.withdraw_request()
        session.pump()
        assert held.robot_id not in ann.desk.pending  # the offer closed: withdrawn
        # bob never held it: his answer is refused; ann's is taken, once
        assert not bob.desk.demonstrate(held.robot_id, held.request_id, "Wait")
        assert ann.desk.demonstrate(held.robot_id, held.request_id, "Wait", held.opened_at)
        assert not ann.desk.demonstrate(held.robot_id, held.request_id, "Wait")
        session.pump()
        with sqlite3.connect(session.robots[held.robot_id].store.path) as con:
            (n,) = con.execute("SELECT COUNT(*) FROM demos WHERE kind = 'request'").fetchone()
        assert n == 1
        closed = [
            (m.request_id, m.outcome, m.reason)
            for m in heard
            if isinstance(m, OfferClosed) and m.robot_id == held.robot_id
        ]
        assert closed[:2] == [
            (held.request_id, "withdrawn", ""),
            (held.request_id, "answered", "late"),
        ]
        assert hub.summary()["teachers"]["ann"]["answers"] == 1
    finally:
        session.close()


def test_the_terminal_ui_shows_a_withdrawn_request_and_takes_its_late_answer(tmp_path):
    """A person reading a request when the robot withdraws it still sees the state it
    asked about, marked withdrawn; the key they press labels that state."""
    import asyncio
    import io
    from types import SimpleNamespace

    from rich.console import Console

    from teacher_hub.tui import TeacherApp

    s = memory_session(tmp_path, teacher="tui")
    hub = s.hub
    assert hub is not None
    runtime = SimpleNamespace(hub=hub, recovered=0, step=lambda wait: 0, report=hub.summary)

    async def person() -> None:
        app = TeacherApp(runtime)  # type: ignore[arg-type]
        async with app.run_test(size=(150, 45)) as pilot:
            agent = s.robots["A"].agent
            assert s.run_until(lambda: "A" in hub.pending, 60)
            app.redraw()
            shown = agent.request
            agent.withdraw_request()
            s.pump()
            assert "A" not in hub.pending
            app.redraw()
            console = Console(width=150, record=True, file=io.StringIO())
            console.print(app._detail())
            detail = console.export_text()
            assert f"#{shown.request_id} withdrawn" in detail, detail
            action = "Wait" if sum(shown.state[:3]) == 0 else "SortLeft"
            await pilot.press(str(app.actions["A"].index(action) + 1))
            s.pump()
            said = [m for _, m in app.messages]
            assert any("for withdrawn request" in m for m in said), said
            (stored,) = s.robots["A"].store.all()
            assert stored.state == shown.state and stored.action == action
            assert hub.robots["A"].late_answers == 1
            assert agent.n_late_answers == 1

    try:
        asyncio.run(person())
    finally:
        s.close()


def test_answer_withdrawn_is_set_from_the_command_line_and_passed_to_every_process():
    from deploy.cli import build_parser, scenario_from_args, scenario_override_args

    args = build_parser().parse_args(["up", TASK1, "--answer-withdrawn", "--mistake-rate", "0"])
    sc = scenario_from_args(args)
    assert sc.teacher.answer_withdrawn and sc.teacher.mistake_rate == 0
    assert "--answer-withdrawn" in scenario_override_args(args)
    plain = build_parser().parse_args(["up", TASK1])
    assert not scenario_from_args(plain).teacher.answer_withdrawn
    assert "--answer-withdrawn" not in scenario_override_args(plain)
