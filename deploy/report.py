"""Human-readable views of a run: the live progress table and the final summary."""

from __future__ import annotations

from typing import Any

from rich.console import Console, RenderableType
from rich.measure import Measurement
from rich.table import Table

from protocol.messages import Status, TeacherStatus
from protocol.scenario import Scenario


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f}%"


def progress_table(
    scenario: Scenario, time: float, status: dict[str, Status], teacher: TeacherStatus | None
) -> Table:
    t = Table(title=f"{scenario.name} · session {scenario.session} · t={time:.1f} s (sim)")
    for col in (
        "robot",
        "mode",
        "action",
        "confidence",
        "demos",
        "corrections",
        "clean eps",
        "learned",
    ):
        t.add_column(col)
    for rid in scenario.robot_ids:
        s = status.get(rid)
        if s is None:
            t.add_row(rid, "offline", "", "", "", "", "", "")
            continue
        t.add_row(
            rid,
            s.mode,
            s.action,
            f"{s.confidence:.2f}/{s.confidence_threshold:.2f}",
            str(s.n_demos),
            str(s.n_corrections),
            f"{s.clean_episodes}/{scenario.stop.clean_episodes}",
            "yes" if s.learned else "no",
        )
    if teacher is not None:
        t.caption = (
            f"teacher: {teacher.phase}, serving {teacher.serving or '—'}, "
            f"queue {list(teacher.queue)}, busy {_pct(teacher.busy_share)}"
        )
    return t


#: Widest table printed unwrapped into a file or a pipe (wider ones wrap there too).
MAX_FILE_WIDTH = 400


def print_unwrapped(console: Console, renderable: RenderableType) -> None:
    """Print ``renderable``: on a terminal fitted to its width; into a file or a pipe at
    its natural width. Rich assumes 80 columns where there is no terminal, so the
    summary of a hub whose output goes to a log or a pipe (a launcher's child, a
    process stopped by SIGTERM from a supervisor) came out squashed: wrapped headers,
    truncated columns."""
    if console.is_terminal:
        console.print(renderable)
        return
    if isinstance(renderable, str):
        console.print(renderable, soft_wrap=True)  # one line, however long
        return
    options = console.options.update(max_width=MAX_FILE_WIDTH)
    natural = Measurement.get(console, options, renderable).maximum
    previous = console.width  # print(width=) cannot widen past it; the console's own can
    console.width = max(natural, previous)
    try:
        console.print(renderable)
    finally:
        console.width = previous


def print_summary(summary: dict[str, Any], console: Console | None = None) -> None:
    """The run's result as two tables and a line (``summary`` as the hub writes it)."""
    console = console or Console()
    t = Table(
        title=f"{summary['scenario']} (session {summary['session']}): "
        f"{summary['sim_time']:.0f} s simulated, phase {summary['phase']}"
    )
    for col in (
        "robot",
        "demos",
        "corr.",
        "learned at",
        "acc. learn",
        "acc. eval",
        "eval req.",
        "sent",
        "rejected",
    ):
        t.add_column(col, justify="right")
    kinds = sorted({k for r in summary["robots"].values() for k in r["messages_sent"]})
    sent = Table(title="messages sent, by type")
    sent.add_column("robot")
    for kind in kinds:
        sent.add_column(kind, justify="right")
    for rid, r in summary["robots"].items():
        msgs = r["messages_sent"]
        t.add_row(
            rid,
            str(r["demonstrations"]),
            str(r["corrections"]),
            "—" if r["learned_at"] is None else f"{r['learned_at']:.0f} s",
            _pct(r["autonomous"]["learning"]["accuracy"]),
            _pct(r["autonomous"]["evaluating"]["accuracy"]),
            str(r["eval_requests"]),
            str(sum(msgs.values())),
            str(r["rejected"]),
        )
        sent.add_row(rid, *(str(msgs.get(k, 0)) for k in kinds))
    print_unwrapped(console, t)
    if kinds:  # a run stopped before any robot reported has no messages to show
        print_unwrapped(console, sent)
    tea = summary["teacher"]
    lt = summary["learning_time"]
    wait = (
        "—"
        if tea["wait_mean"] is None
        else (f"{tea['wait_mean']:.2f} s (p95 {tea['wait_p95']:.2f} s)")
    )
    print_unwrapped(
        console,
        f"learning time: {'not reached' if lt is None else f'{lt:.0f} s'} · teacher busy "
        f"{_pct(tea['busy_share'])} · requests answered {tea['requests_answered']} · "
        f"wait {wait} · queue mean {tea['queue_mean']:.2f}, max {tea['queue_max']}",
    )
    attached = {n: f for n, f in summary.get("teachers", {}).items() if f["kind"] == "client"}
    if attached:  # several teachers: each one's share of the teaching
        teachers = Table(title="teachers (local: the hub's own)")
        teachers.add_column("teacher")
        for col in ("answers", "corr.", "passes", "refused", "busy", "reaction"):
            teachers.add_column(col, justify="right")
        for name, f in summary["teachers"].items():
            reaction = "—" if f["reaction_mean"] is None else f"{f['reaction_mean']:.1f} s"
            teachers.add_row(
                name,
                str(f["answers"]),
                str(f["corrections"]),
                str(f["passes"]),
                str(f["refused"]),
                _pct(f["busy_share"]),
                reaction,
            )
        print_unwrapped(console, teachers)
