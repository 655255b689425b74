"""The scenario file (TOML): one file describes a whole run, read by every process.

Loading is strict: unknown fields, wrong types and out-of-range values raise
:class:`ConfigError` naming the field by its path, e.g. ``robots[1].features.o``.
The format is documented in docs/scenarios.md.
"""

from __future__ import annotations

import math
import tomllib
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from protocol.errors import ConfigError
from protocol.keys import check_id
from protocol.session import SessionConfig
from protocol.validation import Invalid, check

MAX_FEATURE_VALUE = 1e6  # the magnitude bound of a feature without a declared range


def _require(cond: bool, name: str, message: str) -> None:
    if not cond:
        raise ConfigError(name, message)


def _valid_id(value: str, name: str) -> None:
    try:
        check_id(value, name)
    except Exception as exc:
        raise ConfigError(name, str(exc)) from None


@dataclass(frozen=True)
class Distribution:
    """A duration model in simulation seconds: constant, uniform, normal or lognormal.

    Samples are clipped at ``minimum`` (durations are never negative).
    """

    kind: str = "constant"
    value: float = 1.0
    low: float = 0.0
    high: float = 1.0
    mean: float = 1.0
    sd: float = 0.0
    minimum: float = 0.0

    def __post_init__(self) -> None:
        kinds = ("constant", "uniform", "normal", "lognormal")
        _require(
            self.kind in kinds, "kind", f"must be one of {', '.join(kinds)}, got {self.kind!r}"
        )
        for name in ("value", "low", "high", "mean", "sd", "minimum"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, name, f"must be a finite number >= 0, got {v!r}")
        if self.kind == "uniform":
            _require(self.low <= self.high, "high", f"must be >= low ({self.low}), got {self.high}")

    def sample(self, rng: np.random.Generator) -> float:
        if self.kind == "constant":
            x = self.value
        elif self.kind == "uniform":
            x = rng.uniform(self.low, self.high)
        elif self.kind == "normal":
            x = rng.normal(self.mean, self.sd)
        else:
            sigma2 = math.log(1 + (self.sd / self.mean) ** 2) if self.mean > 0 else 0.0
            x = rng.lognormal(math.log(max(self.mean, 1e-9)) - sigma2 / 2, math.sqrt(sigma2))
        return max(float(x), self.minimum)


@dataclass(frozen=True)
class NetworkSpec:
    """How the processes of a run find each other (the launcher starts the router).

    ``mode`` defaults to ``client`` when there is a router (every process talks only to
    it: no peer mesh, whose links and routing tables grow with N squared) and to ``peer``
    without one.
    """

    router: bool = True
    router_listen: str = "tcp/127.0.0.1:7447"
    mode: str = ""
    multicast: bool = False
    zenoh_config_file: str = ""

    def __post_init__(self) -> None:
        if not self.mode:
            object.__setattr__(self, "mode", "client" if self.router else "peer")
        _require(
            "/" in self.router_listen,
            "router_listen",
            f"must be an endpoint like tcp/127.0.0.1:7447, got {self.router_listen!r}",
        )
        _require(
            self.mode in ("peer", "client"), "mode", f"must be peer or client, got {self.mode!r}"
        )
        _require(
            self.router or self.multicast or self.mode == "peer",
            "router",
            "without a router, processes need multicast scouting or explicit endpoints",
        )


@dataclass(frozen=True)
class WorldSpec:
    """The world process: which simulator, its parameters, and its publication periods."""

    kind: str = "ballsort"
    params: Mapping[str, Any] = field(default_factory=dict)
    obs_period: float = 0.1
    snapshot_period: float = 0.2
    clock_period: float = 0.05
    wait_for_robots: bool = True
    # faster than real time, the clock waits while a robot re-learns from a new
    # demonstration (robot/<rid>/relearning), so results do not depend on the speed
    hold_for_relearn: bool = True

    def __post_init__(self) -> None:
        _require(bool(self.kind), "kind", "must name a world")
        for name in ("obs_period", "snapshot_period", "clock_period"):
            v = getattr(self, name)
            _require(0 < v <= 10, name, f"must be in (0, 10] seconds, got {v!r}")
        object.__setattr__(self, "params", types.MappingProxyType(dict(self.params)))

    def holds_for_relearn(self, speed: float) -> bool:
        """Whether the clock waits for re-learns at this speed factor: only faster than
        real time (at 1 a person teaches, and a re-learn ends before the action it
        follows)."""
        return self.hold_for_relearn and speed > 1


