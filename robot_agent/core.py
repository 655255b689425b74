"""One robot's mind: Confident Execution and Corrective Demonstration over a transport.

The core is single-threaded: the process feeds it samples from an Inbox. It never waits
for learning (re-learning runs in a BackgroundLearner) and never blocks in a handler.
Its collaborators each do one thing: the request lifecycle (robot_agent.requests),
group pooling (robot_agent.pooling), learning progress and the offset-start gate
(robot_agent.progress), the state vector (robot_agent.state).
"""

from __future__ import annotations

import logging
import math
import time as _time
from collections import OrderedDict, deque
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np

from protocol.channel import Outbox, Refusals, Rejections
from protocol.clock import SimClock
from protocol.errors import StoreError
from protocol.keys import KeyKind, Keys
from protocol.messages import (
    MAX_ITEMS,
    ActionCommand,
    ActionDone,
    CommMessage,
    DemoAck,
    DemoEdit,
    DemoList,
    Demonstration,
    EditAck,
    Envelope,
    Message,
    Observation,
    PooledDemo,
    SharedUpdate,
    Status,
    clip,
    encode,
)
from protocol.scenario import LearningSpec, RobotSpec, StopSpec
from protocol.transport import Closeable, Transport
from robot_agent.background import BackgroundLearner
from robot_agent.hold import RelearnHold
from robot_agent.policy import Decision, Policy, Reason
from robot_agent.pooling import GroupPool
from robot_agent.progress import LearningProgress, StartGate
from robot_agent.requests import HOVER_AFTER, OpenRequest, RequestLifecycle, is_hovering
from robot_agent.state import StateAssembler
from robot_agent.store import DemoStore, read_history

log = logging.getLogger(__name__)

NO_MODEL = Decision(None, 0.0, None, 1.0, math.inf, 0.0, Reason.NO_DATA)
HEARTBEAT = 1.0  # sim seconds between status messages when nothing changes
MAX_COMM_CHAIN = 3  # communication actions in a row before the robot waits for a new reading
RECENT_STATES = 1024  # states kept by time (100 s at 10 Hz): a late answer finds its state
POLICY_WAIT = 2.0  # wall seconds a decision may wait for the policy that includes a new demo
WORLD_LOST = "world was unreachable while the action ran; abandoned"
RUN_ID_STRIDE = 10**9  # decision and request ids of the store's run r start at (r-1)*stride+1


class Mode(StrEnum):
    HELD = "held"  # offset start: waiting for the robots before it to gain autonomy
    STARTING = "starting"  # no observation yet
    AUTONOMOUS = "autonomous"  # deciding / executing its own decisions
    WAITING = "waiting"  # a demonstration request is open
    TAUGHT = "taught"  # executing a demonstrated action


@dataclass(frozen=True)
class ExecutedDecision:
    """What the robot did at a decision step, kept so a correction can find its state."""

    decision_id: int
    state: tuple[float, ...]
    action: str
    mode: str
    episode: int


