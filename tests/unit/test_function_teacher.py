"""A teacher function (teacher_hub/function.py) teaches Task 1 on the in-memory bus; it
is asked once per request, and a bad answer stops the hub with one line."""

from __future__ import annotations

from collections import Counter

import pytest

from protocol.errors import ConfigError
from protocol.session import SessionConfig
from teacher_hub.function import FunctionTeacher, TeacherFunctionError, TeachRequest
from teacher_hub.node import HubConfig, build_hub
from tests.fixtures.harness import memory_session

RULES = {
    "A": {"red": "SortLeft", "yellow": "SortRight", "blue": "PassRamp"},
    "B": {"blue": "SortLeft", "yellow": "SortRight", "red": "PassRamp"},
}


def colour(state) -> str | None:
    r, g, b = state["R"], state["G"], state["B"]
    if r + g + b == 0:
        return None
    if b > r:
        return "blue"
    return "yellow" if g > 120 else "red"


def by_colour(request: TeachRequest) -> str:
    ball = colour(request.state)
    return "Wait" if ball is None else RULES[request.robot_id][ball]


def test_a_function_teaches_task1_and_each_label_is_its_answer_for_the_state(tmp_path):
    asked: list[TeachRequest] = []

    def teach(request: TeachRequest) -> str:
        asked.append(request)
        return by_colour(request)

    s = memory_session(tmp_path)
    s.hub.teacher = FunctionTeacher(teach)
    try:
        assert s.run_until(lambda: s.hub.phase == "done", max_sim_time=1500), s.hub.summary()
        summary = s.hub.summary()
        assert all(r["learned"] for r in summary["robots"].values()), summary["robots"]
        assert asked and {r.robot_id for r in asked} == {"A", "B"}
        assert all(set(r.state) == {"R", "G", "B"} for r in asked)
        actions = ("SortLeft", "SortRight", "PassRamp", "Wait", "Leave")
        assert all(r.actions == actions for r in asked)
        for rid, robot in s.robots.items():
            demos = robot.store.history()
            assert demos and len(demos) == summary["robots"][rid]["demonstrations"]
            for d in demos:  # stored with the state the function was shown
                state = dict(zip(("R", "G", "B"), d.state, strict=True))
                assert d.action == by_colour(TeachRequest(rid, 0, state, "", "", 0, (), 0))
    finally:
        s.close()


def test_a_request_left_unanswered_is_not_asked_about_again(tmp_path):
    calls: Counter[tuple[str, int]] = Counter()

    def leave(request: TeachRequest) -> None:
        calls[request.robot_id, request.request_id] += 1

    s = memory_session(tmp_path)
    s.hub.teacher = FunctionTeacher(leave)
    try:
        s.run_until(lambda: False, max_sim_time=60)
        assert calls and set(calls.values()) == {1}, calls
        assert s.hub.summary()["teacher"]["requests_answered"] == 0
    finally:
        s.close()


def test_an_action_the_robot_does_not_have_stops_the_hub_naming_it(tmp_path):
    s = memory_session(tmp_path)
    s.hub.teacher = FunctionTeacher(lambda request: "Fly")
    try:
        with pytest.raises(TeacherFunctionError, match=r"answered 'Fly' to [AB]'s request #1; "):
            s.run_until(lambda: False, max_sim_time=60)
    finally:
        s.close()


def test_the_function_is_the_hubs_teacher_only_with_teacher_function(tmp_path):
    s = memory_session(tmp_path, with_hub=False)
    net = SessionConfig(session=s.scenario.session)
    try:
        hub = build_hub(HubConfig(s.scenario, net, teacher="function", answer=by_colour), None)
        assert isinstance(hub.teacher, FunctionTeacher) and hub.teacher_kind == "function"
        with pytest.raises(ConfigError, match=r"^answer: "):
            HubConfig(s.scenario, net, teacher="function")
        with pytest.raises(ConfigError, match=r"^answer: "):
            HubConfig(s.scenario, net, teacher="scripted", answer=by_colour)
        with pytest.raises(ConfigError, match=r"^answer: must be callable"):
            HubConfig(s.scenario, net, teacher="function", answer="teach")
    finally:
        s.close()
