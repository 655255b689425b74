"""``flexmlfd up --teacher tui|none`` and ``up`` stopped by SIGTERM, over real processes.

tui: the hub's UI runs in the launcher's own terminal (tmux); quitting it ends the run,
the launcher stops the rest and prints the summary once the UI has released the screen.
none: the launcher starts no hub; a hub attached from elsewhere ends the run when its
evaluation is done. SIGTERM: every child stops, the summary is a readable table and the
last line says how the run stopped.
"""

from __future__ import annotations

import json
import os
import re
import signal
import sys

import pytest

from tests.fixtures.processes import REPO, exit_code, free_port, wait_until
from tests.fixtures.tmux import Tmux, read_task1_request

pytestmark = pytest.mark.integration

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"
HEADER = "┃ robot ┃ demos ┃ corr. ┃ learned at ┃ acc. learn ┃ acc. eval ┃ eval req. ┃ sent ┃"


def _children_gone(up_log: str) -> bool:
    """Every process the launcher logged as started has exited."""
    pids = [int(p) for p in re.findall(r"started \S+ \(pid (\d+)\)", up_log)]
    assert pids, up_log

    def gone(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        return False

    return all(gone(pid) for pid in pids)


def test_up_with_the_tui_teacher_in_its_own_terminal(tmp_path, session_name):
    """In tmux: the UI comes up in up's terminal, a demonstration key is taken, q ends the
    run; the launcher stops the fleet and prints the summary on the released screen, and
    its own log went to DATA_DIR/logs/up.log, not the screen."""
    tmux = Tmux(f"flexmlfd-{session_name}")
    data = tmp_path / "run"
    up = [sys.executable, "-m", "deploy.cli", "up", TASK1, "--teacher", "tui", "--speed", "20"]
    up += ["--session", session_name, "--data-dir", str(data), "--timeout", "150"]
    up += ["--router-endpoint", f"tcp/127.0.0.1:{free_port()}"]
    # COLUMNS/LINES of the test's environment would override the terminal's size
    env = "env -u COLUMNS -u LINES TERM=xterm-256color"
    command = f"cd {REPO} && {env} {' '.join(up)}; echo UP-EXITED $?; sleep 60"
    try:
        tmux("new-session", "-d", "-s", tmux.target, "-x", "150", "-y", "45", command)
        tmux.wait_for(r"robot\s+mode", 60)
        shown = read_task1_request(tmux)
        rid, request, action = shown.robot, shown.request_id, shown.right
        names = ("SortLeft", "SortRight", "PassRamp", "Wait", "Leave")
        tmux("send-keys", "-t", tmux.target, str(names.index(action) + 1))
        tmux.wait_for(rf"demonstrated {action} to {rid} \(request #{request}", 20)
        assert "deploy.launcher" not in tmux.screen()  # the launcher logs to its file
        tmux("send-keys", "-t", tmux.target, "q")
        tmux.wait_for("UP-EXITED 0", 40)
        screen = tmux.screen()
    finally:
        tmux.kill()
    assert HEADER in screen and "phase learning" in screen, screen
    assert f"summary: {data / 'summary.json'}" in screen
    up_log = (data / "logs" / "up.log").read_text()
    assert "started hub" in up_log and "started world" in up_log
    assert _children_gone(up_log)
    result = json.loads((data / "summary.json").read_text())
    assert result["teacher"]["kind"] == "tui"
    assert result["robots"][rid]["demonstrations"] == 1


@pytest.mark.slow  # teaches Task 1 to completion
def test_up_with_no_teacher_ends_when_an_attached_hub_is_done(tmp_path, session_name, processes):
    """up --teacher none starts no hub and prints how to attach one; a scripted hub
    attached from another process teaches the fleet, and its evaluation ending ends the
    run with the summary."""
    data, port = tmp_path / "run", free_port()
    up = processes.up(
        "up",
        TASK1,
        session=session_name,
        data_dir=data,
        port=port,
        timeout=150,
        extra=("--teacher", "none"),
    )
    assert wait_until(lambda: "started world" in processes.log("up"), 60), processes.log("up")
    attach = re.search(r"^  (flexmlfd hub .*--teacher tui)$", processes.log("up"), re.M)
    assert attach, processes.log("up")
    assert f"--session {session_name}" in attach.group(1)
    assert "started hub" not in processes.log("up")
    hub = processes.start(
        "hub",
        "hub",
        TASK1,
        "--teacher",
        "scripted",
        "--quiet",
        "--speed",
        "20",
        "--session",
        session_name,
        "--data-dir",
        str(data),
        "--router-endpoint",
        f"tcp/127.0.0.1:{port}",
    )
    assert exit_code(hub, 120) == 0, processes.log("hub")
    assert exit_code(up, 60) == 0, processes.log("up")
    out = processes.log("up")
    assert "the attached hub's evaluation is done" in out
    assert HEADER in out and "phase done" in out, out
    assert f"summary: {data / 'summary.json'}" in out
    assert _children_gone(out)


def test_up_stopped_by_sigterm_prints_the_summary_and_how_it_stopped(
    tmp_path, session_name, processes
):
    """SIGTERM to up (output to a file, as under a supervisor): the children stop, the
    summary is an unwrapped table, the last line names SIGTERM, the code is 143."""
    data = tmp_path / "run"
    up = processes.up("up", TASK1, session=session_name, data_dir=data, port=free_port())
    hub_log = data / "logs" / "hub.log"

    def robots_online() -> bool:
        text = hub_log.read_text() if hub_log.exists() else ""
        return "robot A online" in text and "robot B online" in text

    assert wait_until(robots_online, 90), processes.log("up")
    up.send_signal(signal.SIGTERM)
    assert exit_code(up, 40) == 128 + signal.SIGTERM, processes.log("up")
    out = processes.log("up")
    assert "Traceback" not in out
    assert HEADER + " rejected ┃" in out, out
    last = out.rstrip("\n").splitlines()[-1]
    assert re.fullmatch(
        r"flexmlfd up: stopped by SIGTERM after \d+ s; every process stopped "
        rf"\(exit code 143\); logs: {re.escape(str(data / 'logs'))}",
        last,
    ), last
    assert _children_gone(out)
