"""The scripted teacher's Task 3 rules: what it demonstrates, communication first."""

from __future__ import annotations

import pytest

from world_sim.tasks.ballsort.oracles import task3
from world_sim.tasks.ballsort.world import DEFAULT_RULES

RED = {"R": 220.0, "G": 40.0, "B": 40.0}
NONE = {"R": 0.0, "G": 0.0, "B": 0.0}


def comm_state(me: str, colour: dict, sort_colour: int, **own: float) -> dict[str, float]:
    """A robot's state in the active communication representation (10 features)."""
    mate = "B" if me == "A" else "A"
    state = {"PassCount": 0.0, "Empty": 0.0, "PassCount_sent": 0.0, "Empty_sent": 0.0}
    state.update(own)
    return {
        **colour,
        **state,
        f"{mate}.PassCount": 0.0,
        f"{mate}.Empty": 0.0,
        f"{mate}.SortColor": float(sort_colour),
    }


A, B = 0, 1  # stations


@pytest.mark.parametrize(
    ("robot", "station", "head", "state", "expected"),
    [
        # the colour's passer tells its count when it reaches the threshold...
        ("B", B, "red", comm_state("B", RED, 0, PassCount=10), "SendPassCount"),
        ("B", B, "red", comm_state("B", RED, 0, PassCount=10, PassCount_sent=10), "PassRamp"),
        # ...and when it drops below it again, but never below the threshold
        ("A", A, "blue", comm_state("A", RED, 1, PassCount=0, PassCount_sent=10), "SendPassCount"),
        ("B", B, "blue", comm_state("B", RED, 0, PassCount=4), "PassRamp"),
        # the sorter's own count is its own business; nobody counts in the last phase
        ("A", A, "red", comm_state("A", RED, 0, PassCount=10), "SortLeft"),
        ("B", B, "yellow", comm_state("B", RED, 2, PassCount=10), "SortRight"),
        # Empty: a 1 only once idle, a 0 as soon as it is news
        ("A", A, "red", comm_state("A", RED, 0, Empty=1), "SortLeft"),
        ("A", A, "none", comm_state("A", NONE, 0, Empty=1), "SendEmpty"),
        ("A", A, "red", comm_state("A", RED, 0, Empty=0, Empty_sent=1), "SendEmpty"),
    ],
)
def test_task3_teacher_sends_only_what_the_teammate_will_use(robot, station, head, state, expected):
    truth = {"station": station, "head": head, "unsorted": {"red": 1, "blue": 1}}
    truth["rule"] = DEFAULT_RULES[station]
    assert task3(robot, truth, state) == expected


@pytest.mark.parametrize("blue_still_out", [0, 1])
def test_task3_teacher_moves_the_colour_on_by_what_the_robot_can_sense(blue_still_out):
    """Both counts at the threshold: IncSortColor whether or not a ball of the colour is
    still out, so one state never gets two labels."""
    state = comm_state("B", RED, 1, PassCount=10, PassCount_sent=10)
    state["A.PassCount"] = 10.0
    truth = {"station": B, "head": "red", "unsorted": {"red": 0, "blue": blue_still_out}}
    assert task3("B", truth, state) == "IncSortColor"
    idle = comm_state("B", NONE, 1, Empty=1, Empty_sent=1)
    idle["A.Empty"] = 1.0
    truth = {"station": B, "head": "none", "unsorted": {"red": 0, "blue": blue_still_out}}
    assert task3("B", truth, idle) == "IncSortColor"
    assert task3("A", {**truth, "station": A}, {**idle}) == "Wait"  # not A's colour


def test_task3_shared_state_has_no_sends():
    state = {**RED, "PassCount": 10.0, "Empty": 1.0, "B.PassCount": 10.0, "B.Empty": 1.0}
    state["B.SortColor"] = 0.0
    truth = {"station": A, "head": "red", "unsorted": {"red": 1}}
    assert task3("A", truth, state) == "SortLeft"
