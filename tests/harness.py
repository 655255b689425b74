"""An in-memory session for unit tests: the real world node, robot cores and hub core on a
MemoryTransport, stepped deterministically on one thread (no network, no sleeps)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol.keys import Keys
from protocol.scenario import Scenario, load_scenario
from protocol.session import SessionConfig
from protocol.transport import Inbox, MemoryBus, MemoryTransport
from robot_agent.background import BackgroundLearner
from robot_agent.core import RobotAgent
from robot_agent.node import RobotConfig, make_learner_factory
from robot_agent.store import DemoStore
from teacher_hub.core import HubCore
from teacher_hub.node import HubConfig, build_hub
from world_sim.node import WorldConfig, WorldNode

TASK1 = Path("world_sim/tasks/ballsort/scenarios/task1.toml")


class SyncLearner(BackgroundLearner):
    """Fits inside ``submit`` so unit tests are deterministic (the real one is threaded)."""

    def submit(self, X, y) -> int:  # type: ignore[override]
        return self.fit_now(X, y)


@dataclass
class Robot:
    agent: RobotAgent
    inbox: Inbox
    store: DemoStore
    learner: BackgroundLearner


@dataclass
class MemorySession:
    scenario: Scenario
    bus: MemoryBus
    world: WorldNode
    robots: dict[str, Robot]
    hub: HubCore | None
    hub_inbox: Inbox = field(default_factory=Inbox)

    def pump(self) -> None:
        """Deliver every queued message until all inboxes are empty."""
        busy = True
        while busy:
            busy = False
            for key, payload in self.world.inbox.drain():
                busy = True
                self.world.handle(key, payload)
            for robot in self.robots.values():
                for key, payload in robot.inbox.drain():
                    busy = True
                    robot.agent.handle(key, payload)
            if self.hub is not None:
                for key, payload in self.hub_inbox.drain():
                    busy = True
                    self.hub.handle(key, payload)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.world.step()
            self.pump()

    def run_until(self, cond: Callable[[], bool], max_sim_time: float) -> bool:
        while not cond():
            if self.world.world.time >= max_sim_time:
                return False
            self.step()
        return True

    def close(self) -> None:
        for robot in self.robots.values():
            robot.agent.close()
            robot.learner.close()
            robot.store.close()
        self.world.close()
        if self.hub is not None:
            self.hub.close()


def memory_session(
    tmp_path: Path, scenario: Scenario | None = None, with_hub: bool = True, **overrides
) -> MemorySession:
    sc = scenario or load_scenario(TASK1, data_dir=str(tmp_path), **overrides)
    bus = MemoryBus()
    net = SessionConfig(session=sc.session)
    world = WorldNode(WorldConfig(sc, net, speed=1.0), MemoryTransport(bus))
    robots = {}
    for rid in sc.robot_ids:
        cfg = RobotConfig(sc, rid, net)
        transport = MemoryTransport(bus)
        store = DemoStore(cfg.database, sc.state_names(rid))
        learner = SyncLearner(make_learner_factory(cfg))
        agent = RobotAgent(
            sc.robot(rid),
            sc.stop,
            Keys(sc.session),
            transport,
            store,
            learner,
            teammates=sc.robot(rid).team(sc.robot_ids),
            learning=sc.learning,
            predecessors=sc.predecessors(rid),
        )
        inbox = Inbox()
        for key in agent.subscriptions():
            transport.subscribe(key, inbox.push)
        agent.attach()
        robots[rid] = Robot(agent, inbox, store, learner)
    session = MemorySession(sc, bus, world, robots, None)
    if with_hub:
        transport = MemoryTransport(bus)
        hub = build_hub(HubConfig(sc, net), transport)
        for key in hub.subscriptions():
            transport.subscribe(key, session.hub_inbox.push)
        hub.attach(lambda key, alive: hub.on_liveliness(key, alive))
        session.hub = hub
    return session


def oracle_accuracy(session: MemorySession) -> dict[str, float]:
    out = {}
    assert session.hub is not None
    for rid, view in session.hub.robots.items():
        ok, wrong = view.autonomous["evaluating/ok"], view.autonomous["evaluating/wrong"]
        out[rid] = ok / (ok + wrong) if ok + wrong else float(np.nan)
    return out
