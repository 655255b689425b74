"""The small transport interface the agent and hub cores are written against.

Two implementations: :class:`ZenohTransport` (the real network) and
:class:`MemoryTransport` (an in-process bus for unit tests). Handlers may be called from a
transport thread; cores never block in them — processes hand samples to an :class:`Inbox`
and handle them on their own thread (zenoh's callbacks must not block or call zenoh).
"""

from __future__ import annotations

import logging
import queue
import re
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from protocol.errors import TransportError
from protocol.messages import MAX_PAYLOAD_BYTES, OversizedPayload
from protocol.session import SessionConfig

log = logging.getLogger(__name__)

SampleHandler = Callable[[str, bytes], None]
LivelinessHandler = Callable[[str, bool], None]
QueryHandler = Callable[[str], list[tuple[str, bytes]]]


def received(payload: Any) -> bytes:
    """A sample's payload (zenoh ``ZBytes`` or bytes) as bytes; one over the limit as its
    size alone, neither copied nor queued (``decode`` rejects it)."""
    size = len(payload)
    if size > MAX_PAYLOAD_BYTES:
        return OversizedPayload(size)
    return payload if isinstance(payload, bytes) else payload.to_bytes()


class Closeable(Protocol):
    def close(self) -> None: ...


class Transport(ABC):
    """Publish/subscribe, liveliness and query over key expressions."""

    @abstractmethod
    def put(self, key: str, payload: bytes, *, reliable: bool = True) -> None:
        """Publish. ``reliable=False`` lets the network drop it under congestion (telemetry)."""

    @abstractmethod
    def subscribe(self, keyexpr: str, handler: SampleHandler) -> Closeable: ...

    @abstractmethod
    def declare_token(self, key: str) -> Closeable:
        """Declare a liveliness token; it vanishes when closed or when the process dies."""

    @abstractmethod
    def watch_liveliness(self, keyexpr: str, handler: LivelinessHandler) -> Closeable:
        """Call ``handler(key, alive)`` for tokens appearing/vanishing, including existing ones."""

    @abstractmethod
    def declare_queryable(self, keyexpr: str, handler: QueryHandler) -> Closeable:
        """Answer queries; ``handler(selector)`` returns (key, payload) replies, quickly."""

    @abstractmethod
    def get(self, selector: str, timeout: float) -> list[tuple[str, bytes]]:
        """Query and collect every reply until ``timeout`` seconds (wall clock)."""

    @abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Inbox:
    """A thread-safe queue of (key, payload) samples, fed by transport handlers.

    Built on ``queue.Queue``, not ``SimpleQueue``: in CPython 3.11 a timed
    ``SimpleQueue.get`` that follows a ``get_nowait`` can wait forever (the lock is left
    released, the retry's timeout goes negative, and a negative timeout means no
    timeout). The world's pacing loop hit exactly that.

    Bounded: at most ``max_samples`` samples and ``max_bytes`` of payload wait at once;
    a sample beyond either is dropped (never blocking zenoh's thread), counted in
    ``dropped`` and logged, rate-limited.
    """

    def __init__(self, max_samples: int = 16_384, max_bytes: int = 64 << 20) -> None:
        self._q: queue.Queue[tuple[str, bytes]] = queue.Queue(max_samples)
        self._max_bytes = max_bytes
        self._bytes = 0
        self._lock = threading.Lock()
        self.dropped = 0

    def push(self, key: str, payload: bytes) -> None:
        size = len(payload)
        with self._lock:
            full = self._bytes + size > self._max_bytes
            if not full:
                try:
                    self._q.put_nowait((key, payload))
                    self._bytes += size
                except queue.Full:
                    full = True
            if full:
                self.dropped += 1
                if self.dropped <= 10 or self.dropped % 1000 == 0:
                    log.warning("inbox full: dropped sample #%d on %s", self.dropped, key)

    def _taken(self, item: tuple[str, bytes]) -> tuple[str, bytes]:
        with self._lock:
            self._bytes -= len(item[1])
        return item

    def get(self, timeout: float | None) -> tuple[str, bytes] | None:
        try:
            return self._taken(self._q.get(timeout=timeout))
        except queue.Empty:
            return None

    def drain(self, limit: int = 10_000) -> list[tuple[str, bytes]]:
        out: list[tuple[str, bytes]] = []
        while len(out) < limit:
            try:
                out.append(self._taken(self._q.get_nowait()))
            except queue.Empty:
                break
        return out


