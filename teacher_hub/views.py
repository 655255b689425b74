"""What the hub knows of each robot, shared by the routing core and the evaluation."""

from __future__ import annotations

from collections import Counter, OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from protocol.messages import Request, Status

__all__ = ["AutonomousAction", "PendingJudgment", "Phase", "RobotView"]

# a robot's truths kept by time. The hub needs the few since a request's observation was
# taken (it keeps the open request's own); an attached teacher hears of a request only
# when offered it: up to 30 sim seconds of observations at 10 Hz
TRUTHS_KEPT_BY_HUB = 20
TRUTHS_KEPT_BY_TEACHER = 300


@dataclass(frozen=True)
class AutonomousAction:
    """A robot's latest autonomous decision as the hub saw it (what a correction names)."""

    decision_id: int
    action: str
    at: float  # hub time when the hub first saw it


@dataclass
class PendingJudgment:
    """An action not judged yet. Its end (act_done) and its ground truth (simulator-only
    key) come from the world, the state it was decided on from the robot's status: three
    keys, no order between them."""

    action: str = ""  # set by an autonomous act_done of an action that ran
    truth: Mapping[str, Any] | None = None


@dataclass
class RobotView:
    """What the hub knows of one robot."""

    robot_id: str
    online: bool = False
    status: Status | None = None
    demos: int = 0  # acknowledged requested demonstrations
    corrections: int = 0  # acknowledged corrections
    refused: int = 0
    requests: int = 0
    # requests by the robot's reason; answers naming the action the robot had proposed
    # (it was right but unsure), by reason; acknowledged labels the teacher knew wrong
    asked: Counter[str] = field(default_factory=Counter)
    hovering: int = 0  # requests opened although the robot's nearest labels agree
    withdrawn: int = 0  # requests the robot withdrew (it became confident)
    late_answers: int = 0  # acknowledged answers to withdrawn requests (stored, not executed)
    as_proposed: Counter[str] = field(default_factory=Counter)
    wrong_stored: int = 0
    wrong_repaired: int = 0  # of those, relabelled by the teacher that gave them
    learned_at: float | None = None
    autonomous: Counter[str] = field(default_factory=Counter)  # "<phase>/ok", "<phase>/wrong"
    eval_requests: int = 0
    waiting_time: float = 0.0  # sim seconds spent with a request open (idle, waiting)
    decision_states: OrderedDict[int, dict[str, float]] = field(default_factory=OrderedDict)
    unjudged: OrderedDict[int, PendingJudgment] = field(default_factory=OrderedDict)
    sent_at_eval: dict[str, int] = field(default_factory=dict)  # Status.sent as eval began
    sent_after_eval: dict[str, int] = field(default_factory=dict)
    request: Request | None = None  # the open request as the robot sent it (reason, state)
    last_autonomous: AutonomousAction | None = None
    # ground truth by the sim time of the observation it was taken with, newest last; and
    # the truth of the open request's own observation
    truths: OrderedDict[float, Mapping[str, Any]] = field(default_factory=OrderedDict)
    asked_truth: Mapping[str, Any] | None = None

    def note_autonomous(self, decision_id: int, action: str, at: float) -> None:
        last = self.last_autonomous
        if last is None or decision_id > last.decision_id:
            self.last_autonomous = AutonomousAction(decision_id, action, at)

    def eval_messages(self, episodes: int) -> dict[str, float]:
        """Messages sent per evaluation episode, by type (the learned policy at work)."""
        if not self.sent_after_eval or episodes <= 0:
            return {}
        kinds = set(self.sent_after_eval) | set(self.sent_at_eval)
        return {
            k: (self.sent_after_eval.get(k, 0) - self.sent_at_eval.get(k, 0)) / episodes
            for k in sorted(kinds)
        }

    def state_dict(self) -> dict[str, float]:
        """The robot's named state at its latest decision."""
        if self.status is None:
            return {}
        return dict(zip(self.status.features, self.status.state, strict=True))

    def remember_truth(self, at: float, truth: Mapping[str, Any], keep: int) -> None:
        """Keep the truth of the robot's last ``keep`` observations by their time; the open
        request's own is kept for as long as it is open."""
        self.truths[at] = truth
        self.truths.move_to_end(at)
        while len(self.truths) > keep:
            self.truths.popitem(last=False)
        if self.request is not None and self.request.opened_at == at:
            self.asked_truth = truth

    def open_request(self, request: Request) -> None:
        self.request = request
        self.asked_truth = self.truths.get(request.opened_at)

    def request_as_asked(self, request_id: int) -> tuple[dict[str, float], Mapping] | None:
        """Open request ``request_id``'s state by feature name and the ground truth its
        observation was taken in: what a teacher reaching it later judges. None if
        either is not known (another request is open, or that truth never came)."""
        asked = self.request
        if asked is None or asked.request_id != request_id or self.asked_truth is None:
            return None
        return dict(zip(asked.features, asked.state, strict=True)), self.asked_truth

    def remember_decision(self, status: Status, keep: int = 128) -> None:
        """Keep the state each executed decision saw: the first status naming a decision
        is the one published as it was executed (later heartbeats repeat the id)."""
        self.decision_states.setdefault(status.decision_id, self.state_dict())
        while len(self.decision_states) > keep:
            self.decision_states.popitem(last=False)


class Phase:
    LEARNING = "learning"
    EVALUATING = "evaluating"
    DONE = "done"
