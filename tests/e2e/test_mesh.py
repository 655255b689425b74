"""The fleet over hosts, in the reduced form CI runs: benchmarks/mesh_bench.py with 20
robot processes on 2 hosts (network namespaces), one zenoh router each, linked to the
hub host's router; the hub with two scripted teachers learns beacon homing for 90
simulated seconds. The full run (100 robots on 4 hosts) and its figures are in
docs/performance.md.

Needs root (``ip netns``); it fails, not skips, without it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.fixtures.processes import REPO

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOTS, HOSTS, WINDOW = 20, 2, 90.0


def test_twenty_robots_on_two_hosts_learn_through_a_mesh_of_routers(tmp_path):
    out = tmp_path / "mesh.json"
    argv = [sys.executable, str(REPO / "benchmarks/mesh_bench.py")]
    argv += ["--robots", str(ROBOTS), "--hosts", str(HOSTS), "--window", str(WINDOW)]
    argv += ["--teachers", "2", "--work", str(tmp_path / "work"), "--out", str(out)]
    res = subprocess.run(argv, capture_output=True, text=True, timeout=500, cwd=REPO)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    report = json.loads(out.read_text())

    assert report["died"] == {} and report["tracebacks"] == [], (report["died"], res.stdout)
    assert report["robots_online"] == ROBOTS
    assert report["ended_in_time"], "the window did not end"
    # the world's last clock reached the hub on another router: it ended the session
    assert report["hub_stopped_itself"], "the hub did not see the time limit"
    assert report["world_stopped_at"] >= WINDOW, report["world_stopped_at"]
    # every answer crossed the mesh and was stored by its robot; nothing was rejected
    assert report["demos_not_stored"] == {}
    assert report["rejected"] == 0 and report["probe_rejected"] == 0
    assert set(report["teachers"]) == {"local", "t2"}, report["teachers"]
    assert all(t["answers"] > 0 for t in report["teachers"].values()), report["teachers"]
    hosts = report["hosts"]
    for k in range(1, HOSTS + 1):
        host = hosts[f"host-{k}"]
        assert host["robots"] == ROBOTS // HOSTS
        # its robots asked and were answered, and its traffic left over its own link
        assert host["demos"] >= ROBOTS // HOSTS, (k, host)
        assert host["tx_bytes"] > 200_000, (k, host)
        # its router, its robots and its own fit pool ran in its namespace
        assert host["procs_max"] >= ROBOTS // HOSTS + 2, (k, host)
    # the probe's requests from every host reached the hub host
    expected = WINDOW / 0.05
    for sender in ("hub", *(f"host-{k}" for k in range(1, HOSTS + 1))):
        assert report["latency"][sender]["n"] > expected / 2, (sender, report["latency"])
