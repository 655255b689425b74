"""The robot process: a RobotAgent on a zenoh session, fed from an inbox on one thread.

The process also watches the world's liveliness token (``world/alive``). An action
command, or the world's report that it finished, sent while the world was unreachable
(killed and restarted, partitioned away, the router down) is lost, and a robot waiting
for it would wait forever. So when the world comes back after an absence, an action
still in flight is abandoned as refused by the world ("world was unreachable"), an open
request is withdrawn (the state it showed may be gone: a restarted world starts a new
episode, and an answer chosen on the old world's truth must not be recorded with the new
world's state), and the robot decides afresh on the next observation (docs/faults.md).
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.clock import SimClock
from protocol.errors import ConfigError
from protocol.keys import Keys
from protocol.scenario import RobotSpec, Scenario
from protocol.session import SessionConfig
from protocol.transport import Inbox, ZenohTransport
from robot_agent.background import BackgroundLearner, LearnerFactory, check_learner
from robot_agent.core import RobotAgent
from robot_agent.store import DemoStore

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RobotConfig:
    scenario: Scenario
    robot_id: str
    network: SessionConfig
    db_path: str = ""

    def __post_init__(self) -> None:
        if self.robot_id not in self.scenario.robot_ids:
            raise ConfigError(
                "robot_id",
                f"{self.robot_id!r} is not in the scenario"
                f" (robots: {', '.join(self.scenario.robot_ids)})",
            )

    @property
    def database(self) -> Path:
        return (
            Path(self.db_path)
            if self.db_path
            else (self.scenario.data_path / f"robot-{self.robot_id}.sqlite")
        )


def learner_params(spec: RobotSpec) -> dict[str, Any]:
    """The robot's CBALearner keyword arguments; a seeded ``random_state`` unless set, so
    a run is repeatable."""
    return {"random_state": 0, **spec.learner_params}


@contextlib.contextmanager
def learner_errors(field: str) -> Iterator[None]:
    """The learner's refusal of its parameters as a ConfigError naming
    ``field.<parameter>``."""
    try:
        yield
    except TypeError as exc:  # CBALearner(**params) with a name it does not take
        name = str(exc).rsplit(" ", 1)[-1].strip("'")
        raise ConfigError(f"{field}.{name}", "not a parameter of the learner") from None
    except ConfigError as exc:
        raise ConfigError(f"{field}.{exc.field}", exc.reason) from None


def check_scenario_learner(spec: RobotSpec, field: str) -> None:
    """Raise ConfigError naming ``field.<parameter>`` if the robot's learner is invalid
    (here, in this process: for ``flexmlfd check``)."""
    with learner_errors(field):
        check_learner(LearnerFactory(tuple(learner_params(spec).items())))


def feature_widths(cfg: RobotConfig) -> tuple[float | None, ...]:
    """The declared width (high - low) of each state feature, in state-vector order; None
    where the scenario declares no range (or a range of one value). ``<f>_sent`` takes
    the range of ``f``."""
    spec = cfg.scenario.robot(cfg.robot_id)
    f = spec.features
    sent = {f"{e}_sent": e for e in f.e}
    names = f.names(spec.team(cfg.scenario.robot_ids))
    bounds = [f.range_of(sent.get(name, name)) for name in names]
    return tuple(b[1] - b[0] if b is not None and b[1] > b[0] else None for b in bounds)


def exact_features(cfg: RobotConfig) -> tuple[int, ...]:
    """State-vector indices of the features the distance gate matches exactly
    (``features.exact``; a teammate's ``<mate>.<f>`` is exact if ``f`` is)."""
    exact = set(cfg.scenario.robot(cfg.robot_id).features.exact)
    names = cfg.scenario.state_names(cfg.robot_id)
    return tuple(i for i, n in enumerate(names) if n in exact or n.rpartition(".")[2] in exact)


def make_learner_factory(cfg: RobotConfig) -> LearnerFactory:
    """A picklable factory (it may be sent to the fit process) of this robot's learner;
    the distance gate measures each feature in units of its declared range and matches
    the exact ones."""
    params = {
        "feature_widths": feature_widths(cfg),
        "exact_features": exact_features(cfg),
        **learner_params(cfg.scenario.robot(cfg.robot_id)),
    }
    return LearnerFactory(tuple(params.items()))


WORKER_START_TIMEOUT = 120.0  # wall seconds for the fit worker to import (a crowded start)


class WorldPresence:
    """Turns the world's liveliness events (pushed from zenoh's thread) into one decision
    on the robot's thread: was the world away since it was last seen?"""

    def __init__(self) -> None:
        self.events = Inbox()
        self.seen = False
        self.away = False

    def on_liveliness(self, _key: str, alive: bool) -> None:
        self.events.push("", b"1" if alive else b"")

    def came_back(self) -> bool:
        """Apply queued events; True when the world is back after an absence."""
        back = False
        for _key, alive in self.events.drain():
            if alive:
                back = back or self.away
                self.seen, self.away = True, False
            elif self.seen:
                self.away = True
                log.warning("the world is unreachable: waiting for it (no observations)")
        return back


def run(cfg: RobotConfig, stop: threading.Event | None = None) -> None:
    """Run one robot until ``stop`` is set."""
    stop = stop or threading.Event()
    spec = cfg.scenario.robot(cfg.robot_id)
    learner = BackgroundLearner(make_learner_factory(cfg), fit_in=spec.fit_in)
    store: DemoStore | None = None
    try:
        # the learner's parameters are checked, and the fit worker has imported, before
        # anything else starts: a bad parameter stops the robot here, naming it, and the
        # world (which starts its clock once every robot is there) waits for no fit worker
        with learner_errors(f"robots[{cfg.scenario.robot_ids.index(spec.id)}].learner"):
            learner.wait_ready(WORKER_START_TIMEOUT)
        store = DemoStore(cfg.database, cfg.scenario.state_names(cfg.robot_id))
        with ZenohTransport(cfg.network) as transport:
            agent = RobotAgent(
                spec,
                cfg.scenario.stop,
                Keys(cfg.scenario.session),
                transport,
                store,
                learner,
                teammates=spec.team(cfg.scenario.robot_ids),
                learning=cfg.scenario.learning,
                predecessors=cfg.scenario.predecessors(cfg.robot_id),
                clock=SimClock(cfg.scenario.speed),
                hold_world=cfg.scenario.world.holds_for_relearn(cfg.scenario.speed),
            )
            inbox = Inbox()
            handles = [transport.subscribe(k, inbox.push) for k in agent.subscriptions()]
            agent.attach()
            world = WorldPresence()
            handles.append(transport.watch_liveliness(agent.keys.world_token, world.on_liveliness))
            if agent.group:
                pooled = agent.fetch_pool()
                log.info("robot %s fetched %d pooled demonstration(s)", cfg.robot_id, pooled)
            log.info(
                "robot %s up (%d demonstrations on disk at %s)",
                cfg.robot_id,
                len(agent.y),
                cfg.database,
            )
            while not stop.is_set():
                if world.came_back():
                    log.warning("the world is back")
                    agent.on_world_back()
                item = inbox.get(timeout=0.1)
                if item is not None:
                    agent.handle(*item)
                agent.hold.expire()  # a held world sends nothing that would call it
            agent.close()
            for h in handles:
                h.close()
    finally:
        learner.close()
        if store is not None:
            store.close()
    log.info("robot %s stopped", cfg.robot_id)