def _names(names: tuple[str, ...], group: str) -> None:
    _require(len(set(names)) == len(names), group, f"duplicate names in {list(names)}")
    for i, name in enumerate(names):
        _valid_id(name, f"{group}[{i}]")


@dataclass(frozen=True)
class FeatureSpec:
    """State features by group (docs/method.md §5), in state-vector order o, s, c, e, t.

    ``o`` observed and private; ``s`` local, shared with teammates on every change;
    ``c`` local, sent only by communication actions; ``e`` for features of ``c``: the
    value last communicated (state name ``<f>_sent``); ``t`` features of each teammate,
    received (state name ``<teammate>.<f>``); ``team`` also F_t, but one value for the
    whole team computed from what teammates shared (``team_count`` derived features,
    e.g. how many teammates occupy beacon 1). Local features are sensor readings of that
    name, or derived/common features declared on the robot.
    """

    o: tuple[str, ...] = ()
    s: tuple[str, ...] = ()
    c: tuple[str, ...] = ()
    e: tuple[str, ...] = ()
    t: tuple[str, ...] = ()
    team: tuple[str, ...] = ()
    # feature -> [low, high]: the values a reading or a teammate's value may take; any
    # other is rejected and counted, never stored. Undeclared: |value| <= MAX_FEATURE_VALUE
    ranges: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    # state features the learner's distance gate matches exactly (counts, flags): a
    # state is near the data only if a demonstration has the same values of them. A
    # feature's name covers each teammate's copy too; ``<f>_sent`` (``f`` in ``e``) and
    # ``<mate>.<f>`` (``f`` in ``t``) name one state feature alone
    exact: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _require(len(self.o) > 0, "o", "a robot needs at least one observed feature")
        object.__setattr__(self, "ranges", types.MappingProxyType(dict(self.ranges)))
        for group in ("o", "s", "c", "e", "t", "team"):
            _names(getattr(self, group), group)
        local = self.o + self.s + self.c + self.team
        _require(
            len(set(local)) == len(local),
            "s",
            f"a local feature belongs to one of o, s, c; got o={list(self.o)},"
            f" s={list(self.s)}, c={list(self.c)}",
        )
        stray = [f for f in self.e if f not in self.c]
        _require(not stray, "e", f"{stray} are not communicated features (c)")
        features = set(self.o + self.s + self.c + self.t + self.team)
        _require(
            len(set(self.exact)) == len(self.exact),
            "exact",
            f"duplicate names in {list(self.exact)}",
        )
        sent = {f"{f}_sent" for f in self.e}
        for i, name in enumerate(self.exact):
            mate, dot, feature = name.rpartition(".")
            for part in (mate, feature) if dot else (name,):
                _valid_id(part, f"exact[{i}]")
            mate_copy = bool(dot) and feature in self.t
            _require(
                name in features or name in sent or mate_copy,
                "exact",
                f"{name!r} is not a feature of this robot",
            )
        for name, bounds in self.ranges.items():
            _require(name in features, f"ranges.{name}", "is not a feature of this robot")
            _require(
                len(bounds) == 2 and bounds[0] <= bounds[1],
                f"ranges.{name}",
                f"must be [low, high] with low <= high, got {list(bounds)}",
            )

    @property
    def local(self) -> tuple[str, ...]:
        return self.o + self.s + self.c

    def range_of(self, feature: str) -> tuple[float, ...] | None:
        """The declared range of a state feature (a teammate's ``<mate>.<f>`` takes the
        range of ``f``), or None."""
        return self.ranges.get(feature) or self.ranges.get(feature.rpartition(".")[2])

    def moved(self, feature: str, before: float, after: float, tolerance: float) -> bool:
        """Whether a feature moved by more than ``tolerance`` of its scale (its declared
        range's width, else max(1, |before|))."""
        bounds = self.range_of(feature)
        scale = bounds[1] - bounds[0] if bounds is not None else max(1.0, abs(before))
        return abs(after - before) > tolerance * scale

    def admits(self, feature: str, value: float) -> bool:
        """Whether ``value`` is one ``feature`` may take (its declared range, else bounded
        by MAX_FEATURE_VALUE; a teammate's ``<mate>.<f>`` takes the range of ``f``)."""
        bounds = self.range_of(feature)
        if bounds is None:
            return -MAX_FEATURE_VALUE <= value <= MAX_FEATURE_VALUE
        return bounds[0] <= value <= bounds[1]

    def names(self, teammates: tuple[str, ...] = ()) -> tuple[str, ...]:
        """Feature names in state-vector order."""
        return (
            self.local
            + tuple(f"{f}_sent" for f in self.e)
            + tuple(f"{m}.{f}" for m in teammates for f in self.t)
            + self.team
        )


