"""Is the robot done learning, and may it start: clean episodes, autonomy, offset start."""

from __future__ import annotations

import logging
from collections import deque

from protocol.scenario import LearningSpec, StopSpec

__all__ = ["LearningProgress", "StartGate"]

log = logging.getLogger(__name__)


class LearningProgress:
    """An episode is clean when the robot made at least one autonomous decision and opened
    no request and received no correction in it. The robot has learned once
    ``clean_episodes`` clean episodes follow each other, and stays so (it still asks when
    unsure) unless a late correction shows that streak was not clean."""

    def __init__(self, stop: StopSpec, window: int) -> None:
        self.needed = stop.clean_episodes
        self.clean_streak = 0
        self.learned = False
        self._dirty = False
        self._autonomous = 0
        self._streak_first_episode = 0
        self._recent: deque[bool] = deque(maxlen=window)  # executed decisions: own or not

    def end_episode(self, ended: int, request_open: bool) -> None:
        """Episode ``ended`` is over; the next one is dirty already if a request is open."""
        if ended > 0 and self._autonomous > 0:
            if self._dirty:
                self.clean_streak = 0
            else:
                if self.clean_streak == 0:
                    self._streak_first_episode = ended
                self.clean_streak += 1
                if self.clean_streak >= self.needed:
                    self.learned = True
        self._dirty = request_open
        self._autonomous = 0

    def autonomous_decision(self) -> None:
        self._autonomous += 1

    def request_opened(self) -> None:
        self._dirty = True

    def executed(self, autonomous: bool) -> None:
        self._recent.append(autonomous)

    def corrected(self, decided_in: int, episode: int) -> None:
        """A correction of a decision taken in episode ``decided_in`` (now ``episode``)."""
        self._recent.clear()
        if decided_in == episode:
            self._dirty = True
        elif self.clean_streak and decided_in >= self._streak_first_episode:
            self.clean_streak = 0  # the streak was not clean after all
            self.learned = False

    @property
    def autonomy(self) -> float:
        """Share of the last ``window`` executed decisions that were autonomous, counted
        only once that many were executed since the last correction (a robot that acts
        on one demonstration is not yet partially autonomous)."""
        recent = self._recent
        return sum(recent) / len(recent) if len(recent) == recent.maxlen else 0.0


class StartGate:
    """Offset start: a robot is held until every robot before it reports autonomy."""

    def __init__(self, rid: str, learning: LearningSpec, predecessors: tuple[str, ...]) -> None:
        self.rid = rid
        self.threshold = learning.autonomy
        self.predecessors = predecessors
        self._autonomy = dict.fromkeys(predecessors, 0.0)
        self.open = not predecessors

    def watches(self, rid: str) -> bool:
        return rid in self._autonomy

    def report(self, rid: str, autonomy: float) -> bool:
        """A predecessor's autonomy; True when this report opens the gate."""
        self._autonomy[rid] = autonomy
        if self.open or not all(a >= self.threshold for a in self._autonomy.values()):
            return False
        log.info("robot %s starts: robots %s have autonomy", self.rid, self.predecessors)
        self.open = True
        return True
