"""The scripted teacher ("standard controller"): an oracle that answers consistently.

It serves one robot at a time: picks a pending request with the hub's selection
function, takes a sampled response time (simulation seconds, longer with a longer
queue for the human-like model) and demonstrates the oracle's action for the state it
judged: the request's own (``look = "start"``, both models), the robot's state when it
asked with the ground truth of that observation, as a person reads the request on the
screen; or the one it sees as it answers (``"answer"``). A request the robot withdraws
while the teacher judges it is dropped, or with ``answer_withdrawn`` still answered (a
late answer, which the robot stores without executing). With ``mistake_rate`` it names
a wrong action instead, and if it sees the robot begin to carry that one out while it
is free (``repairs``), it relabels it after ``notice_delay`` (plus a sampled correction
time), as a person who notices a slip fixes it; a slip it did not see carried out is
recalled when it sees the robot make that same wrong move where that same right one is
due (in the evaluation episodes too, where the move itself is not corrected), or when a
request shows it as the label the robot doubts (the request's
``doubted_demo``; attached over the network, the offer's ``doubted_answer``).
When no request is pending it watches autonomous actions: a wrong one that finishes
while it is free, or busy with that same robot, is corrected the same way (a robot's
newest wrong decision, once per robot in the queue); mistakes made while it is busy
with another robot go unnoticed.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from protocol.scenario import TeacherSpec
from teacher_hub.core import HubCore
from teacher_hub.oracles import Oracle, consult

log = logging.getLogger(__name__)

MISTAKES_KEPT = 32  # robots noticed erring, and slips, a teacher holds in mind at once
SLIPS_KEPT = 8  # per robot: the teacher's own wrong labels it still remembers


@dataclass
class _Job:
    robot_id: str
    kind: str  # "request", "correction" or "relabel"
    started_at: float
    done_at: float
    request_id: int = 0
    opened_at: float = 0.0  # sim time the robot opened the request
    decision_id: int = 0
    action: str = ""
    demo_id: str = ""  # a relabel: the teacher's own wrong label
    doubted_answer: str = ""  # a request about a stored label the robot doubts: that one
    # what a teacher that reads when it starts to look saw: truth and state, and when
    seen: tuple[dict, dict[str, float], float] | None = None


@dataclass(frozen=True)
class _Mistake:
    """A wrong action the teacher noticed: an autonomous decision to correct, or (with
    ``demo_id``) the teacher's own wrong label, to relabel."""

    robot_id: str
    decision_id: int
    right_action: str
    noticed_at: float
    demo_id: str = ""