@dataclass(frozen=True)
class ActionSpec:
    """Action primitives by group: ``p`` physical (executed by the world), ``c``
    communication (executed at once by the robot: they send features to teammates)."""

    p: tuple[str, ...] = ()
    c: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _require(len(self.p) > 0, "p", "a robot needs at least one physical action")
        _names(self.p, "p")
        _names(self.c, "c")
        both = set(self.p) & set(self.c)
        _require(not both, "c", f"{sorted(both)} are both physical and communication actions")

    @property
    def names(self) -> tuple[str, ...]:
        return self.p + self.c


@dataclass(frozen=True)
class CommSpec:
    """What a communication action sends: the current values of ``sends``."""

    action: str
    sends: tuple[str, ...]

    def __post_init__(self) -> None:
        _valid_id(self.action, "action")
        _require(len(self.sends) > 0, "sends", "a communication action sends something")
        _names(self.sends, "sends")


DERIVED_KINDS = ("consecutive", "team_count")


@dataclass(frozen=True)
class DerivedSpec:
    """A feature computed by the robot, declared not coded.

    ``consecutive``: how many times in a row the robot executed ``action``, capped at
    ``cap`` when ``cap`` > 0; reset by the physical actions in ``reset_by`` (by any other
    physical action when ``reset_by`` is empty). A local feature (o, s or c).
    ``team_count``: how many teammates last shared ``feature`` = ``value`` (e.g. how
    many occupy beacon 1). A ``team`` feature: one F_t value for the whole team.
    """

    name: str
    kind: str
    action: str = ""
    cap: int = 0
    reset_by: tuple[str, ...] = ()
    feature: str = ""
    value: float = 0.0

    def __post_init__(self) -> None:
        _valid_id(self.name, "name")
        _require(
            self.kind in DERIVED_KINDS,
            "kind",
            f"must be one of {', '.join(DERIVED_KINDS)}, got {self.kind!r}",
        )
        _require(self.cap >= 0, "cap", f"must be >= 0, got {self.cap}")
        if self.kind == "consecutive":
            _valid_id(self.action, "action")
        else:
            _valid_id(self.feature, "feature")


@dataclass(frozen=True)
class CommonSpec:
    """A value common to the team (e.g. SortColor): communication action ``action``
    increments the local copy (modulo ``modulo`` when > 0), sends it, and resets the
    derived features ``resets``; a teammate adopts a received value at once."""

    name: str
    action: str
    initial: float = 0.0
    modulo: int = 0
    resets: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _valid_id(self.name, "name")
        _valid_id(self.action, "action")
        _require(self.modulo >= 0, "modulo", f"must be >= 0, got {self.modulo}")


FIT_IN = ("process", "thread", "pool")


