"""``flexmlfd echo``, ``list`` and ``hz`` against a live Task 1 session of real processes
(router, world, two robots, the scripted hub) over zenoh on loopback."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time

import pytest

from protocol.keys import Keys
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from tests.fixtures.processes import REPO, free_port

pytestmark = pytest.mark.integration

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"
SPEED = 5


def _cli(command: str, args: list[str], *extra: str, timeout: float = 90) -> str:
    res = subprocess.run(
        [sys.executable, "-m", "deploy.cli", command, TASK1, *extra, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout


def test_echo_list_and_hz_read_a_live_session(tmp_path, session_name, processes):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ["--session", session_name, "--speed", str(SPEED), "--data-dir", str(tmp_path)]
    args += ["--connect", endpoint, "--no-multicast"]
    processes.start("router", "router", "--listen", endpoint, "--no-multicast")
    for rid in ("A", "B"):
        processes.start(f"robot-{rid}", "robot", TASK1, "--id", rid, *args)
    processes.start("world", "world", TASK1, *args)
    processes.start("hub", "hub", TASK1, *args, "--no-exit")
    rrd = str(tmp_path / "view.rrd")
    processes.start("view", "view", TASK1, *args, "--save", rrd, "--viewer-id", "lab-screen")

    # echo: the first demonstrations, decoded
    lines = _cli("echo", args, "robot/*/demo", "--json", "--count", "2", "--duration", "120")
    demos = [json.loads(line) for line in lines.splitlines()]
    assert len(demos) == 2, lines
    for d in demos:
        assert re.fullmatch(r"robot/[AB]/demo", d["key"]) and d["type"] == "demo", d
        assert d["src"] == "hub" and d["body"]["kind"] in ("request", "correction"), d
        assert d["body"]["action"] in ("SortLeft", "SortRight", "PassRamp", "Wait", "Leave")
    pretty = _cli("echo", args, "--robot", "B", "--kind", "status", "--count", "1")
    assert re.match(r"robot/B/status  t=[\d.]+ status from B: mode=\w+ ", pretty), pretty

    # list: both robots with their mode, the hub, the world and the viewer bridge
    listed = _cli("list", args, "--listen-for", "3")
    for rid in ("A", "B"):
        mode = r"(starting|autonomous|waiting|taught|held)"
        assert re.search(rf"^robot +{rid} +online +{mode} +demos \d+", listed, re.M), listed
    assert re.search(r"^hub +hub +online +teacher scripted", listed, re.M), listed
    assert re.search(r"^world +world +online +t = [\d.]+ s \(sim\), speed 5", listed, re.M)
    assert re.search(r"^viewer +lab-screen +online", listed, re.M), listed

    # hz: robot A's observation rate, against what a probe counts over the same seconds
    net = SessionConfig(session=session_name, connect=(endpoint,), multicast=False)
    counted: list[float] = []
    with ZenohTransport(net) as probe:
        sub = probe.subscribe(Keys(session_name).obs("A"), lambda k, p: counted.append(
            time.monotonic()))  # fmt: skip
        out: list[str] = []
        t = threading.Thread(
            target=lambda: out.append(_cli("hz", args, "robot/A/obs", "--duration", "6"))
        )
        t.start()
        t.join(120)
        sub.close()
    total = re.search(r"^robot/A/obs +([\d.]+) msg/s +[\d.]+ kB/s  total$", out[0], re.M)
    assert total, out[0]
    # the probe heard the whole run; hz its last 6 s: compare rates over the middle
    span = counted[-1] - counted[0]
    probe_rate = (len(counted) - 1) / span
    assert abs(float(total.group(1)) - probe_rate) <= 0.2 * probe_rate, (out[0], probe_rate)
    assert probe_rate >= 0.5 * SPEED / 0.1, probe_rate  # the world observes every 0.1 s sim
