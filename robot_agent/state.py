"""State assembly: the robot's state vector from its feature groups (docs/method.md §5).

Generic over any scenario: sensor readings by name, derived features (counts of the
robot's own actions), team-common values, what teammates shared or sent, and what this
robot last sent. Nothing about a particular task lives here.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from protocol.scenario import RobotSpec


class StateAssembler:
    """Keeps every non-sensor feature value and builds the state vector on demand."""

    def __init__(self, spec: RobotSpec, teammates: tuple[str, ...]) -> None:
        self.spec = spec
        self.teammates = teammates
        f = spec.features
        self.names = f.names(teammates)
        self._derived = {d.name: d for d in spec.derived if d.kind == "consecutive"}
        self._team_counts = {d.name: d for d in spec.derived if d.kind == "team_count"}
        self._listened = set(spec.features.t) | set(spec.team_inputs)
        self._common = {c.name: c for c in spec.common}
        self._common_by_action = {c.action: c for c in spec.common}
        self._sends = {c.action: c.sends for c in spec.comm}
        self.sensors: dict[str, float] = {}
        self.values: dict[str, float] = {}  # derived and common features
        self.sent: dict[str, float] = {}  # F_e: value last communicated
        self.teammate_values: dict[tuple[str, str], float] = {}
        self._told: dict[tuple[str, str], int] = {}  # F_t told by communication: episode
        self._common_told: dict[str, tuple[int, float]] = {}  # common: (episode, value)
        self._published: dict[str, float] = {}  # F_s: value last shared
        self.reset_episode()

    @property
    def sensor_features(self) -> tuple[str, ...]:
        """Local features read from the sensor reading (not derived, not common)."""
        return tuple(
            n for n in self.spec.features.local if n not in self._derived and n not in self._common
        )

    def reset_episode(self, episode: int = 0) -> None:
        """Derived counts and common values start afresh with every episode, and so does
        what was said: F_e and the values teammates told in earlier episodes. Every
        robot resets at the same boundary, so F_e still mirrors the teammate's copy, and
        a count told in the last episode is not left standing after the teller's count
        restarted (a robot had to learn to take it back, a rare state it then got wrong).
        A value told in ``episode`` itself (it arrived before this robot saw the episode
        begin), common ones included, is kept. Shared values are kept: the sharer
        publishes each change."""
        for name in self._derived:
            self.values[name] = 0.0
        for name, c in self._common.items():
            told_in, value = self._common_told.get(name, (-1, c.initial))
            self.values[name] = value if told_in >= episode else c.initial
        self.sent.clear()
        for key in [k for k, told_in in self._told.items() if told_in < episode]:
            self.teammate_values.pop(key, None)
            del self._told[key]

    # -- inputs -----------------------------------------------------------------------------
    def set_sensors(self, reading: Mapping[str, float]) -> None:
        self.sensors = {n: float(reading[n]) for n in self.sensor_features}

    def local(self, name: str) -> float:
        return self.values[name] if name in self.values else self.sensors.get(name, 0.0)

    def team_count(self, name: str) -> float:
        """How many teammates last shared the counted feature at the counted value."""
        d = self._team_counts[name]
        return float(
            sum(self.teammate_values.get((m, d.feature)) == d.value for m in self.teammates)
        )

    def on_physical_action(self, action: str) -> bool:
        """Count a physical action that happened into the derived features; True if any
        of their values changed."""
        changed = False
        for name, d in self._derived.items():
            old = self.values[name]
            if action == d.action:
                n = old + 1
                self.values[name] = min(n, d.cap) if d.cap else n
            elif action in d.reset_by or not d.reset_by:
                self.values[name] = 0.0
            changed = changed or self.values[name] != old
        return changed

    def communicate(self, action: str) -> dict[str, float]:
        """Execute a communication action: update common values, F_e; return what to send."""
        common = self._common_by_action.get(action)
        if common is not None:
            v = self.values[common.name] + 1
            self.values[common.name] = v % common.modulo if common.modulo else v
            for name in common.resets:
                self.values[name] = 0.0
        payload = {name: self.local(name) for name in self._sends[action]}
        for name, value in payload.items():
            if name in self.spec.features.e:
                self.sent[name] = value
        return payload

    def nothing_new(self, action: str) -> bool:
        """True if communication ``action`` would only repeat what was last sent: it
        changes no common value and every feature it sends is in F_e, unchanged."""
        if action in self._common_by_action:
            return False
        sends = self._sends[action]
        e = self.spec.features.e
        return all(n in e and self.local(n) == self.sent.get(n, 0.0) for n in sends)

    def accepts(self, teammate: str, feature: str) -> bool:
        return teammate in self.teammates and (feature in self._listened or feature in self._common)

    def receive(
        self, teammate: str, values: Mapping[str, float], *, told_in: int | None = None
    ) -> None:
        """Values from a teammate (checked with ``accepts`` first): common ones are
        adopted at once, the others land in F_t. ``told_in``: the teller's episode when
        they came by a communication action (they last that episode), None when shared."""
        for name, value in values.items():
            if name in self._common:
                self.values[name] = float(value)
                if told_in is not None:
                    self._common_told[name] = (told_in, float(value))
            if name in self._listened:
                self.teammate_values[(teammate, name)] = float(value)
                if told_in is None:
                    self._told.pop((teammate, name), None)
                else:
                    self._told[(teammate, name)] = told_in

    def shared_changes(self) -> dict[str, float]:
        """F_s features whose value changed since last shared (first values included)."""
        changed = {}
        for name in self.spec.features.s:
            value = self.local(name)
            if self._published.get(name) != value:
                self._published[name] = value
                changed[name] = value
        return changed

    # -- output -----------------------------------------------------------------------------
    def values_now(self) -> tuple[float, ...]:
        """The state's values in feature order (:meth:`vector` as a tuple)."""
        f = self.spec.features
        own = [self.local(n) for n in f.local]
        sent = [self.sent.get(n, 0.0) for n in f.e]
        mates = [self._teammate_value(m, n) for m in self.teammates for n in f.t]
        team = [self.team_count(n) for n in f.team]
        return tuple(own + sent + mates + team)

    def vector(self) -> np.ndarray:
        return np.array(self.values_now(), dtype=float)

    def _teammate_value(self, teammate: str, name: str) -> float:
        if name in self._common:  # one value for the whole team
            return self.values[name]
        return self.teammate_values.get((teammate, name), 0.0)
