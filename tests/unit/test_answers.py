"""A demonstration labels the state the teacher judged (``seen_at``), and a robot whose
state has moved since does not execute it blindly."""

from __future__ import annotations

import dataclasses

import pytest

from protocol.keys import Keys
from protocol.messages import DemoAck, Demonstration, Observation, decode, encode
from protocol.transport import MemoryTransport
from robot_agent.core import RECENT_STATES
from tests.fixtures.harness import memory_session

BLUE = {"R": 40.0, "G": 70.0, "B": 205.0, "Empty": 0.0}


def _asking(tmp_path):
    """Robot A with an open request (no hub: the test is the teacher)."""
    s = memory_session(tmp_path, with_hub=False)
    agent = s.robots["A"].agent
    assert s.run_until(lambda: agent.request is not None, 30)
    return s, agent


def _answer(agent, keys, action: str, seen_at: float, n: int) -> None:
    demo = Demonstration(f"t-{n}", "request", action, agent.request.request_id, 0, seen_at)
    agent.handle(keys.demo("A"), encode(demo, "hub", n, agent.now))


def test_the_answer_is_stored_with_the_state_the_teacher_saw_and_not_executed(tmp_path):
    s, agent = _asking(tmp_path)
    try:
        keys = Keys(s.scenario.session)
        shown, shown_at = tuple(agent.state.tolist()), agent.now
        later = agent.now + 0.5  # a blue ball arrives while the teacher answers
        agent.handle(keys.obs("A"), encode(Observation(BLUE, agent.episode), "world", 10**6, later))
        assert tuple(agent.state.tolist()) != shown
        _answer(agent, keys, "Wait", shown_at, 1)
        (stored,) = s.robots["A"].store.all()
        assert stored.state == shown and stored.action == "Wait"
        assert agent.acting is None and agent.n_moved_answers == 1, "not executed blindly"
        assert agent.request is None  # answered; it decides afresh on the blue ball
    finally:
        s.close()


def test_an_answer_about_the_current_state_is_executed(tmp_path):
    s, agent = _asking(tmp_path)
    try:
        keys = Keys(s.scenario.session)
        now_state = tuple(agent.state.tolist())
        action = "Wait" if agent.state[:3].sum() == 0 else "SortLeft"
        _answer(agent, keys, action, agent.now, 1)
        (stored,) = s.robots["A"].store.all()
        assert stored.state == now_state
        assert agent.n_moved_answers == 0 and agent.last_action == action
    finally:
        s.close()


def test_an_answer_about_a_state_no_longer_kept_is_refused_naming_its_time(tmp_path):
    s, agent = _asking(tmp_path)
    try:
        keys = Keys(s.scenario.session)
        acks: list[DemoAck] = []
        MemoryTransport(s.bus).subscribe(keys.ack("A"), lambda k, p: acks.append(decode(p).body))
        sent_at = agent.request.opened_at + 1e-6  # after the request opened, so not its state
        obs = Observation(BLUE, agent.episode)
        for i in range(RECENT_STATES):  # every state kept is newer than the answer
            agent.handle(keys.obs("A"), encode(obs, "world", 10**6 + i, sent_at + 1e-6 * (i + 1)))
        # seen_at -1: the teacher judged the state of when it sent the answer
        demo = Demonstration("t-old", "request", "Wait", agent.request.request_id, 0, -1.0)
        agent.handle(keys.demo("A"), encode(demo, "hub", 1, sent_at))
        s.pump()
        assert [(a.stored, a.error) for a in acks] == [
            (False, f"the state at t={sent_at:g} is no longer known")
        ]
        assert s.robots["A"].store.all() == [] and agent.request is not None
    finally:
        s.close()


def test_answer_tolerance_is_the_scenarios(tmp_path):
    """With a tolerance wide enough to cover any colour, the same late answer is executed."""
    s0 = memory_session(tmp_path / "probe", with_hub=False)
    sc = s0.scenario
    s0.close()
    robots = tuple(dataclasses.replace(r, answer_tolerance=10.0) for r in sc.robots)
    s = memory_session(tmp_path, dataclasses.replace(sc, robots=robots), with_hub=False)
    try:
        agent, keys = s.robots["A"].agent, Keys(sc.session)
        assert s.run_until(lambda: agent.request is not None, 30)
        shown_at = agent.now
        later = agent.now + 0.5
        agent.handle(keys.obs("A"), encode(Observation(BLUE, agent.episode), "world", 10**6, later))
        _answer(agent, keys, "Wait", shown_at, 1)
        assert agent.n_moved_answers == 0 and agent.last_action == "Wait"
    finally:
        s.close()


def _colour(state: tuple[float, ...]) -> str:
    r, g, b = state[:3]
    if r + g + b == 0:
        return "none"
    if b > r:
        return "blue"
    return "yellow" if g > 120 else "red"


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
def test_every_label_the_scripted_teacher_stores_matches_the_stored_state(tmp_path, seed):
    """The teacher names the time of the truth it judged, so the robot stores the state
    that truth describes, also when an observation arrives in a step without truth."""
    from world_sim.tasks.ballsort.oracles import task1
    from world_sim.tasks.ballsort.world import DEFAULT_RULES

    s = memory_session(tmp_path, seed=seed)
    try:
        assert s.run_until(lambda: s.hub.phase == "done", max_sim_time=900), s.hub.summary()
        for station, rid in enumerate(s.scenario.robot_ids):
            for demo in s.robots[rid].store.all():
                if demo.kind != "request":
                    continue
                truth = {"head": _colour(demo.state), "rule": DEFAULT_RULES[station]}
                assert demo.action == task1(rid, truth, {}), (rid, demo)
    finally:
        s.close()


def test_the_fast_teacher_labels_a_passing_state_it_was_asked_about(tmp_path, monkeypatch):
    """Task 2: after a sort the head is empty for about a second while the next ball
    rolls in (no ball, more waiting), longer than ``ask_after``. The fast teacher reads
    the state when it starts to look, so that state is labelled (Wait) and stops being
    asked about. Read as it answers (``look = "answer"``), the ball has arrived, the
    answer names the settled state, and the robots asked about a passing state 6-8
    times each (seeds 3 and 4, against 2)."""
    from protocol.scenario import load_scenario
    from robot_agent.requests import RequestLifecycle

    opened: list[tuple[str, tuple[float, ...]]] = []
    open_request = RequestLifecycle.open

    def spy(self, decision, state, now, **kw):
        opened.append((self.rid, tuple(state.tolist())))
        return open_request(self, decision, state, now, **kw)

    monkeypatch.setattr(RequestLifecycle, "open", spy)
    sc = load_scenario(
        "world_sim/tasks/ballsort/scenarios/task2-shared.toml", data_dir=str(tmp_path), seed=3
    )
    assert sc.teacher.model == "fast" and sc.teacher.look == "start"
    s = memory_session(tmp_path, sc)
    try:
        assert s.run_until(lambda: s.hub.phase == "done", max_sim_time=2400), s.hub.summary()
        for rid in sc.robot_ids:
            empty = sc.state_names(rid).index("Empty")

            def passing(state: tuple[float, ...], empty: int = empty) -> bool:
                return sum(state[:3]) == 0 and state[empty] == 0.0

            asked = [st for r, st in opened if r == rid and passing(st)]
            labels = {d.action for d in s.robots[rid].store.all() if passing(d.state)}
            assert 1 <= len(asked) <= 3, (rid, asked)
            assert labels == {"Wait"}, (rid, labels)
    finally:
        s.close()