# -- zenoh ------------------------------------------------------------------------------------


class _ZenohHandle:
    def __init__(self, obj: Any) -> None:
        self._obj = obj

    def close(self) -> None:
        if self._obj is not None:
            try:
                self._obj.undeclare()
            except Exception:  # already undeclared with its session
                log.debug("undeclare failed", exc_info=True)
            self._obj = None


_RUST_SOURCE = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
_IN_USE = re.compile(r"bound to (\S+?):? .*Address already in use")
_UNREACHABLE = re.compile(r"Unable to connect to any of \[(.*)\]")


def describe_open_error(text: str, config: SessionConfig) -> str:
    """Zenoh's error on opening a session as one line a user can act on: what failed,
    on which endpoint, what to try; never a Rust source path."""
    text = _RUST_SOURCE.sub("", text).strip()
    if m := _IN_USE.search(text):
        return (
            f"cannot listen on {m.group(1)}: the address is in use (another router or "
            "process listens there); choose another port with --listen"
        )
    if m := _UNREACHABLE.search(text):
        endpoints = ", ".join(config.connect) or re.sub(r"Single\((.*?)\)", r"\1", m.group(1))
        waited = f" after {config.client_wait:g} s" if config.client_wait else ""
        return (
            f"cannot reach a zenoh router at {endpoints} (gave up{waited}): is `flexmlfd "
            "router` running there, and is --connect right? (--wait SECONDS waits longer)"
        )
    return f"cannot open a zenoh session: {text}"


class ZenohTransport(Transport):
    """The real transport: one zenoh session. Keeps every declared entity referenced."""

    def __init__(self, config: SessionConfig) -> None:
        import zenoh

        self._zenoh = zenoh
        try:
            self._session = zenoh.open(config.to_zenoh())
        except Exception as exc:
            raise TransportError(describe_open_error(str(exc), config)) from None
        self._handles: list[_ZenohHandle] = []
        self._publishers: dict[tuple[str, bool], Any] = {}
        self._lock = threading.Lock()
        self._closed = False

    @property
    def session(self) -> Any:
        return self._session

    def _keep(self, obj: Any) -> _ZenohHandle:
        handle = _ZenohHandle(obj)
        self._handles.append(handle)
        return handle

    def put(self, key: str, payload: bytes, *, reliable: bool = True) -> None:
        with self._lock:
            pub = self._publishers.get((key, reliable))
            if pub is None:
                cc = self._zenoh.CongestionControl
                pub = self._session.declare_publisher(
                    key, congestion_control=cc.BLOCK if reliable else cc.DROP
                )
                self._publishers[(key, reliable)] = pub
        try:
            pub.put(payload)
        except Exception as exc:
            raise TransportError(f"put on {key} failed: {exc}") from exc

    def subscribe(self, keyexpr: str, handler: SampleHandler) -> Closeable:
        def on_sample(sample: Any) -> None:
            handler(str(sample.key_expr), received(sample.payload))

        return self._keep(self._session.declare_subscriber(keyexpr, on_sample))

    def declare_token(self, key: str) -> Closeable:
        return self._keep(self._session.liveliness().declare_token(key))

    def watch_liveliness(self, keyexpr: str, handler: LivelinessHandler) -> Closeable:
        put_kind = self._zenoh.SampleKind.PUT

        def on_sample(sample: Any) -> None:
            handler(str(sample.key_expr), sample.kind == put_kind)

        sub = self._session.liveliness().declare_subscriber(keyexpr, on_sample, history=True)
        return self._keep(sub)

    def declare_queryable(self, keyexpr: str, handler: QueryHandler) -> Closeable:
        def on_query(query: Any) -> None:
            try:
                for key, payload in handler(str(query.selector)):
                    query.reply(key, payload)
            except Exception:
                log.exception("queryable handler failed on %s", query.selector)

        return self._keep(self._session.declare_queryable(keyexpr, on_query))

    def get(self, selector: str, timeout: float) -> list[tuple[str, bytes]]:
        out = []
        for reply in self._session.get(selector, timeout=timeout):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), received(reply.ok.payload)))
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for handle in reversed(self._handles):
            handle.close()
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except Exception:
                log.debug("publisher undeclare failed", exc_info=True)
        self._session.close()


