"""Human-readable views of a run: the live progress table and the final summary."""

from __future__ import annotations

from typing import Any

from rich.console import Console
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


def print_summary(summary: dict[str, Any], console: Console | None = None) -> None:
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
    console.print(t)
    console.print(sent)
    tea = summary["teacher"]
    lt = summary["learning_time"]
    wait = (
        "—"
        if tea["wait_mean"] is None
        else (f"{tea['wait_mean']:.2f} s (p95 {tea['wait_p95']:.2f} s)")
    )
    console.print(
        f"learning time: {'not reached' if lt is None else f'{lt:.0f} s'} · teacher busy "
        f"{_pct(tea['busy_share'])} · requests answered {tea['requests_answered']} · "
        f"wait {wait} · queue mean {tea['queue_mean']:.2f}, max {tea['queue_max']}"
    )