@dataclass(frozen=True)
class RobotSpec:
    """One robot: its id, features, actions, how its features are made, and its learner.

    ``teammates`` defaults to every other robot of the scenario.
    """

    id: str
    features: FeatureSpec
    actions: ActionSpec
    # the robot's CBALearner hyperparameters by name (checked by the learner itself:
    # `flexmlfd check` and robot start), and ``fit_in``: where re-learning runs
    learner: Mapping[str, Any] = field(default_factory=dict)
    comm: tuple[CommSpec, ...] = ()
    derived: tuple[DerivedSpec, ...] = ()
    common: tuple[CommonSpec, ...] = ()
    teammates: tuple[str, ...] | None = None
    withdraw_after: float = 0.0  # seconds of confidence before a request is withdrawn
    ask_after: float = 0.0  # seconds of doubt (robot stopped) before it asks
    group: str = ""  # robots of one group pool their demonstrations (common policy)
    # how far the robot's state may have moved since the state a teacher's answer labels
    # (per feature, as a share of its declared range, else of max(1, |value|)) for the
    # robot to still execute the answer; beyond it the label is stored, not executed
    answer_tolerance: float = 0.25
    # simulated seconds after which an action whose completion never came is abandoned
    # (the robot decides afresh); far above any action's duration
    action_timeout: float = 60.0

    def __post_init__(self) -> None:
        _valid_id(self.id, "id")
        object.__setattr__(self, "learner", types.MappingProxyType(dict(self.learner)))
        _require(
            self.fit_in in FIT_IN,
            "learner.fit_in",
            f"must be one of {', '.join(FIT_IN)}, got {self.fit_in!r}",
        )
        if self.group:
            _valid_id(self.group, "group")
        _require(
            self.withdraw_after >= 0,
            "withdraw_after",
            f"must be >= 0 seconds, got {self.withdraw_after}",
        )
        _require(
            self.ask_after >= 0,
            "ask_after",
            f"must be >= 0 seconds, got {self.ask_after}",
        )
        _require(
            self.answer_tolerance >= 0,
            "answer_tolerance",
            f"must be >= 0, got {self.answer_tolerance}",
        )
        _require(
            self.action_timeout > 0,
            "action_timeout",
            f"must be > 0 seconds, got {self.action_timeout}",
        )
        comm_actions = [c.action for c in self.comm]
        _require(
            sorted(comm_actions) == sorted(self.actions.c),
            "comm",
            f"every communication action needs exactly one [[comm]] entry: actions.c is"
            f" {list(self.actions.c)}, comm entries are for {comm_actions}",
        )
        derived = {d.name for d in self.derived}
        common = {c.name for c in self.common}
        for i, d in enumerate(self.derived):
            in_team = d.name in self.features.team
            _require(
                in_team == (d.kind == "team_count"),
                f"derived[{i}].name",
                f"{d.name!r}: team_count features, and only they, belong in features.team",
            )
            if d.kind == "team_count":
                continue
            _require(
                d.action in self.actions.p,
                f"derived[{i}].action",
                f"{d.action!r} is not a physical action of this robot",
            )
            stray = [a for a in d.reset_by if a not in self.actions.p]
            _require(not stray, f"derived[{i}].reset_by", f"{stray} are not physical actions")
        for i, c in enumerate(self.common):
            _require(
                c.action in self.actions.c,
                f"common[{i}].action",
                f"{c.action!r} is not a communication action of this robot",
            )
            stray = [f for f in c.resets if f not in derived]
            _require(not stray, f"common[{i}].resets", f"{stray} are not derived features")
        sendable = set(self.features.s + self.features.c) | common
        for i, c in enumerate(self.comm):
            stray = [f for f in c.sends if f not in sendable]
            _require(
                not stray,
                f"comm[{i}].sends",
                f"{stray} are neither shared (s), communicated (c) nor common features",
            )
        clash = (derived | common) & set(self.actions.names)
        _require(not clash, "derived", f"{sorted(clash)} name both a feature and an action")
        stray = [f for f in self.features.team if f not in derived]
        _require(not stray, "features.team", f"{stray} are not team_count derived features")

    @property
    def fit_in(self) -> str:
        """Where re-learning runs: a worker ``process`` of the robot's own (the fastest),
        the host's fit ``pool`` (one fitting process shared by the robots of a host), or
        a ``thread`` of the robot (no second process, but GIL contention with the
        control loop)."""
        return self.learner.get("fit_in", "process")

    @property
    def learner_params(self) -> dict[str, Any]:
        """The learner's hyperparameters (``learner`` without ``fit_in``)."""
        return {k: v for k, v in self.learner.items() if k != "fit_in"}

    @property
    def team_inputs(self) -> tuple[str, ...]:
        """Teammate features this robot listens to only to compute team counts."""
        return tuple(dict.fromkeys(d.feature for d in self.derived if d.kind == "team_count"))

    def team(self, all_ids: tuple[str, ...]) -> tuple[str, ...]:
        """This robot's teammates, in scenario order."""
        if self.teammates is not None:
            return self.teammates
        return tuple(r for r in all_ids if r != self.id)

    def provides(self, feature: str) -> bool:
        """Whether teammates can learn this robot's ``feature`` (shared, sent or common)."""
        sent = {f for c in self.comm for f in c.sends}
        return (
            feature in self.features.s
            or feature in sent
            or feature in {c.name for c in self.common}
        )