# -- in memory --------------------------------------------------------------------------------


def key_matches(expr: str, key: str) -> bool:
    """Does the concrete ``key`` match key expression ``expr`` (``*`` one chunk, ``**`` any)?"""
    return _match(expr.split("/"), key.split("/"))


def _match(pattern: list[str], chunks: list[str]) -> bool:
    if not pattern:
        return not chunks
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, chunks[i:]) for i in range(len(chunks) + 1))
    if not chunks:
        return False
    return (head == "*" or head == chunks[0]) and _match(rest, chunks[1:])


@dataclass
class MemoryBus:
    """The shared medium of several MemoryTransports (one 'network')."""

    subscribers: list[tuple[str, SampleHandler]] = field(default_factory=list)
    tokens: dict[str, int] = field(default_factory=dict)
    watchers: list[tuple[str, LivelinessHandler]] = field(default_factory=list)
    queryables: list[tuple[str, QueryHandler]] = field(default_factory=list)
    log: list[tuple[str, bytes]] = field(default_factory=list)


class _MemoryHandle:
    def __init__(self, on_close: Callable[[], None]) -> None:
        self._on_close: Callable[[], None] | None = on_close

    def close(self) -> None:
        if self._on_close is not None:
            self._on_close()
            self._on_close = None


class MemoryTransport(Transport):
    """Synchronous in-process transport for unit tests: handlers run inside ``put``."""

    def __init__(self, bus: MemoryBus | None = None) -> None:
        self.bus = bus if bus is not None else MemoryBus()
        self._handles: list[_MemoryHandle] = []

    def _handle(self, on_close: Callable[[], None]) -> _MemoryHandle:
        handle = _MemoryHandle(on_close)
        self._handles.append(handle)
        return handle

    def put(self, key: str, payload: bytes, *, reliable: bool = True) -> None:
        self.bus.log.append((key, payload))
        sample = received(payload)
        for expr, handler in list(self.bus.subscribers):
            if key_matches(expr, key):
                handler(key, sample)

    def subscribe(self, keyexpr: str, handler: SampleHandler) -> Closeable:
        entry = (keyexpr, handler)
        self.bus.subscribers.append(entry)
        return self._handle(lambda: self.bus.subscribers.remove(entry))

    def declare_token(self, key: str) -> Closeable:
        self.bus.tokens[key] = self.bus.tokens.get(key, 0) + 1
        self._notify(key, True)

        def undeclare() -> None:
            self.bus.tokens[key] -= 1
            if not self.bus.tokens[key]:
                del self.bus.tokens[key]
                self._notify(key, False)

        return self._handle(undeclare)

    def _notify(self, key: str, alive: bool) -> None:
        for expr, handler in list(self.bus.watchers):
            if key_matches(expr, key):
                handler(key, alive)

    def watch_liveliness(self, keyexpr: str, handler: LivelinessHandler) -> Closeable:
        entry = (keyexpr, handler)
        self.bus.watchers.append(entry)
        for key in list(self.bus.tokens):
            if key_matches(keyexpr, key):
                handler(key, True)
        return self._handle(lambda: self.bus.watchers.remove(entry))

    def declare_queryable(self, keyexpr: str, handler: QueryHandler) -> Closeable:
        entry = (keyexpr, handler)
        self.bus.queryables.append(entry)
        return self._handle(lambda: self.bus.queryables.remove(entry))

    def get(self, selector: str, timeout: float) -> list[tuple[str, bytes]]:
        out: list[tuple[str, bytes]] = []
        keyexpr = selector.partition("?")[0]  # the parameters are the handler's
        for expr, handler in list(self.bus.queryables):
            if _intersects(expr, keyexpr):
                out.extend(handler(selector))
        return out

    def close(self) -> None:
        for handle in reversed(self._handles):
            handle.close()
        self._handles.clear()


def _intersects(expr: str, selector: str) -> bool:
    """Good enough for tests: a queryable on a concrete key answers a matching wildcard."""
    return key_matches(selector, expr) or key_matches(expr, selector)
