"""Oracles: the task rules the scripted teacher knows, applied to the world's ground truth.

An oracle is ``oracle(robot_id, truth, state) -> action``: ``truth`` is the world's
ground-truth dict for that robot, ``state`` the robot's named feature values. A task
keeps its oracles in its own folder and a scenario names one by import path
(``teacher.oracle = "world_sim.tasks.ballsort.oracles:task1"``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

__all__ = ["Oracle", "acceptable_actions"]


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
