"""``flexmlfd demos``: a robot's stored demonstrations, read from its SQLite store.

``list`` prints them with the state by feature name; ``check`` lists the rows whose
state violates the scenario's declared feature ranges (exit 1 if there are any), so a
store poisoned before the ranges were declared can be found and repaired offline.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from protocol.errors import ConfigError
from protocol.scenario import Scenario
from robot_agent.store import DemoStore, StoredDemo

__all__ = ["out_of_range", "run"]


def out_of_range(scenario: Scenario, rid: str, demo: StoredDemo) -> list[str]:
    """The features of a stored state outside the robot's declared ranges."""
    spec = scenario.robot(rid).features
    names = scenario.state_names(rid)
    return [f"{n}={v:g}" for n, v in zip(names, demo.state, strict=True) if not spec.admits(n, v)]


def _store(scenario: Scenario, rid: str) -> DemoStore:
    path = scenario.data_path / f"robot-{rid}.sqlite"
    if not Path(path).exists():
        raise ConfigError("robot", f"no store for robot {rid!r} at {path}")
    return DemoStore(path, scenario.state_names(rid))


def run(scenario: Scenario, args: argparse.Namespace) -> int:
    robots = scenario.robot_ids if args.robot == "all" else (args.robot,)
    scenario.robot(robots[0])  # a ConfigError names an unknown robot
    bad = 0
    for rid in robots:
        store = _store(scenario, rid)
        try:
            names = scenario.state_names(rid)
            for i, demo in enumerate(store.all(), 1):
                wrong = out_of_range(scenario, rid, demo)
                bad += bool(wrong)
                if args.action == "list" or wrong:
                    state = " ".join(f"{n}={v:g}" for n, v in zip(names, demo.state, strict=True))
                    note = f"  OUT OF RANGE: {', '.join(wrong)}" if wrong else ""
                    print(
                        f"{rid} #{i} {demo.kind} {demo.action} t={demo.sim_time:.1f} {state}{note}"
                    )
        finally:
            store.close()
    if args.action == "check":
        print(f"{bad} stored demonstration(s) outside the declared ranges")
    return 1 if args.action == "check" and bad else 0
