"""The human teacher: a terminal UI (Textual) on the same HubCore the scripted teacher uses.

``flexmlfd hub SCENARIO --teacher tui --connect tcp/HOST:7447`` attaches to a running
fleet. The hub loop (``HubRuntime.step``, teacher_hub/node.py) runs from a timer on the
UI's own thread, so the core stays single-threaded and every key acts on the state that
was just drawn. The keys and what they do are in docs/tui.md and behind ``?``.

``flexmlfd teacher SCENARIO --name NAME --tui`` is the same screen for a person attached
to a running hub as one of its teachers (teacher_hub.client.AttachedRuntime): the hub
offers that person one request at a time, ``x`` passes it back; reviewing and repairing
demonstrations stays with the hub's own screen (only the hub may send those).

Pause is hub-side: the hub holds a paused robot's request (it is neither suggested nor
answerable) and corrects nothing of it; the robot itself is not told (there is no such
message) — a waiting robot simply keeps waiting, an autonomous one keeps acting.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import math
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from rich.table import Table
from rich.text import Text
from textual import events
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal
from textual.screen import ModalScreen
from textual.widgets import Footer, Static

from protocol.errors import FlexmlfdError
from protocol.messages import Request
from teacher_hub.client import AttachedRuntime, TeacherClientConfig
from teacher_hub.core import HubCore
from teacher_hub.node import HubConfig, HubRuntime
from teacher_hub.oracles import consult
from teacher_hub.repair import DemoRecord, fetch_demos
from teacher_hub.seats import LOCAL
from teacher_hub.selection import PendingRequest, Selection, get_selection
from teacher_hub.views import AutonomousAction, Phase, RobotView

log = logging.getLogger(__name__)

PUMP_PERIOD = 0.02  # wall seconds between hub loop steps
RENDER_PERIOD = 0.1  # wall seconds between redraws
MAX_ACTION_KEYS = 9
RECENT_KEPT = 100  # autonomous actions per robot a correction can go back to (a robot
# keeps 512): about a minute of Task 1, time for a person to notice and step back

MODE_NAMES = {
    "starting": "starting",
    "autonomous": "autonomous",
    "waiting": "waiting",
    "taught": "being taught",
}
MODE_STYLES = {
    "autonomous": "green",
    "waiting": "bold yellow",
    "being taught": "bold cyan",
    "offline": "red",
    "starting": "dim",
}


def suggested_order(
    queue: Sequence[PendingRequest], selection: Selection, rng: np.random.Generator
) -> list[PendingRequest]:
    """The queue as the selection function f(D) would serve it: f picks the first, then
    f picks among the rest, and so on (for ``random`` this is a random permutation).
    A stateful f (round robin) is copied first: looking ahead serves nobody."""
    selection = copy.deepcopy(selection)
    rest = list(queue)
    out: list[PendingRequest] = []
    while rest:
        pick = selection(rest, rng)
        out.append(pick)
        rest.remove(pick)
    return out


@dataclass(frozen=True)
class Verdict:
    """The oracle's judgement of an autonomous action (shown with hints on)."""

    action: str
    right_action: str | None


class HumanTeacher:
    """The hub's Teacher protocol for a person: it records, the keys act.

    Busy time (the teacher's load, HubCore.add_busy): for each answer, the time from
    when the teacher could start on it — the request reached the hub or the previous
    answer was sent, whichever is later; for a correction, when ``c`` was pressed — to
    the moment the answer was sent.
    """

    def __init__(self) -> None:
        self.paused: set[str] = set()
        self.verdicts: dict[tuple[str, int], Verdict] = {}
        self.recent: dict[str, deque[AutonomousAction]] = {}  # judged autonomous actions
        self.events: deque[tuple[str, str]] = deque(maxlen=100)  # (severity, text)
        self.selected = ""
        self.free_since: float | None = None

    @property
    def serving_robot(self) -> str:
        return self.selected

    def tick(self, hub: HubCore) -> None:
        if self.free_since is None and hub.started_at is not None:
            self.free_since = hub.started_at

    def on_request_closed(self, hub: HubCore, robot_id: str, request_id: int) -> None:
        self.events.append(("information", f"robot {robot_id} withdrew request #{request_id}"))

    def on_autonomous_action(
        self, hub: HubCore, robot_id: str, decision_id: int, action: str, right_action: str | None
    ) -> None:
        self.verdicts[(robot_id, decision_id)] = Verdict(action, right_action)
        while len(self.verdicts) > 1000:
            self.verdicts.pop(next(iter(self.verdicts)))
        recent = self.recent.setdefault(robot_id, deque(maxlen=RECENT_KEPT))
        if all(a.decision_id != decision_id for a in recent):
            recent.append(AutonomousAction(decision_id, action, hub.now))

    def on_taught_action(self, hub: HubCore, robot_id: str, action: str) -> None:
        """The person at the screen sees it; a wrong label is relabelled in the panel."""

    def candidates(self, view: RobotView) -> list[AutonomousAction]:
        """The robot's recent autonomous actions, oldest first, its last one at the end."""
        by_id = {a.decision_id: a for a in self.recent.get(view.robot_id, ())}
        if view.last_autonomous is not None:
            by_id.setdefault(view.last_autonomous.decision_id, view.last_autonomous)
        return [by_id[k] for k in sorted(by_id)][-RECENT_KEPT:]

    def answered(self, hub: HubCore, available_at: float) -> None:
        """Account the busy time of an answer sent now."""
        start = max(available_at, self.free_since if self.free_since is not None else 0.0)
        hub.add_busy(hub.now - start)
        self.free_since = hub.now


