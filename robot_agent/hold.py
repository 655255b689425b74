"""The robot's hold on the world's clock while it re-learns from a new demonstration."""

from __future__ import annotations

import threading
import time
from typing import Any

from protocol.transport import Transport

__all__ = ["RelearnHold"]


class RelearnHold:
    """A liveliness token held from a new demonstration until the policy that includes
    it is installed, or ``limit`` wall seconds have passed.

    The world's clock waits while any robot holds one (world.hold_for_relearn), so the
    simulated time a re-learn takes is zero at every speed factor: at 100x a 150 ms fit
    would otherwise be 15 simulated seconds on a stale policy. ``hold`` runs on the
    control thread; ``installed`` on the learner's, when a fit ends well or badly.
    """

    def __init__(self, transport: Transport, key: str, limit: float, enabled: bool = True) -> None:
        self._transport = transport
        self._key = key
        self._limit = limit
        self._enabled = enabled
        self._lock = threading.Lock()
        self._token: Any = None
        self._awaited = 0
        self._since = 0.0

    @property
    def held(self) -> bool:
        return self._token is not None

    def hold(self, generation: int) -> None:
        """Hold until ``generation`` (or a newer one) is installed."""
        if not self._enabled:
            return
        with self._lock:
            self._awaited = max(self._awaited, generation)
            self._since = time.monotonic()
            if self._token is None:
                self._token = self._transport.declare_token(self._key)

    def installed(self, generation: int) -> None:
        """A fit of ``generation`` has ended: release if it is the one awaited."""
        with self._lock:
            if generation >= self._awaited:
                self._release()

    def expire(self) -> None:
        """Release a hold older than ``limit`` (a fit that takes too long, or failed)."""
        with self._lock:
            if self._token is not None and time.monotonic() - self._since > self._limit:
                self._release()

    def close(self) -> None:
        with self._lock:
            self._release()

    def _release(self) -> None:
        if self._token is not None:
            self._token.close()
            self._token = None