SELECTIONS = (
    "random",
    "fifo",
    "round_robin",
    "least_confident",
    "fewest_taught",
    "most_autonomous",
)  # teacher_hub.selection's table; tests/unit/test_scenario.py checks they agree


@dataclass(frozen=True)
class TeacherSpec:
    """The teacher at the hub: scripted (an oracle) or a person; timing in sim seconds.

    ``model`` sets the scripted teacher's defaults: ``fast`` answers in 1-2 s and never
    errs; ``human`` behaves like a person (docs/scenarios.md): it answers after a lognormal
    reaction time (median 4 s, p95 10 s) that grows with the queue, and gives a wrong label
    with probability ``mistake_rate``, which it relabels if it sees the robot act on it
    (``repairs``). Both read the request's state when they start to
    look, so the answer labels the state the robot asked about. A field given in the
    scenario overrides the model's.
    """

    kind: str = "scripted"
    oracle: str = ""
    selection: str = "random"
    model: str = "fast"
    response_time: Distribution | None = None
    correction_time: Distribution | None = None
    notice_delay: float | None = None
    mistake_rate: float | None = None  # share of answers that name a wrong action
    queue_slowdown: float | None = None  # reaction time x (1 + this x (queue length - 1))
    look: str | None = None  # "start": reads the state when it starts; "answer": as it sends
    # a request withdrawn after the teacher read it: answered all the same (a late answer,
    # stored and not executed), or dropped for the next one (the default)
    answer_withdrawn: bool = False
    corrections: bool = True
    # a wrong label of its own that the teacher sees the robot act on is relabelled, as a
    # person who notices a slip fixes it (docs/scenarios.md)
    repairs: bool = True
    # sim seconds a teacher attached over the network may hold an offered request
    offer_timeout: float = 60.0

    def __post_init__(self) -> None:
        _require(self.kind in ("scripted",), "kind", f"must be scripted, got {self.kind!r}")
        _require(
            self.kind != "scripted" or ":" in self.oracle,
            "oracle",
            f"a scripted teacher needs an oracle 'package.module:name', got {self.oracle!r}",
        )
        _require(
            self.selection in SELECTIONS,
            "selection",
            f"must be one of {', '.join(SELECTIONS)}, got {self.selection!r}",
        )
        _require(
            self.model in TEACHER_MODELS,
            "model",
            f"must be one of {', '.join(TEACHER_MODELS)}, got {self.model!r}",
        )
        for name, value in TEACHER_MODELS[self.model].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        _require(self.notice_delay >= 0, "notice_delay", f"must be >= 0, got {self.notice_delay}")
        _require(
            0 <= self.mistake_rate <= 1,
            "mistake_rate",
            f"must be in [0, 1], got {self.mistake_rate}",
        )
        _require(
            self.queue_slowdown >= 0,
            "queue_slowdown",
            f"must be >= 0, got {self.queue_slowdown}",
        )
        _require(
            self.look in ("start", "answer"), "look", f"must be start or answer, got {self.look!r}"
        )
        _require(self.offer_timeout > 0, "offer_timeout", f"must be > 0, got {self.offer_timeout}")


#: The scripted teacher's models: the defaults of the teacher fields left unset.
TEACHER_MODELS: dict[str, dict[str, Any]] = {
    "fast": {
        "response_time": Distribution(kind="uniform", low=1.0, high=2.0),
        "correction_time": Distribution(value=1.0),
        "notice_delay": 0.5,
        "mistake_rate": 0.0,
        "queue_slowdown": 0.0,
        # the state asked about: a passing one (a ball rolling in takes about a second)
        # answered as it looks by then would never be labelled, and asked about forever
        "look": "start",
    },
    "human": {
        # lognormal, median 4 s and p95 10 s: mean 4.67 s, sd 2.82 s
        "response_time": Distribution(kind="lognormal", mean=4.67, sd=2.82),
        # lognormal, median 3 s and p95 8 s
        "correction_time": Distribution(kind="lognormal", mean=3.58, sd=2.34),
        "notice_delay": 1.5,
        "mistake_rate": 0.03,
        "queue_slowdown": 0.1,
        "look": "start",
    },
}


