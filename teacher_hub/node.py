"""The hub process: a HubCore with a teacher frontend, on a zenoh session.

:class:`HubRuntime` owns the session, the core and its inputs; its :meth:`~HubRuntime.step`
is the hub loop's body (liveliness, recovery of pending requests, inbox). The plain loop
(:func:`run`) calls it with a short wait; the terminal UI (teacher_hub/tui.py) calls it
from a timer on the UI's thread, so the core stays single-threaded either way.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocol.clock import SimClock
from protocol.errors import ConfigError, FlexmlfdError
from protocol.keys import Keys, check_id
from protocol.plugins import load_object
from protocol.scenario import Scenario
from protocol.session import SessionConfig
from protocol.transport import Closeable, Inbox, Transport, ZenohTransport
from teacher_hub.core import HubCore
from teacher_hub.function import FunctionTeacher, TeachFunction
from teacher_hub.scripted import ScriptedTeacher
from teacher_hub.selection import get_selection
from teacher_hub.views import Phase

log = logging.getLogger(__name__)

TEACHERS = ("scripted", "tui", "none")
#: A hub in a Python program may be taught by a function (HubConfig.answer) instead.
FUNCTION_TEACHER = "function"
OTHER_HUB_GRACE = 1.5  # wall seconds a hub token seen at start may take to vanish
HUB_PROBE = 0.5  # wall seconds for which a new hub looks for another one
CONNECT_TIMEOUT = 5.0  # wall seconds to reach the router before looking for other hubs


class HubConflictError(FlexmlfdError):
    """Another hub already serves this session: a request must never be answered twice."""


@dataclass(frozen=True)
class HubConfig:
    scenario: Scenario
    network: SessionConfig
    hub_id: str = "hub"
    summary_path: str = ""
    exit_when_done: bool = True
    teacher: str = ""  # "" = the scenario's teacher.kind; else TEACHERS or FUNCTION_TEACHER
    answer: TeachFunction | None = None  # the function of teacher "function"

    def __post_init__(self) -> None:
        try:
            check_id(self.hub_id, "hub id")
        except Exception as exc:
            raise ConfigError("hub_id", str(exc)) from None
        kinds = (*TEACHERS, FUNCTION_TEACHER)
        if self.teacher and self.teacher not in kinds:
            raise ConfigError("teacher", f"must be one of {', '.join(kinds)}, got {self.teacher!r}")
        if (self.teacher == FUNCTION_TEACHER) != (self.answer is not None):
            raise ConfigError(
                "answer", f"a function is given exactly with teacher {FUNCTION_TEACHER!r}"
            )
        if self.answer is not None and not callable(self.answer):
            raise ConfigError("answer", f"must be callable, got {type(self.answer).__name__}")

    @property
    def teacher_kind(self) -> str:
        """The frontend that answers: scripted (oracle), tui (a person) or none (watch only)."""
        return self.teacher or self.scenario.teacher.kind

    @property
    def decisions_file(self) -> Path:
        """Every robot status and acknowledged demonstration, one JSON object a line."""
        return self.summary_file.with_name("decisions.jsonl")

    @property
    def summary_file(self) -> Path:
        return (
            Path(self.summary_path)
            if self.summary_path
            else (self.scenario.data_path / "summary.json")
        )


def build_hub(cfg: HubConfig, transport, clock: SimClock | None = None) -> HubCore:
    """The hub core with its teacher; ``clock`` guards the world's times (the process
    passes one paced by the scenario's speed; in-memory tests step freely)."""
    sc = cfg.scenario
    rng = np.random.default_rng(sc.seed + 7919)
    oracle = load_object(sc.teacher.oracle, "teacher.oracle") if sc.teacher.oracle else None
    selection = get_selection(sc.teacher.selection)
    hub = HubCore(sc, cfg.hub_id, transport, selection, oracle, rng, clock)
    hub.teacher_kind = cfg.teacher_kind
    if cfg.teacher_kind == "scripted":
        hub.teacher = ScriptedTeacher(sc.teacher, oracle, rng)
    elif cfg.answer is not None:
        hub.teacher = FunctionTeacher(cfg.answer)
    return hub


