"""Oracles: the task rules the scripted teacher knows, applied to the world's ground truth.

An oracle is ``oracle(robot_id, truth, state) -> action``: ``truth`` is the world's
ground-truth dict for that robot, ``state`` the robot's named feature values. A task
keeps its oracles in its own folder and a scenario names one by import path
(``teacher.oracle = "world_sim.tasks.ballsort.oracles:task1"``).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any, Protocol

__all__ = ["Oracle", "acceptable_actions", "consult"]

log = logging.getLogger(__name__)
_failures = 0


class Oracle(Protocol):
    """The task's rules. Returns the action to demonstrate, or a tuple of actions that
    are all acceptable there, the one to demonstrate first: a teacher does not correct
    a choice it finds just as good (e.g. driving on at a bearing near the turn limit)."""

    def __call__(
        self, robot_id: str, truth: Mapping[str, Any], state: Mapping[str, float]
    ) -> str | tuple[str, ...]: ...


def acceptable_actions(answer: str | tuple[str, ...]) -> tuple[str, ...]:
    """An oracle's answer as the actions it accepts, the one it demonstrates first."""
    return (answer,) if isinstance(answer, str) else tuple(answer)


def consult(
    oracle: Oracle, robot_id: str, truth: Mapping[str, Any], state: Mapping[str, float]
) -> tuple[str, ...] | None:
    """The actions ``oracle`` accepts, or None when it cannot judge: the truth arrives over
    the network and a task's rules need not survive every map (logged, rate-limited)."""
    global _failures
    try:
        return acceptable_actions(oracle(robot_id, truth, state))
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        _failures += 1
        if _failures <= 10 or _failures % 100 == 0:
            log.warning("oracle cannot judge %s (#%d): %r", robot_id, _failures, exc)
        return None
