"""The scripted teacher ("standard controller"): an oracle that answers consistently.

It serves one robot at a time: picks a pending request with the hub's selection
function, takes a sampled response time (simulation seconds, longer with a longer
queue for the human-like model) and demonstrates the oracle's action for the state it
judged: the request's own (``look = "start"``, both models), the robot's state when it
asked with the ground truth of that observation, as a person reads the request on the
screen; or the one it sees as it answers (``"answer"``). A request the robot withdraws
while the teacher judges it is dropped, or with ``answer_withdrawn`` still answered (a
late answer, which the robot stores without executing). With ``mistake_rate`` it names
a wrong action instead. When no request is pending it watches autonomous actions: a
wrong one that finishes while it is free is corrected after ``notice_delay`` (plus a
sampled correction time); mistakes made while it is busy with another robot go
unnoticed.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from protocol.scenario import TeacherSpec
from teacher_hub.core import HubCore
from teacher_hub.oracles import Oracle, consult

log = logging.getLogger(__name__)


@dataclass
class _Job:
    robot_id: str
    kind: str  # "request" or "correction"
    started_at: float
    done_at: float
    request_id: int = 0
    opened_at: float = 0.0  # sim time the robot opened the request
    decision_id: int = 0
    action: str = ""
    # what a teacher that reads when it starts to look saw: truth and state, and when
    seen: tuple[dict, dict[str, float], float] | None = None


@dataclass(frozen=True)
class _Mistake:
    robot_id: str
    decision_id: int
    right_action: str
    noticed_at: float


class ScriptedTeacher:
    """Implements the hub's Teacher protocol with an oracle on ground truth."""

    def __init__(self, spec: TeacherSpec, oracle: Oracle, rng: np.random.Generator) -> None:
        self.spec = spec
        self.oracle = oracle
        self.rng = rng
        self.job: _Job | None = None
        self.mistakes: deque[_Mistake] = deque()
        self.missed_mistakes = 0
        self.wrong_labels = 0  # answers that named a wrong action on purpose (mistake_rate)

    @property
    def serving_robot(self) -> str:
        return self.job.robot_id if self.job else ""

    def tick(self, hub: HubCore) -> None:
        now = hub.now
        job = self.job
        if job is not None and job.kind == "request" and job.seen is None and self._at_start:
            job.seen = self._look_at_request(hub, job.robot_id, job.request_id, job.opened_at)
        if self.job is not None and now >= self.job.done_at:
            self._finish(hub)
        if self.job is None:
            self._start_next(hub)

    def _finish(self, hub: HubCore) -> None:
        job, self.job = self.job, None
        assert job is not None
        hub.add_busy(hub.now - job.started_at)
        if job.kind == "request":
            seen = job.seen or self._look(hub, job.robot_id)
            if seen is None:
                log.warning("no ground truth for %s yet; cannot answer", job.robot_id)
                return
            truth, state, seen_at = seen
            accepted = consult(self.oracle, job.robot_id, truth, state)
            if accepted is not None:
                action = self._perhaps_wrong(hub, job.robot_id, accepted)
                wrong = action not in accepted
                hub.demonstrate(job.robot_id, job.request_id, action, seen_at, wrong)
        elif hub.corrections_enabled:
            hub.correct(job.robot_id, job.decision_id, job.action)
        hub.publish_teacher_status()

    @property
    def _at_start(self) -> bool:
        return self.spec.look == "start"

    def _look_at_request(
        self, hub: HubCore, rid: str, request_id: int, opened_at: float
    ) -> tuple[dict, dict[str, float], float] | None:
        """What the request shows, as a person reads it on the screen: the robot's state
        when it asked, judged by the truth of that very observation, so the answer names
        ``opened_at`` and the robot stores the request's own state. Without that truth
        (never sent, or no longer kept), the newest truth and state since it opened."""
        asked = hub.robots[rid].request_as_asked(request_id)
        if asked is not None:
            state, truth = asked
            return dict(truth), state, opened_at
        return self._look(hub, rid, since=opened_at)

    def _look(
        self, hub: HubCore, rid: str, since: float = -math.inf
    ) -> tuple[dict, dict[str, float], float] | None:
        """The newest truth about the robot, its state, and the sim time of that truth: the
        answer labels the robot's state as of then, which is the state the truth describes
        (the world publishes truth in a step with observations; not every observation
        step has truth, so the answer's send time may be a newer state's). None while the
        newest truth is older than ``since``: truth from before the request may describe
        a world that has changed since (a lamp switched by the robot's last action)."""
        truth = hub.truth.get(rid)
        if truth is None or hub.truth_at.get(rid, -math.inf) < since:
            return None
        return dict(truth), hub.robots[rid].state_dict(), hub.truth_at.get(rid, hub.now)

    def _perhaps_wrong(self, hub: HubCore, rid: str, accepted: tuple[str, ...]) -> str:
        """The oracle's action, or with ``mistake_rate`` another of the robot's actions."""
        if not self.spec.mistake_rate or self.rng.random() >= self.spec.mistake_rate:
            return accepted[0]
        others = [a for a in hub.scenario.robot(rid).actions.names if a not in accepted]
        if not others:
            return accepted[0]
        self.wrong_labels += 1
        return str(others[int(self.rng.integers(len(others)))])

    def _start_next(self, hub: HubCore) -> None:
        req = hub.select()
        now = hub.now
        if req is not None:
            waiting = max(0, hub.queue_length - 1)
            slower = 1.0 + self.spec.queue_slowdown * waiting
            duration = self.spec.response_time.sample(self.rng) * slower
            self.job = _Job(
                req.robot_id,
                "request",
                now,
                now + duration,
                request_id=req.request_id,
                opened_at=req.opened_at,
            )
            if self._at_start:
                self.job.seen = self._look_at_request(
                    hub, req.robot_id, req.request_id, req.opened_at
                )
        elif self.mistakes and self.mistakes[0].noticed_at <= now:
            m = self.mistakes.popleft()
            if not hub.corrections_enabled:
                self.mistakes.clear()
                return
            duration = self.spec.correction_time.sample(self.rng)
            self.job = _Job(
                m.robot_id,
                "correction",
                now,
                now + duration,
                decision_id=m.decision_id,
                action=m.right_action,
            )
        else:
            return
        hub.publish_teacher_status()

    def on_request_closed(self, hub: HubCore, robot_id: str, request_id: int) -> None:
        """The robot withdrew the request being worked on: the teacher stops there and
        moves on, unless ``answer_withdrawn`` and it has read the state already (then it
        finishes: a late answer, which the robot stores and does not execute)."""
        job = self.job
        if (
            job
            and job.kind == "request"
            and (job.robot_id, job.request_id) == (robot_id, request_id)
            and not (self.spec.answer_withdrawn and job.seen is not None)
        ):
            hub.add_busy(hub.now - job.started_at)
            self.job = None

    def on_autonomous_action(
        self, hub: HubCore, robot_id: str, decision_id: int, action: str, right_action: str | None
    ) -> None:
        if not hub.corrections_enabled or right_action is None or right_action == action:
            return
        if self.job is not None:
            self.missed_mistakes += 1
            return
        self.mistakes.append(
            _Mistake(robot_id, decision_id, right_action, hub.now + self.spec.notice_delay)
        )
