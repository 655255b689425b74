"""The teacher hub: robots, the queue of pending requests, routing the teachers' answers
and corrections, and the teachers' metrics. The hub's own frontend (scripted, terminal UI,
function) drives it through a small API (``queue``, ``select``, ``demonstrate``,
``correct``); teachers attached over the network get requests offered to them one at a
time (teacher_hub.seats), and every request is answered at most once.
Judging, the learning phases and the run's result are an observer fed the same events
(teacher_hub.evaluation)."""

from __future__ import annotations

import itertools
import logging
import math
import time as _time
import uuid
from collections import OrderedDict, deque
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple, Protocol

import numpy as np

from protocol.channel import Outbox, Rejections
from protocol.clock import SimClock
from protocol.keys import KeyKind, Keys
from protocol.messages import (
    ActionDone,
    ActionTruth,
    Clock,
    DemoAck,
    Demonstration,
    EditAck,
    GroundTruth,
    Message,
    Offer,
    OfferClosed,
    Request,
    Status,
    TeacherReply,
    TeacherStatus,
    WorldSnapshot,
    clip,
)
from protocol.scenario import Scenario
from protocol.transport import Closeable, Transport
from teacher_hub.evaluation import Evaluation
from teacher_hub.oracles import Oracle
from teacher_hub.repair import EditTracker, new_edit
from teacher_hub.seats import LOCAL, MAX_TEACHERS, Offered, TeacherSeat
from teacher_hub.selection import PendingRequest, Selection
from teacher_hub.views import TRUTHS_KEPT_BY_HUB, Phase, RobotView

log = logging.getLogger(__name__)

TEACHER_STATUS_MIN_GAP = 0.05  # wall seconds between teacher statuses caused by queue changes
CORRECTED_KEPT = 512  # decisions remembered as corrected, per robot (as many as it keeps)
# withdrawn requests the teacher who held them may still answer (a late answer); a robot
# takes one for its last 8 (robot_agent.requests.LATE_ANSWERABLE)
LATE_KEPT = 256
REPAIRS_KEPT = 64  # a teacher's relabels of its own wrong labels awaiting their acks


class Teacher(Protocol):
    """A teacher frontend: the hub calls it on every clock tick and on events."""

    def tick(self, hub: HubCore) -> None: ...

    def on_request_closed(self, hub: HubCore, robot_id: str, request_id: int) -> None: ...

    def on_autonomous_action(
        self, hub: HubCore, robot_id: str, decision_id: int, action: str, right_action: str | None
    ) -> None:
        """An autonomous action was taken (physical: when it ended; communication: when
        it was sent). ``right_action`` is the oracle's answer where the hub has one."""

    def on_taught_action(self, hub: HubCore, robot_id: str, action: str) -> None:
        """The robot began to execute a demonstrated action (the teacher's answer)."""


class AnswerNote(NamedTuple):
    """What the hub keeps of a demonstration in flight until the robot acknowledges it."""

    reason: str | None  # the request's reason; None: the request as sent is not known
    as_proposed: bool  # the answer named the robot's own proposal
    known_wrong: bool  # the teacher knew it wrong (the scripted teacher's mistakes)
    late: bool = False  # an answer to a withdrawn request