class RobotAgent:
    """Confidence-Based Autonomy for one robot (docs/method.md §1-§4)."""

    def __init__(
        self,
        spec: RobotSpec,
        stop: StopSpec,
        keys: Keys,
        transport: Transport,
        store: DemoStore,
        learner: BackgroundLearner,
        teammates: tuple[str, ...] = (),
        history: int = 512,
        learning: LearningSpec | None = None,
        predecessors: tuple[str, ...] = (),
        clock: SimClock | None = None,
        hold_world: bool = False,
    ) -> None:
        """``clock`` guards the world's times (protocol.clock); the default, for in-memory
        tests that step the world as fast as they can, bounds them by MAX_SIM_TIME only.
        ``hold_world``: hold the world's clock while re-learning from a new demonstration
        (:class:`RelearnHold`)."""
        self.spec = spec
        self.rid = spec.id
        self.stop_spec = stop
        self.keys = keys
        self.transport = transport
        self.store = store
        self.learner = learner
        self.teammates = teammates
        self.assembler = StateAssembler(spec, teammates)
        self.features = self.assembler.names
        self.actions = spec.actions.names
        self.physical = set(spec.actions.p)
        self.now = 0.0
        self.out = Outbox(transport, self.rid, lambda: self.now)
        self.rejections = Rejections(f"robot {self.rid}")
        self.refusals = Refusals(f"robot {self.rid}")
        self.clock = clock or SimClock(math.inf)
        self.learning = learning or LearningSpec()
        self.predecessors = predecessors
        self.gate = StartGate(self.rid, self.learning, predecessors)
        self.progress = LearningProgress(stop, self.learning.window)
        self.group = spec.group
        self.pool = (
            GroupPool(self.rid, self.group, keys, self.out, self.features, self.actions)
            if self.group
            else None
        )
        self.mode = Mode.HELD if predecessors else Mode.STARTING
        self.state: np.ndarray | None = None
        self.state_values: tuple[float, ...] = ()
        self.state_time = -math.inf
        self.state_seq = 0
        self.episode = 0
        self.last_decision: Decision = NO_MODEL
        self.decision_state: tuple[float, ...] = ()
        self.decision_policy_size = 0
        self._n_observed = len(spec.features.o)
        self._confident_since: float | None = None
        self._unsure_since: float | None = None
        self._recent_states: deque[tuple[float, tuple[float, ...]]] = deque(maxlen=RECENT_STATES)
        self.last_action = ""
        first_id = (store.begin_run() - 1) * RUN_ID_STRIDE  # ids never repeat across restarts
        self._decision_seq = first_id
        self.requests = RequestLifecycle(
            self.rid, keys, self.out, self.features, self.actions, first_id
        )
        self.acting: ActionCommand | None = None
        self._acting_done_at = -math.inf
        self._acting_since = 0.0  # sim time the action in flight was sent
        self.n_lost_actions = 0  # actions abandoned after action_timeout without completion
        self.history: OrderedDict[int, ExecutedDecision] = OrderedDict()
        self._history_size = history
        self._next_status = 0.0
        self.n_moved_answers = 0  # answers stored but not executed: the state had moved
        self.n_late_answers = 0  # answers to withdrawn requests, stored but not executed
        self._awaited_policy = 0  # generation including the newest demonstration
        self._awaited_since = 0.0
        self.hold = RelearnHold(transport, keys.relearning_token(self.rid), POLICY_WAIT, hold_world)
        learner.notify(self.hold.installed)
        # what each key kind of this robot carries, who may send it, and who handles it
        self._own_keys: dict[KeyKind, tuple[type[Message], Any, Any]] = {
            KeyKind.OBS: (Observation, self._from_world, self._on_observation),
            KeyKind.ACT_DONE: (ActionDone, self._from_world, self._on_action_done),
            KeyKind.DEMO: (Demonstration, self._from_a_hub, self._on_demonstration),
            KeyKind.EDIT: (DemoEdit, self._from_a_hub, self._on_edit),
        }
        self._restore()
        self._handles: list[Closeable] = []

    # -- start-up ---------------------------------------------------------------------------
    def _restore(self) -> None:
        """Reload every stored demonstration and fit synchronously: same policy as before."""
        demos = self._load()
        if demos:
            self.learner.fit_now(np.array(self.X), self.y)
            log.info("robot %s restored %d demonstrations", self.rid, len(demos))

    def _load(self) -> list:
        """The dataset from the store: what it learns from, its counts, its pool."""
        demos = self.store.all()
        self.X = [np.asarray(d.state, dtype=float) for d in demos]
        self.y = [d.action for d in demos]
        self.demo_ids = [d.demo_id for d in demos]  # row by row with X and y
        counts = self.store.counts()
        self.n_demos = counts["request"]
        self.n_corrections = counts["correction"]
        if self.pool is not None:
            self.pool.received = counts.get("pooled", 0)
            self.pool.clear()
            for d in demos:
                if d.kind != "pooled":
                    self.pool.remember(d.demo_id, d.kind, d.action, d.state, self.now)
        return demos

    def attach(self) -> None:
        """Subscribe to this robot's keys and declare its presence."""
        k, r = self.keys, self.rid
        self._handles = [
            self.transport.declare_queryable(k.request(r), self.requests.answer_query),
            self.transport.declare_token(k.robot_token(r)),
            self.transport.declare_queryable(k.demos(r), self.answer_demos_query),
        ]
        if self.pool is not None:
            self._handles.append(
                self.transport.declare_queryable(
                    k.group_pool(self.group, r), self.pool.answer_query
                )
            )

    def subscriptions(self) -> list[str]:
        k, r = self.keys, self.rid
        if not self.teammates:
            mates = []
        elif self.spec.teammates is None:  # the whole fleet: two wildcards, not 2 (N - 1) keys
            mates = [k.all_robots("shared/*"), k.all_robots("comm/*")]
        else:
            mates = [key for m in self.teammates for key in (k.all_shared(m), k.all_comm(m))]
        group = [k.group_demos(self.group)] if self.group else []
        held = [k.status(m) for m in self.predecessors]
        return [k.obs(r), k.act_done(r), k.demo(r), k.edit(r), *mates, *group, *held]

    def fetch_pool(self, timeout: float = 2.0) -> int:
        """A late joiner asks every group member for the demonstrations it pooled;
        returns how many were new to it."""
        if self.pool is None:
            return 0
        replies = self.pool.fetch(self.transport, timeout)
        return sum(self._on_pooled(key, payload) for key, payload in replies)

    # -- compatibility views of the collaborators --------------------------------------------
    @property
    def request(self) -> OpenRequest | None:
        """The open demonstration request, if any."""
        return self.requests.open_request

    @property
    def n_requests(self) -> int:
        return self.requests.count

    @property
    def n_pooled(self) -> int:
        return self.pool.received if self.pool is not None else 0

    @property
    def clean_streak(self) -> int:
        return self.progress.clean_streak

    @property
    def autonomy(self) -> float:
        return self.progress.autonomy

    @property
    def learned(self) -> bool:
        """Learning is complete (robot_agent.progress.LearningProgress)."""
        return self.progress.learned

    # -- inputs -----------------------------------------------------------------------------
    def handle(self, key: str, payload: bytes) -> None:
        """Dispatch one incoming sample; malformed input is rejected and counted."""
        parsed = self.rejections.parse(self.keys, key)
        if parsed is None:
            return
        if parsed.kind in (KeyKind.SHARED, KeyKind.COMM):
            if parsed.owner == self.rid:  # its own updates, heard on the fleet wildcard
                return
            self._on_teammate(key, parsed.kind, parsed.owner, parsed.name, payload)
            return
        if parsed.kind in (KeyKind.GROUP_DEMOS, KeyKind.GROUP_POOL):
            if parsed.owner != self.group:
                self.rejections.reject(key, f"robot {self.rid} is not in group {parsed.owner}")
            else:
                self._on_pooled(key, payload)
            return
        if parsed.kind is KeyKind.STATUS and self.gate.watches(parsed.owner):
            env = self.rejections.decode(key, payload, Status)
            if env is not None:
                self._on_predecessor(parsed.owner, env.body)  # type: ignore[arg-type]
            return
        if parsed.owner != self.rid:
            self.rejections.reject(key, f"key {key} is not for robot {self.rid}")
            return
        entry = self._own_keys.get(parsed.kind)
        if entry is None:
            return
        expected, sender_rule, handler = entry
        env = self.rejections.decode(key, payload, expected)
        if env is None:
            return
        wrong = sender_rule(env)
        if wrong:
            self.rejections.reject(key, wrong)
            return
        handler(env)

    def _from_world(self, env: Envelope) -> str:
        """Observations and action results: from the world, at a time the clock admits
        (protocol.clock); the reason for a refusal, else ""."""
        if env.sender != "world":
            return f"sender {env.sender!r} is not the world"
        if not self.clock.accept(env.time):
            return f"time {env.time!r} is beyond what the clock admits ({self.clock.limit():g})"
        return ""

    def _from_a_hub(self, env: Envelope) -> str:
        """Demonstrations: from a hub, never the world or a robot."""
        if env.sender == "world" or env.sender == self.rid or env.sender in self.teammates:
            return f"sender {env.sender!r} is not a hub"
        return ""

    def _on_teammate(self, key: str, kind: KeyKind, mate: str, name: str, payload: bytes) -> None:
        """Shared-state updates and communication from teammates land in F_t."""
        expect = SharedUpdate if kind is KeyKind.SHARED else CommMessage
        env = self.rejections.decode(key, payload, expect)
        if env is None:
            return
        body = env.body
        if env.sender != mate:
            self.rejections.reject(key, f"sender {env.sender!r} may not speak for {mate!r}")
            return
        if isinstance(body, SharedUpdate):
            if body.feature != name:
                self.rejections.reject(key, f"feature {body.feature!r} sent on key of {name!r}")
                return
            values = {body.feature: body.value}
        else:
            assert isinstance(body, CommMessage)
            values = dict(body.values)
        wild = [f for f, v in values.items() if not self.spec.features.admits(f, v)]
        if wild:
            self.rejections.reject(key, f"from {mate}: {wild} outside their ranges")
            return
        unknown = [f for f in values if not self.assembler.accepts(mate, f)]
        if unknown:  # refuse the whole message: a state is never half updated
            who = (
                "not a teammate" if mate not in self.teammates else f"unknown feature(s) {unknown}"
            )
            self.rejections.reject(key, f"from {mate}: {who}")
            return
        if isinstance(body, CommMessage) and body.episode < self.episode:  # an episode left
            log.info(
                "robot %s: %s from %s was told in episode %d, this is %d: ignored",
                self.rid,
                body.action,
                mate,
                body.episode,
                self.episode,
            )
            return
        told_in = body.episode if isinstance(body, CommMessage) else None
        self.assembler.receive(mate, values, told_in=told_in)
        self._refresh_state()

    def _on_predecessor(self, rid: str, status: Status) -> None:
        """Offset start: begin once every earlier robot has partial autonomy."""
        if self.gate.report(rid, status.autonomy):
            self.mode = Mode.STARTING
            self.publish_status()

    def _on_pooled(self, key: str, payload: bytes) -> bool:
        """A group member's demonstration: learn from it as from one's own (True if new)."""
        env = self.rejections.decode(key, payload, PooledDemo)
        if env is None or self.pool is None:
            return False
        d = env.body
        assert isinstance(d, PooledDemo)
        if not self.pool.accept(key, env.sender, d, self.rejections):
            return False
        try:
            new = self.store.add(
                d.demo_id, "pooled", d.action, d.state, self.now, 0, d.origin, self.episode
            )
        except StoreError as exc:
            log.error("robot %s: %s", self.rid, exc)
            return False
        if new:
            self.X.append(np.asarray(d.state, dtype=float))
            self.y.append(d.action)
            self.demo_ids.append(d.demo_id)
            self.pool.received += 1
            self.learner.submit(np.array(self.X), list(self.y))
        return new

    def _refresh_state(self) -> None:
        if self.assembler.sensors or not self.assembler.sensor_features:
            values = self.assembler.values_now()
            self.state = np.array(values, dtype=float)
            self.state_values = values  # the same, as the tuple messages and records hold
            self._recent_states.append((self.now, values))

    def _state_at(self, time: float) -> tuple[float, ...] | None:
        """The robot's most recent state as of ``time`` (None: older than every state
        kept): an answer labels the state the teacher judged, not the one at its arrival."""
        for at, state in reversed(self._recent_states):
            if at <= time:
                return state
        return None

    def _share_changes(self) -> None:
        for feature, value in self.assembler.shared_changes().items():
            self.out.send(self.keys.shared(self.rid, feature), SharedUpdate(feature, value))

    def _on_observation(self, env: Envelope) -> None:
        time, seq, obs = env.time, env.seq, env.body
        assert isinstance(obs, Observation)
        missing = [f for f in self.assembler.sensor_features if f not in obs.values]
        if missing:
            self.rejections.reject(self.keys.obs(self.rid), f"observation lacks {missing}")
            return
        features = self.spec.features
        wild = [f for f in self.assembler.sensor_features if not features.admits(f, obs.values[f])]
        if wild:  # never reaches the state, the learner or the store
            self.rejections.reject(self.keys.obs(self.rid), f"{wild} outside their ranges")
            return
        self.now = max(self.now, time)
        if obs.episode != self.episode:
            self._on_new_episode(obs.episode)
        self.assembler.set_sensors(obs.values)
        self._share_changes()
        self._refresh_state()
        self.state_time = time
        self.state_seq = seq
        if self.mode is Mode.HELD:
            self._maybe_heartbeat()
            return
        if self.acting is not None and self.now - self._acting_since > self.spec.action_timeout:
            self.n_lost_actions += 1
            self.abandon_action(f"no completion within {self.spec.action_timeout:g} s")
            self._maybe_heartbeat()  # it decided afresh on this observation
            return
        if self.acting is None and time >= self._acting_done_at and self._policy_ready():
            self._decide()
        self._maybe_heartbeat()

    def _policy_ready(self) -> bool:
        """False while the re-learn that includes the newest demonstration is running.

        At real time a re-learn ends long before the demonstrated action does; faster
        than real time it may not, and deciding on the stale policy would ask again for
        what was just shown. Waiting (bounded in wall time) keeps results independent of
        machine speed; the control loop keeps sensing meanwhile.
        """
        if self.learner.generation >= self._awaited_policy:
            return True
        self.hold.expire()
        return _time.monotonic() - self._awaited_since > POLICY_WAIT

    def _await_policy(self) -> None:
        """Re-learn on the data as it is now; decisions (and the world's clock, if held)
        wait for that policy."""
        self._awaited_policy = self.learner.submit(np.array(self.X), list(self.y))
        self._awaited_since = _time.monotonic()
        self.hold.hold(self._awaited_policy)

    def _on_action_done(self, env: Envelope) -> None:
        time, done = env.time, env.body
        assert isinstance(done, ActionDone)
        self.now = max(self.now, time)
        if self.acting is None or done.decision_id != self.acting.decision_id:
            return
        if done.ok:
            # Counted once done: an action that did not happen (refused, or nothing to
            # act on) must not move a derived count (a PassCount reset by a sort of no ball
            # kept a Task 3 colour from ever being done).
            if self.assembler.on_physical_action(done.action):  # else the state is as it was
                self._share_changes()
                self._refresh_state()
        elif done.ran:  # it ran its time with nothing to act on: a wrong decision
            log.info("robot %s: %s did not happen: %s", self.rid, done.action, done.error)
        else:
            log.warning("robot %s: world refused %s: %s", self.rid, done.action, done.error)
        self._action_ended(time)

    def _action_ended(self, time: float, *, state_is_current: bool = True) -> None:
        """The action in flight is over (done, refused or abandoned): decide again, at
        once if the newest observation is current and was taken after the action."""
        assert self.acting is not None
        decided_on = self.acting.obs_seq
        self.acting = None
        self._acting_done_at = time  # decide on an observation taken after the action
        self.mode = Mode.AUTONOMOUS
        # The world's observation at the action's end may arrive before its act/done
        # (two publishers, no order between them): decide on it now, not one period late.
        # Never on the observation the action was chosen on (a refusal at once would loop).
        fresh = state_is_current and self.state_seq > decided_on and self.state_time >= time
        if self.state is not None and fresh and self._policy_ready():
            self._decide()
            self._maybe_heartbeat()

    def abandon_action(self, reason: str) -> bool:
        """End the action in flight as not done after ``action_timeout`` (its completion
        will never come) and decide on the current observation; False if none."""
        return self._abandon(reason, state_is_current=True)

    def _abandon(self, reason: str, *, state_is_current: bool) -> bool:
        cmd = self.acting
        if cmd is None:
            return False
        log.warning(
            "robot %s abandoned %s (decision %d): %s", self.rid, cmd.action, cmd.decision_id, reason
        )
        self._action_ended(self.now, state_is_current=state_is_current)
        return True

    def on_world_back(self) -> None:
        """The world is reachable again after an absence; what referred to it is over.

        The action in flight is abandoned (its command or completion was lost) and the
        open request withdrawn (a restarted world starts a new episode: an answer chosen
        on the old world's truth must not be stored with the new one's state). The
        newest observation is the old world's, so the robot decides on the next one.
        """
        if self._abandon(WORLD_LOST, state_is_current=False):
            log.warning("robot %s abandoned its action in flight", self.rid)
        if self.request is not None:
            request_id = self.request.request_id
            self._close_request("withdrawn")
            self.publish_status()
            log.warning(
                "robot %s withdrew request %d; it asks again if unsure", self.rid, request_id
            )

    def _on_new_episode(self, episode: int) -> None:
        self.progress.end_episode(self.episode, request_open=self.request is not None)
        self.episode = episode
        self.assembler.reset_episode(episode)

    # -- Confident Execution ----------------------------------------------------------------
    def _decide(self) -> None:
        """Decide on the current state; communication actions take no time, so after one
        the robot decides again at once (at most MAX_COMM_CHAIN times in a row)."""
        for _ in range(MAX_COMM_CHAIN + 1):
            if not self._decide_once():
                return

    def _decide_once(self) -> bool:
        """One decision; True if it was a communication action (decide again)."""
        assert self.state is not None
        model = self.learner.current
        decision = model.decide(self.state) if model is not None else NO_MODEL
        if (
            decision.autonomous
            and decision.action not in self.physical
            and self.assembler.nothing_new(decision.action)
        ):
            # A send takes no time and leaves this state as it was: acted on, a wrong
            # one repeats at every reading until the teacher finds time to correct it.
            # The policy cannot be right here, so the robot asks what to do instead.
            decision = replace(decision, reason=Reason.NOTHING_NEW)
        state = self.state_values
        changed = (decision.action, decision.reason, state[self._n_observed :]) != (
            self.last_decision.action,
            self.last_decision.reason,
            self.decision_state[self._n_observed :],
        )
        self.last_decision = decision
        self.decision_state = state
        self.decision_policy_size = model.n_samples if model is not None else 0
        communicated = False
        if not decision.autonomous:
            self._confident_since = None
            if self._unsure_since is None:
                self._unsure_since = self.now
        else:
            self._unsure_since = None
            if self._confident_since is None:
                self._confident_since = self.now
        if decision.autonomous and self._may_withdraw():
            assert decision.action is not None
            if self.request is not None:
                self._close_request("withdrawn")
            self.progress.autonomous_decision()
            communicated = self._execute(decision.action, "autonomous")
        elif self.request is None and not decision.autonomous and self._may_ask():
            self._open_request(decision)
        if changed or self.acting is not None or communicated:
            self.publish_status()
        return communicated

    def _may_withdraw(self) -> bool:
        """A waiting robot withdraws its request only once it has been confident for
        ``withdraw_after`` seconds: a single lucky reading of a noisy borderline state
        would otherwise withdraw every request before the teacher can answer it."""
        if self.request is None or self._confident_since is None:
            return True
        return self.now - self._confident_since >= self.spec.withdraw_after

    def _may_ask(self) -> bool:
        """An unsure robot stops at once but asks only once it has been unsure for
        ``ask_after`` seconds: a reading taken while the world is in flux (a teammate's
        update on its way, a ball settling) has passed by the time the teacher answers,
        the answer is recorded with the settled state, and the passing one is never
        labelled, so the robot would ask on it again in every episode."""
        assert self._unsure_since is not None
        return self.now - self._unsure_since >= self.spec.ask_after

    def _execute(self, action: str, mode: str) -> bool:
        """Execute an action; True if it was a communication action (already done)."""
        self._decision_seq += 1
        self._unsure_since = None
        assert self.state is not None
        record = ExecutedDecision(self._decision_seq, self.state_values, action, mode, self.episode)
        self.history[record.decision_id] = record
        self.progress.executed(mode == "autonomous")
        while len(self.history) > self._history_size:
            self.history.popitem(last=False)
        self.last_action = action
        self.mode = Mode.AUTONOMOUS if mode == "autonomous" else Mode.TAUGHT
        if action not in self.physical:
            values = self.assembler.communicate(action)
            self.out.send(
                self.keys.comm(self.rid, action), CommMessage(action, values, self.episode)
            )
            self._share_changes()  # a common value or a reset count may be shared too
            self._refresh_state()
            return True
        self.acting = ActionCommand(action, record.decision_id, mode, self.state_seq)
        self._acting_since = self.now
        self.out.send(self.keys.act(self.rid), self.acting)
        return False

    def _open_request(self, decision: Decision) -> None:
        assert self.state is not None
        self.progress.request_opened()
        model = self.learner.current
        around = model.neighbour_labels(self.state, HOVER_AFTER) if model is not None else []
        doubted = ("", "")
        if decision.reason is Reason.DOUBTED_LABEL and model is not None:
            doubted = self._doubted_demo(model)
        self.requests.open(
            decision,
            self.state,
            self.now,
            episode=self.episode,
            hovering=is_hovering(around),
            doubted=doubted,
        )
        self.mode = Mode.WAITING

    def _doubted_demo(self, model: Policy) -> tuple[str, str]:
        """The stored demonstration a doubted_label decision at the current state is about:
        (its id, its action), or ("", "") if it is no longer stored (forgotten since the
        policy was fitted). Found by its exact state and label: rows shift on a forget."""
        near = model.doubted_near(self.state)
        if near is None:
            return "", ""
        point, action = near
        same = (np.asarray(self.X) / model.distance_scale == point).all(axis=1)
        rows = np.flatnonzero(same & (np.asarray(self.y) == action))
        return (self.demo_ids[int(rows[0])], action) if len(rows) else ("", "")

    def withdraw_request(self) -> None:
        """Withdraw the open request (the robot asks again if it is still unsure)."""
        if self.request is not None:
            self._close_request("withdrawn")

    def _close_request(self, reason: str) -> None:
        assert self.state is not None
        self.requests.close(reason, self.last_decision, self.state, self.now)
        self.mode = Mode.AUTONOMOUS

    # -- demonstrations ---------------------------------------------------------------------
    def _on_demonstration(self, env: Envelope) -> None:
        demo = env.body
        assert isinstance(demo, Demonstration)
        if demo.action not in self.actions:
            self._ack(demo, False, f"unknown action {demo.action!r}", ())
            return
        if demo.kind == "request":
            self._on_requested_demo(env)
        elif demo.kind == "correction":
            self._on_correction(demo, env.sender)
        else:
            self._ack(demo, False, f"unknown demonstration kind {demo.kind!r}", ())

    def _store(
        self,
        demo: Demonstration,
        state: tuple[float, ...],
        decision_id: int,
        sender: str,
        episode: int,
    ) -> bool:
        """Store durably, then learn; False (and a refusal ack) if the store failed."""
        try:
            new = self.store.add(
                demo.demo_id, demo.kind, demo.action, state, self.now, decision_id, sender, episode
            )
        except StoreError as exc:
            log.error("robot %s: %s", self.rid, exc)
            self._ack(demo, False, str(exc), state)
            return False
        if new:
            self.X.append(np.asarray(state, dtype=float))
            self.y.append(demo.action)
            self.demo_ids.append(demo.demo_id)
            if demo.kind == "request":
                self.n_demos += 1
            else:
                self.n_corrections += 1
            self._await_policy()
            if self.pool is not None:
                self.pool.publish(
                    self.pool.remember(demo.demo_id, demo.kind, demo.action, state, self.now)
                )
        self._ack(demo, True, "", state)
        return new

    def _on_requested_demo(self, env: Envelope) -> None:
        sent_at, demo = env.time, env.body
        assert isinstance(demo, Demonstration)
        if demo.demo_id in self.store:  # a resend: acknowledge again, nothing else
            self._ack(demo, True, "", ())
            return
        if not self.requests.is_open(demo.request_id):
            self._on_late_answer(env)
            return
        assert self.state is not None and self.request is not None
        labelled = self._judged_state(self.request, demo, sent_at)
        if labelled is None:
            return
        if self._store(demo, labelled, self._decision_seq + 1, env.sender, self.episode):
            self._close_request("answered")
            if self._moved_since(labelled):
                # stored as given, but not executed blindly: the robot decides afresh on
                # its current state (it may ask again) once the new policy is in
                self.mode = Mode.AUTONOMOUS
                self.n_moved_answers += 1
            else:
                self._execute(demo.action, "demonstrated")
            self.publish_status()  # a demonstrated communication action: the next
            # observation brings the next decision, once the new policy is in

    def _judged_state(
        self, request: OpenRequest, demo: Demonstration, sent_at: float
    ) -> tuple[float, ...] | None:
        """The state the teacher judged: the request's own if it was judged before the
        request opened or as it opened, else the state the robot had at ``demo.seen_at``
        (-1: when the answer was sent). None, the answer refused, if that is no longer
        known."""
        seen = demo.seen_at if demo.seen_at >= 0 else sent_at
        state = request.state if seen <= request.opened_at else self._state_at(seen)
        if state is None:
            self._ack(demo, False, f"the state at t={seen:g} is no longer known", ())
        return state

    def _on_late_answer(self, env: Envelope) -> None:
        """An answer to a request withdrawn while the teacher was judging it: the pair it
        names is stored and learned from, but nothing is executed (the robot has acted
        on its own since) and the request it may have open now stays open."""
        demo = env.body
        assert isinstance(demo, Demonstration)
        request = self.requests.take_withdrawn(demo.request_id)
        if request is None:
            self._ack(demo, False, f"request {demo.request_id} is not open", ())
            return
        labelled = self._judged_state(request, demo, env.time)
        if labelled is None:
            return
        if self._store(demo, labelled, 0, env.sender, request.episode):
            self.n_late_answers += 1
            self.publish_status()

    def _moved_since(self, labelled: tuple[float, ...]) -> bool:
        """Whether the robot's state has moved beyond ``answer_tolerance`` since the
        state a teacher labelled."""
        assert self.state is not None
        tol, features = self.spec.answer_tolerance, self.spec.features
        now = self.state.tolist()
        return any(
            features.moved(name, before, after, tol)
            for name, before, after in zip(self.features, labelled, now, strict=True)
        )

    def _on_correction(self, demo: Demonstration, sender: str) -> None:
        record = self.history.get(demo.decision_id)
        if record is None or record.mode != "autonomous":
            self._ack(demo, False, f"no autonomous decision {demo.decision_id} to correct", ())
            return
        if self._store(demo, record.state, record.decision_id, sender, record.episode):
            self.progress.corrected(record.episode, self.episode)
            self.publish_status()

    def _ack(self, demo: Demonstration, stored: bool, error: str, state: tuple[float, ...]) -> None:
        error = clip(error)  # it may quote what was sent
        if not stored:
            self.refusals.refuse(f"demonstration {clip(demo.demo_id, 64)}", error)
        ack = DemoAck(demo.demo_id, demo.kind, stored, error, demo.action, state, len(self.y))
        self.out.send(self.keys.ack(self.rid), ack)

    # -- review and repair -------------------------------------------------------------------
    def _on_edit(self, env: Envelope) -> None:
        """Forget or relabel a stored demonstration: commit, refit, then acknowledge."""
        edit = env.body
        assert isinstance(edit, DemoEdit)
        if edit.op == "relabel" and edit.action not in self.actions:
            self._edit_ack(edit, False, f"unknown action {edit.action!r}", "")
            return
        try:
            result = self.store.edit(
                edit.edit_id, edit.op, edit.demo_id, edit.action, self.now, env.sender
            )
        except StoreError as exc:
            log.error("robot %s: %s", self.rid, exc)
            self._edit_ack(edit, False, str(exc), "")
            return
        if result.new:
            log.info("robot %s: %s %s (edit %s)", self.rid, edit.op, edit.demo_id, edit.edit_id)
            self._load()
            if self.y:
                self._await_policy()
            else:
                self.learner.clear()
            self.publish_status()
        self._edit_ack(edit, result.applied, result.error, result.action)

    def _edit_ack(self, edit: DemoEdit, applied: bool, error: str, action: str) -> None:
        error = clip(error)
        if not applied:
            self.refusals.refuse(f"edit {clip(edit.edit_id, 64)}", error)
        ack = EditAck(edit.edit_id, edit.op, edit.demo_id, applied, error, action, len(self.y))
        self.out.send(self.keys.edit_ack(self.rid), ack)

    def answer_demos_query(self, selector: str) -> list[tuple[str, bytes]]:
        """One page of the stored demonstrations (``?after=SEQ``), read on a connection of
        its own (this runs on zenoh's thread while the core writes)."""
        after = _selector_int(selector, "after")
        limit = max(1, MAX_ITEMS // max(1, len(self.features)))
        rows = read_history(self.store.path, after, limit + 1)
        page, more = rows[:limit], len(rows) > limit
        msg = DemoList(
            features=self.features,
            seq=tuple(d.seq for d in page),
            demo_id=tuple(d.demo_id for d in page),
            kind=tuple(d.kind for d in page),
            action=tuple(d.action for d in page),
            teacher=tuple(d.teacher for d in page),
            sim_time=tuple(d.sim_time for d in page),
            state=tuple(v for d in page for v in d.state),
            edited=tuple(d.edited for d in page),
            more=more,
        )
        return [(self.keys.demos(self.rid), encode(msg, self.rid, 0, self.now))]

    # -- telemetry --------------------------------------------------------------------------
    def _maybe_heartbeat(self) -> None:
        if self.now >= self._next_status:
            self.publish_status()

    def publish_status(self) -> None:
        self._next_status = self.now + HEARTBEAT
        d = self.last_decision
        state = self.decision_state
        msg = Status(
            mode=self.mode.value,
            features=self.features if state else (),
            state=state,
            proposed=d.action or "",
            action=self.last_action,
            decision_id=self._decision_seq,
            policy_size=self.decision_policy_size,
            reason=d.reason.value,
            confidence=_finite(d.confidence),
            confidence_threshold=_finite(d.confidence_threshold),
            distance=_finite(d.distance),
            distance_threshold=_finite(d.distance_threshold),
            episode=self.episode,
            n_demos=self.n_demos,
            n_corrections=self.n_corrections,
            n_requests=self.n_requests,
            clean_episodes=self.clean_streak,
            learned=self.learned,
            sent=dict(self.out.sent) | {"status": self.out.sent["status"] + 1},
            rejected=self.rejections.count,
            autonomy=self.autonomy,
            refused=self.refusals.count,
        )
        self.out.send(self.keys.status(self.rid), msg, reliable=False)

    def close(self) -> None:
        for h in self._handles:
            h.close()
        self._handles = []
        self.hold.close()


def _selector_int(selector: str, name: str) -> int:
    """A non-negative integer parameter of a zenoh selector (``key?name=3``); 0 if absent
    or not one."""
    _, _, params = selector.partition("?")
    for part in params.split(";"):
        key, _, value = part.partition("=")
        if key == name and value.isdigit():
            return int(value)
    return 0


def _finite(x: float) -> float:
    """Telemetry carries finite floats only; infinity (no data) is sent as -1."""
    return float(x) if math.isfinite(x) else -1.0
