"""The scripted teacher's rules for the ball-sorting tasks (docs/method.md), on the world's
ground truth and the robot's own state. Scenarios name them by import path, e.g.
``teacher.oracle = "world_sim.tasks.ballsort.oracles:task1"``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["PASS_THRESHOLD", "task1", "task2", "task3"]

# Task 1: each station sorts and passes by its rule (the world's ``rule`` in the truth:
# by default A sorts red left, yellow right and passes blue, B sorts blue left, yellow
# right and passes red). Empty queue: wait.


def task1(robot_id: str, truth: Mapping[str, Any], state: Mapping[str, float]) -> str:
    head = truth["head"]
    if head == "none":
        return "Wait"
    return truth["rule"][head]


def _teammate_empty(state: Mapping[str, float]) -> bool:
    """The robot's belief that its teammate's queue is empty (F_t ``<teammate>.Empty``)."""
    return any(v >= 0.5 for k, v in state.items() if k.endswith(".Empty"))


# Task 2: as Task 1, and a robot whose teammate's queue is empty passes it the balls the
# teammate can sort (A passes blue and yellow, B passes red and yellow). "Queue" is the
# balls waiting behind the one a robot holds (the world's Empty sensor): a robot holding
# its last ball sorts it, so a yellow ball is not passed back and forth forever.
_TEAMMATE_SORTS = ({"blue", "yellow"}, {"red", "yellow"})


def task2(robot_id: str, truth: Mapping[str, Any], state: Mapping[str, float]) -> str:
    """Uses the robot's own knowledge of its teammate (F_t), not the teammate's truth: a
    demonstration must be explainable by the state it is recorded with. With active
    communication the teacher first has the robot tell a change of its Empty flag."""
    if "Empty_sent" in state and state["Empty"] != state["Empty_sent"]:
        return "SendEmpty"
    head = truth["head"]
    if head == "none":
        return "Wait"
    station = int(truth["station"])
    more_waiting = state.get("Empty", 1.0) < 0.5
    if more_waiting and _teammate_empty(state) and head in _TEAMMATE_SORTS[station]:
        return "PassRamp"
    return truth["rule"][head]


# Task 3 (ordering): SortColor 0 = red (A sorts, B passes everything), 1 = blue (B sorts,
# A passes), 2 = yellow (both sort right); then both Leave. When both robots have passed
# PASS_THRESHOLD balls in a row, no ball of the current colour is left and that colour's
# sorter increments SortColor. PassCount is capped at the threshold in the scenarios.
PASS_THRESHOLD = 10
_TASK3_SORTER = ({"red": "SortLeft"}, {"blue": "SortLeft"})  # colour phase -> station


def _teammate(state: Mapping[str, float], feature: str, default: float = 0.0) -> float:
    return next((v for k, v in state.items() if k.endswith(f".{feature}")), default)


def _tell_what_the_teammate_needs(
    state: Mapping[str, float], station: int, phase: int, head: str
) -> str | None:
    """Active communication: send a value when the teammate will act on it and does not
    know it yet, not on every change. When every change was taught, robots were asked
    to send on each of the many Empty flips while the queue rotates, and on PassCount
    crossings the teammate never uses; they had not learned at 3600 s.

    - Empty: a 0 as soon as it is news (a robot told "empty" must not Leave), a 1 only
      once the robot is idle (no ball at its head): while it holds a ball, it may still
      pass it on.
    - PassCount: only the colour's passer sends it (the sorter checks both counts), when
      it crosses the threshold either way; nobody counts in the last phase.
    """
    news = "Empty_sent" in state and state["Empty"] != state["Empty_sent"]
    if news and (state["Empty"] < 0.5 or head == "none"):
        return "SendEmpty"
    if (
        "PassCount_sent" in state
        and phase < 2
        and station != phase
        and (state["PassCount"] >= PASS_THRESHOLD) != (state["PassCount_sent"] >= PASS_THRESHOLD)
    ):
        return "SendPassCount"
    return None


def task3(robot_id: str, truth: Mapping[str, Any], state: Mapping[str, float]) -> str:
    """The rules of Task 3 on the head ball's true colour and the robot's own state.

    The colour moves on when both PassCounts say it is done, even if a ball of it is still
    out (a robot's mistaken pass during learning): the teacher answers from what the
    robot can sense, because a label that hangs on something outside the state (that
    ball) gives one state two labels, and the robot, never confident there, would ask
    about it forever. When both queues are empty there is nothing left to examine and
    the colour's sorter moves on at once. Balls left over from an earlier colour are
    sorted in the last phase by the Task 1 rules, so an episode always ends."""
    station = int(truth["station"])
    phase = min(int(_teammate(state, "SortColor")), 2)
    head = truth["head"]
    message = _tell_what_the_teammate_needs(state, station, phase, head)
    if message is not None:
        return message
    mate_empty = _teammate(state, "Empty") >= 0.5
    if head == "none":
        if state.get("Empty", 0.0) < 0.5 or not mate_empty:
            return "Wait"
        if phase == 2:
            return "Leave"
        # both queues empty: nothing is left to examine, the colour's sorter moves on
        return "IncSortColor" if station == phase else "Wait"
    if phase == 2:
        return truth["rule"][head]
    if station != phase:  # not this robot's colour: it passes every ball
        return "PassRamp"
    if head in _TASK3_SORTER[phase]:
        return _TASK3_SORTER[phase][head]
    examined = (
        state.get("PassCount", 0.0) >= PASS_THRESHOLD
        and _teammate(state, "PassCount") >= PASS_THRESHOLD
    )
    return "IncSortColor" if examined else "PassRamp"