class HubCore:
    """The hub's logic over a transport; single-threaded like the robot core."""

    def __init__(
        self,
        scenario: Scenario,
        hub_id: str,
        transport: Transport,
        selection: Selection,
        oracle: Oracle | None,
        rng: np.random.Generator,
        clock: SimClock | None = None,
    ) -> None:
        """``clock`` guards the world's times (protocol.clock); the default, for in-memory
        tests, bounds them by MAX_SIM_TIME only."""
        self.scenario = scenario
        self.clock = clock or SimClock(math.inf)
        self.hub_id = hub_id
        self.keys = Keys(scenario.session)
        self.transport = transport
        self.selection = selection
        self.oracle = oracle
        self.rng = rng
        self.teacher: Teacher | None = None
        self.teacher_kind = scenario.teacher.kind  # the frontend may differ (node.HubConfig)
        self.telemetry: Callable[[dict[str, Any]], None] | None = None  # decision log sink
        self.now = 0.0
        self.started_at: float | None = None
        self.episode = 0
        self.world_rejected = 0
        self.out = Outbox(transport, hub_id, lambda: self.now)
        self.rejections = Rejections(f"hub {hub_id}")
        self.robots: dict[str, RobotView] = {rid: RobotView(rid) for rid in scenario.robot_ids}
        self._state_names = {rid: scenario.state_names(rid) for rid in scenario.robot_ids}
        self.pending: dict[str, PendingRequest] = {}
        self.truth: dict[str, Mapping[str, Any]] = {}
        # sim time of each robot's newest truth: an answer from it labels the robot's state
        # as of then (the world sends truth and observations in the same steps)
        self.truth_at: dict[str, float] = {}
        self.unacked: dict[str, Demonstration] = {}
        self._answer_notes: dict[str, AnswerNote] = {}  # per demonstration in flight
        self.edits = EditTracker(self.out, self.keys)
        self._repairs: deque[str] = deque(maxlen=REPAIRS_KEPT)  # relabels of own slips in flight
        # the teachers: the hub's own frontend (LOCAL) and those attached over the network;
        # ``offered`` says which seat holds each robot's request (at most one)
        self.seats: dict[str, TeacherSeat] = {LOCAL: TeacherSeat(LOCAL, scenario.teacher.kind)}
        self.offered: dict[str, str] = {}
        # (robot, request) withdrawn while a seat held it -> that seat and the request as
        # sent: the seat may still answer it, once (a late answer, stored but not executed)
        self.late: OrderedDict[tuple[str, int], tuple[str, Request | None]] = OrderedDict()
        self.late_answered = 0  # late answers sent (not in ``waits``: nobody waited)
        # the decisions each robot has been sent a correction for (one per decision)
        self._corrected: dict[str, deque[int]] = {
            rid: deque(maxlen=CORRECTED_KEPT) for rid in scenario.robot_ids
        }
        self._demo_seq = itertools.count(1)
        self._demo_prefix = f"{hub_id}-{uuid.uuid4().hex[:8]}"
        # metrics
        self.waits: list[float] = []
        self.busy_time = 0.0
        self._queue_area = 0.0
        self._queue_changed_at = 0.0
        self.max_queue = 0
        self.evaluation = Evaluation(scenario, oracle, self.robots, self._record, self._judged)
        self._next_teacher_status = 0.0
        self._teacher_status_stale = False
        self._teacher_status_wall = -math.inf
        self._handles: list[Closeable] = []
        # what each robot key kind carries, who may send it, and who handles it (declared once)
        self._robot_keys: dict[KeyKind, tuple[type[Message], bool, Any]] = {
            KeyKind.REQUEST: (Request, False, self._on_request),
            KeyKind.STATUS: (Status, False, self._on_status),
            KeyKind.ACK: (DemoAck, False, self._on_ack),
            KeyKind.EDIT_ACK: (EditAck, False, self._on_edit_ack),
            KeyKind.ACT_DONE: (ActionDone, True, self.evaluation.on_action_done),
            KeyKind.ACT_TRUTH: (ActionTruth, True, self.evaluation.on_action_truth),
        }

    @property
    def phase(self) -> str:
        """learning, evaluating or done (teacher_hub.evaluation)."""
        return self.evaluation.phase

    @property
    def all_learned_at(self) -> float | None:
        return self.evaluation.all_learned_at

    # -- wiring -----------------------------------------------------------------------------
    def subscriptions(self) -> list[str]:
        k = self.keys
        return [k.all_robots(s) for s in ("request", "status", "act/done", "ack", "edit/ack")] + [
            k.all_teacher_replies,
            k.clock,
            k.snapshot,
            k.ground_truth,
            k.all_act_truths,
        ]

    def attach(self, on_liveliness: Any) -> None:
        self._handles = [
            self.transport.declare_token(self.keys.hub_token(self.hub_id)),
            self.transport.watch_liveliness(self.keys.all_robot_tokens, on_liveliness),
            self.transport.watch_liveliness(self.keys.all_teacher_tokens, on_liveliness),
        ]

    def recover_requests(self, robot_id: str | None = None, timeout: float = 2.0) -> int:
        """Ask robots for their open requests (a hub that joins late or restarted)."""
        selector = self.keys.request(robot_id) if robot_id else self.keys.all_robots("request")
        replies = self.transport.get(selector, timeout=timeout)
        for key, payload in replies:
            self.handle(key, payload)
        return len(replies)

    def close(self) -> None:
        for h in self._handles:
            h.close()
        self._handles = []

    # -- inputs -----------------------------------------------------------------------------
    def on_liveliness(self, key: str, alive: bool) -> bool:
        """A robot's or an attached teacher's presence changed. Returns True when a robot
        came online (the caller then recovers its requests)."""
        parsed = self.rejections.parse(self.keys, key)
        if parsed is None:
            return False
        if parsed.kind is KeyKind.TEACHER_TOKEN:
            self._on_teacher_presence(key, parsed.owner, alive)
            return False
        if parsed.kind is not KeyKind.ROBOT_TOKEN:
            return False
        view = self.robots.get(parsed.owner)
        if view is None:
            log.warning(
                "unknown robot %s is online; not in scenario %s", parsed.owner, self.scenario.name
            )
            return False
        view.online = alive
        log.info("robot %s %s", parsed.owner, "online" if alive else "offline")
        if not alive and parsed.owner in self.pending:
            self._remove_pending(parsed.owner)
        return alive

    def handle(self, key: str, payload: bytes) -> None:
        parsed = self.rejections.parse(self.keys, key)
        if parsed is None:
            return
        kind = parsed.kind
        if kind is KeyKind.CLOCK:
            env = self.rejections.decode(key, payload, Clock)
            if env is None:
                return
            if env.sender != "world":
                self.rejections.reject(key, f"sender {env.sender!r} is not the world")
            elif not self.clock.accept(env.time):
                self.rejections.reject(key, f"time {env.time!r} is beyond what the clock admits")
            else:
                self._on_clock(env.time, env.body)  # type: ignore[arg-type]
            return
        if kind is KeyKind.SNAPSHOT:
            env = self.rejections.decode(key, payload, WorldSnapshot)
            if env is not None:
                self.evaluation.on_outcomes(env.body.data)  # type: ignore[union-attr]
            return
        if kind is KeyKind.GROUND_TRUTH:
            env = self.rejections.decode(key, payload, GroundTruth)
            if env is not None and env.sender == "world":
                truth = env.body.truth  # type: ignore[union-attr]
                for rid, t in truth.items():
                    if rid in self.robots and isinstance(t, dict):
                        self.truth[rid] = t
                        self.truth_at[rid] = env.time
                        self.robots[rid].remember_truth(env.time, t, TRUTHS_KEPT_BY_HUB)
            elif env is not None:
                self.rejections.reject(key, f"sender {env.sender!r} may not send ground truth")
            return
        if kind is KeyKind.TEACHER_REPLY:
            env = self.rejections.decode(key, payload, TeacherReply)
            if env is None:
                return
            if env.sender != parsed.owner:
                self.rejections.reject(
                    key, f"sender {env.sender!r} may not speak for {parsed.owner}"
                )
                return
            self._on_teacher_reply(key, parsed.owner, env.body)  # type: ignore[arg-type]
            return
        view = self.robots.get(parsed.owner)
        if view is None:
            self.rejections.reject(key, f"robot {parsed.owner!r} is not in the scenario")
            return
        entry = self._robot_keys.get(kind)
        if entry is None:
            return
        expected, from_world, handler = entry
        env = self.rejections.decode(key, payload, expected)
        if env is None:
            return
        if env.sender != ("world" if from_world else parsed.owner):
            self.rejections.reject(key, f"sender {env.sender!r} may not speak for {parsed.owner}")
            return
        wrong = self._misfit(parsed.owner, env.body)
        if wrong:
            self.rejections.reject(key, wrong)
            return
        handler(view, env.body)

    def _misfit(self, rid: str, body: Message) -> str:
        """What does not fit the scenario in a robot's status or request ("" if nothing):
        its state must be that robot's state vector, named as the scenario names it."""
        if not isinstance(body, Status | Request):
            return ""
        if len(body.features) != len(body.state):
            return f"{len(body.features)} feature names but {len(body.state)} values"
        if body.features and body.features != self._state_names[rid]:
            return f"features {clip(str(list(body.features)), 120)} are not {rid}'s state"
        doubted = body.doubted_action if isinstance(body, Request) else ""
        if doubted and doubted not in self.scenario.robot(rid).actions.names:
            return f"doubted action {clip(doubted, 64)!r} is not one of {rid}'s"
        return ""

    def _on_clock(self, time: float, clock: Clock) -> None:
        self.now = max(self.now, time)
        self.world_rejected = clock.rejected
        if self.started_at is None:
            self.started_at = self.now
            self._queue_changed_at = self.now
        self.episode = clock.episode
        self.evaluation.on_clock(self.now, clock.episode)
        self.edits.resend_due()
        self._expire_offers()
        if self.teacher is not None and self.phase != Phase.DONE:
            self.teacher.tick(self)
        self._offer_to_free_seats()
        if self.now >= self._next_teacher_status or (
            self._teacher_status_stale
            and _time.monotonic() - self._teacher_status_wall >= TEACHER_STATUS_MIN_GAP
        ):
            self.publish_teacher_status()

    def _on_request(self, view: RobotView, req: Request) -> None:
        rid = view.robot_id
        current = self.pending.get(rid)
        if req.open:
            if current is not None and current.request_id == req.request_id:
                return  # already known (recovered twice)
            if current is not None:  # a newer request replaces it: its offer ends
                self._release_offer(rid, current.request_id)
            view.requests += 1
            view.asked[clip(req.reason, 32)] += 1
            view.hovering += req.hovering
            self.evaluation.on_request_opened(view)
            view.open_request(req)
            self._set_pending(
                rid,
                PendingRequest(
                    rid,
                    req.request_id,
                    req.opened_at,
                    self.now,
                    req.confidence,
                    view.demos + view.corrections,
                    view.status.autonomy if view.status is not None else 0.0,
                ),
            )
            self._offer_to_free_seats()
        elif current is not None and current.request_id == req.request_id:
            holder, asked = self.offered.get(rid, LOCAL), view.request
            self._remove_pending(rid)
            if req.reason == "withdrawn":
                view.withdrawn += 1
                self.late[(rid, req.request_id)] = (holder, asked)
                while len(self.late) > LATE_KEPT:
                    self.late.popitem(last=False)
            if self.teacher is not None:
                self.teacher.on_request_closed(self, rid, req.request_id)

    def _record(self, kind: str, robot_id: str, **fields: Any) -> None:
        if self.telemetry is not None:
            self.telemetry({"t": self.now, "kind": kind, "robot": robot_id, **fields})

    def _on_status(self, view: RobotView, status: Status) -> None:
        new_decision = status.decision_id not in view.decision_states
        view.status = status
        view.online = True
        view.remember_decision(status)
        if new_decision and status.mode == "autonomous" and status.action:
            view.note_autonomous(status.decision_id, status.action, self.now)
        elif new_decision and status.mode == "taught" and self.teacher is not None:
            self.teacher.on_taught_action(self, view.robot_id, status.action)
        self.evaluation.on_status(view, status, new_decision, self.truth.get(view.robot_id))
        self._record(
            "status",
            view.robot_id,
            mode=status.mode,
            proposed=status.proposed,
            reason=status.reason,
            confidence=status.confidence,
            confidence_threshold=status.confidence_threshold,
            distance=status.distance,
            distance_threshold=status.distance_threshold,
            policy_size=status.policy_size,
            learned=status.learned,
        )

    def _judged(self, view: RobotView, decision_id: int, action: str, right: str | None) -> None:
        if self.teacher is not None:
            self.teacher.on_autonomous_action(self, view.robot_id, decision_id, action, right)

    def _on_ack(self, view: RobotView, ack: DemoAck) -> None:
        sent = self.unacked.pop(ack.demo_id, None)
        note = self._answer_notes.pop(ack.demo_id, None)
        if sent is None:
            return
        if ack.stored and note is not None:
            view.late_answers += note.late
            if note.reason is not None:
                view.as_proposed[note.reason] += note.as_proposed
                view.wrong_stored += note.known_wrong
        if not ack.stored:
            view.refused += 1
            log.warning("robot %s refused %s: %s", view.robot_id, ack.demo_id, ack.error)
            return
        self._record(ack.kind, view.robot_id, action=ack.action, n_demos=ack.n_demos)
        if ack.kind == "request":
            view.demos += 1
        else:
            view.corrections += 1

    def _on_edit_ack(self, view: RobotView, ack: EditAck) -> None:
        if not self.edits.acknowledged(view.robot_id, ack):
            return
        if ack.applied:
            log.info("robot %s: %s of %s applied", view.robot_id, ack.op, ack.demo_id)
            if ack.edit_id in self._repairs:
                self._repairs.remove(ack.edit_id)
                view.wrong_repaired += 1
        else:
            log.warning(
                "robot %s refused to %s %s: %s", view.robot_id, ack.op, ack.demo_id, ack.error
            )
        self._record(f"edit/{ack.op}", view.robot_id, demo_id=ack.demo_id, applied=ack.applied)

    # -- queue ------------------------------------------------------------------------------
    def _set_pending(self, rid: str, req: PendingRequest) -> None:
        self._account_queue()
        self.pending[rid] = req
        self.max_queue = max(self.max_queue, len(self.pending))
        self._queue_changed()

    def _remove_pending(self, rid: str, answered_by: str = "") -> PendingRequest | None:
        """The robot's request leaves the queue: answered by seat ``answered_by``, else
        withdrawn (the robot closed it or left). A teacher it was offered to is told."""
        self._account_queue()
        req = self.pending.pop(rid, None)
        if req is not None:  # answered or withdrawn: the robot stood idle meanwhile
            self.robots[rid].waiting_time += max(0.0, self.now - req.opened_at)
            for seat in self.seats.values():
                seat.passed.discard((rid, req.request_id))
        holder = self.offered.pop(rid, None)
        if holder is not None and holder != LOCAL and req is not None:
            seat = self.seats[holder]
            if holder == answered_by:
                seat.answered(self.now)
                self._close_offer(holder, req.robot_id, req.request_id, "answered", "")
            else:
                seat.close_offer(self.now)
                self._close_offer(holder, req.robot_id, req.request_id, "withdrawn", "")
        self.robots[rid].request = None
        self._queue_changed()
        return req

    def _account_queue(self) -> None:
        self._queue_area += len(self.pending) * (self.now - self._queue_changed_at)
        self._queue_changed_at = self.now

    @property
    def queue(self) -> list[PendingRequest]:
        return sorted(self.pending.values(), key=lambda r: (r.opened_at, r.robot_id))

    @property
    def queue_length(self) -> int:
        """Requests waiting for a teacher, held ones included."""
        return len(self.pending)

    @property
    def local_queue(self) -> list[PendingRequest]:
        """The requests the hub's own frontend may answer: those not offered to a
        teacher attached over the network."""
        return [r for r in self.queue if self.offered.get(r.robot_id, LOCAL) == LOCAL]

    def select(self) -> PendingRequest | None:
        """The request the hub's own frontend serves next (the selection function over
        ``local_queue``); it is held for that frontend until it is answered or withdrawn,
        or the frontend selects again."""
        for rid, holder in list(self.offered.items()):
            if holder == LOCAL:
                del self.offered[rid]
        q = self.local_queue
        chosen = self.selection(q, self.rng) if q else None
        if chosen is not None:
            self.offered[chosen.robot_id] = LOCAL
        return chosen

    # -- teachers attached over the network (teacher_hub.seats) -----------------------------
    def _on_teacher_presence(self, key: str, name: str, alive: bool) -> None:
        seat = self.seats.get(name)
        if alive:
            if seat is None:
                if name == LOCAL or len(self.seats) > MAX_TEACHERS:
                    why = "is the hub's own" if name == LOCAL else f"{MAX_TEACHERS} are attached"
                    self.rejections.reject(key, f"teacher name {name!r} refused: {why}")
                    return
                self.seats[name] = TeacherSeat(name, "client", attached_at=self.now)
            self.seats[name].online = True
            log.info("teacher %s attached", name)
            self._offer_to_free_seats()
            return
        if seat is None or not seat.online:
            return
        seat.online = False
        offer = seat.close_offer(self.now)
        log.info("teacher %s left", name)
        if offer is not None and self.offered.get(offer.robot_id) == name:
            del self.offered[offer.robot_id]
            seat.returned += 1
            log.info("request %d of %s goes back to the queue", offer.request_id, offer.robot_id)
        self._offer_to_free_seats()

    def _offer_to_free_seats(self) -> None:
        """Offer waiting requests to free attached teachers, least busy first, each
        chosen by the selection function among the requests nobody holds."""
        if len(self.seats) == 1 or self.phase == Phase.DONE:
            return
        free = sorted(
            (s for s in self.seats.values() if s.name != LOCAL and s.free),
            key=lambda s: (s.busy_time, s.name),
        )
        for seat in free:
            open_ = [
                r
                for r in self.queue
                if r.robot_id not in self.offered and (r.robot_id, r.request_id) not in seat.passed
            ]
            asked = [r for r in open_ if self._request_of(r.robot_id, r.request_id) is not None]
            if not asked:
                continue
            chosen = self.selection(asked, self.rng)
            self._offer(seat, chosen)

    def _request_of(self, rid: str, request_id: int) -> Request | None:
        req = self.robots[rid].request
        return req if req is not None and req.request_id == request_id else None

    def _offer(self, seat: TeacherSeat, pending: PendingRequest) -> None:
        req = self._request_of(pending.robot_id, pending.request_id)
        assert req is not None
        expires = self.now + self.scenario.teacher.offer_timeout
        seat.offer = Offered(pending.robot_id, pending.request_id, self.now, expires)
        self.offered[pending.robot_id] = seat.name
        waiting = sum(1 for r in self.pending if r not in self.offered)
        offer = Offer(
            pending.robot_id,
            req.request_id,
            req.reason,
            req.features,
            req.state,
            req.actions,
            req.proposed,
            req.confidence,
            req.opened_at,
            expires,
            waiting,
            req.doubted_demo,
            req.doubted_action,
            seat.answer_that_stored(pending.robot_id, req.doubted_demo),
        )
        self.out.send(self.keys.offer(self.hub_id, seat.name), offer, reliable=True)
        self._record("offer", pending.robot_id, teacher=seat.name, request_id=req.request_id)

    def _release_offer(self, rid: str, request_id: int) -> None:
        """Whoever holds robot ``rid``'s request ``request_id`` no longer does (withdrawn)."""
        holder = self.offered.pop(rid, None)
        if holder is not None and holder != LOCAL:
            self.seats[holder].close_offer(self.now)
            self._close_offer(holder, rid, request_id, "withdrawn", "")

    def _close_offer(self, name: str, rid: str, request_id: int, outcome: str, why: str) -> None:
        msg = OfferClosed(rid, request_id, outcome, clip(why, 200))
        self.out.send(self.keys.offer(self.hub_id, name), msg, reliable=True)
        if outcome != "refused":
            self._record(f"offer/{outcome}", rid, teacher=name, request_id=request_id)

    def _expire_offers(self) -> None:
        for seat in self.seats.values():
            offer = seat.offer
            if offer is None or self.now < offer.expires_at:
                continue
            seat.close_offer(self.now)
            seat.expired += 1
            if self.offered.get(offer.robot_id) == seat.name:
                del self.offered[offer.robot_id]
            self._close_offer(seat.name, offer.robot_id, offer.request_id, "expired", "")
            log.info(
                "teacher %s held request %d of %s too long; it goes back to the queue",
                seat.name,
                offer.request_id,
                offer.robot_id,
            )

    def _on_teacher_reply(self, key: str, name: str, reply: TeacherReply) -> None:
        """An attached teacher's answer, pass or correction; a reply the hub does not
        take is refused back to the teacher with the reason (and changes nothing)."""
        seat = self.seats.get(name)
        if seat is None or name == LOCAL or not seat.online:
            self.rejections.reject(key, f"teacher {name!r} is not attached")
            return
        rid, request_id = reply.robot_id, reply.request_id
        why = self._refusal(seat, reply)
        if why:
            seat.refused += 1
            log.warning("refused %s's %s for %s: %s", name, reply.kind, rid, why)
            self._close_offer(name, rid, request_id, "refused", why)
            return
        if reply.kind == "correct":
            self.correct(rid, reply.decision_id, reply.action, seat=name)
        elif reply.kind == "relabel":
            demo_id = seat.answered_demos.pop((rid, request_id))
            self.relabel(rid, demo_id, reply.action, repair=True)
            seat.relabels += 1
        elif reply.kind == "pass":
            seat.close_offer(self.now)
            seat.passes += 1
            seat.passed.add((rid, request_id))
            del self.offered[rid]
            self._close_offer(name, rid, request_id, "passed", "")
            self._offer_to_free_seats()
        else:
            self.demonstrate(rid, request_id, reply.action, reply.seen_at, seat=name)

    def _refusal(self, seat: TeacherSeat, reply: TeacherReply) -> str:
        """Why the hub does not take this reply ("" if it does)."""
        rid = reply.robot_id
        if reply.kind not in ("answer", "pass", "correct", "relabel"):
            return f"kind {clip(reply.kind, 32)!r} is not answer, pass, correct or relabel"
        if rid not in self.robots:
            return f"robot {clip(rid, 64)!r} is not in the scenario"
        if reply.kind != "pass" and reply.action not in self.scenario.robot(rid).actions.names:
            return f"{clip(reply.action, 64)!r} is not one of {rid}'s actions"
        if reply.kind == "correct":
            if not self.corrections_enabled:
                return f"corrections are off ({self.phase})"
            if reply.decision_id in self._corrected[rid]:
                return f"decision {reply.decision_id} of {rid} is already corrected"
            return ""
        if reply.kind == "relabel":
            if (rid, reply.request_id) not in seat.answered_demos:
                return f"request {reply.request_id} of {rid} is not one {seat.name} answered lately"
            return ""
        pending = self.pending.get(rid)
        if reply.kind == "answer" and self.late.get((rid, reply.request_id), ("",))[0] == seat.name:
            return ""  # withdrawn while this teacher held it: a late answer
        if pending is None or pending.request_id != reply.request_id:
            return f"request {reply.request_id} of {rid} is not open (answered or withdrawn)"
        if self.offered.get(rid) != seat.name:
            return f"request {reply.request_id} of {rid} is not offered to {seat.name}"
        return ""

    # -- teacher actions --------------------------------------------------------------------
    def _new_demo_id(self) -> str:
        return f"{self._demo_prefix}-{next(self._demo_seq)}"

    def demonstrate(
        self,
        robot_id: str,
        request_id: int,
        action: str,
        seen_at: float = -1.0,
        known_wrong: bool = False,
        seat: str = LOCAL,
    ) -> str:
        """Answer an open request about the robot's state at sim time ``seen_at`` (when
        the teacher looked; -1: now); returns the demonstration's id, or "" (nothing
        sent) if it is no longer open, or is offered to another teacher than ``seat``.
        ``known_wrong``: a scripted teacher's deliberate mistake, counted once stored."""
        req = self.pending.get(robot_id)
        if req is None or req.request_id != request_id:
            return self._answer_late(robot_id, request_id, action, seen_at, known_wrong, seat)
        if self.offered.get(robot_id, seat) != seat:
            return ""
        demo = Demonstration(self._new_demo_id(), "request", action, request_id, 0, seen_at)
        self._note_answer(demo, self.robots[robot_id].request, known_wrong)
        self.waits.append(self.now - req.opened_at)
        self._send(robot_id, demo)
        self.seats[seat].remember_answer(robot_id, request_id, demo.demo_id)
        if seat == LOCAL:
            self.seats[LOCAL].answers += 1
        self._remove_pending(robot_id, answered_by=seat)
        return demo.demo_id

    def _answer_late(
        self,
        robot_id: str,
        request_id: int,
        action: str,
        seen_at: float,
        known_wrong: bool,
        seat: str,
    ) -> str:
        """Answer a request the robot withdrew while ``seat`` held it (its teacher had
        begun to judge it): the robot stores the pair and executes nothing. "" if
        ``seat`` did not hold it or it has been answered already."""
        holder, asked = self.late.get((robot_id, request_id), ("", None))
        if holder != seat:
            return ""
        del self.late[(robot_id, request_id)]
        demo = Demonstration(self._new_demo_id(), "request", action, request_id, 0, seen_at)
        self._note_answer(demo, asked, known_wrong, late=True)
        self.late_answered += 1
        self._send(robot_id, demo)
        self.seats[seat].remember_answer(robot_id, request_id, demo.demo_id)
        self.seats[seat].answers += 1  # not ``answered``: the seat may hold a new offer
        if seat != LOCAL:  # the teacher hears its late answer went through
            self._close_offer(seat, robot_id, request_id, "answered", "late")
        return demo.demo_id

    def late_request(self, robot_id: str, seat: str = LOCAL) -> Request | None:
        """The robot's newest withdrawn request that ``seat`` held and may still answer
        (a late answer), as the robot sent it."""
        for (rid, _), (holder, asked) in reversed(self.late.items()):
            if rid == robot_id:
                return asked if holder == seat else None
        return None

    def _note_answer(
        self, demo: Demonstration, asked: Request | None, known_wrong: bool, late: bool = False
    ) -> None:
        if asked is not None and asked.request_id == demo.request_id:
            reason = clip(asked.reason, 32)
            note = AnswerNote(reason, demo.action == asked.proposed, known_wrong, late)
        else:
            note = AnswerNote(None, False, False, late)
        self._answer_notes[demo.demo_id] = note

    def correct(self, robot_id: str, decision_id: int, action: str, seat: str = LOCAL) -> bool:
        """Send a correction of an autonomous decision; False (nothing sent) if that
        decision has been corrected already (by any teacher)."""
        if decision_id in self._corrected[robot_id]:
            return False
        self.seats[seat].corrections += 1
        self._corrected[robot_id].append(decision_id)
        self._send(
            robot_id, Demonstration(self._new_demo_id(), "correction", action, 0, decision_id)
        )
        return True

    def forget(self, robot_id: str, demo_id: str) -> str:
        """Ask a robot to forget one stored demonstration; returns the edit's id (its
        result lands in ``edits.results`` once the robot acknowledges)."""
        edit = new_edit("forget", demo_id, prefix=self._demo_prefix)
        self.edits.send(robot_id, edit)
        return edit.edit_id

    def relabel(self, robot_id: str, demo_id: str, action: str, repair: bool = False) -> str:
        """Ask a robot to give one stored demonstration another action; ``repair``: the
        teacher's own known-wrong label, counted per robot once applied."""
        edit = new_edit("relabel", demo_id, action, prefix=self._demo_prefix)
        self.edits.send(robot_id, edit)
        if repair:
            self._repairs.append(edit.edit_id)
        return edit.edit_id

    def _send(self, robot_id: str, demo: Demonstration) -> None:
        self.unacked[demo.demo_id] = demo
        self.out.send(self.keys.demo(robot_id), demo)

    def add_busy(self, seconds: float) -> None:
        self.busy_time += max(0.0, seconds)

    @property
    def corrections_enabled(self) -> bool:
        return self.evaluation.teaching and self.scenario.teacher.corrections

    @property
    def teaching(self) -> bool:
        """Whether the policy may still be changed by a teacher (not evaluating)."""
        return self.evaluation.teaching

    #: the hub's own teacher may relabel stored demonstrations (an attached one its answers)
    can_repair = True

    def doubted_answer(self, robot_id: str, request_id: int) -> str:
        """What the hub's own teacher knows its answers by (the demonstration id) for the
        label that robot's open request ``request_id`` doubts ("" if none)."""
        asked = self.robots[robot_id].request
        if asked is None or asked.request_id != request_id:
            return ""
        return asked.doubted_demo

    # -- telemetry and summary --------------------------------------------------------------
    def elapsed(self) -> float:
        return 0.0 if self.started_at is None else self.now - self.started_at

    def busy_share(self) -> float:
        elapsed = self.elapsed()
        return self.busy_time / elapsed if elapsed > 0 else 0.0

    def _queue_changed(self) -> None:
        """Tell frontends at once, but at most every TEACHER_STATUS_MIN_GAP wall seconds
        (under a burst of requests the status was a quarter of the hub's work); a
        change held back goes out on the next clock tick."""
        self._teacher_status_stale = True
        if _time.monotonic() - self._teacher_status_wall >= TEACHER_STATUS_MIN_GAP:
            self.publish_teacher_status()

    def publish_teacher_status(self, serving: str = "", reliable: bool = False) -> None:
        """Telemetry, dropped under congestion unless ``reliable`` (a hub's last status)."""
        self._next_teacher_status = self.now + 1.0
        self._teacher_status_stale = False
        self._teacher_status_wall = _time.monotonic()
        serving = serving or getattr(self.teacher, "serving_robot", "")
        msg = TeacherStatus(
            self.teacher_kind,
            serving,
            tuple(r.robot_id for r in self.queue),
            self.busy_share(),
            sum(v.demos for v in self.robots.values()),
            sum(v.corrections for v in self.robots.values()),
            self.phase,
            tuple(n for n, seat in self.seats.items() if n != LOCAL and seat.online),
            {rid: name for rid, name in self.offered.items() if name != LOCAL},
        )
        self.out.send(self.keys.teacher(self.hub_id), msg, reliable=reliable)

    def _teacher_figures(self, elapsed: float) -> dict[str, dict[str, Any]]:
        """Per teacher (the hub's own frontend as ``local``); the local seat's busy time
        is what its frontend reported (add_busy)."""
        correct = sum(
            n for v in self.robots.values() for k, n in v.autonomous.items() if k.endswith("/ok")
        )
        labels = sum(s.answers + s.corrections for s in self.seats.values())
        self.seats[LOCAL].kind = self.teacher_kind
        self.seats[LOCAL].busy_time = self.busy_time
        return {
            name: seat.figures(elapsed, correct, labels)
            for name, seat in self.seats.items()
            if name != LOCAL or seat.answers + seat.corrections or self.teacher is not None
        }

    def summary(self) -> dict[str, Any]:
        self._account_queue()
        elapsed = self.elapsed()
        robots = {}
        for rid, v in self.robots.items():
            status = v.status
            robots[rid] = {
                "demonstrations": v.demos,
                "corrections": v.corrections,
                "refused": v.refused,
                "requests": v.requests,
                **self.evaluation.robot_result(v),
                "messages_sent": dict(status.sent) if status else {},
                "rejected": status.rejected if status else 0,
                "robot_reported_demos": status.n_demos if status else 0,
                "robot_reported_corrections": status.n_corrections if status else 0,
                "robot_refused": status.refused if status else 0,
                "requests_by_reason": dict(v.asked),
                "hovering_requests": v.hovering,
                "withdrawn_requests": v.withdrawn,
                "late_answers": v.late_answers,
                "answered_as_proposed": dict(v.as_proposed),
                "wrong_labels_stored": v.wrong_stored,
                "wrong_labels_repaired": v.wrong_repaired,
                "waiting_time": v.waiting_time,
            }
        waits = np.array(self.waits) if self.waits else np.array([math.nan])
        return {
            "scenario": self.scenario.name,
            "session": self.scenario.session,
            "phase": self.phase,
            "sim_time": elapsed,
            "learning_time": (self.all_learned_at - (self.started_at or 0.0))
            if self.all_learned_at is not None
            else None,
            "robots": robots,
            "teacher": {
                "kind": self.teacher_kind,
                "selection": self.scenario.teacher.selection,
                "busy_share": self.busy_share(),
                "requests_answered": len(self.waits) + self.late_answered,
                "late_answers": self.late_answered,
                "wait_mean": float(np.nanmean(waits)) if self.waits else None,
                "wait_p95": float(np.nanpercentile(waits, 95)) if self.waits else None,
                "queue_mean": self._queue_area / elapsed if elapsed > 0 else 0.0,
                "queue_max": self.max_queue,
                "unacknowledged": len(self.unacked),
                "model": self.scenario.teacher.model,
                "wrong_labels": getattr(self.teacher, "wrong_labels", 0),
                "repairs": getattr(self.teacher, "repairs", 0),
                "missed_mistakes": getattr(self.teacher, "missed_mistakes", 0),
            },
            "teachers": self._teacher_figures(elapsed),
            "hub_rejected": self.rejections.count,
            "world_rejected": self.world_rejected,
            "eval_outcomes": self.evaluation.eval_outcomes(),
        }
