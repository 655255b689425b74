"""The teachers attached to one hub, and their figures.

The hub is the fleet's request broker: every open request is answered by at most one
teacher. The hub's own frontend (scripted, terminal UI or function) is the seat named
``LOCAL``; every teacher that attaches over the network (its liveliness token,
``teacher/<name>``) gets a seat of its own, and a request offered to it is offered to
nobody else until it answers, passes, leaves or the offer expires.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

__all__ = ["LOCAL", "MAX_TEACHERS", "Offered", "TeacherSeat"]

#: The seat of the hub's own frontend.
LOCAL = "local"
#: Attached teachers a hub keeps seats for; more are refused (counted, logged).
MAX_TEACHERS = 64
#: Per seat: its newest answers it may still relabel (robot, request) -> demonstration id.
ANSWERS_KEPT = 64


@dataclass(frozen=True)
class Offered:
    """A request offered to one seat."""

    robot_id: str
    request_id: int
    offered_at: float  # sim time
    expires_at: float


@dataclass
class TeacherSeat:
    """One teacher: what it holds now and what it has done (sim seconds)."""

    name: str
    kind: str  # "scripted", "tui", "function", "none" for the local seat; "client"
    online: bool = True
    offer: Offered | None = None
    answers: int = 0
    corrections: int = 0
    passes: int = 0
    expired: int = 0
    refused: int = 0  # replies the hub did not take (not offered, no longer open, ...)
    returned: int = 0  # offers given back to the queue because the teacher left
    busy_time: float = 0.0
    reaction_sum: float = 0.0
    reaction_max: float = 0.0
    relabels: int = 0  # of its own answers, relabelled at its word (kind "relabel")
    attached_at: float = 0.0
    passed: set[tuple[str, int]] = field(default_factory=set)
    # what a "relabel" may name: this seat's newest answers, by (robot, request id)
    answered_demos: OrderedDict[tuple[str, int], str] = field(default_factory=OrderedDict)

    @property
    def free(self) -> bool:
        return self.online and self.offer is None

    def close_offer(self, now: float) -> Offered | None:
        """End the current offer; its time counts as busy."""
        offer, self.offer = self.offer, None
        if offer is not None:
            self.busy_time += max(0.0, now - offer.offered_at)
        return offer

    def remember_answer(self, robot_id: str, request_id: int, demo_id: str) -> None:
        self.answered_demos[(robot_id, request_id)] = demo_id
        while len(self.answered_demos) > ANSWERS_KEPT:
            self.answered_demos.popitem(last=False)

    def answer_that_stored(self, robot_id: str, demo_id: str) -> int:
        """The request id of this seat's answer that stored ``demo_id`` (one of its newest,
        those a "relabel" may name), or -1."""
        if demo_id:
            for (rid, request_id), stored in self.answered_demos.items():
                if rid == robot_id and stored == demo_id:
                    return request_id
        return -1

    def answered(self, now: float) -> None:
        offer = self.close_offer(now)
        self.answers += 1
        if offer is not None:
            reaction = max(0.0, now - offer.offered_at)
            self.reaction_sum += reaction
            self.reaction_max = max(self.reaction_max, reaction)

    def figures(self, elapsed: float, fleet_correct: int, fleet_labels: int) -> dict[str, Any]:
        """The seat's figures for the summary. ``return_on_effort`` is the fleet's
        correct autonomous actions per teacher-second, shared out by this teacher's part
        of all the labels the fleet stored (docs/protocol.md, Teachers)."""
        labels = self.answers + self.corrections
        busy = self.busy_time
        share = labels / fleet_labels if fleet_labels else 0.0
        return {
            "kind": self.kind,
            "online": self.online,
            "answers": self.answers,
            "corrections": self.corrections,
            "passes": self.passes,
            "expired": self.expired,
            "refused": self.refused,
            "returned": self.returned,
            "relabels": self.relabels,
            "busy_time": busy,
            "busy_share": busy / elapsed if elapsed > 0 else 0.0,
            "reaction_mean": self.reaction_sum / self.answers if self.answers else None,
            "reaction_max": self.reaction_max if self.answers else None,
            "return_on_effort": fleet_correct * share / busy if busy > 0 else None,
        }
