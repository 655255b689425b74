"""Sending and receiving messages with sequence numbers, accounting and rejection counting."""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable

from protocol.errors import ProtocolError
from protocol.keys import Keys, ParsedKey
from protocol.messages import Envelope, Message, decode, encode
from protocol.transport import Transport

log = logging.getLogger(__name__)


class Outbox:
    """Encodes messages in envelopes from one sender and counts what it sent, by type."""

    def __init__(self, transport: Transport, sender: str, now: Callable[[], float]) -> None:
        self._transport = transport
        self._sender = sender
        self._now = now
        self._seq = 0
        self.sent: Counter[str] = Counter()
        self.bytes_sent: Counter[str] = Counter()

    def send(self, key: str, body: Message, *, reliable: bool = True) -> int:
        """Publish ``body``; returns its sequence number."""
        self._seq += 1
        payload = encode(body, self._sender, self._seq, self._now())
        self._transport.put(key, payload, reliable=reliable)
        self.sent[body.TYPE] += 1
        self.bytes_sent[body.TYPE] += len(payload)
        return self._seq


MAX_REASONS = 64  # distinct reasons counted one by one; more are counted as "other"


class CappedCounter(Counter):
    """A Counter of at most ``cap`` keys ("other" among them): input cannot grow it
    without bound."""

    def __init__(self, cap: int = MAX_REASONS) -> None:
        super().__init__()
        self.cap = cap

    def add(self, key: str) -> None:
        self[key if key in self or len(self) < self.cap - 1 else "other"] += 1


class Refusals:
    """Well-formed requests a process refused (a demonstration for a request that is not
    open, an unknown action): counted by reason, logged rate-limited like rejections."""

    def __init__(self, owner: str, log_every: int = 100) -> None:
        self.owner = owner
        self.count = 0
        self.by_reason = CappedCounter()
        self._log_every = log_every

    def refuse(self, what: str, reason: str) -> None:
        self.count += 1
        self.by_reason.add(reason.split(" ", 1)[0])
        if self.count <= 10 or self.count % self._log_every == 0:
            log.warning("%s refused %s (#%d): %s", self.owner, what, self.count, reason)


class Rejections:
    """Decodes incoming payloads; a bad one is logged (rate-limited) and counted, never raised."""

    def __init__(self, owner: str, log_every: int = 100) -> None:
        self.owner = owner
        self.count = 0
        self.by_reason = CappedCounter()
        self._log_every = log_every

    def decode(
        self, key: str, payload: bytes, expect: type[Message] | tuple[type[Message], ...]
    ) -> Envelope | None:
        try:
            return decode(payload, expect)
        except ProtocolError as exc:
            self.reject(key, str(exc))
            return None

    def parse(self, keys: Keys, key: str) -> ParsedKey | None:
        """Parse a key of this session, or reject it (None)."""
        try:
            return keys.parse(key)
        except ProtocolError as exc:
            self.reject(key, str(exc))
            return None

    def reject(self, key: str, reason: str) -> None:
        self.count += 1
        self.by_reason.add(reason.split(":")[0])
        if self.count <= 10 or self.count % self._log_every == 0:
            log.warning("%s rejected message #%d on %s: %s", self.owner, self.count, key, reason)
