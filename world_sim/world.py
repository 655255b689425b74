"""The world interface: what the world process calls on a simulator, and how it is built.

A task package (``world_sim/tasks/<task>/``, or any importable package a scenario
names) has a module ``world`` whose ``World`` satisfies :class:`World`. Simulators are
pure and deterministic for a seed: no networking, no rendering, time in steps of ``dt``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar, Protocol

from protocol.errors import ConfigError
from protocol.plugins import task_module

__all__ = [
    "Changed",
    "CompletedAction",
    "Drawing",
    "World",
    "check_int",
    "check_real",
    "create_world",
    "drawing_class",
    "world_class",
]

#: ``changed(entity, signature)``: whether ``entity`` would get other data than last time
#: (and then remember ``signature``), so a drawing logs static geometry only on change.
Changed = Callable[[str, Any], bool]


@dataclass(frozen=True)
class CompletedAction:
    """A finished durative action, with the ground truth it was chosen in (for the oracle).

    ``error`` is set when the action ran its time and achieved nothing (a sort or pass
    with no ball at the head): it was still a decision to judge, but it did not happen,
    so it must not count as one (a derived count such as PassCount stays as it was)."""

    robot_id: str
    action: str
    started_at: float
    finished_at: float
    truth_at_start: dict
    error: str = ""


class World(Protocol):
    """A simulator as the world process drives it.

    ``Params`` is a frozen dataclass built as ``Params(seed=..., **scenario_params)`` that
    raises ConfigError for a bad value; the constructor raises ConfigError("robots", ...)
    for a robot list the world cannot take.
    """

    Params: ClassVar[type]

    def __init__(self, params: Any, robot_ids: Sequence[str]) -> None: ...

    @property
    def time(self) -> float:
        """Simulation seconds since the start (steps times dt)."""
        ...

    @property
    def episode(self) -> int:
        """The current episode, from 1."""
        ...

    def step(self) -> list[CompletedAction]:
        """Advance one dt; the actions that finished in it."""
        ...

    def start_action(self, robot_id: str, action: str) -> dict:
        """Start a durative action; the ground truth it was chosen in."""
        ...

    def is_busy(self, robot_id: str) -> bool: ...

    def observe(self, robot_id: str) -> dict[str, float]:
        """The robot's sensor readings by name."""
        ...

    def truth(self, robot_id: str) -> dict:
        """Ground truth about the robot's situation, for oracles (plain data)."""
        ...

    def snapshot(self) -> dict:
        """Everything a drawing needs, as plain data."""
        ...


class Drawing(Protocol):
    """How the viewer draws a task's snapshots in Rerun (the task's ``drawing.Drawing``).

    Optional: a task without a ``drawing`` module is shown as text.
    """

    def __init__(self, robot_ids: Sequence[str], params: Mapping[str, Any]) -> None: ...

    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """The 2D view's initial x and y range (view coordinates, y down), or None: fit."""
        ...

    def draw(self, data: Mapping[str, Any], episode: int, rec: Any, changed: Changed) -> None:
        """Log one snapshot's ``data`` to the recording ``rec`` under ``world/``."""
        ...


def world_class(kind: str) -> type[World]:
    """The ``World`` class of the task package ``kind`` (ConfigError names world.kind)."""
    module = task_module(kind, "world", "world.kind")
    cls = getattr(module, "World", None)
    if cls is None:
        raise ConfigError("world.kind", f"{module.__name__!r} defines no World class")
    return cls


def drawing_class(kind: str) -> type[Drawing] | None:
    """The ``Drawing`` class of the task package ``kind``, or None if it has none."""
    module = task_module(kind, "drawing", "world.kind", optional=True)
    return None if module is None else getattr(module, "Drawing", None)


def create_world(
    kind: str, params: Mapping[str, Any], robot_ids: Sequence[str], seed: int
) -> World:
    """Build the scenario's world; every error is a ConfigError naming the scenario field."""
    cls = world_class(kind)
    try:
        world_params = cls.Params(seed=seed, **params)
    except TypeError as exc:
        raise ConfigError("world.params", _unexpected(exc)) from None
    except ConfigError as exc:
        raise ConfigError(f"world.params.{exc.field}", exc.reason) from None
    return cls(world_params, robot_ids)


def _unexpected(exc: TypeError) -> str:
    """'Params.__init__() got an unexpected keyword argument 'x'' as a scenario message."""
    text = str(exc)
    if "unexpected keyword argument" in text:
        name = text.rsplit(" ", 1)[-1].strip("'")
        return f"the world takes no parameter {name!r}"
    return text


def check_real(
    name: str, value: object, *, low: float, high: float = math.inf, open_low: bool = False
) -> None:
    """Reject non-numbers, bools, NaN/inf and values outside the range (open at low if asked)."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ConfigError(name, f"must be a finite number, got {value!r}")
    if value < low or value > high or (open_low and value == low):
        bracket = "(" if open_low else "["
        raise ConfigError(name, f"must be in {bracket}{low}, {high}], got {value!r}")


def check_int(name: str, value: object, *, low: int, high: float = math.inf) -> None:
    """Reject non-integers (bools included) and values outside [low, high]."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ConfigError(name, f"must be an integer, got {value!r}")
    if not low <= value <= high:
        raise ConfigError(name, f"must be in [{low}, {high}], got {value!r}")