@dataclass(frozen=True)
class StopSpec:
    """When learning counts as complete and when the run ends.

    A robot has learned once it ran ``clean_episodes`` whole episodes in a row without a
    request or a correction. Then the hub evaluates ``eval_episodes`` more episodes
    (corrections off) and the run ends; ``max_sim_time`` bounds the whole run.
    """

    clean_episodes: int = 3
    eval_episodes: int = 2
    max_sim_time: float = 3600.0

    def __post_init__(self) -> None:
        _require(
            self.clean_episodes >= 1, "clean_episodes", f"must be >= 1, got {self.clean_episodes}"
        )
        _require(
            self.eval_episodes >= 0, "eval_episodes", f"must be >= 0, got {self.eval_episodes}"
        )
        _require(self.max_sim_time > 0, "max_sim_time", f"must be > 0, got {self.max_sim_time}")


START_MODES = ("together", "offset")


@dataclass(frozen=True)
class LearningSpec:
    """How a fleet starts learning (docs/method.md §8).

    ``together``: every robot starts at once (synchronous start). ``offset``: robots
    start one at a time in scenario order, each once every earlier robot has partial
    autonomy: at least ``autonomy`` of its last ``window`` executed decisions were its
    own (not demonstrated), none of them corrected. Common-policy learning is per
    robot: robots with the same ``group`` pool their demonstrations.
    """

    start: str = "together"
    autonomy: float = 0.8
    window: int = 20

    def __post_init__(self) -> None:
        _require(
            self.start in START_MODES,
            "start",
            f"must be one of {', '.join(START_MODES)}, got {self.start!r}",
        )
        _require(0 < self.autonomy <= 1, "autonomy", f"must be in (0, 1], got {self.autonomy}")
        _require(self.window >= 1, "window", f"must be >= 1, got {self.window}")


@dataclass(frozen=True)
class Scenario:
    """A whole run."""

    name: str
    robots: tuple[RobotSpec, ...]
    teacher: TeacherSpec
    world: WorldSpec = field(default_factory=WorldSpec)
    network: NetworkSpec = field(default_factory=NetworkSpec)
    stop: StopSpec = field(default_factory=StopSpec)
    learning: LearningSpec = field(default_factory=LearningSpec)
    session: str = "default"
    seed: int = 0
    speed: float = 1.0
    data_dir: str = "runs/{session}"

    def __post_init__(self) -> None:
        _valid_id(self.name, "name")
        _valid_id(self.session, "session")
        _require(len(self.robots) > 0, "robots", "a scenario needs at least one robot")
        ids = [r.id for r in self.robots]
        _require(len(set(ids)) == len(ids), "robots", f"duplicate robot ids in {ids}")
        _require(0 < self.speed <= 1000, "speed", f"must be in (0, 1000], got {self.speed}")
        for i, r in enumerate(self.robots):
            mates = r.team(self.robot_ids)
            unknown = [m for m in mates if m not in ids or m == r.id]
            _require(not unknown, f"robots[{i}].teammates", f"{unknown} are not other robots")
            for group, wanted in (("t", r.features.t), ("derived", r.team_inputs)):
                for f in wanted:
                    silent = [m for m in mates if not self.robot(m).provides(f)]
                    _require(
                        not silent,
                        f"robots[{i}].{'features.t' if group == 't' else 'derived'}",
                        f"teammate(s) {silent} neither share, send nor hold in common {f!r}",
                    )
            names = self.state_names(r.id)
            stray = [f for f in r.features.exact if "." in f and f not in names]
            _require(
                not stray,
                f"robots[{i}].features.exact",
                f"{stray} name no teammate's feature (state features: {list(names)})",
            )
        groups: dict[str, tuple[str, tuple[str, ...]]] = {}
        for i, r in enumerate(self.robots):
            if not r.group:
                continue
            names = self.state_names(r.id)
            first = groups.setdefault(r.group, (r.id, names))
            _require(
                first[1] == names,
                f"robots[{i}].group",
                f"robots pooling demonstrations need the same state features: {r.id} has"
                f" {list(names)}, {first[0]} has {list(first[1])}",
            )

    def predecessors(self, rid: str) -> tuple[str, ...]:
        """The robots that must reach partial autonomy before ``rid`` starts (offset)."""
        if self.learning.start != "offset":
            return ()
        ids = self.robot_ids
        return ids[: ids.index(rid)]

    def state_names(self, rid: str) -> tuple[str, ...]:
        """The state-vector feature names of robot ``rid``."""
        r = self.robot(rid)
        return r.features.names(r.team(self.robot_ids))

    def robot(self, rid: str) -> RobotSpec:
        for r in self.robots:
            if r.id == rid:
                return r
        raise ConfigError("robot", f"no robot {rid!r} in scenario {self.name!r}")

    @property
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.robots)

    @property
    def data_path(self) -> Path:
        return Path(self.data_dir.format(session=self.session, name=self.name))

    def network_config(self) -> SessionConfig:
        """The zenoh session config every process of this run uses by default."""
        net = self.network
        return SessionConfig(
            session=self.session,
            mode=net.mode,
            connect=(_connectable(net.router_listen),) if net.router else (),
            multicast=net.multicast,
            zenoh_config_file=net.zenoh_config_file,
        )


