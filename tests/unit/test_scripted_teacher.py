"""The scripted teacher judges the world as it was when the robot asked, never before."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from protocol.scenario import TeacherSpec
from teacher_hub.scripted import ScriptedTeacher
from teacher_hub.selection import PendingRequest


def switch_off_lit(robot_id: str, truth: dict, state: dict) -> str:
    return "SwitchOff" if truth["lit"] else "Wait"


@dataclass
class _View:
    state: dict[str, float]

    def state_dict(self) -> dict[str, float]:
        return dict(self.state)


@dataclass
class FakeHub:
    """The part of HubCore a scripted teacher uses: one robot, one pending request."""

    now: float = 0.0
    request: PendingRequest | None = None
    truth: dict[str, dict] = field(default_factory=dict)
    truth_at: dict[str, float] = field(default_factory=dict)
    robots: dict[str, _View] = field(default_factory=dict)
    answers: list[tuple[str, float]] = field(default_factory=list)
    corrections_enabled: bool = True
    queue_length: int = 1

    def select(self) -> PendingRequest | None:
        req, self.request = self.request, None
        return req

    def demonstrate(self, rid, request_id, action, seen_at=-1.0, known_wrong=False) -> None:
        self.answers.append((action, seen_at))

    def add_busy(self, seconds: float) -> None:
        pass

    def publish_teacher_status(self) -> None:
        pass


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
