"""Shared fixtures: free loopback ports, unique session names, CLI subprocesses, and a
test-side zenoh session (opened after every child is spawned: never fork zenoh)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]

# CI runs the property tests on a fixed sequence of examples, so a run is repeatable and a
# new counter-example is found by someone exploring, not by the landing check:
# HYPOTHESIS_PROFILE=explore draws fresh examples (and prints how to reproduce a failure).
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
    """Poll ``cond`` until it holds or ``timeout`` seconds pass (never a bare sleep)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(interval)
    return cond()


def exit_code(proc: subprocess.Popen, timeout: float) -> int | None:
    """``proc``'s exit code, or None if it is still running after ``timeout`` seconds (so
    ``assert exit_code(p, t) == 0, log`` shows the log instead of a bare TimeoutExpired)."""
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        return None


class Processes:
    """CLI subprocesses started by a test; all stopped (SIGINT, then SIGKILL) at teardown."""

    def __init__(self, logdir: Path) -> None:
        self.logdir = logdir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *args: str) -> subprocess.Popen:
        log = (self.logdir / f"{name}.log").open("wb")
        proc = subprocess.Popen(
            [sys.executable, "-m", "deploy.cli", *args],
            cwd=REPO,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
        self.procs[name] = proc
        return proc

    def up(
        self,
        name: str,
        scenario: str,
        *,
        session: str,
        data_dir: Path,
        port: int,
        speed: float = 20,
        timeout: float = 400,
        extra: tuple[str, ...] = (),
    ) -> subprocess.Popen:
        """``flexmlfd up`` a whole session on its own router port and data directory."""
        return self.start(
            name,
            "up",
            scenario,
            "--speed",
            str(speed),
            "--session",
            session,
            "--data-dir",
            str(data_dir),
            "--router-endpoint",
            f"tcp/127.0.0.1:{port}",
            "--no-live",
            "--timeout",
            str(timeout),
            *extra,
        )

    def log(self, name: str) -> str:
        return (self.logdir / f"{name}.log").read_text(errors="replace")

    def stop_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[Processes]:
    logdir = tmp_path / "proc-logs"
    logdir.mkdir()
    procs = Processes(logdir)
    yield procs
    procs.stop_all()


@pytest.fixture
def session_name() -> str:
    return f"t{os.getpid()}-{uuid.uuid4().hex[:8]}"
