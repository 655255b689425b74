"""Load everything a launch loads, before anything starts: ``flexmlfd check`` and ``up``.

A scenario that parses can still fail in a child process: a world parameter the world
does not take, a task package or oracle that does not import, more robots than the world
holds, a learner parameter out of range. Each of these raises the same ConfigError here,
naming the scenario field, that the child would raise at start.
"""

from __future__ import annotations

from protocol.errors import ConfigError
from protocol.plugins import load_object
from protocol.scenario import Scenario
from robot_agent.node import check_scenario_learner
from teacher_hub.selection import get_selection
from world_sim.world import create_world, drawing_class

__all__ = ["check_scenario", "undeclared_ranges"]


def check_scenario(sc: Scenario) -> None:
    """Raise ConfigError naming the first field of ``sc`` that a launch would fail on."""
    create_world(sc.world.kind, sc.world.params, sc.robot_ids, sc.seed)
    drawing_class(sc.world.kind)
    if sc.teacher.oracle:
        oracle = load_object(sc.teacher.oracle, "teacher.oracle")
        if not callable(oracle):
            raise ConfigError("teacher.oracle", f"{sc.teacher.oracle!r} is not callable")
    get_selection(sc.teacher.selection)
    for i, robot in enumerate(sc.robots):
        check_scenario_learner(robot, f"robots[{i}].learner")


def undeclared_ranges(sc: Scenario) -> dict[tuple[str, ...], list[str]]:
    """Observed features without a declared range, mapped to the robots that have them.

    They launch all the same, but their readings are bounded only by ±10^6 and the
    learner's distance gate measures them by their spread in the data so far, not by what
    the sensor can read (docs/learner.md).
    """
    missing: dict[tuple[str, ...], list[str]] = {}
    for robot in sc.robots:
        bare = tuple(f for f in robot.features.o if robot.features.range_of(f) is None)
        if bare:
            missing.setdefault(bare, []).append(robot.id)
    return missing
