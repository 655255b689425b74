"""The robot's demonstration request: open, answered or withdrawn, and what the hub sees."""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from protocol.channel import Outbox
from protocol.keys import Keys
from protocol.messages import Request, encode
from robot_agent.policy import Decision

__all__ = ["HOVER_AFTER", "LATE_ANSWERABLE", "OpenRequest", "RequestLifecycle", "is_hovering"]

log = logging.getLogger(__name__)

#: A request is *hovering* when the robot's HOVER_AFTER nearest stored demonstrations
#: around its state (within the distance threshold) all carry one action: it has been
#: told what to do there, alike, that often, and still asks.
HOVER_AFTER = 3

#: How many of its most recently withdrawn requests a robot still takes an answer for:
#: a teacher who had started to judge one when the robot withdrew it has seen its state,
#: and that label is stored (not executed) rather than asked for again.
LATE_ANSWERABLE = 8


def is_hovering(around: list[str]) -> bool:
    """Whether the labels nearest a request's state (CBALearner.neighbour_labels with
    HOVER_AFTER) make it a hovering request."""
    return len(around) >= HOVER_AFTER and len(set(around)) == 1


@dataclass
class OpenRequest:
    request_id: int
    opened_at: float
    decision: Decision
    state: tuple[float, ...]  # the state it asks about
    episode: int = 0  # the episode it was opened in
    hovering: bool = False  # its nearest stored labels agree (is_hovering)
    doubted: tuple[str, str] = ("", "")  # a doubted_label request: (demo id, its action)


class RequestLifecycle:
    """At most one open request; every change is published on the robot's request key,
    and the open one is also what a hub's query of that key returns (a late hub)."""

    def __init__(
        self,
        rid: str,
        keys: Keys,
        out: Outbox,
        features: tuple[str, ...],
        actions: tuple[str, ...],
        first_id: int,
    ) -> None:
        self.rid = rid
        self.keys = keys
        self.out = out
        self.features = features
        self.actions = actions
        self.open_request: OpenRequest | None = None
        # the last LATE_ANSWERABLE withdrawn requests, by id, until answered late
        self.withdrawn: OrderedDict[int, OpenRequest] = OrderedDict()
        self.count = 0  # requests opened by this process
        self._seq = first_id
        self._payload: bytes | None = None  # the open request as sent: read by zenoh's thread

    def is_open(self, request_id: int | None = None) -> bool:
        """Whether a request (this one, if given) is open."""
        req = self.open_request
        return req is not None and (request_id is None or req.request_id == request_id)

    def open(
        self,
        decision: Decision,
        state: np.ndarray,
        now: float,
        *,
        episode: int = 0,
        hovering: bool = False,
        doubted: tuple[str, str] = ("", ""),
    ) -> OpenRequest:
        self._seq += 1
        self.count += 1
        self.open_request = OpenRequest(
            self._seq, now, decision, tuple(state.tolist()), episode, hovering, doubted
        )
        self._send(True, decision.reason.value, decision, state, now)
        return self.open_request

    def close(self, reason: str, latest: Decision, state: np.ndarray, now: float) -> None:
        """Close the open request (``answered`` or ``withdrawn``); ``latest`` is the
        decision that closed it, logged beside the one that opened it."""
        req = self.open_request
        assert req is not None
        self._send(False, reason, latest, state, now)
        self.open_request = None
        if reason == "withdrawn":
            self.withdrawn[req.request_id] = req
            while len(self.withdrawn) > LATE_ANSWERABLE:
                self.withdrawn.popitem(last=False)

    def take_withdrawn(self, request_id: int) -> OpenRequest | None:
        """The recently withdrawn request ``request_id``, which a late answer now labels
        (it is answerable once); None if it is not one of them."""
        return self.withdrawn.pop(request_id, None)

    def answer_query(self, _selector: str) -> list[tuple[str, bytes]]:
        payload = self._payload  # one reference read: safe from the zenoh thread
        return [(self.keys.request(self.rid), payload)] if payload is not None else []

    def _send(
        self, open_: bool, reason: str, shown: Decision, state: np.ndarray, now: float
    ) -> None:
        req = self.open_request
        assert req is not None
        log.info(
            "robot %s request %d %s (%s%s) state=%s proposed=%s conf=%.3f/%.3f dist=%.3f/%.3f",
            self.rid,
            req.request_id,
            "opened" if open_ else "closed",
            reason,
            ", hovering" if open_ and req.hovering else "",
            np.round(state, 1).tolist(),
            shown.action,
            shown.confidence,
            shown.confidence_threshold,
            shown.distance,
            shown.distance_threshold,
        )
        d = req.decision
        msg = Request(
            req.request_id,
            open_,
            reason,
            self.features,
            tuple(state.tolist()),
            self.actions,
            d.action or "",
            float(d.confidence),
            req.opened_at,
            req.hovering,
            *req.doubted,
        )
        self._payload = encode(msg, self.rid, 0, now) if open_ else None
        self.out.send(self.keys.request(self.rid), msg)
