"""The command line as a user first meets it: a process started with no router to talk to
gives up in seconds with one line that says what to try."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest

from tests.fixtures.processes import REPO, free_port

pytestmark = pytest.mark.integration

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"


def test_a_robot_and_a_world_with_no_router_fail_fast_with_one_line(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    common = [TASK1, "--router-endpoint", endpoint, "--data-dir", str(tmp_path)]
    started = time.monotonic()
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-m", "deploy.cli", name, *common, *extra],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, extra in (("robot", ["--id", "A"]), ("world", []))
    }
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=60)
        took = time.monotonic() - started
        assert proc.returncode == 2, (name, out, err)
        assert took < 10, f"{name} took {took:.1f} s to give up"
        assert err.count("\n") == 1, err
        assert err.startswith(f"flexmlfd {name}: error: cannot reach a zenoh router at {endpoint}")
        assert "--wait" in err and ".rs" not in err and "Traceback" not in err


def test_up_prints_why_a_child_failed(tmp_path):
    """A launch that check cannot foresee: the router's port is taken by another program.
    The router child exits with its one-line error, and up repeats that line itself."""
    squatter = socket.socket()
    squatter.bind(("127.0.0.1", 0))
    squatter.listen()
    port = squatter.getsockname()[1]
    try:
        flags = ["--no-live", "--restart", "none", "--data-dir", str(tmp_path)]
        router = ["--router-endpoint", f"tcp/127.0.0.1:{port}"]
        done = subprocess.run(
            [sys.executable, "-m", "deploy.cli", "up", TASK1, *flags, *router],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        squatter.close()
    assert done.returncode == 1, done.stdout + done.stderr
    lines = [line for line in done.stderr.splitlines() if "router exited with code 2" in line]
    assert lines, done.stderr
    assert f"cannot listen on tcp/127.0.0.1:{port}: the address is in use" in lines[0]
    assert "Traceback" not in done.stderr and ".rs:" not in done.stderr
