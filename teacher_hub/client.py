"""A teacher attached to the hub over the network (``flexmlfd teacher``).

The hub offers it one request at a time (protocol Offer); it answers, passes or corrects
with TeacherReply messages, and the hub tells it how each offer ended (OfferClosed). Its
presence is a liveliness token, ``teacher/<name>``: when the process ends, or its network
goes, the hub gives the request it held to another teacher.

This process runs the scripted teacher (teacher_hub.scripted) with the scenario's oracle,
fast or human-like, or a person at the terminal UI (teacher_hub.tui, ``--tui``). What
either reads of the hub is an :class:`OfferDesk`: the offered request, the world's clock
and ground truth, and the robots' statuses, behind the same small API as the hub core.
It watches the robots' autonomous actions itself (the hub's judging,
teacher_hub.evaluation, fed the same messages) so that a wrong one can be corrected, as
at the hub; the hub takes one correction per decision. A slip of its own that it sees
carried out it relabels (kind "relabel"; the hub sends the robot the edit). Any other
program can be a teacher the same way (docs/protocol.md, Teachers).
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
    Request,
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
from teacher_hub.views import TRUTHS_KEPT_BY_TEACHER, Phase, RobotView

__all__ = [
    "AttachedRuntime",
    "OfferDesk",
    "TeacherClient",
    "TeacherClientConfig",
    "run",
]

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
    """What a teacher attached over the network works from: the same small API as the
    hub core (``now``, ``pending``, ``select``, ``demonstrate``, ``robots``, ...), backed
    by the offers made to it. ``teacher`` is its frontend (scripted, or the terminal UI's
    person), which the client calls as the hub calls its own."""

    def __init__(
        self, scenario: Scenario, out: Outbox, reply_key: str, name: str, oracle: Any
    ) -> None:
        self.scenario = scenario
        self.out = out
        self.reply_key = reply_key
        self.name = name
        self.oracle = oracle
        self.teacher: Any = None
        self.hub_id = ""  # the hub that makes the offers, once it has said so
        self.hub_phase = ""
        self.attached_teachers: tuple[str, ...] = ()  # every attached teacher, by the hub
        self.offered: dict[str, str] = {}  # robot -> the other teacher holding its request
        self.unacked: dict[str, Any] = {}  # acknowledgements go to the hub, not here
        self.started_at: float | None = None
        self.episode = 0
        self.now = 0.0
        self.truth: dict[str, Any] = {}
        self.truth_at: dict[str, float] = {}
        self.robots = {rid: RobotView(rid) for rid in scenario.robot_ids}
        self.pending: dict[str, PendingRequest] = {}
        self.offers: dict[str, Offer] = {}
        self.late: dict[str, Request | None] = {}  # robot -> its request withdrawn while held
        self.busy_time = 0.0
        self.answers = 0
        self.corrections = 0
        self.passes = 0
        self.relabels = 0
        self.phase = Phase.LEARNING  # as this teacher judges it (the hub has the last word)
        self.teaching = True  # corrections still taken (Evaluation.teaching), as judged here
        self.outcomes: dict[str, int] = {}
        self.waiting = 0  # other requests waiting, as of the latest offer

    def offer_made(self, offer: Offer) -> None:
        self.offers[offer.robot_id] = offer
        self.waiting = offer.queue
        self.pending[offer.robot_id] = PendingRequest(
            offer.robot_id, offer.request_id, offer.opened_at, self.now, offer.confidence
        )
        view = self.robots[offer.robot_id]
        view.open_request(
            Request(  # the request as the robot sent it, for the screen
                offer.request_id,
                True,
                offer.reason,
                offer.features,
                offer.state,
                offer.actions,
                offer.proposed,
                offer.confidence,
                offer.opened_at,
                doubted_demo=offer.doubted_demo,
                doubted_action=offer.doubted_action,
            )
        )

    def doubted_answer(self, robot_id: str, request_id: int) -> str:
        """What this teacher knows its answers by (the request id it answered, as
        :meth:`demonstrate` returns it) for the label the offered request doubts, when
        the hub says that label was this teacher's own answer ("" otherwise)."""
        offer = self.offers.get(robot_id)
        if offer is None or offer.request_id != request_id or offer.doubted_answer < 0:
            return ""
        return str(offer.doubted_answer)

    def closed(self, msg: OfferClosed) -> bool:
        """The offer ended; True if it was the one held (the teacher stops working on it)."""
        self.outcomes[msg.outcome] = self.outcomes.get(msg.outcome, 0) + 1
        held = self.pending.get(msg.robot_id)
        if held is None or held.request_id != msg.request_id:
            return False
        if msg.outcome == "withdrawn":  # the teacher may still answer it (a late answer)
            self.late[msg.robot_id] = self.robots[msg.robot_id].request
        del self.pending[msg.robot_id]
        self.offers.pop(msg.robot_id, None)
        self._forget_request(msg.robot_id, msg.request_id)
        return True

    def _forget_request(self, robot_id: str, request_id: int) -> None:
        view = self.robots[robot_id]
        if view.request is not None and view.request.request_id == request_id:
            view.request = None

    def hub_status(self, hub_id: str, status: TeacherStatus) -> None:
        """The hub's word on the phase and on who else teaches what."""
        self.hub_id = hub_id
        self.hub_phase = status.phase
        if status.phase in (Phase.EVALUATING, Phase.DONE):
            self.phase = status.phase
        self.attached_teachers = tuple(status.teachers)
        self.offered = {rid: n for rid, n in status.held.items() if n != self.name}

    @property
    def local_queue(self) -> list[PendingRequest]:
        """The requests offered to this teacher (the terminal UI's queue)."""
        return list(self.pending.values())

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
    ) -> str:
        """Answer the request offered for ``robot_id``, or the one withdrawn while held (a
        late answer); returns what ``relabel`` takes to replace this label (the request's
        id, as text), or "" if there is no such request."""
        held = self.pending.get(robot_id)
        if held is not None and held.request_id == request_id:
            del self.pending[robot_id]
            self.offers.pop(robot_id, None)
            self._forget_request(robot_id, request_id)
        elif (late := self.late_request(robot_id)) is not None and late.request_id == request_id:
            del self.late[robot_id]
        else:
            return ""
        reply = TeacherReply("answer", robot_id, request_id, 0, action, seen_at)
        self.out.send(self.reply_key, reply, reliable=True)
        self.answers += 1
        return str(request_id)

    def late_request(self, robot_id: str) -> Request | None:
        """The robot's request withdrawn while this teacher held it, which it may still
        answer (a late answer; the hub takes it once)."""
        return self.late.get(robot_id)

    #: the teacher may relabel its own answers; the hub sends the edit (the access
    #: control lets only the hub edit a robot's store)
    can_repair = True

    def relabel(self, robot_id: str, answer: str, action: str, repair: bool = False) -> str:
        """Replace the label of this teacher's answer ``answer`` (what ``demonstrate``
        returned); the hub refuses it, with the reason, once the answer is no longer among
        this teacher's newest. ``repair``: always, here."""
        reply = TeacherReply("relabel", robot_id, int(answer), 0, action)
        self.out.send(self.reply_key, reply, reliable=True)
        self.relabels += 1
        return answer

    @property
    def corrections_enabled(self) -> bool:
        return self.phase != Phase.DONE and self.teaching and self.scenario.teacher.corrections

    def correct(self, robot_id: str, decision_id: int, action: str) -> bool:
        """Send a correction; True (the hub refuses a second one of a decision and says
        so in an OfferClosed, which the client logs)."""
        reply = TeacherReply("correct", robot_id, 0, decision_id, action)
        self.out.send(self.reply_key, reply, reliable=True)
        self.corrections += 1
        return True

    def pass_back(self, robot_id: str) -> bool:
        """Give the request offered for ``robot_id`` back to the hub, for another teacher."""
        held = self.pending.pop(robot_id, None)
        self.offers.pop(robot_id, None)
        if held is None:
            return False
        self._forget_request(robot_id, held.request_id)
        reply = TeacherReply("pass", robot_id, held.request_id, 0, "")
        self.out.send(self.reply_key, reply, reliable=True)
        self.passes += 1
        return True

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
        teacher: Any = None,
    ) -> None:
        """``teacher``: the frontend (the terminal UI's person); default the scenario's
        scripted teacher, which needs the scenario's oracle."""
        sc = cfg.scenario
        self.cfg = cfg
        self.keys = Keys(sc.session)
        self.transport = transport
        self.clock = clock or SimClock(math.inf)
        self.rejections = Rejections(f"teacher {cfg.name}")
        self.out = Outbox(transport, cfg.name, lambda: self.desk.now)
        oracle = load_object(sc.teacher.oracle, "teacher.oracle") if sc.teacher.oracle else None
        self.desk = OfferDesk(sc, self.out, self.keys.teacher_reply(cfg.name), cfg.name, oracle)
        if teacher is None:
            if oracle is None:
                raise ConfigError(
                    "teacher.oracle", "a scripted teacher needs the scenario's oracle"
                )
            teacher = ScriptedTeacher(sc.teacher, oracle, np.random.default_rng(cfg.seed))
        self.desk.teacher = teacher
        self.evaluation = Evaluation(
            sc, oracle, self.desk.robots, lambda *a, **k: None, self._judged
        )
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
    def teacher(self) -> Any:
        return self.desk.teacher

    @property
    def done(self) -> bool:
        return self.desk.hub_phase == Phase.DONE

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
        self.desk.episode = env.body.episode
        if self.desk.started_at is None:
            self.desk.started_at = self.desk.now
        self.evaluation.on_clock(self.desk.now, env.body.episode)
        self.desk.phase = self.evaluation.phase
        self.desk.teaching = self.evaluation.teaching
        if not self.done:
            self.teacher.tick(self.desk)  # type: ignore[arg-type]

    def _on_truth(self, key: str, owner: str, env: Any) -> None:
        if env.sender != "world":
            return
        for rid, truth in env.body.truth.items():
            if rid in self.desk.robots and isinstance(truth, dict):
                self.desk.truth[rid] = truth
                self.desk.truth_at[rid] = env.time
                self.desk.robots[rid].remember_truth(env.time, truth, TRUTHS_KEPT_BY_TEACHER)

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
        elif new_decision and status.mode == "taught":  # where a slip of its own shows
            self.teacher.on_taught_action(self.desk, owner, status.action)  # type: ignore[arg-type]
        self.evaluation.on_status(view, status, new_decision, self.desk.truth.get(owner))
        self.desk.phase = self.evaluation.phase
        self.desk.teaching = self.evaluation.teaching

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
            self.desk.offer_made(body)
            return
        if body.outcome == "refused":
            log.warning("hub refused reply for %s: %s", body.robot_id, body.reason)
        elif body.outcome in ("expired", "withdrawn"):
            log.info("request %d of %s %s", body.request_id, body.robot_id, body.outcome)
        if self.desk.closed(body) and body.outcome != "answered":
            self.teacher.on_request_closed(self.desk, body.robot_id, body.request_id)  # type: ignore[arg-type]

    def _on_hub_status(self, key: str, owner: str, env: Any) -> None:
        if env.sender == owner:
            self.desk.hub_status(owner, env.body)

    def summary(self) -> dict[str, Any]:
        scripted = isinstance(self.teacher, ScriptedTeacher)  # else a person at the TUI
        return {
            "teacher": self.cfg.name,
            "model": self.spec.model if scripted else "person",
            "answers": self.desk.answers,
            "corrections": self.desk.corrections,
            "passes": self.desk.passes,
            "relabels": self.desk.relabels,
            "wrong_labels": self.teacher.wrong_labels if scripted else None,
            "busy_time": self.desk.busy_time,
            "offers_closed": dict(self.desk.outcomes),
            "rejected": self.rejections.count,
        }


