"""A teacher attached to the hub over the network (``flexmlfd teacher``).

The hub offers it one request at a time (protocol Offer); it answers, passes or corrects
with TeacherReply messages, and the hub tells it how each offer ended (OfferClosed). Its
presence is a liveliness token, ``teacher/<name>``: when the process ends, or its network
goes, the hub gives the request it held to another teacher.

This process runs the scripted teacher (teacher_hub.scripted) with the scenario's oracle,
fast or human-like. What the scripted teacher reads of the hub is an :class:`OfferDesk`:
the offered request, the world's clock and ground truth, and the robots' statuses. It
watches the robots' autonomous actions itself (the hub's judging, teacher_hub.evaluation,
fed the same messages) and corrects a wrong one it notices while it is free, as the hub's
own scripted teacher does; the hub takes one correction per decision. Any other program
can be a teacher the same way (docs/protocol.md, Teachers).
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.channel import Outbox, Rejections
from protocol.clock import SimClock
from protocol.errors import ConfigError
from protocol.keys import KeyKind, Keys, check_id
from protocol.messages import (
    ActionDone,
    ActionTruth,
    Clock,
    GroundTruth,
    Offer,
    OfferClosed,
    Status,
    TeacherReply,
    TeacherStatus,
)
from protocol.plugins import load_object
from protocol.scenario import Scenario, TeacherSpec
from protocol.session import SessionConfig
from protocol.transport import Closeable, Inbox, Transport, ZenohTransport
from teacher_hub.evaluation import Evaluation
from teacher_hub.scripted import ScriptedTeacher
from teacher_hub.selection import PendingRequest
from teacher_hub.views import Phase, RobotView

__all__ = ["OfferDesk", "TeacherClient", "TeacherClientConfig", "run"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TeacherClientConfig:
    """One attached teacher: its name (unique in the session) and its model."""

    scenario: Scenario
    network: SessionConfig
    name: str
    seed: int = 0  # the teacher's own random draws (reaction times, mistakes)

    def __post_init__(self) -> None:
        try:
            check_id(self.name, "teacher name")
        except Exception as exc:
            raise ConfigError("name", str(exc)) from None
        if self.name == "local":
            raise ConfigError("name", "'local' is the hub's own teacher")


class OfferDesk:
    """What the scripted teacher works from when it is attached over the network: the
    same small API as the hub core (``now``, ``pending``, ``select``, ``demonstrate``,
    ...), backed by the offers made to it."""

    def __init__(self, scenario: Scenario, out: Outbox, reply_key: str) -> None:
        self.scenario = scenario
        self.out = out
        self.reply_key = reply_key
        self.now = 0.0
        self.truth: dict[str, Any] = {}
        self.truth_at: dict[str, float] = {}
        self.robots = {rid: RobotView(rid) for rid in scenario.robot_ids}
        self.pending: dict[str, PendingRequest] = {}
        self.offers: dict[str, Offer] = {}
        self.busy_time = 0.0
        self.answers = 0
        self.corrections = 0
        self.phase = Phase.LEARNING  # as this teacher judges it (the hub has the last word)
        self.outcomes: dict[str, int] = {}
        self.waiting = 0  # other requests waiting, as of the latest offer

    def offered(self, offer: Offer) -> None:
        self.offers[offer.robot_id] = offer
        self.waiting = offer.queue
        self.pending[offer.robot_id] = PendingRequest(
            offer.robot_id, offer.request_id, offer.opened_at, self.now, offer.confidence
        )

    def closed(self, msg: OfferClosed) -> bool:
        """The offer ended; True if it was the one held (the teacher stops working on it)."""
        self.outcomes[msg.outcome] = self.outcomes.get(msg.outcome, 0) + 1
        held = self.pending.get(msg.robot_id)
        if held is None or held.request_id != msg.request_id:
            return False
        del self.pending[msg.robot_id]
        self.offers.pop(msg.robot_id, None)
        return True

    @property
    def queue_length(self) -> int:
        """Requests waiting for a teacher, the one offered to this teacher included."""
        return len(self.pending) + self.waiting

    def select(self) -> PendingRequest | None:
        return next(iter(self.pending.values()), None)

    def demonstrate(
        self,
        robot_id: str,
        request_id: int,
        action: str,
        seen_at: float = -1.0,
        known_wrong: bool = False,
    ) -> bool:
        held = self.pending.pop(robot_id, None)
        self.offers.pop(robot_id, None)
        if held is None or held.request_id != request_id:
            return False
        reply = TeacherReply("answer", robot_id, request_id, 0, action, seen_at)
        self.out.send(self.reply_key, reply, reliable=True)
        self.answers += 1
        return True

    @property
    def corrections_enabled(self) -> bool:
        return self.phase == Phase.LEARNING and self.scenario.teacher.corrections

    def correct(self, robot_id: str, decision_id: int, action: str) -> None:
        reply = TeacherReply("correct", robot_id, 0, decision_id, action)
        self.out.send(self.reply_key, reply, reliable=True)
        self.corrections += 1

    def add_busy(self, seconds: float) -> None:
        self.busy_time += max(0.0, seconds)

    def publish_teacher_status(self) -> None:
        """The hub publishes the fleet's teacher status; an attached teacher has none."""


