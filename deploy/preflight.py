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
from robot_agent.node import check_learner
from teacher_hub.selection import get_selection
from world_sim.world import create_world, drawing_class

__all__ = ["check_scenario"]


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
        check_learner(robot, f"robots[{i}].learner")
