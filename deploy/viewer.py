"""The viewer bridge (``flexmlfd view``): a whole session, live, in the Rerun viewer.

It subscribes to every key of a session (``flexmlfd/<session>/**``) and to its liveliness
tokens, decodes every sample with the protocol's strict codec and logs, on the simulation
clock (timeline ``sim_time``), the world in 2D, each robot's mind (confidence and distance
against their thresholds, mode, action, counts), the teacher (queue, who is served, busy
share, request waiting times), the traffic itself (messages and bytes per key and per
message type), every message decoded (``messages/...``, text) and each request's life
(``requests/<robot>``, a table: opened, answered by which demonstration, stored, closed).
A malformed sample becomes a "rejected message" event and a counter.

Zenoh callbacks only push samples onto :class:`protocol.transport.Inbox` queues; the
main thread decodes and logs (zenoh's callbacks must not block or call zenoh). The bridge
can attach to a session that is already running: everything it draws is periodic or
event-driven, and the robots' open requests are fetched with a query at start.

:class:`ViewerBridge` is the network-free core (tests feed it samples directly);
:func:`run` wires it to zenoh and to Rerun's sinks. See docs/viewer.md.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import threading
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from protocol.channel import CappedCounter, Rejections
from protocol.errors import ConfigError, ProtocolError
from protocol.keys import KeyKind, Keys, ParsedKey, check_id
from protocol.messages import (
    ActionCommand,
    ActionDone,
    ActionTruth,
    Clock,
    CommMessage,
    DemoAck,
    DemoEdit,
    Demonstration,
    EditAck,
    Envelope,
    GroundTruth,
    Message,
    Observation,
    PooledDemo,
    Request,
    SharedUpdate,
    Status,
    TeacherStatus,
    WorldSnapshot,
    decode,
    wire_size,
)
from protocol.scenario import Scenario
from protocol.session import SessionConfig
from protocol.transport import Inbox, ZenohTransport
from world_sim.world import Drawing, drawing_class

log = logging.getLogger(__name__)

APPLICATION_ID = "flexmlfd"
TIMELINE = "sim_time"
MAX_KEYS = 512  # distinct keys tracked one by one; more (garbage) are lumped as "other"
REJECTED_EVENTS_LOGGED = 1000  # then one event every hundredth rejection
FILE_FLUSH_TICK = 2.0  # wall seconds between two batches of chunks, when only saving
MAX_SIM_TIME = 1e9  # seconds; a larger (or negative) envelope time is rejected
STATS_EVERY = 10.0  # wall seconds between two progress lines in the bridge's own log

#: Which message type each key kind carries (anything else on that key is rejected).
EXPECTED: Mapping[KeyKind, type[Message] | None] = {
    KeyKind.OBS: Observation,
    KeyKind.ACT: ActionCommand,
    KeyKind.ACT_DONE: ActionDone,
    KeyKind.STATUS: Status,
    KeyKind.REQUEST: Request,
    KeyKind.DEMO: Demonstration,
    KeyKind.ACK: DemoAck,
    KeyKind.EDIT: DemoEdit,
    KeyKind.EDIT_ACK: EditAck,
    KeyKind.TEACHER: TeacherStatus,
    KeyKind.CLOCK: Clock,
    KeyKind.SNAPSHOT: WorldSnapshot,
    KeyKind.SHARED: SharedUpdate,
    KeyKind.COMM: CommMessage,
    KeyKind.GROUP_DEMOS: PooledDemo,
    KeyKind.GROUP_POOL: PooledDemo,
    KeyKind.GROUND_TRUTH: GroundTruth,
    KeyKind.ACT_TRUTH: ActionTruth,
}
#: Keys a robot publishes: the envelope's sender must be that robot.
ROBOT_SENT = frozenset(
    {
        KeyKind.ACT,
        KeyKind.STATUS,
        KeyKind.REQUEST,
        KeyKind.ACK,
        KeyKind.EDIT_ACK,
        KeyKind.SHARED,
        KeyKind.COMM,
    }
)
#: What a robot's status reports as sent and the recording compares with what arrived.
DELIVERY_TYPES = ("status", "act", "request", "ack", "shared", "comm")
#: Keys only the world publishes.
WORLD_SENT = frozenset(
    {
        KeyKind.OBS,
        KeyKind.ACT_DONE,
        KeyKind.CLOCK,
        KeyKind.SNAPSHOT,
        KeyKind.GROUND_TRUTH,
        KeyKind.ACT_TRUTH,
    }
)

#: Kinds sent every step or more often: their decoded payload is logged at most once per
#: PAYLOAD_SAMPLE_PERIOD simulated seconds per key; every other kind, each message.
SAMPLED_PAYLOADS = frozenset(
    {
        KeyKind.OBS,
        KeyKind.ACT,
        KeyKind.ACT_DONE,
        KeyKind.STATUS,
        KeyKind.TEACHER,
        KeyKind.CLOCK,
        KeyKind.SNAPSHOT,
        KeyKind.GROUND_TRUTH,
        KeyKind.ACT_TRUTH,
    }
)
PAYLOAD_SAMPLE_PERIOD = 1.0
MAX_PAYLOAD_TEXT = 4000  # characters of one decoded payload kept in the recording
MAX_REQUEST_LINKS = 4096  # demo id -> request id, per robot, for the acks (oldest dropped)

SERIES = {
    "value": (70, 150, 255),
    "threshold": (255, 120, 60),
}


def _bounded_put(table: dict, key: Any, value: Any) -> None:
    """Insert, dropping the oldest entry beyond MAX_REQUEST_LINKS."""
    table[key] = value
    if len(table) > MAX_REQUEST_LINKS:
        del table[next(iter(table))]


def payload_text(body: Message) -> str:
    """A decoded message body as one line of JSON, cut at MAX_PAYLOAD_TEXT characters."""
    text = json.dumps(body.to_wire(), default=str, separators=(", ", ": "))
    if len(text) > MAX_PAYLOAD_TEXT:
        return f"{text[:MAX_PAYLOAD_TEXT]}… ({len(text)} characters)"
    return text


def has_display() -> bool:
    """Whether a desktop viewer could open a window here (X11 or Wayland)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def default_save_path(scenario: Scenario) -> str:
    return str(scenario.data_path / "session.rrd")


