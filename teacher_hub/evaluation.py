"""Judging, the learning phases and the run's result: an observer of the hub's events.

The hub core queues and routes; it feeds this observer the same events it sees (clock
ticks, statuses, the ends and ground truth of autonomous actions, episode outcomes) and
reads back the phase. The observer sends nothing.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Mapping
from typing import Any

from protocol.messages import ActionDone, ActionTruth, Status
from protocol.scenario import Scenario
from teacher_hub.oracles import Oracle, consult
from teacher_hub.views import PendingJudgment, Phase, RobotView

__all__ = ["Evaluation"]

log = logging.getLogger(__name__)

OUTCOME_WAIT = 5.0  # sim seconds to wait for the world's verdict on the last episode
UNJUDGED_KEPT = 16  # actions awaiting their end, truth or decision state, per robot

#: ``on_judged(view, decision_id, action, right_action)``: an autonomous action was judged
#: (``right_action`` None when there is no oracle); the hub tells its teacher.
Judged = Callable[[RobotView, int, str, "str | None"], None]
Record = Callable[..., None]


class Evaluation:
    """Learning (corrections on) until every robot has learned, then ``eval_episodes``
    whole episodes judged with corrections off, then done. The rest of the episode in
    which the last robot learned is still taught (:attr:`teaching`)."""

    def __init__(
        self,
        scenario: Scenario,
        oracle: Oracle | None,
        robots: Mapping[str, RobotView],
        record: Record,
        on_judged: Judged,
    ) -> None:
        self.scenario = scenario
        self.oracle = oracle
        self.robots = robots
        self._record = record
        self._on_judged = on_judged
        self._communication = {r.id: set(r.actions.c) for r in scenario.robots}
        self.now = 0.0
        self.episode = 0
        self.phase = Phase.LEARNING
        self.all_learned_at: float | None = None
        self.episode_outcomes: dict[int, str] = {}  # episode -> outcome, if the world says
        self._learned_episode = 0
        self._eval_until_episode = 0
        self._evaluated_at: float | None = None  # sim time the last evaluation episode ended

    # -- events ---------------------------------------------------------------------------
    def on_clock(self, now: float, episode: int) -> None:
        self.now = now
        if episode != self.episode:
            self.episode = episode
            if self.phase == Phase.EVALUATING and episode == self._learned_episode + 1:
                for v in self.robots.values():
                    v.sent_at_eval = dict(v.status.sent) if v.status else {}
            if self.phase == Phase.EVALUATING and episode > self._eval_until_episode:
                self._evaluated_at = now
                for v in self.robots.values():
                    v.sent_after_eval = dict(v.status.sent) if v.status else {}
        if self._evaluated_at is not None and self.phase == Phase.EVALUATING:
            self._maybe_done()

    def on_request_opened(self, view: RobotView) -> None:
        if self.phase == Phase.EVALUATING:
            view.eval_requests += 1

    def on_status(
        self,
        view: RobotView,
        status: Status,
        new_decision: bool,
        truth: Mapping[str, Any] | None,
    ) -> None:
        """A status, after the view has taken it in; ``truth`` is the robot's newest."""
        if new_decision:
            self._try_judge(view, status.decision_id)
        if (
            new_decision
            and status.mode == "autonomous"
            and status.action in self._communication[view.robot_id]
            and truth is not None
        ):
            # communication actions never reach the world: judge them as they are sent
            self._judge(view, status.decision_id, status.action, truth, view.state_dict())
        if status.learned and view.learned_at is None:
            view.learned_at = self.now
            log.info("robot %s has learned (t=%.1f)", view.robot_id, self.now)
        if not status.learned and self.phase == Phase.LEARNING:
            view.learned_at = None
        if self.phase == Phase.LEARNING and all(
            v.learned_at is not None for v in self.robots.values()
        ):
            stop = self.scenario.stop
            self.all_learned_at = self.now
            self._learned_episode = self.episode
            self._eval_until_episode = self.episode + stop.eval_episodes
            self.phase = Phase.EVALUATING if stop.eval_episodes else Phase.DONE
            log.info(
                "all robots learned at t=%.1f; evaluating episodes %d..%d",
                self.now,
                self.episode + 1,
                self._eval_until_episode,
            )

    def on_action_done(self, view: RobotView, done: ActionDone) -> None:
        # An action that ran and achieved nothing (not ok) is judged too: it was a decision.
        # One refused at once never ran, and a demonstrated one is the teacher's own.
        if self.oracle is None:
            return
        if done.mode != "autonomous" or not done.ran:
            view.unjudged.pop(done.decision_id, None)
            return
        self._pending(view, done.decision_id).action = done.action
        self._try_judge(view, done.decision_id)

    def on_action_truth(self, view: RobotView, truth: ActionTruth) -> None:
        if self.oracle is None:
            return
        self._pending(view, truth.decision_id).truth = truth.truth
        self._try_judge(view, truth.decision_id)

    def on_outcomes(self, data: Any) -> None:
        """Worlds that judge episodes (beacon homing) list recent outcomes in snapshots."""
        recent = data.get("outcomes", {}).get("recent", []) if isinstance(data, dict) else []
        for record in recent:
            if isinstance(record, dict) and isinstance(record.get("episode"), int):
                self.episode_outcomes[record["episode"]] = str(record.get("outcome", ""))
        if self._evaluated_at is not None and self.phase == Phase.EVALUATING:
            self._maybe_done()

    # -- judging --------------------------------------------------------------------------
    def _pending(self, view: RobotView, decision_id: int) -> PendingJudgment:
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
        """Score an autonomous action against the oracle and tell the hub."""
        right = None
        accepted = None
        if self.oracle is not None and self.phase != Phase.DONE:
            accepted = consult(self.oracle, view.robot_id, truth, state)
        if accepted is not None:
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
        self._on_judged(view, decision_id, action, right)

    @property
    def teaching(self) -> bool:
        """Whether a teacher may still correct: learning, or the rest of the episode in
        which the last robot learned. That rest is not evaluated, and a robot confidently
        wrong there (waiting at a ball it should sort) would never end it uncorrected."""
        return self.phase == Phase.LEARNING or (
            self.phase == Phase.EVALUATING and not self._counts_for_eval()
        )

    def _counts_for_eval(self) -> bool:
        """Evaluation covers whole episodes after the one in which all robots had learned."""
        return self.phase == Phase.EVALUATING and self.episode > self._learned_episode

    def _maybe_done(self) -> None:
        """The last evaluation episode has ended; a world that judges episodes reports its
        outcome in a snapshot that may come after the clock: wait for it, briefly."""
        last = self._eval_until_episode
        judged = not self.episode_outcomes or last in self.episode_outcomes
        assert self._evaluated_at is not None
        if judged or self.now - self._evaluated_at >= OUTCOME_WAIT:
            self.phase = Phase.DONE
            log.info("evaluation done at t=%.1f", self.now)

    # -- the result -----------------------------------------------------------------------
    def robot_result(self, view: RobotView) -> dict[str, Any]:
        """One robot's learning figures for the summary."""
        acc = {}
        for phase in (Phase.LEARNING, Phase.EVALUATING):
            ok, wrong = view.autonomous[f"{phase}/ok"], view.autonomous[f"{phase}/wrong"]
            acc[phase] = {
                "ok": ok,
                "wrong": wrong,
                "accuracy": ok / (ok + wrong) if ok + wrong else None,
            }
        return {
            "eval_requests": view.eval_requests,
            "learned": view.learned_at is not None,
            "learned_at": view.learned_at,
            "autonomous": acc,
            "eval_messages_per_episode": view.eval_messages(self.scenario.stop.eval_episodes),
        }

    def eval_outcomes(self) -> dict[str, int]:
        """How the evaluation episodes ended, for worlds that say (else empty)."""
        if self.all_learned_at is None:
            return {}
        first, last = self._learned_episode + 1, self._eval_until_episode
        return dict(Counter(o for ep, o in self.episode_outcomes.items() if first <= ep <= last))
