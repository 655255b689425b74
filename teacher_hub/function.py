"""A teacher that is a Python function: the hub asks it once about each request.

The function gets a :class:`TeachRequest` (the robot, its state by feature name, the
action it proposed and why it asked) and returns the action to demonstrate, or None to
leave the request unanswered (the robot keeps waiting, withdraws it or asks again with a
new request, which the function is asked about in turn). It runs on the hub's thread,
between two steps of the hub loop, so it sees the request as the hub last heard it and
should return quickly: while it runs, the hub handles nothing else.

It answers at once (no simulated response time) and corrects nothing: it is asked about
requests only. An exception it raises, or an action the robot does not have, ends the
hub loop with :class:`TeacherFunctionError`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from protocol.errors import FlexmlfdError
from teacher_hub.core import HubCore

__all__ = ["FunctionTeacher", "TeachFunction", "TeachRequest", "TeacherFunctionError"]


class TeacherFunctionError(FlexmlfdError):
    """The teacher function raised, or named an action the robot does not have."""


@dataclass(frozen=True)
class TeachRequest:
    """What a robot asked: the state its answer labels, by the scenario's feature names."""

    robot_id: str
    request_id: int
    state: Mapping[str, float]
    proposed: str  # the action the robot's policy proposed ("" when it has no policy yet)
    reason: str  # why it asked: no_data, low_confidence, far_from_data, nothing_new, ...
    confidence: float
    actions: tuple[str, ...]  # the robot's action names: the answers it accepts
    opened_at: float  # simulation seconds


TeachFunction = Callable[[TeachRequest], "str | None"]


class FunctionTeacher:
    """Implements the hub's Teacher protocol (teacher_hub.core.Teacher) with a function."""

    kind = "function"

    def __init__(self, answer: TeachFunction) -> None:
        self.answer = answer
        self.asked: set[tuple[str, int]] = set()  # (robot, request) the function was asked
        self.serving_robot = ""  # answers take no time: the teacher is never busy

    def tick(self, hub: HubCore) -> None:
        for pending in hub.local_queue:
            rid, request_id = pending.robot_id, pending.request_id
            request = hub.robots[rid].request
            if (rid, request_id) in self.asked or request is None:
                continue
            if request.request_id != request_id:
                continue  # the hub has not heard this request's own message yet
            self.asked.add((rid, request_id))
            names = request.features or hub.scenario.state_names(rid)
            asked = TeachRequest(
                rid,
                request_id,
                dict(zip(names, request.state, strict=True)),
                request.proposed,
                request.reason,
                request.confidence,
                tuple(request.actions or hub.scenario.robot(rid).actions.names),
                request.opened_at,
            )
            try:
                action = self.answer(asked)
            except Exception as exc:
                raise TeacherFunctionError(
                    f"the teacher function raised on {rid}'s request #{request_id}: {exc!r}"
                ) from exc
            if action is None:
                continue
            if action not in asked.actions:
                raise TeacherFunctionError(
                    f"the teacher function answered {action!r} to {rid}'s request "
                    f"#{request_id}; {rid}'s actions are {', '.join(asked.actions)}"
                )
            # the answer labels the state the function was shown: the request's own
            if hub.demonstrate(rid, request_id, action, seen_at=request.opened_at):
                self.asked.discard((rid, request_id))  # answered: it leaves the queue

    def on_request_closed(self, hub: HubCore, robot_id: str, request_id: int) -> None:
        self.asked.discard((robot_id, request_id))

    def on_autonomous_action(
        self, hub: HubCore, robot_id: str, decision_id: int, action: str, right_action: str | None
    ) -> None:
        """A function teacher corrects nothing: it is asked about requests only."""

    def on_taught_action(self, hub: HubCore, robot_id: str, action: str) -> None:
        """Nor does it watch its answers carried out."""