class AttachedRuntime:
    """One attached teacher on its own zenoh session: the client, its subscriptions, its
    presence token and the loop step, as HubRuntime is for the hub (the terminal UI runs
    either). ``close`` withdraws the token, so the hub re-offers what it held."""

    def __init__(self, cfg: TeacherClientConfig, teacher: Any = None) -> None:
        self.cfg = cfg
        self.transport = ZenohTransport(cfg.network)
        try:
            self.client = TeacherClient(cfg, self.transport, SimClock(cfg.scenario.speed), teacher)
            self.inbox = Inbox()
            self._handles = [
                self.transport.subscribe(k, self.inbox.push) for k in self.client.subscriptions()
            ]
            self.client.attach()
        except BaseException:
            self.transport.close()
            raise
        self.hub = self.client.desk
        self.recovered = 0  # the hub re-offers; nothing is recovered here
        log.info("teacher %s attached to session %s", cfg.name, cfg.scenario.session)

    def step(self, wait: float) -> int:
        """Handle every queued sample, waiting up to ``wait`` seconds for the first."""
        item = self.inbox.get(timeout=wait)
        if item is None:
            return 0
        self.client.handle(*item)
        handled = 1
        for key, payload in self.inbox.drain(1000):
            self.client.handle(key, payload)
            handled += 1
        return handled

    def report(self) -> dict[str, Any]:
        return self.client.summary()

    def close(self) -> dict[str, Any]:
        summary = self.client.summary()
        self.client.close()
        for h in self._handles:
            h.close()
        self._handles = []
        self.transport.close()
        return summary


def run(cfg: TeacherClientConfig, stop: threading.Event | None = None) -> dict[str, Any]:
    """Attach the scripted teacher to the session's hub and teach until ``stop`` or the
    hub's evaluation ends; returns the teacher's own summary."""
    stop = stop or threading.Event()
    runtime = AttachedRuntime(cfg)
    try:
        while not stop.is_set() and not runtime.client.done:
            runtime.step(0.05)
    finally:
        summary = runtime.close()
    return summary
