"""The scripted teacher's rule for beacon homing (docs/method.md §10), the "standard controller".

Scenarios name it as ``teacher.oracle = "world_sim.tasks.beacon.oracle:beacon_homing"``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from world_sim.tasks.beacon.world import BEACON_IDS, NOT_AT_BEACON, OUT_OF_VIEW_DISTANCE

#: How far off a beacon's bearing may be before the robot turns rather than drives. One
#: Left or Right turns turn_rate * action_time = 0.75 rad by default, so a beacon just
#: beyond the tolerance ends up at most 0.75 - 0.45 = 0.30 rad on the other side, inside
#: the tolerance: the robot then drives instead of turning back and forth (the 0.15 rad
#: margin covers the angle noise).
ANGLE_TOLERANCE = 0.45
#: Up to this much beyond the tolerance, driving on is fine too: the teacher demonstrates
#: the turn and does not correct a robot that drives on late (a person would not: the
#: robot re-decides every action and still gets there; measured, the learned policies
#: kept driving on at 0.6-0.8 rad, the edge of the camera's view, long after 100
#: demonstrations, and no episode was ever clean with a 0.15 rad slack). Early turns get
#: much less slack: with 0.3 on both sides, a 0.75 rad turn from 0.43 rad put the beacon
#: at -0.33 rad, where turning back was accepted too, and a policy turned Left, Right,
#: Left, ... for whole episodes without a single action judged wrong.
ANGLE_SLACK = 0.3
#: An early turn, just inside the tolerance, is accepted only this close to it: a turn
#: from there (0.38-0.45 rad) lands the beacon at -0.30 to -0.37 rad, inside the
#: tolerance and outside this band, so no turn back is accepted. The bound is
#: (2 * ANGLE_TOLERANCE - one turn) / 2 = 0.075 rad for the default 0.75 rad turn.
EARLY_TURN_SLACK = 0.07


def beacon_homing(
    robot_id: str, truth: Mapping[str, Any], state: Mapping[str, float]
) -> str | tuple[str, ...]:
    """Drive to a beacon that has room and stop there, from the robot's own state only,
    so every demonstration is explained by the state recorded with it.

    ``state`` holds d1..d3, a1..a3 (the camera; d = 4000 when out of view), mybeacon and
    n1..n3, the number of *other* robots at each beacon as the robot knows from its
    teammates (missing: none known). Only ``truth["m"]``, the most robots a beacon may
    hold, comes from the world. The rules, first match wins:

    1. at beacon i with n_i < m: Stop (stay; with n_i >= m it is over-full, so go on);
    2. of the visible beacons i with n_i < m, take the nearest: bearing above
       ANGLE_TOLERANCE: Left; below -ANGLE_TOLERANCE: Right; else Forward;
    3. no such beacon in view: Search (turn in place to scan).

    Near the tolerance the answer is a pair, the rule's action first: up to ANGLE_SLACK
    beyond it driving on is accepted too, up to EARLY_TURN_SLACK inside it turning is.
    """
    m = int(truth["m"])
    others = {b: state.get(f"n{b}", 0.0) for b in BEACON_IDS}
    mine = round(state["mybeacon"])
    if mine != NOT_AT_BEACON and others[mine] < m:
        return "Stop"
    candidates = [
        (state[f"d{b}"], b)
        for b in BEACON_IDS
        if state[f"d{b}"] < OUT_OF_VIEW_DISTANCE and others[b] < m
    ]
    if not candidates:
        return "Search"
    _, nearest = min(candidates)
    bearing = state[f"a{nearest}"]
    turn = "Left" if bearing > 0 else "Right"
    if abs(bearing) <= ANGLE_TOLERANCE - EARLY_TURN_SLACK:
        return "Forward"
    if abs(bearing) <= ANGLE_TOLERANCE:
        return ("Forward", turn)
    if abs(bearing) <= ANGLE_TOLERANCE + ANGLE_SLACK:
        return (turn, "Forward")
    return turn
