"""Common-policy learning: robots of one group pool every demonstration they store."""

from __future__ import annotations

from protocol.channel import Outbox, Rejections
from protocol.keys import Keys
from protocol.messages import PooledDemo, encode
from protocol.transport import Transport

__all__ = ["GroupPool"]


class GroupPool:
    """This robot's side of a learning group: what it pooled itself (answered to a late
    joiner's query), what it publishes, and which pooled demonstrations fit it."""

    def __init__(
        self,
        rid: str,
        group: str,
        keys: Keys,
        out: Outbox,
        features: tuple[str, ...],
        actions: tuple[str, ...],
    ) -> None:
        self.rid = rid
        self.group = group
        self.keys = keys
        self.out = out
        self.features = features
        self.actions = actions
        self.received = 0  # pooled demonstrations of other members, stored
        self._payloads: dict[str, bytes] = {}  # own demonstrations, for pool queries

    def remember(
        self, demo_id: str, kind: str, action: str, state: tuple[float, ...], now: float
    ) -> PooledDemo:
        """Keep one of this robot's own demonstrations for the pool; returns the message."""
        msg = PooledDemo(demo_id, self.rid, kind, action, self.features, tuple(state))
        self._payloads[demo_id] = encode(msg, self.rid, 0, now)
        return msg

    def clear(self) -> None:
        """Forget what was kept for pool queries (the store is reloaded after an edit).

        An edit reaches this robot's store only: members that pooled the demonstration
        before keep their copy (docs/method.md §12)."""
        self._payloads = {}

    def publish(self, msg: PooledDemo) -> None:
        self.out.send(self.keys.group_demos(self.group), msg)

    def answer_query(self, _selector: str) -> list[tuple[str, bytes]]:
        key = self.keys.group_pool(self.group, self.rid)
        return [(key, p) for p in list(self._payloads.values())]  # a copy: zenoh's thread

    def fetch(self, transport: Transport, timeout: float) -> list[tuple[str, bytes]]:
        """A late joiner asks every member for the demonstrations it pooled."""
        return transport.get(self.keys.group_pool(self.group), timeout=timeout)

    def accept(self, key: str, sender: str, demo: PooledDemo, rejections: Rejections) -> bool:
        """Whether a member's pooled demonstration is one to learn from (else counted)."""
        if demo.origin == self.rid:
            return False
        if sender != demo.origin:
            rejections.reject(key, f"sender {sender!r} may not pool for {demo.origin!r}")
            return False
        if demo.features != self.features or demo.action not in self.actions:
            rejections.reject(key, f"pooled demonstration {demo.demo_id} does not fit this robot")
            return False
        return True
