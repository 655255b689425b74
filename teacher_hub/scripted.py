"""The scripted teacher ("standard controller"): an oracle that answers consistently.

It serves one robot at a time: picks a pending request with the hub's selection
function, takes a sampled response time (simulation seconds) and demonstrates the
oracle's action. When no request is pending it watches autonomous actions: a wrong one
that finishes while it is free is corrected after ``notice_delay`` (plus a sampled
correction time); mistakes made while it is busy with another robot go unnoticed.
"""

from __future__ import annotations

import logging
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
    decision_id: int = 0
    action: str = ""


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

    @property
    def serving_robot(self) -> str:
        return self.job.robot_id if self.job else ""

    def tick(self, hub: HubCore) -> None:
        now = hub.now
        if self.job is not None and now >= self.job.done_at:
            self._finish(hub)
        if self.job is None:
            self._start_next(hub)

    def _finish(self, hub: HubCore) -> None:
        job, self.job = self.job, None
        assert job is not None
        hub.add_busy(hub.now - job.started_at)
        if job.kind == "request":
            truth = hub.truth.get(job.robot_id)
            if truth is None:
                log.warning("no ground truth for %s yet; cannot answer", job.robot_id)
                return
            view = hub.robots[job.robot_id]
            accepted = consult(self.oracle, job.robot_id, truth, view.state_dict())
            if accepted is not None:
                hub.demonstrate(job.robot_id, job.request_id, accepted[0])
        elif hub.corrections_enabled:
            hub.correct(job.robot_id, job.decision_id, job.action)
        hub.publish_teacher_status()

    def _start_next(self, hub: HubCore) -> None:
        req = hub.select()
        now = hub.now
        if req is not None:
            duration = self.spec.response_time.sample(self.rng)
            self.job = _Job(req.robot_id, "request", now, now + duration, request_id=req.request_id)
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
        """The robot withdrew the request being worked on: the teacher stops there."""
        job = self.job
        if (
            job
            and job.kind == "request"
            and (job.robot_id, job.request_id) == (robot_id, request_id)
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
