"""The scripted teacher judges the world as it was when the robot asked, never before."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest

from protocol.messages import Request
from protocol.scenario import TeacherSpec
from teacher_hub.scripted import ScriptedTeacher
from teacher_hub.selection import PendingRequest
from teacher_hub.views import RobotView


def switch_off_lit(robot_id: str, truth: dict, state: dict) -> str:
    return "SwitchOff" if truth["lit"] else "Wait"


@dataclass
class _View:
    state: dict[str, float]
    request: Request | None = None  # the robot's open request, as it sent it

    def state_dict(self) -> dict[str, float]:
        return dict(self.state)

    def request_as_asked(self, request_id: int) -> None:
        return None  # no truth of the request's own observation: the fallback


@dataclass(frozen=True)
class _Actions:
    names: tuple[str, ...]


@dataclass(frozen=True)
class _Scenario:
    """Every robot has the same actions."""

    names: tuple[str, ...]

    def robot(self, rid: str) -> SimpleNamespace:
        return SimpleNamespace(actions=_Actions(self.names))


@dataclass
class FakeHub:
    """The part of HubCore a scripted teacher uses: one robot, one pending request."""

    now: float = 0.0
    request: PendingRequest | None = None
    truth: dict[str, dict] = field(default_factory=dict)
    truth_at: dict[str, float] = field(default_factory=dict)
    robots: dict[str, _View | RobotView] = field(default_factory=dict)
    answers: list[tuple[str, float]] = field(default_factory=list)
    corrections: list[tuple[str, int, str]] = field(default_factory=list)
    relabels: list[tuple[str, str, str]] = field(default_factory=list)
    teaching: bool = True
    can_repair: bool = True
    queue_length: int = 1
    scenario: _Scenario = field(default_factory=lambda: _Scenario(("SwitchOff", "Wait")))

    @property
    def corrections_enabled(self) -> bool:
        return self.teaching

    def select(self) -> PendingRequest | None:
        req, self.request = self.request, None
        return req

    def demonstrate(self, rid, request_id, action, seen_at=-1.0, known_wrong=False) -> str:
        self.answers.append((action, seen_at))
        return f"demo-{len(self.answers)}"

    def correct(self, rid: str, decision_id: int, action: str) -> bool:
        self.corrections.append((rid, decision_id, action))
        return True

    def relabel(self, rid: str, demo_id: str, action: str, repair: bool = False) -> str:
        assert repair
        self.relabels.append((rid, demo_id, action))
        return f"edit-{len(self.relabels)}"

    def add_busy(self, seconds: float) -> None:
        pass

    def publish_teacher_status(self) -> None:
        pass

    def doubted_answer(self, rid: str, request_id: int) -> str:
        asked = self.robots[rid].request
        return asked.doubted_demo if asked is not None and asked.request_id == request_id else ""


@pytest.mark.parametrize("model", ["fast", "human"])
def test_truth_older_than_the_request_is_not_what_the_teacher_judges(model: str) -> None:
    """A lamp: the robot's last action ended at 77.5 s and the next lamp is lit; the
    robot asks at 77.55 s. The world's newest truth, from 77.5 s, still says dark. The
    teacher waits for truth from the request's time on (77.6 s) and labels the lit lamp;
    judging the older truth, it named Wait for a lit reading."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model=model)
    teacher = ScriptedTeacher(spec, switch_off_lit, np.random.default_rng(0))
    hub = FakeHub(now=77.55)
    hub.truth["L1"], hub.truth_at["L1"] = {"lit": False}, 77.5
    hub.robots["L1"] = _View({"brightness": 0.88})
    hub.request = PendingRequest("L1", 9, opened_at=77.55, received_at=77.55, confidence=0.75)
    teacher.tick(hub)
    assert teacher.job is not None and teacher.job.seen is None  # nothing as new yet
    hub.now = 77.6
    hub.truth["L1"], hub.truth_at["L1"] = {"lit": True}, 77.6
    teacher.tick(hub)
    assert teacher.job.seen == ({"lit": True}, {"brightness": 0.88}, 77.6)
    hub.truth["L1"], hub.truth_at["L1"] = {"lit": False}, 79.0  # switched off meanwhile
    hub.now = teacher.job.done_at
    teacher.tick(hub)
    assert hub.answers == [("SwitchOff", 77.6)]