def _connectable(listen: str) -> str:
    return listen.replace("0.0.0.0", "127.0.0.1")


# -- loading ---------------------------------------------------------------------------------


def load_scenario(
    path: str | Path,
    teacher_model: str | None = None,
    mistake_rate: float | None = None,
    answer_withdrawn: bool | None = None,
    **overrides: Any,
) -> Scenario:
    """Read and validate a scenario file; ``overrides`` replace top-level fields,
    ``teacher_model`` the teacher's model (fast or human), ``mistake_rate`` its share
    of wrong labels and ``answer_withdrawn`` whether it answers withdrawn requests."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError("scenario", f"no such file {str(path)!r}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("scenario", f"{path}: not valid TOML: {exc}") from None
    data.update({k: v for k, v in overrides.items() if v is not None})
    if teacher_model is not None and isinstance(data.get("teacher"), dict):
        data["teacher"] = {**data["teacher"], "model": teacher_model}
    for name, value in (("mistake_rate", mistake_rate), ("answer_withdrawn", answer_withdrawn)):
        if value is not None and isinstance(data.get("teacher"), dict):
            data["teacher"] = {**data["teacher"], name: value}
    return scenario_from_dict(data)


def scenario_from_dict(data: Mapping[str, Any]) -> Scenario:
    """Build and validate a scenario (protocol.validation, as the codec's general path);
    a bad value is a ConfigError naming its field by path."""
    data = dict(data)
    if isinstance(data.get("robots"), list):
        data["robots"] = _expand_counts(data["robots"])
    try:
        return check(Scenario, data, "")
    except Invalid as exc:
        raise ConfigError(exc.where or "scenario", exc.reason) from None


def _expand_counts(robots: list[Any]) -> list[Any]:
    """A ``[[robots]]`` entry with ``count = n`` stands for n identical robots with ids
    ``<id>01`` .. ``<id>n`` (zero-padded to the width of n)."""
    out: list[Any] = []
    for i, entry in enumerate(robots):
        if not isinstance(entry, Mapping) or "count" not in entry:
            out.append(entry)
            continue
        n = entry["count"]
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 1000:
            raise ConfigError(f"robots[{i}].count", f"must be an integer in 1..1000, got {n!r}")
        stem = entry.get("id", "")
        if not isinstance(stem, str):
            raise ConfigError(f"robots[{i}].id", f"expected a string, got {stem!r}")
        width = max(2, len(str(n)))
        rest = {k: v for k, v in entry.items() if k != "count"}
        out.extend({**rest, "id": f"{stem}{k:0{width}d}"} for k in range(1, n + 1))
    return out