def live_hubs(transport: Transport, keys: Keys, timeout: float = 1.0) -> list[str]:
    """Hub liveliness tokens present on the session now."""
    session = getattr(transport, "session", None)
    if session is not None:  # zenoh: ask the network for the tokens that exist
        replies = session.liveliness().get(keys.all_hub_tokens, timeout=timeout)
        return sorted({str(r.ok.key_expr) for r in replies if r.ok is not None})
    found: list[str] = []  # in-memory transport: existing tokens are reported at once
    watch = transport.watch_liveliness(
        keys.all_hub_tokens, lambda key, alive: found.append(key) if alive else None
    )
    watch.close()
    return sorted(set(found))


def wait_connected(transport: Transport, timeout: float) -> bool:
    """Wait until the zenoh session has a router or peer (the network answers queries)."""
    session = getattr(transport, "session", None)
    if session is None:
        return True
    deadline = time.monotonic() + timeout
    while True:
        if session.info.routers_zid() or session.info.peers_zid():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)


def refuse_second_hub(
    transport: Transport,
    keys: Keys,
    grace: float = OTHER_HUB_GRACE,
    connect_timeout: float = 0.0,
    probe: float = HUB_PROBE,
) -> None:
    """Raise HubConflictError if another hub serves the session (checked before this hub
    declares its own token).

    With ``connect_timeout``, first wait that long at most for the session to reach the
    network. A liveliness query sent just after connecting may still find nothing, so it
    is repeated for ``probe`` seconds. A token that then vanishes within ``grace`` seconds
    (gone in two queries in a row) is a hub that was just quitting (detach, then attach a
    new one at once)."""
    if connect_timeout > 0 and not wait_connected(transport, connect_timeout):
        log.warning("no router or peer after %.1f s; cannot check for another hub", connect_timeout)
    announced: set[str] = set()  # and whatever the network announces meanwhile
    watch = transport.watch_liveliness(
        keys.all_hub_tokens,
        lambda key, alive: announced.add(key) if alive else announced.discard(key),
    )
    try:
        until = time.monotonic() + probe
        while True:
            others = live_hubs(transport, keys) or sorted(announced)
            if others or time.monotonic() >= until:
                break
            time.sleep(0.1)
    finally:
        watch.close()
    if not others:
        return
    deadline = time.monotonic() + grace
    gone = 0
    while time.monotonic() < deadline:
        time.sleep(0.1)
        now_live = live_hubs(transport, keys)
        gone = 0 if now_live else gone + 1
        if gone >= 2:
            return
        others = now_live or others
    names = ", ".join(k.rsplit("/", 1)[-1] for k in others)
    raise HubConflictError(
        f"another teacher hub ({names}) already serves session {keys.session!r}; "
        "one hub per session (a request must never be answered twice): "
        "stop it first, or use another --session"
    )