@pytest.mark.parametrize("model", ["fast", "human"])
def test_the_teacher_judges_the_request_as_asked_with_the_truth_of_its_observation(
    model: str,
) -> None:
    """The robot asks at 40.0 s about a dark reading. By the time the teacher reaches the
    request, a lamp is lit and the robot's latest status shows it; a person reads the
    request's own state on the screen, and so does the scripted teacher: it judges the
    truth of the 40.0 s observation and names that time, so the robot stores the state it
    asked about (the request's own)."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model=model)
    teacher = ScriptedTeacher(spec, switch_off_lit, np.random.default_rng(0))
    view = RobotView("L1")
    view.remember_truth(39.9, {"lit": True}, 20)
    view.remember_truth(40.0, {"lit": False}, 20)
    view.open_request(
        Request(
            9,
            True,
            "low_confidence",
            ("brightness",),
            (0.12,),
            ("SwitchOff", "Wait"),
            "",
            0.6,
            40.0,
        )
    )
    view.remember_truth(40.1, {"lit": True}, 20)  # newer truth: the world moved on
    hub = FakeHub(now=45.0, robots={"L1": view})
    hub.truth["L1"], hub.truth_at["L1"] = {"lit": True}, 45.0
    hub.request = PendingRequest("L1", 9, opened_at=40.0, received_at=40.02, confidence=0.6)
    teacher.tick(hub)
    assert teacher.job is not None
    assert teacher.job.seen == ({"lit": False}, {"brightness": 0.12}, 40.0)
    hub.now = teacher.job.done_at
    teacher.tick(hub)
    assert hub.answers == [("Wait", 40.0)]


def test_the_truth_of_a_request_that_arrives_before_its_observation_truth_is_kept() -> None:
    view = RobotView("L1")
    view.open_request(Request(3, True, "no_data", ("b",), (0.5,), ("Wait",), "", 0.0, 12.5))
    assert view.request_as_asked(3) is None  # its truth is still on its way
    view.remember_truth(12.5, {"lit": True}, 20)
    for k in range(40):  # kept while the request is open, however long the log runs
        view.remember_truth(12.6 + k / 10, {"lit": False}, 20)
    assert view.request_as_asked(3) == ({"b": 0.5}, {"lit": True})
    assert len(view.truths) == 20 and 12.5 not in view.truths  # the log itself is bounded
    assert view.request_as_asked(4) is None  # not the open request


def _slip(spec: TeacherSpec) -> tuple[ScriptedTeacher, FakeHub]:
    """A teacher that has just answered robot L1's request at a lit lamp with the wrong
    key (Wait), and is free."""
    teacher = ScriptedTeacher(spec, switch_off_lit, np.random.default_rng(0))
    hub = FakeHub(now=10.0)
    hub.truth["L1"], hub.truth_at["L1"] = {"lit": True}, 10.0
    hub.robots["L1"] = _View({"brightness": 0.9})
    hub.request = PendingRequest("L1", 4, opened_at=10.0, received_at=10.0, confidence=0.0)
    teacher.tick(hub)
    hub.now = teacher.job.done_at
    teacher.tick(hub)
    assert hub.answers == [("Wait", 10.0)] and teacher.wrong_labels == 1
    return teacher, hub


def _serve_another_robot(teacher: ScriptedTeacher, hub: FakeHub) -> None:
    """The teacher takes up a request of robot L2, and is busy with it."""
    hub.robots["L2"] = _View({"brightness": 0.1})
    hub.truth["L2"], hub.truth_at["L2"] = {"lit": False}, hub.now
    hub.request = PendingRequest("L2", 1, hub.now, hub.now, confidence=0.0)
    teacher.tick(hub)
    assert teacher.serving_robot == "L2"


def _until_idle(teacher: ScriptedTeacher, hub: FakeHub) -> None:
    for _ in range(100):
        hub.now += 0.5
        teacher.tick(hub)


def test_a_wrong_label_the_robot_carries_out_is_relabelled_once_noticed() -> None:
    """A person who presses the wrong key and then sees the robot act on it fixes that
    label (a relabel, not a second demonstration), after noticing it and a correction's
    time."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model="human", mistake_rate=1.0)
    teacher, hub = _slip(spec)
    teacher.on_taught_action(hub, "L1", "Wait")
    hub.now += spec.notice_delay - 0.1
    teacher.tick(hub)
    assert teacher.job is None  # not noticed yet
    _until_idle(teacher, hub)
    assert hub.relabels == [("L1", "demo-1", "SwitchOff")]
    assert teacher.repairs == 1 and hub.corrections == []


