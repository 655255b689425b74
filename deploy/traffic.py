"""Read a live session's traffic: ``flexmlfd echo``, ``flexmlfd list``, ``flexmlfd hz``.

Each attaches over the network like the hub (``--connect``, ``--zenoh-config``) and
only listens: it declares no token and publishes nothing.

- ``echo [KEY-GLOB]``: every sample under the session's keys (``robot/*/demo``, ``**``
  by default), decoded, one per line: pretty, or JSON with ``--json``; ``--robot`` and
  ``--kind`` (a message type, e.g. ``demo``) filter; ``--count N`` stops after N.
- ``list``: who is in the session (robots, hubs, the world) from liveliness tokens,
  with each robot's mode and counts from its status, each hub's teacher and queue, the
  world's clock.
- ``hz KEY-GLOB``: messages and bytes per second for each matching key, a line per
  key every ``--every`` seconds; with ``--duration`` it stops and prints the totals.
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

import msgspec

from protocol.errors import ConfigError, FlexmlfdError
from protocol.keys import KeyKind, Keys
from protocol.messages import Clock, Status, TeacherStatus, decode, wire_size
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport

__all__ = ["EchoOptions", "echo", "hz", "list_session", "sample_line"]

MAX_QUEUED = 65_536  # samples waiting to be printed; beyond that they are counted, dropped


def _key_expr(keys: Keys, glob: str) -> str:
    """A key expression under the session from a glob relative to it (``robot/*/demo``)."""
    glob = glob.strip("/") or "**"
    if glob.startswith(keys.root + "/") or glob == keys.root:
        return glob
    if glob.startswith("flexmlfd/"):
        raise ConfigError("key", f"{glob!r} is not under this session's {keys.root}/")
    return f"{keys.root}/{glob}"


@dataclass(frozen=True)
class EchoOptions:
    glob: str = "**"
    robot: str = ""
    kind: str = ""  # a message type tag (demo, request, status, ...)
    as_json: bool = False
    count: int = 0  # 0: until interrupted
    duration: float = math.inf


def sample_line(keys: Keys, key: str, payload: bytes, as_json: bool) -> tuple[str, str, str]:
    """``(robot or "", message type, line)`` for one sample; undecodable samples are
    shown as such (type ``"?"``), never dropped silently."""
    rel = key.removeprefix(keys.root + "/")
    try:
        parsed = keys.parse(key)
        owner = parsed.owner if parsed.kind not in (KeyKind.HUB_TOKEN, KeyKind.TEACHER) else ""
    except FlexmlfdError:
        owner = ""
    try:
        env = decode(payload)
    except FlexmlfdError as exc:
        size = wire_size(payload)
        if as_json:
            return owner, "?", json.dumps({"key": rel, "error": str(exc), "bytes": size})
        return owner, "?", f"{rel}  undecodable ({size} bytes): {exc}"
    body = msgspec.to_builtins(env.body)
    tag = env.body.TYPE
    if as_json:
        row = {"key": rel, "type": tag, "src": env.sender, "seq": env.seq, "time": env.time}
        return owner, tag, json.dumps({**row, "body": body})
    fields = " ".join(f"{k}={_short(v)}" for k, v in body.items())
    return owner, tag, f"{rel}  t={env.time:.2f} {tag} from {env.sender}: {fields}"


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list) and len(value) > 8:
        return "[" + ", ".join(_short(v) for v in value[:8]) + f", … {len(value)} items]"
    if isinstance(value, list):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_short(v)}" for k, v in value.items()) + "}"
    return json.dumps(value) if isinstance(value, str) and " " in value else str(value)


def _samples(
    network: SessionConfig, expr: str, stop: Callable[[], bool], every: float, out: Any
) -> int:
    """Subscribe to ``expr`` and feed samples to ``out(key, payload)`` on this thread
    (zenoh's callback only queues them; ``out(None, b"")`` when ``every`` s pass without
    one) until ``stop()``; returns how many were dropped because the queue was full."""
    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(MAX_QUEUED)
    dropped = 0

    def push(key: str, payload: bytes) -> None:
        nonlocal dropped
        try:
            inbox.put_nowait((key, payload))
        except queue.Full:
            dropped += 1

    with ZenohTransport(network) as transport:
        sub = transport.subscribe(expr, push)
        try:
            while not stop():
                try:
                    key, payload = inbox.get(timeout=every)
                except queue.Empty:
                    out(None, b"")
                    continue
                out(key, payload)
        finally:
            sub.close()
    return dropped


def echo(
    network: SessionConfig, keys: Keys, opts: EchoOptions, stop: Any, stream: TextIO = sys.stdout
) -> int:
    """Print matching samples until ``stop`` is set, ``count`` were printed or
    ``duration`` wall seconds passed; returns how many were printed."""
    expr = _key_expr(keys, opts.glob)
    printed = 0
    end = time.monotonic() + opts.duration

    def out(key: str | None, payload: bytes) -> None:
        nonlocal printed
        if key is None:
            return
        owner, tag, line = sample_line(keys, key, payload, opts.as_json)
        if (opts.robot and owner != opts.robot) or (opts.kind and tag != opts.kind):
            return
        print(line, file=stream, flush=True)
        printed += 1

    def done() -> bool:
        count_reached = bool(opts.count) and printed >= opts.count
        return stop.is_set() or count_reached or time.monotonic() >= end

    dropped = _samples(network, expr, done, 0.2, out)
    if dropped:
        print(f"# {dropped} sample(s) dropped: printing could not keep up", file=sys.stderr)
    return printed


def hz(
    network: SessionConfig,
    keys: Keys,
    glob: str,
    stop: Any,
    every: float = 1.0,
    duration: float = math.inf,
    stream: TextIO = sys.stdout,
) -> dict[str, tuple[float, float]]:
    """Print each matching key's rate (messages/s) and bandwidth (bytes/s) every
    ``every`` s; returns the rates over the whole run, by key relative to the session."""
    if not (every > 0 and math.isfinite(every)):
        raise ConfigError("every", f"must be a finite number > 0, got {every!r}")
    expr = _key_expr(keys, glob)
    counts: Counter[str] = Counter()
    sizes: Counter[str] = Counter()
    window: Counter[str] = Counter()
    window_bytes: Counter[str] = Counter()
    started = time.monotonic()
    end = started + duration
    last = started

    def out(key: str | None, payload: bytes) -> None:
        nonlocal last
        if key is not None:
            rel = key.removeprefix(keys.root + "/")
            size = wire_size(payload)
            counts[rel] += 1
            sizes[rel] += size
            window[rel] += 1
            window_bytes[rel] += size
        now = time.monotonic()
        if now - last >= every:
            span = now - last
            for rel in sorted(window):
                rate, bw = window[rel] / span, window_bytes[rel] / span
                print(f"{rel:<40} {rate:9.1f} msg/s {bw / 1e3:9.2f} kB/s", file=stream, flush=True)
            if not window:
                print(f"# no samples on {expr} in the last {span:.1f} s", file=stream, flush=True)
            window.clear()
            window_bytes.clear()
            last = now

    _samples(network, expr, lambda: stop.is_set() or time.monotonic() >= end, every / 4, out)
    span = max(time.monotonic() - started, 1e-9)
    rates = {rel: (counts[rel] / span, sizes[rel] / span) for rel in sorted(counts)}
    print(f"# over {span:.1f} s:", file=stream)
    for rel, (rate, bw) in rates.items():
        print(f"{rel:<40} {rate:9.1f} msg/s {bw / 1e3:9.2f} kB/s  total", file=stream)
    return rates


@dataclass
class _Member:
    kind: str
    name: str
    online: bool = False
    detail: str = ""


def list_session(
    network: SessionConfig, keys: Keys, wait: float, stream: TextIO = sys.stdout
) -> list[_Member]:
    """Who is in the session, listening ``wait`` wall seconds for tokens and status."""
    members: dict[tuple[str, str], _Member] = {}
    inbox: queue.Queue[tuple[str, Any]] = queue.Queue(MAX_QUEUED)

    def on_token(key: str, alive: bool) -> None:
        with contextlib.suppress(queue.Full):
            inbox.put_nowait(("token", (key, alive)))

    def on_sample(key: str, payload: bytes) -> None:
        with contextlib.suppress(queue.Full):  # a status burst: the next one says the same
            inbox.put_nowait(("sample", (key, payload)))

    with ZenohTransport(network) as transport:
        handles = [
            transport.watch_liveliness(f"{keys.root}/**", on_token),
            transport.subscribe(keys.all_robots("status"), on_sample),
            transport.subscribe(f"{keys.all_hub_tokens}/teacher", on_sample),
            transport.subscribe(keys.clock, on_sample),
        ]
        end = time.monotonic() + wait
        while (left := end - time.monotonic()) > 0:
            try:
                what, item = inbox.get(timeout=left)
            except queue.Empty:
                break
            if what == "token":
                _on_token(keys, members, *item)
            else:
                _on_status(keys, members, *item)
        for h in handles:
            h.close()
    order = {"world": 0, "hub": 1, "teacher": 2, "robot": 3, "viewer": 4}
    rows = sorted(members.values(), key=lambda m: (order.get(m.kind, 4), m.name))
    if not rows:
        print(f"nobody in session {keys.session!r} (is the router reachable?)", file=stream)
    for m in rows:
        state = "online" if m.online else "offline"
        print(f"{m.kind:<7} {m.name:<12} {state:<8} {m.detail}".rstrip(), file=stream)
    return rows


def _member(members: dict, kind: str, name: str) -> _Member:
    return members.setdefault((kind, name), _Member(kind, name))


def _on_token(keys: Keys, members: dict, key: str, alive: bool) -> None:
    try:
        parsed = keys.parse(key)
    except FlexmlfdError:
        return
    kinds = {
        KeyKind.ROBOT_TOKEN: "robot",
        KeyKind.HUB_TOKEN: "hub",
        KeyKind.WORLD_TOKEN: "world",
        KeyKind.VIEWER_TOKEN: "viewer",
        KeyKind.TEACHER_TOKEN: "teacher",
    }
    if parsed.kind in kinds:
        name = parsed.owner or "world"
        _member(members, kinds[parsed.kind], name).online = alive


def _on_status(keys: Keys, members: dict, key: str, payload: bytes) -> None:
    try:
        parsed = keys.parse(key)
        env = decode(payload, (Status, TeacherStatus, Clock))
    except FlexmlfdError:
        return
    body = env.body
    if isinstance(body, Status):
        _member(members, "robot", parsed.owner).detail = (
            f"{body.mode:<10} demos {body.n_demos}, corrections {body.n_corrections}, "
            f"requests {body.n_requests}, episode {body.episode}"
            + (", learned" if body.learned else "")
        )
    elif isinstance(body, TeacherStatus):
        queue_text = ", ".join(body.queue) or "empty"
        attached = ", ".join(
            f"{t} ({', '.join(r for r, h in body.held.items() if h == t) or 'free'})"
            for t in body.teachers
        )
        _member(members, "hub", parsed.owner).detail = (
            f"teacher {body.teacher}, {body.phase}, queue {queue_text}, "
            f"busy {100 * body.busy_share:.0f}%" + (f"; attached {attached}" if attached else "")
        )
    elif isinstance(body, Clock) and env.sender == "world":
        _member(
            members, "world", "world"
        ).detail = f"t = {env.time:.1f} s (sim), speed {body.speed:g}, episode {body.episode}"
