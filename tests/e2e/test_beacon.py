"""Beacon homing over real processes: three robots learn in each learning mode with the
scripted teacher, then solve fresh episodes (every robot at a beacon, at most m each)."""

from __future__ import annotations

import json
import sqlite3

import pytest

from tests.fixtures.processes import exit_code, free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _stored_kinds(db) -> dict[str, int]:
    with sqlite3.connect(db) as con:
        return dict(con.execute("SELECT kind, COUNT(*) FROM demos GROUP BY kind").fetchall())


# The late joiner's fetch of the pool is tested in tests/test_fleet.py.
@pytest.mark.parametrize("mode", ["beacon3", "beacon3-offset", "beacon3-common"])
def test_three_robots_learn_beacon_homing(tmp_path, session_name, processes, mode):
    data = tmp_path / "run"
    up = processes.up(
        "up",
        f"world_sim/tasks/beacon/scenarios/{mode}.toml",
        session=session_name,
        data_dir=data,
        port=free_port(),
        speed=10,
        timeout=900,
    )
    assert exit_code(up, 920) == 0, processes.log("up")
    summary = json.loads((data / "summary.json").read_text())
    assert summary["phase"] == "done", summary
    for rid, r in summary["robots"].items():
        assert r["learned"], f"robot {rid} did not learn: {r}"
        assert r["demonstrations"] == r["robot_reported_demos"]
    outcomes = summary["eval_outcomes"]
    assert sum(outcomes.values()) == 3, outcomes  # the world's verdict on every eval episode
    assert outcomes.get("success", 0) >= 2, outcomes  # success: all at beacons, <= m each
    assert outcomes.get("success", 0) >= 2 * outcomes.get("timeout", 0), outcomes
    kinds = {rid: _stored_kinds(data / f"robot-{rid}.sqlite") for rid in summary["robots"]}
    if mode == "beacon3-common":  # one policy: each learns from every robot's demonstrations
        own = {rid: k.get("request", 0) + k.get("correction", 0) for rid, k in kinds.items()}
        for rid, k in kinds.items():
            others = sum(n for r, n in own.items() if r != rid)
            # every teammate's own demonstration reached it (a last one may be in flight)
            assert others - 2 <= k.get("pooled", 0) <= others, kinds
    else:
        assert all("pooled" not in k for k in kinds.values()), kinds  # each its own policy
    if mode == "beacon3-offset":  # robots started one after another
        log = (data / "logs" / "robot-r03.log").read_text()
        assert "starts: robots" in log