class HubRuntime:
    """One hub on its own zenoh session: the core, its subscriptions and the loop step.

    Opening it checks that no other hub serves the session, declares the hub's token and
    asks every robot for its pending request (a hub that joins late or comes back learns
    them). ``close`` writes the session summary and returns it.
    """

    def __init__(self, cfg: HubConfig, transport: Transport | None = None) -> None:
        self.cfg = cfg
        self.transport = transport if transport is not None else ZenohTransport(cfg.network)
        self._owns_transport = transport is None
        self.summary: dict[str, Any] | None = None
        try:
            connect_timeout = CONNECT_TIMEOUT if cfg.network.connect else 0.0
            refuse_second_hub(
                self.transport, Keys(cfg.scenario.session), connect_timeout=connect_timeout
            )
            self.hub = build_hub(cfg, self.transport, SimClock(cfg.scenario.speed))
        except BaseException:
            self._close_transport()
            raise
        cfg.decisions_file.parent.mkdir(parents=True, exist_ok=True)
        self._decisions = cfg.decisions_file.open("a", buffering=1)
        self.hub.telemetry = lambda row: self._decisions.write(json.dumps(row) + "\n")
        self.inbox = Inbox()
        self._handles: list[Closeable] = [
            self.transport.subscribe(k, self.inbox.push) for k in self.hub.subscriptions()
        ]
        self._liveliness = Inbox()
        self.hub.attach(lambda key, alive: self._liveliness.push(key, b"1" if alive else b""))
        self.recovered = self.hub.recover_requests()
        log.info("hub %s up; recovered %d pending request(s)", cfg.hub_id, self.recovered)

    def step(self, wait: float) -> int:
        """One turn of the hub loop: presence changes (recovering the pending request of a
        robot that came online), then every queued sample, waiting up to ``wait`` seconds
        for the first. Returns the number of samples handled."""
        hub = self.hub
        came_online: list[str] = []
        for key, alive in self._liveliness.drain():
            if hub.on_liveliness(key, bool(alive)):
                came_online.append(key.rsplit("/", 1)[-1])
        for rid in came_online:
            hub.recover_requests(rid, timeout=1.0)
        handled = 0
        item = self.inbox.get(timeout=wait)
        if item is not None:
            hub.handle(*item)
            handled = 1
            for key, payload in self.inbox.drain(1000):
                hub.handle(key, payload)
                handled += 1
        return handled

    def report(self) -> dict[str, Any]:
        """The session summary as of now (what a frontend returns when it quits)."""
        return self.hub.summary()

    @property
    def finished(self) -> bool:
        """The evaluation is over, or the scenario's time limit is reached."""
        hub = self.hub
        return hub.phase == Phase.DONE or hub.now >= self.cfg.scenario.stop.max_sim_time

    def close(self) -> dict[str, Any]:
        """Stop, write the session summary (the same file for every teacher) and return it."""
        if self.summary is not None:
            return self.summary
        for h in self._handles:
            h.close()
        self._drain_inbox()
        self.summary = {**self.hub.summary(), "hub_inbox_dropped": self.inbox.dropped}
        # the phase the hub ends in, sent so that it arrives: a launcher that started no
        # hub of its own ends the run when an attached hub says its evaluation is done
        self.hub.publish_teacher_status(reliable=True)
        self.hub.close()
        self._decisions.close()
        self._close_transport()
        cfg = self.cfg
        cfg.summary_file.parent.mkdir(parents=True, exist_ok=True)
        cfg.summary_file.write_text(json.dumps(self.summary, indent=2))
        log.info("hub %s stopped; summary in %s", cfg.hub_id, cfg.summary_file)
        return self.summary

    def _drain_inbox(self) -> None:
        """Handle what arrived before the subscriptions closed, so that the summary counts
        it (a robot's last acknowledgements and statuses, a rejected message), without a
        teacher: nothing is answered once the hub is stopping."""
        teacher, self.hub.teacher = self.hub.teacher, None
        while batch := self.inbox.drain():
            for key, payload in batch:
                self.hub.handle(key, payload)
        self.hub.teacher = teacher  # its figures are in the summary

    def _close_transport(self) -> None:
        if self._owns_transport:
            self.transport.close()

    def __enter__(self) -> HubRuntime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run(cfg: HubConfig, stop: threading.Event | None = None) -> dict:
    """Run the hub without a screen until ``stop`` or the end of the evaluation; returns
    the summary. The terminal UI (teacher_hub.tui.run_tui) runs the same loop on its own
    timer; the CLI chooses between them."""
    stop = stop or threading.Event()
    with HubRuntime(cfg) as runtime:
        while not stop.is_set():
            runtime.step(0.05)
            if cfg.exit_when_done and runtime.finished:
                break
    return runtime.close()
