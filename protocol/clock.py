"""Simulation time as a receiver accepts it: only from the world, and only as fast as the
run's speed allows, so one forged time can neither end a session nor skew a clock.

A time is accepted when it is finite, in [0, MAX_SIM_TIME], and no later than the newest
accepted time plus ``speed`` times the wall seconds since then (twice over, for
scheduling jitter) plus ``slack`` simulated seconds. Older times are accepted (messages
arrive late) but do not move the clock. The first time is bounded by MAX_SIM_TIME only.
Accepting a time never lowers the bound: after a partition the messages queued before it
arrive first, and each is newer than the last one accepted, yet says nothing about how
far the world has run since; re-anchoring the bound on them rejected the world's
current time for seconds after the link came back.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

__all__ = ["MAX_SIM_TIME", "SimClock"]

MAX_SIM_TIME = 1e9  # simulated seconds (about 32 years); no run comes near it
SPEED_MARGIN = 2.0  # how much faster than the run's speed the world may seem to run
SLACK = 5.0  # simulated seconds a time may lead by however little wall time passed


class SimClock:
    """The newest simulation time a process has accepted from the world. ``speed`` inf
    (in-memory tests, which step the world as fast as they can) bounds by MAX_SIM_TIME
    only."""

    def __init__(
        self, speed: float, slack: float = SLACK, wall: Callable[[], float] = time.monotonic
    ) -> None:
        self.speed = speed
        self.slack = slack
        self._wall = wall
        self.now = 0.0
        self._accepted_at: float | None = None  # wall time of the newest accepted time
        self._bound = 0.0  # the latest time acceptable at _accepted_at

    def limit(self) -> float:
        """The latest time acceptable now."""
        if self._accepted_at is None or math.isinf(self.speed):
            return MAX_SIM_TIME
        elapsed = self._wall() - self._accepted_at
        return min(MAX_SIM_TIME, self._bound + SPEED_MARGIN * self.speed * elapsed)

    def accept(self, t: float) -> bool:
        """Whether ``t`` is a plausible simulation time (then the clock moves to it if it
        is newer)."""
        limit = self.limit()
        if not (math.isfinite(t) and 0.0 <= t <= limit):
            return False
        if t >= self.now or self._accepted_at is None:
            first = self._accepted_at is None
            self._bound = t + self.slack if first else max(t + self.slack, limit)
            self.now = max(self.now, t)
            self._accepted_at = self._wall()
        return True