@dataclass(frozen=True)
class _Slip:
    """A wrong label the teacher gave and has not relabelled."""

    demo_id: str
    action: str
    right_action: str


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
        self.repairs = 0  # of those, relabelled once the teacher saw the robot act on one
        self._last_slip: dict[str, _Slip] = {}  # per robot: its newest unacted wrong label
        self._slips: dict[str, deque[_Slip]] = {}  # per robot: wrong labels remembered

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
                demo_id = hub.demonstrate(job.robot_id, job.request_id, action, seen_at, wrong)
                if wrong and demo_id and self.spec.repairs and hub.can_repair:
                    self._remember_slip(job.robot_id, _Slip(demo_id, action, accepted[0]))
                if job.doubted_answer and demo_id:
                    self._recall_doubted(hub, job.robot_id, job.doubted_answer)
        elif job.kind == "relabel":  # in the evaluation too: requests there are answered
            hub.relabel(job.robot_id, job.demo_id, job.action, repair=True)
            self.repairs += 1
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
                doubted_answer=hub.doubted_answer(req.robot_id, req.request_id),
            )
            if self._at_start:
                self.job.seen = self._look_at_request(
                    hub, req.robot_id, req.request_id, req.opened_at
                )
        elif self.mistakes and self.mistakes[0].noticed_at <= now:
            m = self.mistakes.popleft()
            if not m.demo_id and not hub.teaching:  # evaluated: actions are not corrected
                return
            duration = self.spec.correction_time.sample(self.rng)
            self.job = _Job(
                m.robot_id,
                "relabel" if m.demo_id else "correction",
                now,
                now + duration,
                decision_id=m.decision_id,
                action=m.right_action,
                demo_id=m.demo_id,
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
        if right_action is None or right_action == action:
            return
        if hub.corrections_enabled:
            if self._notice(hub, _Mistake(robot_id, decision_id, right_action, hub.now)):
                self._recall_slip(hub, robot_id, action, right_action)
        elif hub.can_repair and self._watches(robot_id):
            # evaluated: the move is not corrected, but a remembered slip of the teacher's
            # behind it is relabelled, as one seen carried out is (on_taught_action)
            self._recall_slip(hub, robot_id, action, right_action)

    def _watches(self, robot_id: str) -> bool:
        """Whether a move of that robot is seen: the teacher is free or serving it."""
        return self.job is None or self.job.robot_id == robot_id

    def on_taught_action(self, hub: HubCore, robot_id: str, action: str) -> None:
        """The robot carries out an answer: the teacher's last wrong label to it, if this
        is that one, is a slip it may notice. A slip not seen now (the robot did not carry
        it out, its state having moved on, or the teacher was busy with another robot) is
        remembered, to be recalled by the wrong move it teaches (on_autonomous_action)."""
        slip = self._last_slip.pop(robot_id, None)
        if slip is None:
            return
        seen = slip.action == action
        if not (
            seen
            and self._notice(hub, _Mistake(robot_id, 0, slip.right_action, hub.now, slip.demo_id))
        ):
            self._slips.setdefault(robot_id, deque(maxlen=SLIPS_KEPT)).append(slip)

    def _remember_slip(self, robot_id: str, slip: _Slip) -> None:
        """A wrong label just given, to be noticed if the robot carries it out. One given
        before it that the robot never carried out is remembered for recall, not lost."""
        unseen = self._last_slip.get(robot_id)
        if unseen is not None:
            self._slips.setdefault(robot_id, deque(maxlen=SLIPS_KEPT)).append(unseen)
        self._last_slip[robot_id] = slip

    def _recall_slip(self, hub: HubCore, robot_id: str, action: str, right_action: str) -> None:
        """The robot just made, where ``right_action`` was due, the move one of the
        teacher's own remembered wrong labels taught it: the teacher relabels that one too,
        as a person who keeps correcting the same move looks for the label behind it."""
        slips = self._slips.get(robot_id, ())
        for slip in slips:
            if (slip.action, slip.right_action) == (action, right_action):
                slips.remove(slip)
                self._notice(hub, _Mistake(robot_id, 0, right_action, hub.now, slip.demo_id))
                return

    def _recall_doubted(self, hub: HubCore, robot_id: str, demo_id: str) -> None:
        """The request it just answered showed a label the robot doubts: if that is one of
        the teacher's own remembered wrong labels, it relabels it, as a person shown a
        slip of theirs fixes it."""
        slip = self._last_slip.get(robot_id)
        if slip is not None and slip.demo_id == demo_id:
            del self._last_slip[robot_id]
        else:
            slips = self._slips.get(robot_id, deque())
            slip = next((s for s in slips if s.demo_id == demo_id), None)
            if slip is None:
                return
            slips.remove(slip)
        self._notice(hub, _Mistake(robot_id, 0, slip.right_action, hub.now, slip.demo_id))

    def _notice(self, hub: HubCore, seen: _Mistake) -> bool:
        """A wrong action just seen: noticed unless the teacher is busy with another robot
        (watching the robot it serves, it sees that one act). A robot already noticed
        erring is one thing to fix: its newest wrong decision is the one corrected, as
        soon as the first would have been (a robot waiting wrongly errs every step)."""
        if not self._watches(seen.robot_id):
            self.missed_mistakes += 1
            return False
        noticed = dataclasses.replace(seen, noticed_at=seen.noticed_at + self.spec.notice_delay)
        for k, m in enumerate(self.mistakes):
            if m.robot_id == seen.robot_id and not m.demo_id and not seen.demo_id:
                self.mistakes[k] = dataclasses.replace(noticed, noticed_at=m.noticed_at)
                return True
        if len(self.mistakes) >= MISTAKES_KEPT:
            self.missed_mistakes += 1
            return False
        self.mistakes.append(noticed)
        return True