def _check_port(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 65535:
        raise ConfigError(name, f"must be a port in [1, 65535], got {value!r}")


@dataclass(frozen=True)
class ViewerConfig:
    """What the bridge watches and where it sends the recording.

    Sinks (at least one, they combine): ``save`` an .rrd file; ``serve`` a gRPC server on
    ``grpc_port`` plus the web viewer on ``web_port``; ``spawn`` the desktop viewer
    (listening on ``grpc_port``); ``rerun_url`` an already running viewer or server.
    Every bridge of a session uses the same ``recording_id`` (default
    ``flexmlfd-<session>``), so several processes can log into one recording.
    ``traffic_period`` is in simulation seconds; ``fetch_timeout`` (wall seconds) bounds
    the query for the robots' open requests at start (0: do not ask). ``viewer_id`` names
    the bridge's liveliness token (``viewer/<id>``; default ``view-<pid>``).
    """

    scenario: Scenario
    network: SessionConfig
    save: str = ""
    serve: bool = False
    spawn: bool = False
    rerun_url: str = ""
    grpc_port: int = 9876
    web_port: int = 9090
    open_browser: bool = False
    recording_id: str = ""
    traffic_period: float = 1.0
    fetch_timeout: float = 1.0
    hub_ids: tuple[str, ...] = ("hub",)
    viewer_id: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, Scenario):
            raise ConfigError("scenario", f"must be a Scenario, got {type(self.scenario).__name__}")
        if not isinstance(self.network, SessionConfig):
            raise ConfigError(
                "network", f"must be a SessionConfig, got {type(self.network).__name__}"
            )
        if self.network.session != self.scenario.session:
            raise ConfigError(
                "network",
                f"session {self.network.session!r} is not the scenario's {self.scenario.session!r}",
            )
        if not (self.save or self.serve or self.spawn or self.rerun_url):
            raise ConfigError("save", "no output: give save, serve, spawn or rerun_url")
        if self.save and not str(self.save).endswith(".rrd"):
            raise ConfigError("save", f"must be an .rrd file, got {self.save!r}")
        if self.rerun_url and not self.rerun_url.startswith(
            ("rerun://", "rerun+http://", "rerun+https://")
        ):
            raise ConfigError(
                "rerun_url",
                f"must look like rerun+http://host:9876/proxy, got {self.rerun_url!r}",
            )
        _check_port("grpc_port", self.grpc_port)
        _check_port("web_port", self.web_port)
        if self.serve and self.spawn:
            raise ConfigError("spawn", "serve and spawn would both listen on grpc_port; choose one")
        if not isinstance(self.recording_id, str) or len(self.recording_id) > 256:
            raise ConfigError(
                "recording_id", f"must be a string of <= 256 characters, got {self.recording_id!r}"
            )
        if not self.recording_id:
            object.__setattr__(self, "recording_id", f"flexmlfd-{self.scenario.session}")
        if not self.viewer_id:
            object.__setattr__(self, "viewer_id", f"view-{os.getpid()}")
        try:
            check_id(self.viewer_id, "viewer id")
        except ProtocolError as exc:
            raise ConfigError("viewer_id", str(exc)) from None
        for name in ("traffic_period", "fetch_timeout"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(name, f"must be a finite number, got {v!r}")
        if self.traffic_period <= 0:
            raise ConfigError("traffic_period", f"must be > 0, got {self.traffic_period}")
        if not 0 <= self.fetch_timeout <= 30:
            raise ConfigError(
                "fetch_timeout", f"must be in [0, 30] seconds, got {self.fetch_timeout}"
            )
        if not self.hub_ids or isinstance(self.hub_ids, str):
            raise ConfigError("hub_ids", f"must be a non-empty tuple of ids, got {self.hub_ids!r}")
        for hid in self.hub_ids:
            try:
                check_id(hid, "hub id")
            except ProtocolError as exc:
                raise ConfigError("hub_ids", str(exc)) from None
        object.__setattr__(self, "hub_ids", tuple(self.hub_ids))


# -- the default blueprint ------------------------------------------------------------------


def world_bounds(scenario: Scenario) -> rrb.VisualBounds2D | None:
    """The 2D view's initial extent from the task's drawing (None: fit the data)."""
    drawing = task_drawing(scenario)
    extent = drawing.bounds() if drawing is not None else None
    if extent is None:
        return None
    return rrb.VisualBounds2D(x_range=extent[0], y_range=extent[1])


def task_drawing(scenario: Scenario) -> Drawing | None:
    """The scenario's task drawing, or None when the task has none (shown as text)."""
    cls = drawing_class(scenario.world.kind)
    return None if cls is None else cls(scenario.robot_ids, scenario.world.params)


def build_blueprint(
    robot_ids: Sequence[str],
    hub_ids: Sequence[str],
    bounds: rrb.VisualBounds2D | None = None,
) -> rrb.Blueprint:
    """The world and the event log on top; below, a column per robot (confidence and
    distance against their thresholds, counts, its mind) and one for the teacher and the
    traffic; the time panel on the simulation clock."""
    unit = rrb.ScalarAxis(range=(-0.02, 1.02))
    robots = [
        rrb.Vertical(
            rrb.TimeSeriesView(
                origin=f"robots/{rid}/confidence",
                name=f"{rid}: confidence vs threshold",
                axis_y=unit,
            ),
            rrb.TimeSeriesView(
                origin=f"robots/{rid}/distance", name=f"{rid}: distance vs threshold"
            ),
            rrb.Horizontal(
                rrb.TextDocumentView(origin=f"robots/{rid}/state", name=f"{rid}: mind"),
                rrb.TimeSeriesView(
                    origin=f"robots/{rid}/counts", name=f"{rid}: demos, corrections, requests"
                ),
            ),
            name=f"robot {rid}",
        )
        for rid in robot_ids
    ]
    traffic = rrb.Tabs(
        rrb.TimeSeriesView(origin="traffic/rate/key", name="msg/s by key"),
        rrb.TimeSeriesView(origin="traffic/rate/type", name="msg/s by type"),
        rrb.TimeSeriesView(origin="traffic/byte_rate/type", name="bytes/s by type"),
        rrb.TimeSeriesView(origin="traffic/count/key", name="messages by key"),
        rrb.TimeSeriesView(origin="viewer", name="viewer load"),
        rrb.TextLogView(origin="messages", name="messages, decoded"),
        rrb.DataframeView(
            origin="requests",
            name="requests and their demonstrations",
            query=rrb.archetypes.DataframeQuery(timeline=TIMELINE, auto_scroll=True),
        ),
        *[
            rrb.TimeSeriesView(origin=f"robots/{rid}/delivery", name=f"{rid}: sent vs received")
            for rid in robot_ids
        ],
        name="traffic",
    )
    teacher = rrb.Vertical(
        rrb.Horizontal(
            rrb.TimeSeriesView(
                origin="teacher",
                contents=[f"+ teacher/{h}/queue" for h in hub_ids]
                + [f"+ teacher/{h}/busy_share" for h in hub_ids],
                name="teacher: queue, busy share",
            ),
            *[
                rrb.TextDocumentView(origin=f"teacher/{h}/state", name=f"teacher {h}")
                for h in hub_ids
            ],
        ),
        rrb.TimeSeriesView(origin="teacher/waits", name="request waiting times (s)"),
        traffic,
        name="teacher and traffic",
    )
    top = rrb.Horizontal(
        rrb.Spatial2DView(origin="world", name="world", visual_bounds=bounds),
        rrb.TextLogView(origin="log", contents="+ log/events", name="events"),
        column_shares=[3, 2],
    )
    return rrb.Blueprint(
        rrb.Vertical(top, rrb.Horizontal(*robots, teacher), row_shares=[2, 3]),
        rrb.TimePanel(timeline=TIMELINE, expanded=False, play_state="following"),
        rrb.BlueprintPanel(expanded=False),
        rrb.SelectionPanel(expanded=False),
    )


def mind_text(rid: str, s: Status) -> str:
    """A robot's last decision, compactly, as markdown (its "mind" panel)."""
    learned = " · **learned**" if s.learned else ""
    dist = f"{s.distance:.1f} / {s.distance_threshold:.1f}" if s.distance >= 0 else "— (no data)"
    lines = [
        f"**{rid}** {s.mode}{learned}",
        f"proposes **{s.proposed or '—'}** ({s.reason}), last did {s.action or '—'}",
        f"confidence {s.confidence:.2f} / {s.confidence_threshold:.2f}",
        f"distance {dist}",
        f"demos {s.n_demos} · corrections {s.n_corrections} · requests {s.n_requests}",
        f"policy of {s.policy_size} · episode {s.episode} · clean streak {s.clean_episodes}",
        f"rejected {s.rejected}",
    ]
    return "  \n".join(lines)


# -- traffic accounting -----------------------------------------------------------------------


@dataclass
class Traffic:
    """What the bridge received: messages and bytes per normalised key and per type.

    Every sample counts under its key (rejected ones too: they are traffic); under its
    message type only once decoded, else under ``rejected``.
    """

    by_key: Counter[str] = field(default_factory=Counter)
    bytes_by_key: Counter[str] = field(default_factory=Counter)
    by_type: Counter[str] = field(default_factory=Counter)
    bytes_by_type: Counter[str] = field(default_factory=Counter)
    samples: int = 0
    rejected: int = 0
    rejected_by_reason: CappedCounter = field(default_factory=CappedCounter)
    fetched: int = 0  # query replies (open requests), not counted as traffic


@dataclass
class _RobotView:
    mode: str = ""
    action: str = ""
    online: bool = False
    received: Counter[str] = field(default_factory=Counter)  # accepted, by type
    open_requests: dict[int, float] = field(default_factory=dict)  # request id -> opened at
    request_of_demo: dict[str, int] = field(default_factory=dict)  # demo id -> request id
    # acks that arrived before their demonstration (robot and hub publish independently)
    early_acks: dict[str, DemoAck] = field(default_factory=dict)


@dataclass
class _HubView:
    phase: str = ""
    serving: str = ""


class ViewerBridge:
    """Decodes samples of one session and logs them to a Rerun recording stream.

    Single-threaded and network-free: :func:`run` feeds it from its inboxes, tests feed it
    directly. Nothing a sample contains can make it raise.
    """

    def __init__(
        self,
        scenario: Scenario,
        rec: rr.RecordingStream,
        *,
        traffic_period: float = 1.0,
        hub_ids: Sequence[str] = ("hub",),
    ) -> None:
        self.scenario = scenario
        self.keys = Keys(scenario.session)
        self.rec = rec
        self.traffic = Traffic()
        self.rejections = Rejections("viewer")
        self.time = 0.0  # the newest simulation time seen in any envelope
        self._now = 0.0  # the time rows are being logged at
        self.traffic_period = traffic_period
        self.robots: dict[str, _RobotView] = {rid: _RobotView() for rid in scenario.robot_ids}
        self.hubs: dict[str, _HubView] = {h: _HubView() for h in hub_ids}
        self._prefix = self.keys.root + "/"
        self._next_traffic: float | None = None
        self._last_traffic_time = 0.0
        self._last_counts: tuple[Counter[str], Counter[str], Counter[str]] = (
            Counter(),
            Counter(),
            Counter(),
        )
        self._seen_valid: set[str] = set()
        self._payload_logged: dict[str, float] = {}  # sampled key -> time of its last payload
        self._last: dict[str, Any] = {}  # entity -> what was logged there last (see _changed)
        self._unknown_worlds: set[str] = set()
        self._drawing = task_drawing(scenario)
        self._episode = -1
        self._announced = False
        self._early_presence: list[tuple[str, bool]] = []  # before any time was known
        self._layout_changed = False
        self._wall_mark = (time.monotonic(), 0)
        self.max_batch = 0
        self.internal_errors = 0
        self._log_static()

    # -- setup ------------------------------------------------------------------------------
    def _log_static(self) -> None:
        rec = self.rec
        for rid in self.robots:
            self._log_robot_static(rid)
        for hid in self.hubs:
            self._log_hub_static(hid)
        rec.log("viewer/received_per_s", rr.SeriesLines(names="received/s (wall)"), static=True)
        rec.log("viewer/batch", rr.SeriesLines(names="largest batch"), static=True)
        rec.log("viewer/rejected", rr.SeriesLines(names="rejected"), static=True)
        # No static TextLog on log/events: static data hides an entity's temporal rows.

    def _log_hub_static(self, hid: str) -> None:
        self.rec.log(
            f"teacher/{hid}/busy_share",
            rr.SeriesLines(names=f"{hid} busy share", colors=SERIES["threshold"]),
            static=True,
        )
        self.rec.log(
            f"teacher/{hid}/queue",
            rr.SeriesLines(names=f"{hid} queue length", colors=SERIES["value"]),
            static=True,
        )

    def _log_robot_static(self, rid: str) -> None:
        rec = self.rec
        for what in ("confidence", "distance"):
            rec.log(
                f"robots/{rid}/{what}/value",
                rr.SeriesLines(names=what, colors=SERIES["value"]),
                static=True,
            )
            rec.log(
                f"robots/{rid}/{what}/threshold",
                rr.SeriesLines(names="threshold", colors=SERIES["threshold"]),
                static=True,
            )
        rec.log(
            f"robots/{rid}/counts",
            rr.SeriesLines(names=["demonstrations", "corrections", "requests"]),
            static=True,
        )
        rec.log(
            f"robots/{rid}/delivery",
            rr.SeriesLines(
                names=[f"{t} {who}" for t in DELIVERY_TYPES for who in ("sent", "received")]
            ),
            static=True,
        )
        rec.log(
            f"teacher/waits/{rid}",
            rr.SeriesPoints(names=f"{rid} waited", marker_sizes=4.0),
            static=True,
        )

    def _robot(self, rid: str) -> _RobotView:
        view = self.robots.get(rid)
        if view is None:
            view = self.robots[rid] = _RobotView()
            self._log_robot_static(rid)
            self._layout_changed = True
            self._event(f"robot {rid} (not in the scenario) appeared", level="WARN")
        return view

    def take_layout_change(self) -> bool:
        """True once after a robot or hub the blueprint does not show appeared."""
        changed, self._layout_changed = self._layout_changed, False
        return changed

    def blueprint(self) -> rrb.Blueprint:
        return build_blueprint(list(self.robots), list(self.hubs), world_bounds(self.scenario))

    # -- helpers ------------------------------------------------------------------------------
    def _at(self, t: float) -> None:
        self._now = t
        self.rec.set_time(TIMELINE, duration=t)

    def _event(self, text: str, *, level: str = "INFO", entity: str = "") -> None:
        """A line in the session's event log (and in ``entity``'s own log, if given).

        Logged at the newest time seen, not the sender's: senders' clocks differ by a
        step or so (the hub's follows the world's clock, a robot's its observations), and
        events read in the order they happened, e.g. a demonstration before its ack.
        """
        entry = rr.TextLog(text, level=level)
        now = self._now
        self.rec.set_time(TIMELINE, duration=self.time)
        self.rec.log("log/events", entry)
        if entity:
            self.rec.log(entity, entry)
        self.rec.set_time(TIMELINE, duration=now)

    def _normalise(self, key: str) -> str:
        rel = key[len(self._prefix) :] if key.startswith(self._prefix) else key
        if rel not in self.traffic.by_key and len(self.traffic.by_key) >= MAX_KEYS:
            return "other"
        return rel

    # -- samples ------------------------------------------------------------------------------
    def handle(self, key: str, payload: bytes, *, fetched: bool = False) -> None:
        """One sample from the session (``fetched``: a query reply, not counted as traffic)."""
        try:
            self._handle(key, payload, fetched)
        except Exception:  # a bug here must not end the live view
            self.internal_errors += 1
            log.exception("viewer failed on a sample on %s", key)

    def _handle(self, key: str, payload: bytes, fetched: bool) -> None:
        size = wire_size(payload)
        if fetched:
            self.traffic.fetched += 1
        else:
            norm = self._normalise(key)
            self.traffic.samples += 1
            self.traffic.by_key[norm] += 1
            self.traffic.bytes_by_key[norm] += size
        try:
            parsed = self.keys.parse(key)
            expect = EXPECTED.get(parsed.kind, ())
            if expect == ():
                raise ProtocolError(f"nothing is published on {parsed.kind.value} keys")
            env = decode(payload, expect)
            if parsed.kind in ROBOT_SENT and env.sender != parsed.owner:
                raise ProtocolError(
                    f"sender {env.sender!r} may not publish for robot {parsed.owner!r}"
                )
            if parsed.kind in WORLD_SENT and env.sender != "world":
                raise ProtocolError(f"sender {env.sender!r} is not the world")
            if not 0.0 <= env.time <= MAX_SIM_TIME:
                raise ProtocolError(f"envelope.time {env.time!r} is not in [0, {MAX_SIM_TIME:g}]")
        except ProtocolError as exc:
            self._reject(key, size, str(exc))
            return
        if not fetched:
            if parsed.kind in ROBOT_SENT:
                self._robot(parsed.owner).received[env.body.TYPE] += 1
            self.traffic.by_type[env.body.TYPE] += 1
            self.traffic.bytes_by_type[env.body.TYPE] += size
            if key not in self._seen_valid and len(self._seen_valid) < MAX_KEYS:
                self._seen_valid.add(key)
                log.info(
                    "first message on %s (%s from %s)",
                    key[len(self._prefix) :],
                    env.body.TYPE,
                    env.sender,
                )
        self.time = max(self.time, env.time)
        self._at(env.time)
        if not self._announced:  # at the first time known, so a late join starts there
            self._announced = True
            self._event(
                f"viewer attached to session {self.scenario.session!r} (scenario "
                f"{self.scenario.name}, robots {', '.join(self.scenario.robot_ids)})"
            )
            for presence in self._early_presence:
                self.on_presence(*presence)
            self._early_presence.clear()
            self._at(env.time)
        try:
            self._log_payload(key, parsed, env)
            self._dispatch(parsed, env, fetched)
        except Exception as exc:  # a well-formed message we cannot draw must not stop us
            log.warning("cannot show %s on %s: %s", env.body.TYPE, key, exc, exc_info=True)
            self._event(f"cannot show {env.body.TYPE} on {key}: {exc}", level="WARN")

    def _reject(self, key: str, size: int, reason: str) -> None:
        t = self.traffic
        t.rejected += 1
        t.rejected_by_reason.add(reason.split(":")[0])
        t.by_type["rejected"] += 1
        t.bytes_by_type["rejected"] += size
        self.rejections.reject(key, reason)  # the python log, rate-limited
        self._at(self.time)
        self.rec.log("viewer/rejected", rr.Scalars(float(t.rejected)))
        if t.rejected <= REJECTED_EVENTS_LOGGED or t.rejected % 100 == 0:
            where = key[len(self._prefix) :] if key.startswith(self._prefix) else key
            self._event(
                f"rejected message #{t.rejected} on {where} ({size} bytes): {reason}",
                level="WARN",
            )
            self.rec.log("log/rejected", rr.TextLog(f"{where}: {reason}", level="WARN"))

    def _log_payload(self, key: str, parsed: ParsedKey, env: Envelope) -> None:
        """The message itself, decoded, under ``messages/<owner>/<kind>`` (high-rate kinds
        sampled, see SAMPLED_PAYLOADS)."""
        if parsed.kind in SAMPLED_PAYLOADS:
            last = self._payload_logged.get(key)
            if last is None and len(self._payload_logged) >= MAX_KEYS:
                return
            if last is not None and 0 <= env.time - last < PAYLOAD_SAMPLE_PERIOD:
                return
            self._payload_logged[key] = env.time
        entity = "/".join(("messages", *filter(None, (parsed.owner, parsed.kind.value))))
        self.rec.log(
            entity,
            rr.TextLog(f"{env.body.TYPE} from {env.sender}: {payload_text(env.body)}"),
        )

    def _request_row(self, rid: str, request_id: int, event: str, text: str, **values) -> None:
        """One row of ``requests/<robot>``: what happened to request #id, as a table.

        Logged at the newest time seen, as events are: the hub's clock and the robot's
        differ by a step, and a demonstration must not appear after its acknowledgement.
        """
        columns = {"request_id": request_id, "event": event, **values}
        now = self._now
        self.rec.set_time(TIMELINE, duration=self.time)
        self.rec.log(
            f"requests/{rid}",
            rr.TextLog(f"#{request_id} {event}: {text}"),
            rr.AnyValues(**{k: [v] for k, v in columns.items()}),
        )
        self.rec.set_time(TIMELINE, duration=now)

    def _dispatch(self, parsed: ParsedKey, env: Envelope, fetched: bool) -> None:
        kind, owner, body = parsed.kind, parsed.owner, env.body
        if kind in (KeyKind.SHARED, KeyKind.COMM, KeyKind.GROUP_DEMOS):
            self._on_reserved(parsed, env)
        elif isinstance(body, Status):
            self._on_status(owner, env.time, body)
        elif isinstance(body, WorldSnapshot):
            self._on_snapshot(body)
        elif isinstance(body, Observation):
            self._on_obs(owner, body)
        elif isinstance(body, Clock):
            if body.episode != self._episode:
                self._episode = body.episode
                self.rec.log("world/episode", rr.Scalars(float(body.episode)))
                self._event(f"episode {body.episode} (speed x{body.speed:g})")
        elif isinstance(body, Request):
            self._on_request(owner, env.time, body, fetched)
        elif isinstance(body, Demonstration):
            self._on_demo(owner, body)
        elif isinstance(body, DemoAck):
            self._on_ack(owner, body)
        elif isinstance(body, ActionCommand):
            self._robot(owner).action = body.action
            self.rec.set_time(TIMELINE, duration=self.time)
            self.rec.log(
                f"robots/{owner}/events",
                rr.TextLog(f"act {body.action} ({body.mode}, decision {body.decision_id})"),
            )
        elif isinstance(body, ActionDone):
            if not body.ok:
                self._event(
                    f"world refused {owner}'s {body.action}: {body.error}",
                    level="WARN",
                    entity=f"robots/{owner}/events",
                )
        elif isinstance(body, TeacherStatus):
            self._on_teacher(owner, body)
        elif isinstance(body, GroundTruth | ActionTruth):
            pass  # the simulator's answers for the teacher: counted as traffic, not drawn
        else:
            self._event(f"{env.body.TYPE} from {env.sender} on a {kind.value} key")

    def _on_reserved(self, parsed: ParsedKey, env: Envelope) -> None:
        """Shared-state changes, communication actions and group pools."""
        body, rid = env.body, parsed.owner
        entity = f"robots/{rid}/events"
        if isinstance(body, SharedUpdate):
            self._event(f"{rid} shares {body.feature} = {body.value:g}", entity=entity)
            self.rec.log(f"robots/{rid}/shared/{parsed.name}", rr.Scalars(body.value))
        elif isinstance(body, CommMessage):
            values = ", ".join(f"{k}={v:g}" for k, v in body.values.items())
            self._event(
                f"{rid} communicates {body.action} ({values or 'no values'})", entity=entity
            )
        else:
            text = json.dumps(body.to_wire(), default=str, separators=(",", ":"))[:200]
            self._event(f"group {rid}: {body.TYPE} from {env.sender}: {text}")

    # -- robots -------------------------------------------------------------------------------
    def _on_status(self, rid: str, t: float, s: Status) -> None:
        view = self._robot(rid)
        rec = self.rec
        rec.log(f"robots/{rid}/confidence/value", rr.Scalars(s.confidence))
        rec.log(f"robots/{rid}/confidence/threshold", rr.Scalars(s.confidence_threshold))
        if s.distance >= 0:  # -1: no data (infinite)
            rec.log(f"robots/{rid}/distance/value", rr.Scalars(s.distance))
        if s.distance_threshold > 0:
            rec.log(f"robots/{rid}/distance/threshold", rr.Scalars(s.distance_threshold))
        rec.log(
            f"robots/{rid}/counts",
            rr.Scalars([float(s.n_demos), float(s.n_corrections), float(s.n_requests)]),
        )
        rec.log(
            f"robots/{rid}/delivery",
            rr.Scalars(
                [float(n) for t in DELIVERY_TYPES for n in (s.sent.get(t, 0), view.received[t])]
            ),
        )
        if s.mode != view.mode:
            if view.mode:
                self._event(f"{rid}: {view.mode} -> {s.mode}", entity=f"robots/{rid}/events")
            view.mode = s.mode
        mind = mind_text(rid, s)
        if self._changed(f"robots/{rid}/state", mind):
            rec.log(f"robots/{rid}/state", rr.TextDocument(mind, media_type="text/markdown"))

    def _on_obs(self, rid: str, obs: Observation) -> None:
        values = [float(v) for v in obs.values.values()]
        if values:
            self.rec.log(f"robots/{rid}/sensors", rr.Scalars(values))

    def _on_request(self, rid: str, t: float, r: Request, fetched: bool) -> None:
        view = self._robot(rid)
        entity = f"robots/{rid}/events"
        if r.open:
            new = r.request_id not in view.open_requests
            view.open_requests[r.request_id] = r.opened_at
            if new:
                how = " (open when the viewer attached)" if fetched else ""
                self._event(
                    f"{rid} requests a demonstration #{r.request_id}{how}: proposed "
                    f"{r.proposed or '—'}, confidence {r.confidence:.2f}",
                    entity=entity,
                )
                state = ", ".join(f"{n}={v:g}" for n, v in zip(r.features, r.state, strict=False))
                self._request_row(
                    rid,
                    r.request_id,
                    "opened",
                    f"{r.reason}; proposed {r.proposed or '—'}; {state}",
                    reason=r.reason,
                    action=r.proposed,
                    confidence=r.confidence,
                )
            return
        view.open_requests.pop(r.request_id, None)
        if r.reason == "answered":
            wait = max(0.0, t - r.opened_at)
            self.rec.log(f"teacher/waits/{rid}", rr.Scalars(wait))
            self._event(f"{rid} request #{r.request_id} answered after {wait:.2f} s", entity=entity)
            self._request_row(
                rid, r.request_id, "closed", f"answered after {wait:.2f} s", wait=wait
            )
        else:
            self._event(f"{rid} request #{r.request_id} {r.reason}", entity=entity)
            self._request_row(rid, r.request_id, "closed", r.reason, reason=r.reason)

    def _on_demo(self, rid: str, d: Demonstration) -> None:
        what = (
            f"demonstration {d.action} for request #{d.request_id}"
            if d.kind == "request"
            else f"correction {d.action} of decision {d.decision_id}"
        )
        self._event(f"teacher -> {rid}: {what}", entity=f"robots/{rid}/events")
        if d.kind == "request":
            view = self._robot(rid)
            _bounded_put(view.request_of_demo, d.demo_id, d.request_id)
            self._request_row(
                rid,
                d.request_id,
                "demonstration",
                f"{d.action} ({d.demo_id})",
                action=d.action,
                demo_id=d.demo_id,
            )
            if (ack := view.early_acks.pop(d.demo_id, None)) is not None:
                self._ack_row(rid, ack)

    def _ack_row(self, rid: str, a: DemoAck) -> None:
        request_id = self._robot(rid).request_of_demo.pop(a.demo_id, None)
        if request_id is None:
            _bounded_put(self._robot(rid).early_acks, a.demo_id, a)
            return
        self._request_row(
            rid,
            request_id,
            "stored" if a.stored else "refused",
            f"{a.action} (policy of {a.n_demos})" if a.stored else a.error,
            action=a.action,
            demo_id=a.demo_id,
        )

    def _on_ack(self, rid: str, a: DemoAck) -> None:
        kind = "demonstration" if a.kind == "request" else a.kind
        if a.kind == "request":
            self._ack_row(rid, a)
        if a.stored:
            self._event(
                f"{rid} stored {kind} {a.action} (policy of {a.n_demos})",
                entity=f"robots/{rid}/events",
            )
        else:
            self._event(
                f"{rid} refused {kind} {a.action}: {a.error}",
                level="WARN",
                entity=f"robots/{rid}/events",
            )

    # -- teacher ------------------------------------------------------------------------------
    def _on_teacher(self, hid: str, s: TeacherStatus) -> None:
        view = self.hubs.get(hid)
        if view is None:
            view = self.hubs[hid] = _HubView()
            self._log_hub_static(hid)
            self._layout_changed = True
        rec = self.rec
        rec.log(f"teacher/{hid}/queue", rr.Scalars(float(len(s.queue))))
        rec.log(f"teacher/{hid}/busy_share", rr.Scalars(s.busy_share))
        if s.phase != view.phase:
            self._event(f"hub {hid}: phase {view.phase or '—'} -> {s.phase}")
            view.phase = s.phase
        if s.serving != view.serving:
            if s.serving:
                self._event(f"teacher serves {s.serving}", entity=f"teacher/{hid}/events")
            view.serving = s.serving
        lines = [
            f"**{s.teacher} teacher** ({hid}) · {s.phase}",
            f"serving **{s.serving or '—'}**",
            f"queue {', '.join(s.queue) or '—'}",
            f"busy {100 * s.busy_share:.1f} %",
            f"demos {s.demos} · corrections {s.corrections}",
        ]
        rec.log(
            f"teacher/{hid}/state",
            rr.TextDocument("  \n".join(lines), media_type=rr.MediaType.MARKDOWN),
        )

    # -- the world ----------------------------------------------------------------------------
    def _on_snapshot(self, snap: WorldSnapshot) -> None:
        if self._drawing is not None and snap.world == self.scenario.world.kind:
            self._drawing.draw(snap.data, snap.episode, self.rec, self._changed)
            return
        if snap.world not in self._unknown_worlds:
            self._unknown_worlds.add(snap.world)
            self._event(
                f"world kind {snap.world!r} has no 2D drawing; its snapshots are shown as text",
                level="WARN",
            )
        text = json.dumps(snap.data, default=str)[:4000]
        self.rec.log(
            "world/info",
            rr.TextDocument(
                f"### world {snap.world}, episode {snap.episode}\n\n```json\n{text}\n```",
                media_type=rr.MediaType.MARKDOWN,
            ),
        )

    def _changed(self, entity: str, signature: Any) -> bool:
        """Whether ``entity`` would get other data than last time (then remember it)."""
        if self._last.get(entity) == signature:
            return False
        self._last[entity] = signature
        return True

    # -- liveliness ---------------------------------------------------------------------------
    def on_presence(self, key: str, alive: bool) -> None:
        if not self._announced:  # shown at the first simulation time the viewer learns
            self._early_presence.append((key, alive))
            return
        try:
            parsed = self.keys.parse(key)
        except ProtocolError:
            return
        self._at(self.time)
        word = "online" if alive else "offline"
        if parsed.kind is KeyKind.ROBOT_TOKEN:
            self._robot(parsed.owner).online = alive
            self.rec.log(f"robots/{parsed.owner}/online", rr.Scalars(1.0 if alive else 0.0))
            self._event(f"robot {parsed.owner} {word}", entity=f"robots/{parsed.owner}/events")
        elif parsed.kind is KeyKind.HUB_TOKEN:
            self._event(f"hub {parsed.owner} {word}")
        elif parsed.kind is KeyKind.WORLD_TOKEN:
            self._event(f"world {word}")
        elif parsed.kind is KeyKind.VIEWER_TOKEN:
            self._event(f"viewer {parsed.owner} {word}")

    # -- periodic -----------------------------------------------------------------------------
    def tick(self, batch: int = 0) -> None:
        """Log the traffic when a traffic period of simulation time has passed."""
        self.max_batch = max(self.max_batch, batch)
        if self._next_traffic is None:
            if self.traffic.samples:
                self._next_traffic = self.time + self.traffic_period
                self._last_traffic_time = self.time
            return
        if self.time >= self._next_traffic:
            self.log_traffic()

    def log_traffic(self) -> None:
        t = self.time
        self._at(t)
        rec = self.rec
        tr = self.traffic
        span = t - self._last_traffic_time
        old_key, old_type, old_bytes = self._last_counts
        for key, n in tr.by_key.items():
            parts = key.split("/")
            rec.log(["traffic", "count", "key", *parts], rr.Scalars(float(n)))
            rec.log(["traffic", "bytes", "key", *parts], rr.Scalars(float(tr.bytes_by_key[key])))
            if span > 0:
                rec.log(["traffic", "rate", "key", *parts], rr.Scalars((n - old_key[key]) / span))
        for typ, n in tr.by_type.items():
            rec.log(["traffic", "count", "type", typ], rr.Scalars(float(n)))
            rec.log(["traffic", "bytes", "type", typ], rr.Scalars(float(tr.bytes_by_type[typ])))
            if span > 0:
                rec.log(["traffic", "rate", "type", typ], rr.Scalars((n - old_type[typ]) / span))
                rec.log(
                    ["traffic", "byte_rate", "type", typ],
                    rr.Scalars((tr.bytes_by_type[typ] - old_bytes[typ]) / span),
                )
        now = time.monotonic()
        wall0, samples0 = self._wall_mark
        if now > wall0:
            rec.log("viewer/received_per_s", rr.Scalars((tr.samples - samples0) / (now - wall0)))
        rec.log("viewer/batch", rr.Scalars(float(self.max_batch)))
        self._wall_mark = (now, tr.samples)
        self.max_batch = 0
        self._last_counts = (Counter(tr.by_key), Counter(tr.by_type), Counter(tr.bytes_by_type))
        self._last_traffic_time = t
        self._next_traffic = t + self.traffic_period

    def finish(self) -> None:
        """Log the final traffic counts (call once, before the recording is closed)."""
        if not self._announced:
            self._announced = True
            for presence in self._early_presence:
                self.on_presence(*presence)
        if self.traffic.samples:
            self.log_traffic()
        self._at(self.time)
        self._event(
            f"viewer detached: {self.traffic.samples} messages, {self.traffic.rejected} rejected"
        )


# -- the process ------------------------------------------------------------------------------


def open_recording(cfg: ViewerConfig, blueprint: rrb.Blueprint) -> rr.RecordingStream:
    """A recording stream with the configured sinks (file, gRPC server + web viewer, ...)."""
    # Every flush makes one chunk per entity; a file alone needs no low latency, and
    # bigger chunks make it several times smaller (~1.3 kB overhead per chunk).
    file_only = cfg.save and not (cfg.serve or cfg.spawn or cfg.rerun_url)
    batcher = rr.ChunkBatcherConfig(flush_tick=FILE_FLUSH_TICK) if file_only else None
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=cfg.recording_id, batcher_config=batcher)
    sinks: list[Any] = []
    if cfg.save:
        Path(cfg.save).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(cfg.save))
    if cfg.serve:
        sinks.append(rr.GrpcServerSink(port=cfg.grpc_port))
    if cfg.spawn:
        if not has_display():
            log.warning("no DISPLAY or WAYLAND_DISPLAY: the desktop viewer may not open")
        # the viewer binary comes with the SDK, next to this interpreter (the venv may not
        # be on PATH when flexmlfd is run as .venv/bin/flexmlfd)
        exe = Path(sys.executable).with_name("rerun")
        try:
            rr.spawn(
                port=cfg.grpc_port,
                connect=False,
                executable_path=str(exe) if exe.exists() else None,
                recording=rec,
            )
        except RuntimeError as exc:
            raise ConfigError("spawn", f"cannot start the Rerun viewer: {exc}") from None
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{cfg.grpc_port}/proxy"))
    if cfg.rerun_url:
        sinks.append(rr.GrpcSink(cfg.rerun_url))
    rec.set_sinks(*sinks, default_blueprint=blueprint)
    if cfg.serve:
        url = f"rerun+http://127.0.0.1:{cfg.grpc_port}/proxy"
        rr.serve_web_viewer(web_port=cfg.web_port, open_browser=cfg.open_browser, connect_to=url)
        log.info(
            "web viewer: http://127.0.0.1:%d/?url=%s  (native: rerun %s)",
            cfg.web_port,
            url.replace(":", "%3A").replace("/", "%2F").replace("+", "%2B"),
            url,
        )
    if cfg.save:
        log.info("saving the recording to %s", cfg.save)
    return rec