class _LogToEvents(logging.Handler):
    """Warnings of the hub (a refused demonstration, ...) become notifications."""

    def __init__(self, events: deque[tuple[str, str]]) -> None:
        super().__init__(logging.WARNING)
        self.events = events

    def emit(self, record: logging.LogRecord) -> None:
        with contextlib.suppress(Exception):  # never let logging break the UI
            self.events.append(("warning", record.getMessage()))


HELP = """\
[b]flexmlfd teacher — keys[/b]

  [b]↑ ↓[/b] or [b]k j[/b]      select the previous / next robot
  [b]Tab[/b] or [b]n[/b]        select the next pending request, in the suggested order
  [b]Shift+Tab[/b]       select the previous pending request
  [b]1 … 9[/b]           demonstrate that action to the selected robot
                  (its own action names are listed under its state)
  [b]c[/b] then [b]1 … 9[/b]     correct the selected robot's last autonomous action
  [b]← →[/b] or [b]h l[/b]      after c: pick an earlier / later autonomous action instead
  [b]Esc[/b]             cancel a correction
  [b]p[/b]               pause / resume the selected robot (the hub holds its request)
  [b]x[/b]               attached to a hub: pass the selected robot's request back
  [b]o[/b]               show / hide the oracle's answer (the scenario's rules)
  [b]?[/b]               this help
  [b]q[/b]               quit: write the session summary; robots keep waiting

  [b]d[/b]               the selected robot's demonstrations: review, forget, relabel

Requests can be answered in any order. An answer labels the state the request shows
(the robot's state when it asked); if the robot's state has changed since, a red
⚠ changed line says so, and the robot stores the label without executing it.
A key that does not apply shows a message and does nothing.

[dim]Esc, q or ? closes this help.[/dim]"""


class HelpScreen(ModalScreen[None]):
    BINDINGS = [
        Binding("escape", "dismiss", "close"),
        Binding("q", "dismiss", "close", show=False),
        Binding("question_mark", "dismiss", "close", show=False),
    ]
    DEFAULT_CSS = """
    HelpScreen { align: center middle; }
    #help { width: 90; height: auto; border: thick $accent; padding: 1 2; background: $panel; }
    """

    def compose(self) -> ComposeResult:
        yield Static(HELP, id="help")


def _fmt(x: float | None, digits: int = 2, none: str = "—") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return f"{x:.{digits}f}"


def _sent(x: float) -> float | None:
    """A telemetry value, or None for the -1 a robot sends for "none" (infinity)."""
    return None if x < 0 else x


def _plain(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.2f}"
    if isinstance(value, list | tuple):
        return f"[{', '.join(map(str, value[:6]))}{', …' if len(value) > 6 else ''}]"
    return str(value)