@pytest.mark.parametrize("what", ["not carried out", "busy with another robot", "repairs off"])
def test_a_wrong_label_goes_unrepaired_when_nobody_sees_it_carried_out(what: str) -> None:
    spec = TeacherSpec(
        oracle="lamps:switch_off_lit",
        model="human",
        mistake_rate=1.0,
        repairs=what != "repairs off",
    )
    teacher, hub = _slip(spec)
    if what == "not carried out":  # the robot's state had moved: it decided afresh
        teacher.on_taught_action(hub, "L1", "SwitchOff")
    if what == "busy with another robot":
        _serve_another_robot(teacher, hub)
    teacher.on_taught_action(hub, "L1", "Wait")
    _until_idle(teacher, hub)
    assert hub.relabels == [] and teacher.repairs == 0


def test_a_slip_carried_out_in_the_evaluation_episodes_is_relabelled_not_a_wrong_action() -> None:
    """Requests are still answered in the evaluation episodes, so a slip can be made
    there: the teacher who sees it carried out relabels it (a Task 2 comm trial scored
    91.1 % on one such slip, acted on 8 more times); a wrong autonomous action there is
    not corrected."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model="human", mistake_rate=1.0)
    teacher, hub = _slip(spec)
    hub.teaching = False  # the slip's request came in the evaluation
    teacher.on_taught_action(hub, "L1", "Wait")
    _until_idle(teacher, hub)
    assert hub.relabels == [("L1", "demo-1", "SwitchOff")] and teacher.repairs == 1
    teacher.on_autonomous_action(hub, "L1", 7, "Wait", "SwitchOff")
    _until_idle(teacher, hub)
    assert hub.corrections == []


@pytest.mark.parametrize("watching", [True, False])
def test_a_remembered_slip_repeated_in_the_evaluation_is_relabelled_not_corrected(
    watching: bool,
) -> None:
    """L1 did not carry out the teacher's wrong label while learning; in the evaluation it
    makes that same wrong move (Task 2 comm seed 7 scored 88.9 % on seven of them). The
    teacher, watching, relabels the slip and corrects nothing; busy with another robot,
    it sees nothing and keeps the slip for the next time it is free to see it."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model="human", mistake_rate=1.0)
    teacher, hub = _slip(spec)
    teacher.on_taught_action(hub, "L1", "SwitchOff")  # its state had moved on
    _until_idle(teacher, hub)
    hub.teaching = False
    if not watching:
        _serve_another_robot(teacher, hub)
    teacher.on_autonomous_action(hub, "L1", 7, "Wait", "SwitchOff")
    _until_idle(teacher, hub)
    assert hub.corrections == []
    if watching:
        assert hub.relabels == [("L1", "demo-1", "SwitchOff")] and teacher.repairs == 1
    else:
        assert hub.relabels == [] and teacher.repairs == 0
        teacher.on_autonomous_action(hub, "L1", 8, "Wait", "SwitchOff")
        _until_idle(teacher, hub)
        assert hub.relabels == [("L1", "demo-1", "SwitchOff")] and hub.corrections == []


def test_a_teacher_correcting_a_robot_sees_it_err_again_but_not_another() -> None:
    """While it corrects L1 it watches L1: L1's next wrong action is corrected too, and
    L2's, made meanwhile, goes unnoticed."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model="human")
    teacher = ScriptedTeacher(spec, switch_off_lit, np.random.default_rng(0))
    hub = FakeHub(now=20.0)
    teacher.on_autonomous_action(hub, "L1", 7, "Wait", "SwitchOff")
    hub.now += spec.notice_delay
    teacher.tick(hub)
    assert teacher.serving_robot == "L1"
    teacher.on_autonomous_action(hub, "L1", 8, "Wait", "SwitchOff")
    teacher.on_autonomous_action(hub, "L2", 3, "Wait", "SwitchOff")
    _until_idle(teacher, hub)
    assert hub.corrections == [("L1", 7, "SwitchOff"), ("L1", 8, "SwitchOff")]
    assert teacher.missed_mistakes == 1


def test_a_robot_that_keeps_erring_is_corrected_at_its_newest_decision_once() -> None:
    """L1 waits wrongly three times before the teacher gets to it: one correction, of the
    newest of them, due when the first was noticed; L2's mistake is its own."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model="human")
    teacher = ScriptedTeacher(spec, switch_off_lit, np.random.default_rng(0))
    hub = FakeHub(now=20.0)
    for decision_id in (7, 8, 9):
        teacher.on_autonomous_action(hub, "L1", decision_id, "Wait", "SwitchOff")
        hub.now += 0.5
    teacher.on_autonomous_action(hub, "L2", 3, "Wait", "SwitchOff")
    assert [m.decision_id for m in teacher.mistakes] == [9, 3]
    assert teacher.mistakes[0].noticed_at == 20.0 + spec.notice_delay
    _until_idle(teacher, hub)
    assert hub.corrections == [("L1", 9, "SwitchOff"), ("L2", 3, "SwitchOff")]
    assert teacher.missed_mistakes == 0


