"""The run's summary where there is no terminal (a pipe, a log: a hub or ``up`` under a
supervisor that stops it by SIGTERM) is printed unwrapped; on a terminal it fits."""

from __future__ import annotations

import io
import json

from rich.console import Console

from deploy.report import print_summary


def _summary() -> dict:
    robot = {
        "demonstrations": 10,
        "corrections": 0,
        "learned_at": 83.0,
        "autonomous": {"learning": {"accuracy": 1.0}, "evaluating": {"accuracy": None}},
        "eval_requests": 0,
        "messages_sent": {"ack": 10, "act": 90, "request": 20, "status": 141},
        "rejected": 0,
    }
    teacher = {"wait_mean": 1.79, "wait_p95": 2.82, "busy_share": 0.31}
    teacher |= {"requests_answered": 21, "queue_mean": 0.38, "queue_max": 2}
    return {
        "scenario": "task1",
        "session": "task1",
        "sim_time": 97.0,
        "phase": "evaluating",
        "robots": {"A": robot, "B": robot},
        "teacher": teacher,
        "learning_time": 93.0,
    }


def test_the_summary_into_a_pipe_is_not_squashed_to_80_columns():
    out = io.StringIO()
    print_summary(json.loads(json.dumps(_summary())), Console(file=out, width=80))
    text = out.getvalue()
    header = "┃ robot ┃ demos ┃ corr. ┃ learned at ┃ acc. learn ┃ acc. eval ┃ eval req. ┃ sent ┃"
    assert header + " rejected ┃" in text, text
    assert "…" not in text
    last = text.rstrip("\n").splitlines()[-1]
    assert last.startswith("learning time: 93 s") and last.endswith("queue mean 0.38, max 2")


def test_the_summary_on_a_terminal_fits_its_width():
    out = io.StringIO()
    print_summary(_summary(), Console(file=out, width=60, force_terminal=True, color_system=None))
    assert max(len(line) for line in out.getvalue().splitlines()) <= 60


def test_attached_teachers_get_a_table_of_their_own():
    figures = {"answers": 7, "corrections": 2, "passes": 1, "refused": 0}
    figures |= {"busy_share": 0.25, "reaction_mean": 1.5}
    summary = _summary() | {
        "teachers": {
            "local": figures | {"kind": "scripted"},
            "ann": figures | {"kind": "client", "answers": 9, "reaction_mean": None},
        }
    }
    out = io.StringIO()
    print_summary(summary, Console(file=out, width=120))
    text = out.getvalue()
    assert "teachers (local: the hub's own)" in text
    rows = [line for line in text.splitlines() if "│ ann " in line or "│ local " in line]
    assert len(rows) == 2 and "9" in rows[1] and "—" in rows[1], text
    out = io.StringIO()
    print_summary(
        _summary() | {"teachers": {"local": summary["teachers"]["local"]}}, Console(file=out)
    )
    assert "teachers (" not in out.getvalue()  # one teacher: the line above says it all