class TeacherApp(App[dict]):
    """One person teaching the whole fleet through a HubRuntime."""

    TITLE = "flexmlfd teacher"
    CSS = """
    Screen { layout: vertical; }
    #head { height: auto; padding: 0 1; background: $boost; }
    #top { height: auto; }
    #robots { width: 3fr; height: auto; border: round $primary; }
    #queue { width: 2fr; height: auto; border: round $warning; }
    #detail { height: auto; border: round $accent; padding: 0 1; }
    #events { height: 1fr; border: round $surface-lighten-2; padding: 0 1; }
    #metrics { height: auto; border: round $success; padding: 0 1; }
    #prompt { height: auto; padding: 0 1; }
    .narrow #top { layout: vertical; }
    .narrow #robots, .narrow #queue { width: 100%; }
    """
    NARROW = 120  # columns below which the queue goes under the robots
    BINDINGS = [
        Binding("question_mark", "help", "help"),
        Binding("up,k", "move(-1)", "robot ↑", show=False),
        Binding("down,j", "move(1)", "robot ↓"),
        Binding("tab,n", "next_request(1)", "next request", priority=True),
        Binding("shift+tab", "next_request(-1)", "prev request", show=False, priority=True),
        Binding("c", "correct", "correct"),
        Binding("escape", "cancel", "cancel", show=False),
        Binding("left,h", "correction_target(-1)", "earlier action", show=False),
        Binding("right,l", "correction_target(1)", "later action", show=False),
        Binding("p", "pause", "pause/resume"),
        Binding("o", "hints", "oracle"),
        Binding("d", "demos", "demonstrations"),
        Binding("x", "pass_back", "pass", show=False),
        Binding("q", "quit_hub", "quit"),
        Binding("ctrl+c", "quit_hub", "quit", show=False, priority=True),
        *(Binding(str(k), f"action_key({k})", show=False) for k in range(10)),
    ]

    def __init__(
        self, runtime: HubRuntime | AttachedRuntime, stop: threading.Event | None = None
    ) -> None:
        super().__init__()
        self.runtime = runtime
        # the hub's own screen, or a person attached to a hub as one of its teachers (an
        # OfferDesk with the hub core's API): the same keys, on what is offered to them
        self.attached = isinstance(runtime, AttachedRuntime)
        self.hub: HubCore = runtime.hub  # type: ignore[assignment]
        self.stop = stop or threading.Event()
        frontend = self.hub.teacher
        self.teacher = frontend if isinstance(frontend, HumanTeacher) else HumanTeacher()
        self.hub.teacher = self.teacher
        sc = self.hub.scenario
        self.robot_ids: tuple[str, ...] = sc.robot_ids
        self.actions: dict[str, tuple[str, ...]] = {r.id: r.actions.names for r in sc.robots}
        self.teacher.selected = self.robot_ids[0]
        self.correcting: tuple[str, AutonomousAction] | None = None
        self._correct_started = 0.0
        self.hints = False
        self.messages: list[tuple[str, str]] = []  # (severity, text), newest last
        self.shown_request: dict[str, int] = {}  # request id on screen, per robot
        self._order_rng = np.random.default_rng(sc.seed + 104729)
        self._selection = get_selection(sc.teacher.selection)  # knows whom you served
        self._served = 0
        self._order_key: tuple = ()
        self._order: list[PendingRequest] = []
        self._teaching: dict[str, str] = {}  # robot -> demo id sent, not yet acknowledged
        self._phase = self.hub.phase
        self._log_handler = _LogToEvents(self.teacher.events)
        self.pump_errors = 0

    # -- layout -----------------------------------------------------------------------------
    def compose(self) -> ComposeResult:
        yield Static(id="head")
        with Horizontal(id="top"):
            yield Static(id="robots")
            yield Static(id="queue")
        yield Static(id="detail")
        yield Static(id="events")
        yield Static(id="metrics")
        yield Static(id="prompt")
        yield Footer()

    def on_mount(self) -> None:
        self.query_one("#robots").border_title = "robots"
        self.query_one("#queue").border_title = (
            "requests offered to you (the hub allocates them)"
            if self.attached
            else f"requests · suggested order f(D) = {self.hub.scenario.teacher.selection}"
        )
        self.query_one("#metrics").border_title = "teacher"
        self.query_one("#events").border_title = "recent"
        self.set_class(self.size.width < self.NARROW, "narrow")
        logging.getLogger("teacher_hub").addHandler(self._log_handler)
        self.set_interval(PUMP_PERIOD, self._pump)
        self.set_interval(RENDER_PERIOD, self.redraw)
        if self.attached:
            self.say(
                f"teacher {self.runtime.cfg.name} attached to session "
                f"{self.hub.scenario.session}: the hub offers you one request at a time, "
                "x passes it back. ? shows the keys",
            )
        else:
            self.say(
                f"hub {self.hub.hub_id} attached to session {self.hub.scenario.session}; "
                f"recovered {self.runtime.recovered} pending request(s). ? shows the keys",
            )
        self.redraw()

    def on_resize(self, event: events.Resize) -> None:
        self.set_class(event.size.width < self.NARROW, "narrow")

    def on_unmount(self) -> None:
        logging.getLogger("teacher_hub").removeHandler(self._log_handler)

    # -- state ------------------------------------------------------------------------------
    @property
    def selected(self) -> str:
        return self.teacher.selected

    def select(self, rid: str) -> None:
        if self.correcting is not None and self.correcting[0] != rid:
            self.correcting = None
            self.say("correction cancelled", "warning")
        self.teacher.selected = rid
        self.redraw()

    def order(self) -> list[PendingRequest]:
        """Pending requests in the suggested order; paused robots' requests last; those an
        attached teacher holds are not shown (the robot's mode says who has it)."""
        q = self.hub.local_queue
        paused = tuple(sorted(self.teacher.paused))
        key = (*((r.robot_id, r.request_id) for r in q), paused, self._served)
        if key != self._order_key:
            active = [r for r in q if r.robot_id not in self.teacher.paused]
            held = [r for r in q if r.robot_id in self.teacher.paused]
            self._order = suggested_order(active, self._selection, self._order_rng) + held
            self._order_key = key
        return self._order

    def say(self, text: str, severity: str = "information", toast: bool = False) -> None:
        """A message on the prompt line; warnings and errors also pop up (a toast)."""
        self.messages.append((severity, text))
        del self.messages[:-200]
        log.info("teacher: %s", text)
        if toast or severity != "information":
            self.notify(text, severity=severity, timeout=4)  # type: ignore[arg-type]
        if self.is_mounted:
            self._draw_prompt()

    @property
    def last_message(self) -> str:
        return self.messages[-1][1] if self.messages else ""

    def mode(self, view: RobotView) -> str:
        if not view.online:
            return "offline"
        if view.status is None:
            return "starting"
        if view.robot_id in self._teaching:
            return "being taught"
        holder = self.hub.offered.get(view.robot_id, LOCAL)
        if holder != LOCAL:
            return f"with {holder}"  # another teacher holds its request
        if view.robot_id in self.hub.pending:
            return "waiting"
        return MODE_NAMES.get(view.status.mode, view.status.mode)

    # -- the hub loop -----------------------------------------------------------------------
    def _pump(self) -> None:
        if self.stop.is_set():
            self.exit(self.runtime.report())
            return
        try:
            self.runtime.step(0)
            for rid, demo_id in list(self._teaching.items()):
                if demo_id not in self.hub.unacked:
                    del self._teaching[rid]
            while self.teacher.events:
                severity, text = self.teacher.events.popleft()
                self.say(text, severity)
            if self.hub.phase != self._phase:
                self._phase = self.hub.phase
                if self._phase == Phase.EVALUATING:
                    self.say("every robot has learned: evaluating, corrections off", toast=True)
                elif self._phase == Phase.DONE:
                    self.say(
                        "evaluation done: the session is complete. q writes the summary", toast=True
                    )
        except Exception as exc:  # a bug here must not take the teacher's screen away
            self.pump_errors += 1
            log.exception("hub step failed")
            if self.pump_errors <= 3:
                self.say(f"hub step failed: {exc}", "error")

    # -- keys -------------------------------------------------------------------------------
    def action_move(self, delta: int) -> None:
        i = self.robot_ids.index(self.selected)
        self.select(self.robot_ids[(i + delta) % len(self.robot_ids)])

    def action_next_request(self, delta: int) -> None:
        order = self.order()
        if not order:
            self.say("no pending requests", "warning")
            return
        ids = [r.robot_id for r in order]
        if self.selected in ids:
            i = (ids.index(self.selected) + delta) % len(ids)
        else:
            i = 0 if delta > 0 else len(ids) - 1
        self.select(ids[i])

    def action_action_key(self, number: int) -> None:
        rid = self.selected
        actions = self.actions[rid]
        if not 1 <= number <= min(len(actions), MAX_ACTION_KEYS):
            self.say(
                f"robot {rid} has no action {number}: its actions are "
                + ", ".join(f"{i} {a}" for i, a in enumerate(actions[:MAX_ACTION_KEYS], 1)),
                "warning",
            )
            return
        action = actions[number - 1]
        if self.correcting is not None:
            self._send_correction(action)
        else:
            self._demonstrate(rid, action)

    def _demonstrate(self, rid: str, action: str) -> None:
        hub = self.hub
        if rid in self.teacher.paused:
            self.say(f"robot {rid} is paused: p resumes it", "warning")
            return
        req = hub.pending.get(rid)
        late = hub.late_request(rid)
        if req is None and late is not None and self.shown_request.get(rid) == late.request_id:
            self._answer_late(rid, late, action)
            return
        if req is None:
            self.say(
                f"robot {rid} has no open request "
                "(Tab selects one; c then a key corrects its last autonomous action)",
                "warning",
            )
            return
        holder = hub.offered.get(rid, LOCAL)
        if holder != LOCAL:
            self.say(f"request #{req.request_id} of {rid} is with teacher {holder}", "warning")
            return
        if self.shown_request.get(rid) != req.request_id:
            self.shown_request[rid] = req.request_id
            self.redraw()
            self.say(f"robot {rid} has a new request #{req.request_id}: look again", "warning")
            return
        waited = hub.now - req.opened_at
        asked = hub.robots[rid].request
        # the answer labels the state the request shows (the robot's state when it asked)
        seen_at = (
            asked.opened_at if asked is not None and asked.request_id == req.request_id else -1.0
        )
        if not hub.demonstrate(rid, req.request_id, action, seen_at):
            self.say(f"request #{req.request_id} of robot {rid} is no longer open", "warning")
            return
        self.teacher.answered(hub, req.received_at)
        self._selection([req], np.random.default_rng(0))  # a round robin moves on
        self._served += 1
        if hub.unacked:
            self._teaching[rid] = next(reversed(hub.unacked))
        self.say(
            f"demonstrated {action} to {rid} (request #{req.request_id}, waited {waited:.1f} s)"
        )
        self.redraw()

    def _answer_late(self, rid: str, late: Request, action: str) -> None:
        """The request on screen was withdrawn while the person judged it: the answer
        still labels the state shown (the robot stores it and executes nothing)."""
        if not self.hub.demonstrate(rid, late.request_id, action, late.opened_at):
            self.say(f"request #{late.request_id} of robot {rid} is no longer open", "warning")
            return
        self.teacher.answered(self.hub, late.opened_at)
        self._served += 1
        self.say(
            f"demonstrated {action} to {rid} for withdrawn request #{late.request_id} "
            "(stored, not executed)"
        )
        self.redraw()

    def action_correct(self) -> None:
        rid = self.selected
        hub = self.hub
        if rid in self.teacher.paused:
            self.say(f"robot {rid} is paused: p resumes it", "warning")
            return
        if not hub.corrections_enabled:
            why = "the scenario turns them off" if hub.phase == Phase.LEARNING else hub.phase
            self.say(f"corrections are off ({why})", "warning")
            return
        candidates = self.teacher.candidates(hub.robots[rid])
        if not candidates:
            self.say(f"robot {rid} has made no autonomous decision to correct", "warning")
            return
        last = candidates[-1]
        self.correcting = (rid, last)
        self._correct_started = hub.now
        self.say(
            f"correct robot {rid}'s decision #{last.decision_id} ({last.action}): "
            "press the right action's key; ← → pick an earlier or later one, Esc cancels"
        )
        self.redraw()

    def action_correction_target(self, delta: int) -> None:
        if self.correcting is None:
            self.say("← → choose which action to correct, after c", "warning")
            return
        rid, target = self.correcting
        candidates = self.teacher.candidates(self.hub.robots[rid])
        ids = [a.decision_id for a in candidates]
        i = ids.index(target.decision_id) if target.decision_id in ids else len(ids) - 1
        j = min(max(i + delta, 0), len(ids) - 1)
        if j == i:
            self.say("no " + ("earlier" if delta < 0 else "later") + " autonomous action kept")
        self.correcting = (rid, candidates[j])
        self.redraw()

    def _send_correction(self, action: str) -> None:
        assert self.correcting is not None
        rid, target = self.correcting
        self.correcting = None
        hub = self.hub
        if not hub.corrections_enabled:
            self.say("corrections are off now; nothing sent", "warning")
            return
        if action == target.action:
            self.say(
                f"{action} is what robot {rid} did at #{target.decision_id}: nothing to correct",
                "warning",
            )
            return
        if not hub.correct(rid, target.decision_id, action):
            self.say(
                f"robot {rid}'s decision #{target.decision_id} is corrected already", "warning"
            )
            return
        self.teacher.answered(hub, self._correct_started)
        hub.publish_teacher_status()
        self.say(
            f"corrected robot {rid}'s decision #{target.decision_id}: {target.action} → {action}"
        )
        self.redraw()

    def action_cancel(self) -> None:
        if self.correcting is not None:
            self.correcting = None
            self.say("correction cancelled")
            self.redraw()

    def action_pause(self) -> None:
        rid = self.selected
        paused = self.teacher.paused
        if rid in paused:
            paused.discard(rid)
            self.say(f"robot {rid} resumed")
        else:
            paused.add(rid)
            if self.correcting is not None and self.correcting[0] == rid:
                self.correcting = None
            self.say(f"robot {rid} paused: its request is held; p resumes")
        self.redraw()

    def action_hints(self) -> None:
        self.hints = not self.hints
        if self.hints and self.hub.oracle is None:
            self.say("this scenario names no oracle: no hints", "warning")
        self.redraw()

    def action_help(self) -> None:
        self.push_screen(HelpScreen())

    def action_demos(self) -> None:
        if self.attached:
            self.say(
                "demonstrations are reviewed and repaired at the hub's own screen or with "
                "flexmlfd demos (only the hub may forget or relabel)",
                "warning",
            )
            return
        self.push_screen(DemosScreen(self, self.selected))

    def action_pass_back(self) -> None:
        rid = self.selected
        if not self.attached:
            self.say("x passes a request back to the hub, for a teacher attached to it", "warning")
            return
        desk = self.runtime.hub
        if not desk.pass_back(rid):  # type: ignore[union-attr]
            self.say(f"robot {rid}'s request is not offered to you", "warning")
            return
        self.say(f"passed robot {rid}'s request back to the hub")
        self.redraw()

    def _late_shown(self, rid: str) -> Request | None:
        """The withdrawn request still on screen for ``rid``, which an answer labels."""
        late = self.hub.late_request(rid)
        if late is None or self.shown_request.get(rid) != late.request_id:
            return None
        return late

    def action_quit_hub(self) -> None:
        self.exit(self.runtime.report())

    # -- drawing ----------------------------------------------------------------------------
    def redraw(self) -> None:
        # on exit the app stops running first, then its screen's widgets go, while its
        # timers may still tick: a redraw then would find no widget
        if not (self.is_mounted and self.is_running):
            return
        order = self.order()
        for r in order:
            self.shown_request[r.robot_id] = r.request_id
        self.query_one("#head", Static).update(self._head())
        self.query_one("#robots", Static).update(self._robots_table())
        self.query_one("#queue", Static).update(self._queue_table(order))
        self.query_one("#detail", Static).update(self._detail())
        self.query_one("#metrics", Static).update(self._metrics())
        self.query_one("#events", Static).update(self._events())
        self.query_one("#detail").border_title = f"robot {self.selected}"
        self._draw_prompt()

    def _draw_prompt(self) -> None:
        t = Text()
        if self.correcting is not None:
            rid, target = self.correcting
            ids = [a.decision_id for a in self.teacher.candidates(self.hub.robots[rid])]
            back = len(ids) - 1 - ids.index(target.decision_id) if target.decision_id in ids else 0
            where = "the last one" if back == 0 else f"{back} before the last"
            t.append(
                f"CORRECTING robot {rid}'s decision #{target.decision_id} ({target.action}, "
                f"{where}): press the right action's key · ← → another · Esc cancels\n",
                style="bold reverse magenta",
            )
            decided_on = self.hub.robots[rid].decision_states.get(target.decision_id)
            state = (
                "  ".join(f"{k} = {_plain(v)}" for k, v in decided_on.items())
                if decided_on
                else "not known"
            )
            t.append(f"it decided {target.action} on: {state}", style="magenta")
            t.append(self._verdict(rid, target.decision_id, target.action, "  · oracle: "))
            t.append("\n")
        if self.messages:
            severity, text = self.messages[-1]
            style = {"warning": "bold yellow", "error": "bold red"}.get(severity, "")
            t.append(text, style=style)
        self.query_one("#prompt", Static).update(t)

    def _head(self) -> Text:
        hub = self.hub
        sc = hub.scenario
        learned = sum(1 for v in hub.robots.values() if v.learned_at is not None)
        t = Text()
        t.append("flexmlfd teacher", style="bold")
        if self.attached:
            t.append(f" · {self.runtime.cfg.name}, attached to hub {hub.hub_id or '?'}")
            t.append(f" · session {sc.session} · scenario {sc.name}")
        else:
            t.append(f" · hub {hub.hub_id} · session {sc.session} · scenario {sc.name}")
        t.append(f" · t = {hub.now:.1f} s (sim) · episode {hub.episode}")
        t.append(f" · phase {hub.phase}", style="bold green" if hub.phase != "learning" else "")
        t.append(f" · learned {learned}/{len(hub.robots)}")
        if self.hints:
            t.append(" · oracle hints on", style="magenta")
        return t

    def _robots_table(self) -> Table:
        hub = self.hub
        t = Table(expand=True, box=None, padding=(0, 1))
        for col in ("robot", "mode", "conf/thr", "action", "demo/corr", "clean", "last auto"):
            t.add_column(col, no_wrap=True, overflow="ellipsis")
        for rid in self.robot_ids:
            view = hub.robots[rid]
            s = view.status
            mode = self.mode(view)
            mode_text = Text(mode, style=MODE_STYLES.get(mode, ""))
            if rid in self.teacher.paused:
                mode_text.append(" (paused)", style="bold red")
            last = view.last_autonomous
            last_text = Text(f"#{last.decision_id} {last.action}" if last else "—")
            if last and self.hints:
                verdict = self.teacher.verdicts.get((rid, last.decision_id))
                if verdict and verdict.right_action and verdict.right_action != last.action:
                    last_text.append(f" ✗ {verdict.right_action}", style="bold red")
            chosen = rid == self.selected
            t.add_row(
                Text(("▶ " if chosen else "  ") + rid, style="bold" if chosen else ""),
                mode_text,
                f"{_fmt(s.confidence)}/{_fmt(s.confidence_threshold)}" if s else "—",
                (s.action or "—") if s else "—",
                f"{s.n_demos}/{s.n_corrections}" if s else "—",
                (
                    f"{s.clean_episodes}/{hub.scenario.stop.clean_episodes}"
                    + (" ✓" if s.learned else "")
                )
                if s
                else "—",
                last_text,
                style="on grey23" if chosen else "",
            )
        return t

    def _queue_table(self, order: list[PendingRequest]) -> Table | Text:
        if not order:
            return Text("no pending requests", style="dim")
        hub = self.hub
        t = Table(expand=True, box=None, padding=(0, 1))
        for col, width in (("#", 1), ("robot", 5), ("req", 3), ("waited", 6), ("why", 3)):
            t.add_column(col, no_wrap=True, min_width=width)
        t.add_column("proposed", no_wrap=True, overflow="ellipsis")
        for i, r in enumerate(order, 1):
            req = hub.robots[r.robot_id].request
            reason = req.reason if req is not None else "?"
            proposed = (req.proposed or "—") if req is not None else "—"
            paused = r.robot_id in self.teacher.paused
            t.add_row(
                "‖" if paused else str(i),
                r.robot_id + (" (paused)" if paused else ""),
                f"#{r.request_id}",
                f"{max(0.0, hub.now - r.opened_at):.1f} s",
                reason,
                proposed,
                style="reverse" if r.robot_id == self.selected else ("dim" if paused else ""),
            )
        return t

    def _detail(self) -> Table:
        hub = self.hub
        rid = self.selected
        view = hub.robots[rid]
        s = view.status
        out = Table.grid(padding=(0, 1))
        out.add_column(style="bold", no_wrap=True)
        out.add_column()
        paused = " (paused)" if rid in self.teacher.paused else ""
        out.add_row("mode", Text(self.mode(view) + paused))
        state = view.state_dict()
        req = hub.pending.get(rid)
        asked = view.request
        late = self._late_shown(rid) if req is None else None
        if req is not None and asked is not None and asked.request_id == req.request_id:
            shown = dict(zip(asked.features, asked.state, strict=True))  # what an answer labels
            out.add_row("state", Text("  ".join(f"{k} = {_plain(v)}" for k, v in shown.items())))
            if self._moved(rid, shown, state):
                now = "  ".join(f"{k} = {_plain(v)}" for k, v in state.items())
                out.add_row(
                    "⚠ changed",
                    Text(
                        f"since shown: now {now} (an answer labels the state above)",
                        style="bold red",
                    ),
                )
        elif late is not None:
            shown = dict(zip(late.features, late.state, strict=True))
            out.add_row("state", Text("  ".join(f"{k} = {_plain(v)}" for k, v in shown.items())))
        elif state:
            out.add_row("state", Text("  ".join(f"{k} = {_plain(v)}" for k, v in state.items())))
        else:
            out.add_row("state", Text("— (no decision yet)", style="dim"))
        if s is not None and s.state:
            out.add_row(
                "proposed",
                Text(
                    f"{s.proposed or '—'} · confidence {_fmt(s.confidence)} "
                    f"(threshold {_fmt(s.confidence_threshold)}) · distance "
                    f"{_fmt(_sent(s.distance))} (threshold {_fmt(_sent(s.distance_threshold))}) · "
                    f"{s.reason} · policy of {s.policy_size} demonstrations"
                ),
            )
        if req is not None:
            asked = view.request
            why = (
                f"{asked.reason}; proposed {asked.proposed or '—'} at confidence "
                f"{asked.confidence:.2f}"
                if asked is not None and asked.request_id == req.request_id
                else "?"
            )
            out.add_row(
                "request",
                Text(
                    f"#{req.request_id} open, waiting {max(0.0, hub.now - req.opened_at):.1f} s"
                    f" · asked because {why}",
                    style="bold yellow",
                ),
            )
            if asked is not None and asked.request_id == req.request_id and asked.doubted_demo:
                out.add_row(
                    "doubts",
                    Text(
                        f"your label {asked.doubted_action} of {asked.doubted_demo}, stored "
                        "near this state: if it was a slip, relabel it (d)",
                        style="yellow",
                    ),
                )
        elif late is not None:
            out.add_row(
                "request",
                Text(
                    f"#{late.request_id} withdrawn (the robot went on by itself) · an answer "
                    "still labels the state above: stored, not executed",
                    style="yellow",
                ),
            )
        else:
            out.add_row("request", Text("none open", style="dim"))
        truth = hub.truth.get(rid)
        if truth:
            out.add_row(
                "world", Text("  ".join(f"{k}={_plain(v)}" for k, v in truth.items()), style="dim")
            )
        if self.hints:
            out.add_row("oracle", Text(self._hint(rid, truth, state), style="magenta"))
        last = view.last_autonomous
        if last is not None:
            text = Text(f"#{last.decision_id} {last.action} at t={last.at:.1f} s")
            text.append(self._verdict(rid, last.decision_id, last.action, "  "))
            out.add_row("last autonomous", text)
        keys = Text()
        for i, a in enumerate(self.actions[rid][:MAX_ACTION_KEYS], 1):
            keys.append(f" {i} ", style="bold reverse")
            keys.append(f" {a}   ")
        out.add_row("keys", keys)
        return out

    def _verdict(self, rid: str, decision_id: int, action: str, prefix: str) -> Text:
        """The oracle's verdict on an autonomous action, with hints on (else nothing)."""
        verdict = self.teacher.verdicts.get((rid, decision_id))
        if not (self.hints and verdict is not None and verdict.right_action):
            return Text()
        if verdict.right_action == action:
            return Text(f"{prefix}✓ right", style="green")
        return Text(f"{prefix}✗ wrong: {verdict.right_action}", style="bold red")

    def _events(self) -> Text:
        t = Text()
        styles = {"warning": "yellow", "error": "bold red"}
        for severity, text in self.messages[-12:]:
            t.append(text + "\n", style=styles.get(severity, "dim"))
        return t

    def _moved(self, rid: str, shown: dict[str, float], now: dict[str, float]) -> bool:
        """Whether the robot's state moved beyond its answer tolerance since it was shown."""
        spec = self.hub.scenario.robot(rid)
        return any(
            spec.features.moved(k, v, now.get(k, v), spec.answer_tolerance)
            for k, v in shown.items()
        )

    def _hint(self, rid: str, truth: Mapping[str, Any] | None, state: dict[str, float]) -> str:
        if self.hub.oracle is None:
            return "no oracle in this scenario"
        if not truth:
            return "no ground truth yet"
        accepted = consult(self.hub.oracle, rid, truth, state)
        if accepted is None:
            return "the oracle cannot judge this state"
        return f"the scenario's rules say {' or '.join(accepted)}"

    def _metrics(self) -> Text:
        if self.attached:
            return self._own_metrics()
        hub = self.hub
        s = hub.summary()["teacher"]
        demos = sum(v.demos for v in hub.robots.values())
        corrections = sum(v.corrections for v in hub.robots.values())
        refused = sum(v.refused for v in hub.robots.values())
        t = Text()
        t.append(f"demonstrations {demos} · corrections {corrections}")
        if refused:
            t.append(f" · refused {refused}", style="yellow")
        t.append(f" · busy {100 * s['busy_share']:.0f}%")
        t.append(
            f" · wait mean {_fmt(s['wait_mean'], 1)} s, p95 {_fmt(s['wait_p95'], 1)} s"
            f" · queue now {len(hub.pending)}, mean {s['queue_mean']:.2f}, max {s['queue_max']}"
        )
        if s["unacknowledged"]:
            t.append(f" · unacknowledged {s['unacknowledged']}")
        attached = [seat for name, seat in hub.seats.items() if name != LOCAL and seat.online]
        if attached:
            held = ", ".join(
                f"{seat.name} ({seat.offer.robot_id} #{seat.offer.request_id})"
                if seat.offer
                else f"{seat.name} (free)"
                for seat in attached
            )
            t.append(f"\nalso teaching: {held}")
        return t

    def _own_metrics(self) -> Text:
        """An attached teacher's own figures; the fleet's are the hub's."""
        s = self.runtime.report()
        elapsed = self.hub.now - (self.hub.started_at or 0.0)
        busy = 100 * s["busy_time"] / elapsed if elapsed > 0 else 0.0
        t = Text()
        t.append(f"you: answers {s['answers']} · corrections {s['corrections']}")
        t.append(f" · passed {s['passes']} · busy {busy:.0f}%")
        ended = ", ".join(f"{k} {v}" for k, v in sorted(s["offers_closed"].items()))
        if ended:
            t.append(f" · offers ended: {ended}")
        others = [n for n in self.hub.attached_teachers if n != self.runtime.cfg.name]  # type: ignore[attr-defined]
        if others:
            t.append(f"\nalso teaching: {', '.join(others)}")
        return t


