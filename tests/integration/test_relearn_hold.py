"""The world's clock waits while a robot re-learns (robot/<rid>/relearning), over a real
router and a real world process: faster than real time it stands still while the token
is held and goes on once it is gone; at speed 1 it never waits."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from protocol.keys import Keys
from protocol.session import SessionConfig
from tests.fixtures.faults import Probe
from tests.fixtures.paths import BALLSORT
from tests.fixtures.processes import free_port, wait_until

pytestmark = pytest.mark.integration


def _world_alone(tmp_path: Path) -> Path:
    """Task 1 with a world that starts its clock without waiting for robots."""
    text = Path(BALLSORT + "task1.toml").read_text()
    assert "[world]\n" in text
    path = tmp_path / "task1-world-alone.toml"
    path.write_text(text.replace("[world]\n", "[world]\nwait_for_robots = false\n", 1))
    return path


def _start(processes, tmp_path: Path, session: str, speed: float) -> tuple[Probe, Keys]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ["--session", session, "--speed", str(speed), "--data-dir", str(tmp_path / "run")]
    args += ["--connect", endpoint, "--no-multicast"]
    processes.start("router", "router", "--listen", endpoint, "--no-multicast")
    processes.start("world", "world", str(_world_alone(tmp_path)), *args)
    keys = Keys(session)
    probe = Probe(keys, SessionConfig(session=session, connect=(endpoint,), multicast=False))
    assert wait_until(lambda: len(probe.clock) >= 5, 60), processes.log("world")
    return probe, keys


def _quiet_for(probe: Probe, seconds: float) -> bool:
    """No clock message for ``seconds`` (the world publishes one every 2.5 ms at 20x)."""
    return time.monotonic() - probe.last_clock().at > seconds


def test_the_clock_stands_still_while_a_robot_relearns(tmp_path, session_name, processes):
    probe, keys = _start(processes, tmp_path, session_name, speed=20)
    try:
        token = probe.transport.declare_token(keys.relearning_token("A"))
        assert wait_until(lambda: _quiet_for(probe, 0.2), 10), "the clock did not stop"
        stood_at = probe.last_clock().sim
        # held for another wall second: still nothing, where its pace makes 20 sim s
        assert not wait_until(lambda: probe.last_clock().sim > stood_at, 1.0)
        token.close()
        released = time.monotonic()
        assert wait_until(lambda: probe.last_clock().at > released + 1.5, 10)
        with probe.lock:
            after = [c for c in probe.clock if released + 0.5 < c.at < released + 1.5]
        # it goes on at its pace from where it stood, not catching up the held time
        rate = (after[-1].sim - after[0].sim) / (after[-1].at - after[0].at)
        assert 10 < rate < 30, rate
        assert after[0].sim < stood_at + 0.5 * 20 + 5  # caught up: + 24 or more
    finally:
        probe.close()


def test_at_real_time_the_clock_never_waits(tmp_path, session_name, processes):
    probe, keys = _start(processes, tmp_path, session_name, speed=1)
    try:
        token = probe.transport.declare_token(keys.relearning_token("A"))
        since = probe.last_clock().sim
        assert wait_until(lambda: probe.last_clock().sim > since + 1.5, 5), "the clock waited"
        token.close()
    finally:
        probe.close()