@pytest.mark.parametrize("first", ["not carried out", "busy with another robot"])
def test_a_slip_not_seen_is_relabelled_when_the_robot_repeats_it(first: str) -> None:
    """A wrong label the teacher did not see carried out is remembered: when it later sees
    L1 make that same wrong move where the same right one is due, it corrects the move and
    relabels the slip; another wrong move of L1 recalls nothing."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model="human", mistake_rate=1.0)
    teacher, hub = _slip(spec)
    if first == "busy with another robot":
        _serve_another_robot(teacher, hub)
        teacher.on_taught_action(hub, "L1", "Wait")
    else:
        teacher.on_taught_action(hub, "L1", "SwitchOff")
    _until_idle(teacher, hub)
    assert hub.relabels == []
    teacher.on_autonomous_action(hub, "L1", 7, "SwitchOff", "Wait")  # another wrong move
    _until_idle(teacher, hub)
    assert hub.relabels == [] and hub.corrections == [("L1", 7, "Wait")]
    teacher.on_autonomous_action(hub, "L1", 8, "Wait", "SwitchOff")
    _until_idle(teacher, hub)
    assert hub.corrections[-1] == ("L1", 8, "SwitchOff")
    assert hub.relabels == [("L1", "demo-1", "SwitchOff")] and teacher.repairs == 1
    teacher.on_autonomous_action(hub, "L1", 9, "Wait", "SwitchOff")
    _until_idle(teacher, hub)
    assert len(hub.relabels) == 1  # relabelled once


def test_a_slip_overtaken_by_another_before_the_robot_acts_is_still_recalled() -> None:
    """Two wrong labels to L1 in a row, neither carried out (its state had moved on each
    time): the first is not forgotten when the second is given, and L1's repeat of the
    first one's wrong move recalls it."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model="human", mistake_rate=1.0)
    teacher, hub = _slip(spec)  # demo-1: Wait at a lit lamp
    hub.truth["L1"], hub.truth_at["L1"] = {"lit": False}, hub.now
    hub.request = PendingRequest("L1", 5, hub.now, hub.now, confidence=0.0)
    _until_idle(teacher, hub)
    assert [a for a, _ in hub.answers] == ["Wait", "SwitchOff"]  # demo-2: wrong too
    teacher.on_autonomous_action(hub, "L1", 7, "Wait", "SwitchOff")
    _until_idle(teacher, hub)
    assert hub.corrections == [("L1", 7, "SwitchOff")]
    assert hub.relabels == [("L1", "demo-1", "SwitchOff")]


def _doubting_request(request_id: int, doubted_demo: str) -> Request:
    return Request(
        request_id, True, "doubted_label", ("brightness",), (0.9,), ("SwitchOff", "Wait"),
        "SwitchOff", 0.9, 20.0, doubted_demo=doubted_demo, doubted_action="Wait",
    )  # fmt: skip


@pytest.mark.parametrize("named", ["demo-1", "demo-9"])
def test_a_slip_a_doubted_label_request_shows_is_relabelled(named: str) -> None:
    """L1 did not carry out the teacher's wrong label (demo-1); later it asks about a
    state near it because it doubts that label, and the request names it. The teacher,
    shown its own slip, relabels it; a doubted label that is not one of its slips
    (demo-9) it leaves alone."""
    spec = TeacherSpec(oracle="lamps:switch_off_lit", model="human", mistake_rate=1.0)
    teacher, hub = _slip(spec)
    teacher.on_taught_action(hub, "L1", "SwitchOff")  # its state had moved on
    _until_idle(teacher, hub)
    assert hub.relabels == []
    hub.robots["L1"] = _View({"brightness": 0.9}, _doubting_request(5, named))
    hub.truth["L1"], hub.truth_at["L1"] = {"lit": True}, hub.now
    hub.request = PendingRequest("L1", 5, hub.now, hub.now, confidence=0.9)
    _until_idle(teacher, hub)
    assert len(hub.answers) == 2
    if named == "demo-1":
        assert hub.relabels == [("L1", "demo-1", "SwitchOff")] and teacher.repairs == 1
    else:
        assert hub.relabels == [] and teacher.repairs == 0