class DemosScreen(ModalScreen[None]):
    """One robot's stored demonstrations, listed from the robot itself (its ``demos``
    queryable, on a worker thread): review them, forget one, relabel one. Edits go
    through the hub (HubCore.forget/relabel) and the list reloads once acknowledged."""

    BINDINGS = [
        Binding("escape,q", "dismiss", "close"),
        Binding("up,k", "move(-1)", "↑"),
        Binding("down,j", "move(1)", "↓"),
        Binding("f", "forget", "forget"),
        Binding("r", "relabel", "relabel"),
        Binding("g", "reload", "reload"),
        *(Binding(str(k), f"action_key({k})", show=False) for k in range(10)),
    ]
    DEFAULT_CSS = """
    DemosScreen { align: center middle; }
    #demos { width: 95%; height: auto; max-height: 90%; border: thick $accent;
             padding: 0 1; background: $panel; }
    """
    ROWS_SHOWN = 25

    def __init__(self, teacher_app: TeacherApp, rid: str) -> None:
        super().__init__()
        self.teacher_app = teacher_app
        self.rid = rid
        self.rows: list[DemoRecord] = []
        self.cursor = -1  # index into rows; -1 until loaded (then the newest)
        self.status = "loading…"
        self.relabelling = False
        self.waiting: tuple[str, DemoRecord] | None = None  # (edit id, its target)

    @property
    def hub(self) -> HubCore:
        return self.teacher_app.hub

    def compose(self) -> ComposeResult:
        yield Static(id="demos")

    def on_mount(self) -> None:
        self.action_reload()
        self.set_interval(RENDER_PERIOD, self._poll_edit)

    def action_reload(self) -> None:
        self.status = "loading…"
        self._draw()
        runtime = self.teacher_app.runtime
        keys, rid = self.hub.keys, self.rid

        def fetch() -> None:
            try:
                rows = fetch_demos(runtime.transport, keys, rid, timeout=3.0)
            except FlexmlfdError as exc:
                self.app.call_from_thread(self._failed, str(exc))
            else:
                self.app.call_from_thread(self._loaded, rows)

        self.run_worker(fetch, thread=True, exclusive=True)

    def _loaded(self, rows: list[DemoRecord]) -> None:
        self.rows = rows
        if not 0 <= self.cursor < len(rows):
            self.cursor = len(rows) - 1
        active = sum(d.active for d in rows)
        self.status = f"{active} it learns from, {len(rows) - active} forgotten"
        self._draw()

    def _failed(self, error: str) -> None:
        self.status = f"could not list: {error}"
        self._draw()

    def _selected(self) -> DemoRecord | None:
        return self.rows[self.cursor] if 0 <= self.cursor < len(self.rows) else None

    def action_move(self, delta: int) -> None:
        if self.rows:
            self.cursor = min(max(self.cursor + delta, 0), len(self.rows) - 1)
            self.relabelling = False
            self._draw()

    def action_forget(self) -> None:
        d = self._selected()
        if d is None or not d.active or self.waiting is not None:
            self._say("nothing to forget here" if self.waiting is None else "an edit is pending")
            return
        self.waiting = (self.hub.forget(self.rid, d.demo_id), d)
        self._say(f"forgetting #{d.seq} ({d.action}) of robot {self.rid}…")

    def action_relabel(self) -> None:
        d = self._selected()
        if d is None or not d.active or self.waiting is not None:
            self._say("nothing to relabel here" if self.waiting is None else "an edit is pending")
            return
        self.relabelling = True
        self._say(f"relabel #{d.seq} ({d.action}): press the new action's key, Esc cancels")

    def action_action_key(self, number: int) -> None:
        d = self._selected()
        actions = self.teacher_app.actions[self.rid]
        if not self.relabelling or d is None:
            self._say("r first, then the new action's key")
            return
        if not 1 <= number <= min(len(actions), MAX_ACTION_KEYS) or actions[number - 1] == d.action:
            self._say(f"not a new action for #{d.seq}: its actions are {', '.join(actions)}")
            return
        self.relabelling = False
        action = actions[number - 1]
        self.waiting = (self.hub.relabel(self.rid, d.demo_id, action), d)
        self._say(f"relabelling #{d.seq} of robot {self.rid}: {d.action} → {action}…")

    def action_dismiss(self) -> None:  # type: ignore[override]
        if self.relabelling:
            self.relabelling = False
            self._say("relabel cancelled")
            return
        self.dismiss()

    def _poll_edit(self) -> None:
        if self.waiting is None:
            return
        edit_id, d = self.waiting
        ack = self.hub.edits.results.get(edit_id)
        if ack is None:
            return
        self.waiting = None
        if ack.applied:
            done = "forgot" if ack.op == "forget" else f"relabelled {ack.action}:"
            self._say(f"{done} #{d.seq} of robot {self.rid}; it learns from {ack.n_demos}")
        else:
            self._say(f"robot {self.rid} refused to {ack.op} #{d.seq}: {ack.error}", "warning")
        self.action_reload()

    def _say(self, text: str, severity: str = "information") -> None:
        self.teacher_app.say(text, severity)
        self.status = text
        self._draw()

    def _draw(self) -> None:
        if not self.is_mounted:
            return
        t = Table(
            title=f"demonstrations of robot {self.rid}",
            caption="↑↓ select · f forget · r then 1-9 relabel · g reload · Esc close",
            expand=True,
            box=None,
            padding=(0, 1),
        )
        for col in ("#", "kind", "action", "t (s)", "by", "state", "edited"):
            t.add_column(col, no_wrap=col != "state", overflow="fold")
        first = max(0, min(self.cursor - self.ROWS_SHOWN // 2, len(self.rows) - self.ROWS_SHOWN))
        for i in range(first, min(first + self.ROWS_SHOWN, len(self.rows))):
            d = self.rows[i]
            style = "reverse" if i == self.cursor else ("dim strike" if not d.active else "")
            t.add_row(
                f"▶ {d.seq}" if i == self.cursor else str(d.seq),
                d.kind,
                d.action,
                f"{d.sim_time:.1f}",
                d.teacher or "—",
                d.state_text(),
                d.edited,
                style=style,
            )
        body = Table.grid()
        body.add_row(t)
        body.add_row(Text(self.status, style="bold"))
        self.query_one("#demos", Static).update(body)


def run_tui(cfg: HubConfig, stop: threading.Event | None = None) -> dict:
    """Attach a hub with the terminal UI; returns the summary written when the teacher quits."""
    runtime = HubRuntime(cfg)
    try:
        TeacherApp(runtime, stop).run()
    finally:
        summary = runtime.close()
    return summary


def run_attached_tui(cfg: TeacherClientConfig, stop: threading.Event | None = None) -> dict:
    """Attach the terminal UI to a running hub as one of its teachers; returns this
    teacher's own summary (the fleet's is the hub's)."""
    runtime = AttachedRuntime(cfg, HumanTeacher())
    try:
        TeacherApp(runtime, stop).run()
    finally:
        summary = runtime.close()
    return summary