def run(cfg: ViewerConfig, stop: threading.Event | None = None) -> Traffic:
    """Log the session to Rerun until ``stop`` is set; returns what was received."""
    stop = stop or threading.Event()
    sc = cfg.scenario
    keys = Keys(sc.session)
    rec = open_recording(cfg, build_blueprint(sc.robot_ids, cfg.hub_ids, world_bounds(sc)))
    bridge = ViewerBridge(sc, rec, traffic_period=cfg.traffic_period, hub_ids=cfg.hub_ids)
    try:
        with ZenohTransport(cfg.network) as transport:
            inbox, presence = Inbox(), Inbox()
            handles = [
                transport.subscribe(keys.everything, inbox.push),
                transport.watch_liveliness(
                    keys.everything, lambda key, alive: presence.push(key, b"1" if alive else b"")
                ),
                transport.declare_token(keys.viewer_token(cfg.viewer_id)),
            ]
            if cfg.fetch_timeout > 0:
                for key, payload in transport.get(
                    keys.all_robots("request"), timeout=cfg.fetch_timeout
                ):
                    bridge.handle(key, payload, fetched=True)
            log.info("viewer attached to session %s (recording %s)", sc.session, cfg.recording_id)
            next_stats = time.monotonic() + STATS_EVERY
            while not stop.is_set():
                for key, alive in presence.drain():
                    bridge.on_presence(key, bool(alive))
                item = inbox.get(timeout=0.05)
                batch = 0
                if item is not None:
                    bridge.handle(*item)
                    batch = 1
                    for key, payload in inbox.drain(2000):
                        bridge.handle(key, payload)
                        batch += 1
                bridge.tick(batch)
                if bridge.take_layout_change():
                    rec.send_blueprint(bridge.blueprint(), make_active=False, make_default=True)
                if time.monotonic() >= next_stats:
                    next_stats = time.monotonic() + STATS_EVERY
                    log.info(
                        "t=%.1f s: %d messages, %d rejected",
                        bridge.time,
                        bridge.traffic.samples,
                        bridge.traffic.rejected,
                    )
            for handle in handles:
                handle.close()
            for key, payload in inbox.drain(1_000_000):
                bridge.handle(key, payload)
    finally:
        bridge.finish()
        rec.flush(timeout_sec=10.0)
        rec.disconnect()
    log.info(
        "viewer stopped: %d messages (%d rejected) up to t=%.1f s",
        bridge.traffic.samples,
        bridge.traffic.rejected,
        bridge.time,
    )
    return bridge.traffic
