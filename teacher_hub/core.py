"""The teacher hub: robots, the queue of pending requests, routing one teacher's answers
and corrections, and the teacher's metrics. Frontends (scripted, terminal UI) drive it
through the same small API (``queue``, ``select``, ``demonstrate``, ``correct``)."""

from __future__ import annotations

import itertools
import logging
import math
import time as _time
import uuid
from collections import Counter, OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from protocol.channel import Outbox, Rejections
from protocol.keys import KeyKind, Keys
from protocol.messages import (
    ActionDone,
    ActionTruth,
    Clock,
    DemoAck,
    Demonstration,
    GroundTruth,
    Request,
    Status,
    TeacherStatus,
    WorldSnapshot,
)
from protocol.scenario import Scenario
from protocol.transport import Closeable, Transport
from teacher_hub.oracles import Oracle, acceptable_actions
from teacher_hub.selection import PendingRequest, Selection

log = logging.getLogger(__name__)

TEACHER_STATUS_MIN_GAP = 0.05  # wall seconds between teacher statuses caused by queue changes
OUTCOME_WAIT = 5.0  # sim seconds to wait for the world's verdict on the last episode
UNJUDGED_KEPT = 16  # actions awaiting their end, truth or decision state, per robot


class Teacher(Protocol):
    """A teacher frontend: the hub calls it on every clock tick and on events."""

    def tick(self, hub: HubCore) -> None: ...

    def on_request_closed(self, hub: HubCore, robot_id: str, request_id: int) -> None: ...

    def on_autonomous_action(
        self, hub: HubCore, robot_id: str, decision_id: int, action: str, right_action: str | None
    ) -> None:
        """An autonomous action was taken (physical: when it ended; communication: when
        it was sent). ``right_action`` is the oracle's answer where the hub has one."""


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
    ) -> None:
        self.scenario = scenario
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
        self._communication = {r.id: set(r.actions.c) for r in scenario.robots}
        self.pending: dict[str, PendingRequest] = {}
        self.truth: dict[str, Mapping[str, Any]] = {}
        self.episode_outcomes: dict[int, str] = {}  # episode -> outcome, if the world says
        self.unacked: dict[str, Demonstration] = {}
        self._demo_seq = itertools.count(1)
        self._demo_prefix = f"{hub_id}-{uuid.uuid4().hex[:8]}"
        # metrics
        self.waits: list[float] = []
        self.busy_time = 0.0
        self._queue_area = 0.0
        self._queue_changed_at = 0.0
        self.max_queue = 0
        self.phase = Phase.LEARNING
        self.all_learned_at: float | None = None
        self._learned_episode = 0
        self._eval_until_episode = 0
        self._evaluated_at: float | None = None  # sim time the last evaluation episode ended
        self._next_teacher_status = 0.0
        self._teacher_status_stale = False
        self._teacher_status_wall = -math.inf
        self._handles: list[Closeable] = []

    # -- wiring -----------------------------------------------------------------------------
    def subscriptions(self) -> list[str]:
        k = self.keys
        return [k.all_robots(s) for s in ("request", "status", "act/done", "ack")] + [
            k.clock,
            k.snapshot,
            k.ground_truth,
            k.all_act_truths,
        ]

    def attach(self, on_liveliness: Any) -> None:
        self._handles = [
            self.transport.declare_token(self.keys.hub_token(self.hub_id)),
            self.transport.watch_liveliness(self.keys.all_robot_tokens, on_liveliness),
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
        """Returns True when a robot came online (the caller then recovers its requests)."""
        parsed = self.rejections.parse(self.keys, key)
        if parsed is None:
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
            if env is not None:
                self._on_clock(env.time, env.body)  # type: ignore[arg-type]
            return
        if kind is KeyKind.SNAPSHOT:
            env = self.rejections.decode(key, payload, WorldSnapshot)
            if env is not None:
                self._note_outcomes(env.body.data)  # type: ignore[union-attr]
            return
        if kind is KeyKind.GROUND_TRUTH:
            env = self.rejections.decode(key, payload, GroundTruth)
            if env is not None and env.sender == "world":
                truth = env.body.truth  # type: ignore[union-attr]
                self.truth.update((r, t) for r, t in truth.items() if r in self.robots)
            elif env is not None:
                self.rejections.reject(key, f"sender {env.sender!r} may not send ground truth")
            return
        view = self.robots.get(parsed.owner)
        if view is None:
            self.rejections.reject(key, f"robot {parsed.owner!r} is not in the scenario")
            return
        expected = {
            KeyKind.REQUEST: Request,
            KeyKind.STATUS: Status,
            KeyKind.ACT_DONE: ActionDone,
            KeyKind.ACT_TRUTH: ActionTruth,
            KeyKind.ACK: DemoAck,
        }.get(kind)
        if expected is None:
            return
        env = self.rejections.decode(key, payload, expected)
        if env is None:
            return
        from_world = kind in (KeyKind.ACT_DONE, KeyKind.ACT_TRUTH)
        sender_ok = env.sender == ("world" if from_world else parsed.owner)
        if not sender_ok:
            self.rejections.reject(key, f"sender {env.sender!r} may not speak for {parsed.owner}")
            return
        body = env.body
        if isinstance(body, Request):
            self._on_request(view, body)
        elif isinstance(body, Status):
            self._on_status(view, body)
        elif isinstance(body, ActionDone):
            self._on_action_done(view, body)
        elif isinstance(body, ActionTruth):
            self._on_action_truth(view, body)
        elif isinstance(body, DemoAck):
            self._on_ack(view, body)

    def _on_clock(self, time: float, clock: Clock) -> None:
        self.now = max(self.now, time)
        self.world_rejected = clock.rejected
        if self.started_at is None:
            self.started_at = self.now
            self._queue_changed_at = self.now
        if clock.episode != self.episode:
            self.episode = clock.episode
            if self.phase == Phase.EVALUATING and self.episode == self._learned_episode + 1:
                for v in self.robots.values():
                    v.sent_at_eval = dict(v.status.sent) if v.status else {}
            if self.phase == Phase.EVALUATING and self.episode > self._eval_until_episode:
                self._evaluated_at = self.now
                for v in self.robots.values():
                    v.sent_after_eval = dict(v.status.sent) if v.status else {}
        if self._evaluated_at is not None and self.phase == Phase.EVALUATING:
            self._maybe_done()
        if self.teacher is not None and self.phase != Phase.DONE:
            self.teacher.tick(self)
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
            view.requests += 1
            if self.phase == Phase.EVALUATING:
                view.eval_requests += 1
            view.request = req
            self._set_pending(
                rid,
                PendingRequest(
                    rid,
                    req.request_id,
                    req.opened_at,
                    self.now,
                    req.confidence,
                    view.demos + view.corrections,
                ),
            )
        elif current is not None and current.request_id == req.request_id:
            self._remove_pending(rid)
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
        if new_decision:
            self._try_judge(view, status.decision_id)
        if (
            new_decision
            and status.mode == "autonomous"
            and status.action in self._communication[view.robot_id]
            and view.robot_id in self.truth
        ):
            # communication actions never reach the world: judge them as they are sent
            self._judge(
                view,
                status.decision_id,
                status.action,
                self.truth[view.robot_id],
                view.state_dict(),
            )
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
        if status.learned and view.learned_at is None:
            view.learned_at = self.now
            log.info("robot %s has learned (t=%.1f)", view.robot_id, self.now)
        if not status.learned and self.phase == Phase.LEARNING:
            view.learned_at = None
        if self.phase == Phase.LEARNING and all(
            v.learned_at is not None for v in self.robots.values()
        ):
            self.all_learned_at = self.now
            self._learned_episode = self.episode
            self._eval_until_episode = self.episode + self.scenario.stop.eval_episodes
            self.phase = Phase.EVALUATING if self.scenario.stop.eval_episodes else Phase.DONE
            log.info(
                "all robots learned at t=%.1f; evaluating episodes %d..%d",
                self.now,
                self.episode + 1,
                self._eval_until_episode,
            )

    def _on_action_done(self, view: RobotView, done: ActionDone) -> None:
        # An action that ran and achieved nothing (not ok) is judged too: it was a decision.
        # One refused at once never ran, and a demonstrated one is the teacher's own.
        if self.oracle is None:
            return
        if done.mode != "autonomous" or not done.ran:
            view.unjudged.pop(done.decision_id, None)
            return
        self._pending_judgment(view, done.decision_id).action = done.action
        self._try_judge(view, done.decision_id)

    def _on_action_truth(self, view: RobotView, truth: ActionTruth) -> None:
        if self.oracle is None:
            return
        self._pending_judgment(view, truth.decision_id).truth = truth.truth
        self._try_judge(view, truth.decision_id)

    def _pending_judgment(self, view: RobotView, decision_id: int) -> PendingJudgment:
        pending = view.unjudged.get(decision_id)
        if pending is None:
            pending = view.unjudged[decision_id] = PendingJudgment()
            while len(view.unjudged) > UNJUDGED_KEPT:
                lost = view.unjudged.popitem(last=False)[0]
                log.warning("robot %s: decision %d incomplete; not judged", view.robot_id, lost)
        return pending

    def _try_judge(self, view: RobotView, decision_id: int) -> None:
        """Judge the action once its end, its truth and its decision's state are all here
        (judged on the decision's own state, never on the one before)."""
        pending = view.unjudged.get(decision_id)
        state = view.decision_states.get(decision_id)
        if pending is None or not pending.action or pending.truth is None or state is None:
            return
        del view.unjudged[decision_id]
        self._judge(view, decision_id, pending.action, pending.truth, state)

    def _judge(
        self,
        view: RobotView,
        decision_id: int,
        action: str,
        truth: Mapping[str, Any],
        state: Mapping[str, float],
    ) -> None:
        """Score an autonomous action against the oracle and let the teacher watch it."""
        right = None
        if self.oracle is not None and self.phase != Phase.DONE:
            accepted = acceptable_actions(self.oracle(view.robot_id, truth, state))
            right = action if action in accepted else accepted[0]
            phase = Phase.EVALUATING if self._counts_for_eval() else Phase.LEARNING
            view.autonomous[f"{phase}/{'ok' if right == action else 'wrong'}"] += 1
            self._record(
                "judged",
                view.robot_id,
                decision_id=decision_id,
                action=action,
                expected=right,
                accepted=list(accepted),
                phase=phase,
                truth=dict(truth),
                state=dict(state),
            )
        view.note_autonomous(decision_id, action, self.now)
        if self.teacher is not None:
            self.teacher.on_autonomous_action(self, view.robot_id, decision_id, action, right)

    def _counts_for_eval(self) -> bool:
        """Evaluation covers whole episodes after the one in which all robots had learned."""
        return self.phase == Phase.EVALUATING and self.episode > self._learned_episode

    def _on_ack(self, view: RobotView, ack: DemoAck) -> None:
        sent = self.unacked.pop(ack.demo_id, None)
        if sent is None:
            return
        if not ack.stored:
            view.refused += 1
            log.warning("robot %s refused %s: %s", view.robot_id, ack.demo_id, ack.error)
            return
        self._record(ack.kind, view.robot_id, action=ack.action, n_demos=ack.n_demos)
        if ack.kind == "request":
            view.demos += 1
        else:
            view.corrections += 1

    # -- queue ------------------------------------------------------------------------------
    def _set_pending(self, rid: str, req: PendingRequest) -> None:
        self._account_queue()
        self.pending[rid] = req
        self.max_queue = max(self.max_queue, len(self.pending))
        self._queue_changed()

    def _remove_pending(self, rid: str) -> PendingRequest | None:
        self._account_queue()
        req = self.pending.pop(rid, None)
        if req is not None:  # answered or withdrawn: the robot stood idle meanwhile
            self.robots[rid].waiting_time += max(0.0, self.now - req.opened_at)
        self.robots[rid].request = None
        self._queue_changed()
        return req

    def _account_queue(self) -> None:
        self._queue_area += len(self.pending) * (self.now - self._queue_changed_at)
        self._queue_changed_at = self.now

    @property
    def queue(self) -> list[PendingRequest]:
        return sorted(self.pending.values(), key=lambda r: (r.opened_at, r.robot_id))

    def select(self) -> PendingRequest | None:
        q = self.queue
        return self.selection(q, self.rng) if q else None

    # -- teacher actions --------------------------------------------------------------------
    def _new_demo_id(self) -> str:
        return f"{self._demo_prefix}-{next(self._demo_seq)}"

    def demonstrate(self, robot_id: str, request_id: int, action: str) -> bool:
        """Answer an open request. False (nothing sent) if it is no longer open."""
        req = self.pending.get(robot_id)
        if req is None or req.request_id != request_id:
            return False
        demo = Demonstration(self._new_demo_id(), "request", action, request_id, 0)
        self.waits.append(self.now - req.opened_at)
        self._send(robot_id, demo)
        self._remove_pending(robot_id)
        return True

    def correct(self, robot_id: str, decision_id: int, action: str) -> None:
        self._send(
            robot_id, Demonstration(self._new_demo_id(), "correction", action, 0, decision_id)
        )

    def _send(self, robot_id: str, demo: Demonstration) -> None:
        self.unacked[demo.demo_id] = demo
        self.out.send(self.keys.demo(robot_id), demo)

    def add_busy(self, seconds: float) -> None:
        self.busy_time += max(0.0, seconds)

    @property
    def corrections_enabled(self) -> bool:
        return self.phase == Phase.LEARNING and self.scenario.teacher.corrections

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

    def publish_teacher_status(self, serving: str = "") -> None:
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
        )
        self.out.send(self.keys.teacher(self.hub_id), msg, reliable=False)

    def summary(self) -> dict[str, Any]:
        self._account_queue()
        elapsed = self.elapsed()
        robots = {}
        for rid, v in self.robots.items():
            acc = {}
            for phase in (Phase.LEARNING, Phase.EVALUATING):
                ok, wrong = v.autonomous[f"{phase}/ok"], v.autonomous[f"{phase}/wrong"]
                acc[phase] = {
                    "ok": ok,
                    "wrong": wrong,
                    "accuracy": ok / (ok + wrong) if ok + wrong else None,
                }
            status = v.status
            robots[rid] = {
                "demonstrations": v.demos,
                "corrections": v.corrections,
                "refused": v.refused,
                "requests": v.requests,
                "eval_requests": v.eval_requests,
                "learned": v.learned_at is not None,
                "learned_at": v.learned_at,
                "autonomous": acc,
                "messages_sent": dict(status.sent) if status else {},
                "eval_messages_per_episode": v.eval_messages(self.scenario.stop.eval_episodes),
                "rejected": status.rejected if status else 0,
                "robot_reported_demos": status.n_demos if status else 0,
                "robot_reported_corrections": status.n_corrections if status else 0,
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
                "requests_answered": len(self.waits),
                "wait_mean": float(np.nanmean(waits)) if self.waits else None,
                "wait_p95": float(np.nanpercentile(waits, 95)) if self.waits else None,
                "queue_mean": self._queue_area / elapsed if elapsed > 0 else 0.0,
                "queue_max": self.max_queue,
                "unacknowledged": len(self.unacked),
            },
            "hub_rejected": self.rejections.count,
            "world_rejected": self.world_rejected,
            "eval_outcomes": self._eval_outcomes(),
        }

    def _note_outcomes(self, data: Any) -> None:
        """Worlds that judge episodes (beacon homing) list recent outcomes in snapshots."""
        recent = data.get("outcomes", {}).get("recent", []) if isinstance(data, dict) else []
        for record in recent:
            if isinstance(record, dict) and isinstance(record.get("episode"), int):
                self.episode_outcomes[record["episode"]] = str(record.get("outcome", ""))
        if self._evaluated_at is not None and self.phase == Phase.EVALUATING:
            self._maybe_done()

    def _maybe_done(self) -> None:
        """The last evaluation episode has ended; a world that judges episodes reports its
        outcome in a snapshot that may come after the clock: wait for it, briefly."""
        last = self._eval_until_episode
        judged = not self.episode_outcomes or last in self.episode_outcomes
        assert self._evaluated_at is not None
        if judged or self.now - self._evaluated_at >= OUTCOME_WAIT:
            self.phase = Phase.DONE
            log.info("evaluation done at t=%.1f", self.now)

    def _eval_outcomes(self) -> dict[str, int]:
        """How the evaluation episodes ended, for worlds that say (else empty)."""
        if self.all_learned_at is None:
            return {}
        first, last = self._learned_episode + 1, self._eval_until_episode
        return dict(Counter(o for ep, o in self.episode_outcomes.items() if first <= ep <= last))
