"""Selection functions f(D): which pending request the teacher serves next (docs/method.md §7)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from protocol.errors import ConfigError


@dataclass(frozen=True)
class PendingRequest:
    robot_id: str
    request_id: int
    opened_at: float  # sim time the robot opened it
    received_at: float  # sim time the hub learned of it
    confidence: float
    taught: int = 0  # demonstrations and corrections the robot had when it asked
    autonomy: float = 0.0  # share of the robot's last decisions it took on its own then


class Selection(Protocol):
    """Picks the request to serve from a non-empty queue; may keep state between calls."""

    def __call__(
        self, queue: Sequence[PendingRequest], rng: np.random.Generator
    ) -> PendingRequest: ...


def random_choice(queue: Sequence[PendingRequest], rng: np.random.Generator) -> PendingRequest:
    """The paper's choice: uniformly at random."""
    return queue[int(rng.integers(len(queue)))]


def fifo(queue: Sequence[PendingRequest], rng: np.random.Generator) -> PendingRequest:
    """First opened, first served: the request that has waited longest."""
    return min(queue, key=lambda r: (r.opened_at, r.received_at, r.robot_id))


class RoundRobin:
    """Robots take turns in id order, whatever their requests' age: no robot is served
    twice while another waits."""

    def __init__(self) -> None:
        self._last = ""

    def __call__(self, queue: Sequence[PendingRequest], rng: np.random.Generator) -> PendingRequest:
        after = [r for r in queue if r.robot_id > self._last]
        chosen = min(after or queue, key=lambda r: r.robot_id)
        self._last = chosen.robot_id
        return chosen


def least_confident(queue: Sequence[PendingRequest], rng: np.random.Generator) -> PendingRequest:
    """The most uncertain robot first: its demonstration is likely the most informative
    (uncertainty sampling); ties by age."""
    return min(queue, key=lambda r: (r.confidence, r.opened_at, r.robot_id))


def fewest_taught(queue: Sequence[PendingRequest], rng: np.random.Generator) -> PendingRequest:
    """The robot that has been taught least first: every robot reaches autonomy early,
    so fewer robots wait at once (the least-taught robot asks most); ties by age."""
    return min(queue, key=lambda r: (r.taught, r.opened_at, r.robot_id))


def most_autonomous(queue: Sequence[PendingRequest], rng: np.random.Generator) -> PendingRequest:
    """The robot closest to learned first (the highest share of its recent decisions
    taken on its own): an answer there unblocks a robot that otherwise runs by itself, so
    the fleet's autonomous time grows most per answer, and robots finish learning one by
    one rather than all late; ties by age."""
    return min(queue, key=lambda r: (-r.autonomy, r.opened_at, r.robot_id))


_FACTORIES: dict[str, Callable[[], Selection]] = {
    "random": lambda: random_choice,
    "fifo": lambda: fifo,
    "round_robin": RoundRobin,
    "least_confident": lambda: least_confident,
    "fewest_taught": lambda: fewest_taught,
    "most_autonomous": lambda: most_autonomous,
}
SELECTIONS = tuple(_FACTORIES)


def get_selection(name: str) -> Selection:
    """A fresh selection function (stateful ones start afresh for every hub)."""
    try:
        return _FACTORIES[name]()
    except KeyError:
        raise ConfigError(
            "selection", f"unknown {name!r}; known: {', '.join(SELECTIONS)}"
        ) from None