class TeacherClient:
    """The attached teacher's logic over a transport; single-threaded, like the hub core."""

    def __init__(
        self,
        cfg: TeacherClientConfig,
        transport: Transport,
        clock: SimClock | None = None,
    ) -> None:
        sc = cfg.scenario
        self.cfg = cfg
        self.keys = Keys(sc.session)
        self.transport = transport
        self.clock = clock or SimClock(math.inf)
        self.rejections = Rejections(f"teacher {cfg.name}")
        self.out = Outbox(transport, cfg.name, lambda: self.desk.now)
        self.desk = OfferDesk(sc, self.out, self.keys.teacher_reply(cfg.name))
        oracle = load_object(sc.teacher.oracle, "teacher.oracle")
        self.teacher = ScriptedTeacher(sc.teacher, oracle, np.random.default_rng(cfg.seed))
        self.evaluation = Evaluation(
            sc, oracle, self.desk.robots, lambda *a, **k: None, self._judged
        )
        self.hub_phase = ""
        self._handles: list[Closeable] = []
        self._inputs: dict[KeyKind, tuple[Any, Any]] = {
            KeyKind.CLOCK: (Clock, self._on_clock),
            KeyKind.GROUND_TRUTH: (GroundTruth, self._on_truth),
            KeyKind.STATUS: (Status, self._on_status),
            KeyKind.ACT_DONE: (ActionDone, self._on_action_done),
            KeyKind.ACT_TRUTH: (ActionTruth, self._on_action_truth),
            KeyKind.OFFER: ((Offer, OfferClosed), self._on_offer),
            KeyKind.TEACHER: (TeacherStatus, self._on_hub_status),
        }

    @property
    def spec(self) -> TeacherSpec:
        return self.cfg.scenario.teacher

    def subscriptions(self) -> list[str]:
        k = self.keys
        return [
            k.clock,
            k.ground_truth,
            k.all_robots("status"),
            k.all_robots("act/done"),
            k.all_act_truths,
            k.all_offers(self.cfg.name),
            f"{k.all_hub_tokens}/teacher",
        ]

    def attach(self) -> None:
        """Declare the teacher's presence: from now on the hub offers it requests."""
        self._handles.append(self.transport.declare_token(self.keys.teacher_token(self.cfg.name)))

    def close(self) -> None:
        for h in self._handles:
            h.close()
        self._handles = []

    @property
    def done(self) -> bool:
        return self.hub_phase == Phase.DONE

    def handle(self, key: str, payload: bytes) -> None:
        parsed = self.rejections.parse(self.keys, key)
        if parsed is None:
            return
        entry = self._inputs.get(parsed.kind)
        if entry is None:
            return
        expected, handler = entry
        env = self.rejections.decode(key, payload, expected)
        if env is not None:
            handler(key, parsed.owner, env)

    def _on_clock(self, key: str, owner: str, env: Any) -> None:
        if env.sender != "world" or not self.clock.accept(env.time):
            self.rejections.reject(key, f"sender {env.sender!r} or time {env.time!r} refused")
            return
        self.desk.now = max(self.desk.now, env.time)
        self.evaluation.on_clock(self.desk.now, env.body.episode)
        self.desk.phase = self.evaluation.phase
        if not self.done:
            self.teacher.tick(self.desk)  # type: ignore[arg-type]

    def _on_truth(self, key: str, owner: str, env: Any) -> None:
        if env.sender != "world":
            return
        for rid, truth in env.body.truth.items():
            if rid in self.desk.robots and isinstance(truth, dict):
                self.desk.truth[rid] = truth
                self.desk.truth_at[rid] = env.time

    def _on_status(self, key: str, owner: str, env: Any) -> None:
        view = self.desk.robots.get(owner)
        if view is None or env.sender != owner:
            return
        status = env.body
        new_decision = status.decision_id not in view.decision_states
        view.status = status
        view.online = True
        view.remember_decision(status)
        if new_decision and status.mode == "autonomous" and status.action:
            view.note_autonomous(status.decision_id, status.action, self.desk.now)
        self.evaluation.on_status(view, status, new_decision, self.desk.truth.get(owner))
        self.desk.phase = self.evaluation.phase

    def _on_action_done(self, key: str, owner: str, env: Any) -> None:
        view = self.desk.robots.get(owner)
        if view is not None and env.sender == "world":
            self.evaluation.on_action_done(view, env.body)

    def _on_action_truth(self, key: str, owner: str, env: Any) -> None:
        view = self.desk.robots.get(owner)
        if view is not None and env.sender == "world":
            self.evaluation.on_action_truth(view, env.body)

    def _judged(self, view: RobotView, decision_id: int, action: str, right: str | None) -> None:
        self.teacher.on_autonomous_action(self.desk, view.robot_id, decision_id, action, right)  # type: ignore[arg-type]

    def _on_offer(self, key: str, owner: str, env: Any) -> None:
        body = env.body
        if env.sender != owner or body.robot_id not in self.desk.robots:
            self.rejections.reject(key, f"offer from {env.sender!r} for {body.robot_id!r}")
            return
        if isinstance(body, Offer):
            log.info("offered request %d of %s", body.request_id, body.robot_id)
            self.desk.offered(body)
            return
        if body.outcome == "refused":
            log.warning("hub refused reply for %s: %s", body.robot_id, body.reason)
        if self.desk.closed(body) and body.outcome != "answered":
            self.teacher.on_request_closed(self.desk, body.robot_id, body.request_id)  # type: ignore[arg-type]

    def _on_hub_status(self, key: str, owner: str, env: Any) -> None:
        if env.sender == owner:
            self.hub_phase = env.body.phase

    def summary(self) -> dict[str, Any]:
        return {
            "teacher": self.cfg.name,
            "model": self.spec.model,
            "answers": self.desk.answers,
            "corrections": self.desk.corrections,
            "wrong_labels": self.teacher.wrong_labels,
            "busy_time": self.desk.busy_time,
            "offers_closed": dict(self.desk.outcomes),
            "rejected": self.rejections.count,
        }


def run(cfg: TeacherClientConfig, stop: threading.Event | None = None) -> dict[str, Any]:
    """Attach to the session's hub and teach until ``stop`` or the hub's evaluation ends;
    returns the teacher's own summary."""
    stop = stop or threading.Event()
    transport = ZenohTransport(cfg.network)
    try:
        client = TeacherClient(cfg, transport, SimClock(cfg.scenario.speed))
        inbox = Inbox()
        handles = [transport.subscribe(k, inbox.push) for k in client.subscriptions()]
        client.attach()
        log.info("teacher %s attached to session %s", cfg.name, cfg.scenario.session)
        try:
            while not stop.is_set() and not client.done:
                item = inbox.get(timeout=0.05)
                if item is None:
                    continue
                client.handle(*item)
                for key, payload in inbox.drain(1000):
                    client.handle(key, payload)
        finally:
            client.close()
            for h in handles:
                h.close()
        return client.summary()
    finally:
        transport.close()
