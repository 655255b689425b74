"""Teaching many robots: robot templates, team counts, offset start and common policy
(in memory; the real-process versions are in tests/test_beacon_e2e.py)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from protocol.errors import ConfigError
from protocol.keys import Keys
from protocol.messages import PooledDemo, Status, encode
from protocol.scenario import load_scenario, scenario_from_dict
from robot_agent.core import Mode
from robot_agent.state import StateAssembler
from tests.fixtures.harness import memory_session
from tests.fixtures.paths import BEACON

BEACON3 = Path(BEACON + "beacon3.toml")


def _beacon_dict(**robot_changes) -> dict:
    data = tomllib.loads(BEACON3.read_text())
    data["robots"][0].update(robot_changes)
    return data


def test_a_robot_template_with_count_makes_numbered_robots():
    sc = scenario_from_dict(_beacon_dict(count=12))
    assert sc.robot_ids == tuple(f"r{k:02d}" for k in range(1, 13))
    assert sc.state_names("r05")[-3:] == ("n1", "n2", "n3")  # one team value, not per mate
    for bad, field in ((0, "robots[0].count"), ("7", "robots[0].count")):
        with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
            scenario_from_dict(_beacon_dict(count=bad))


def test_team_counts_count_teammates_by_their_shared_value():
    sc = scenario_from_dict(_beacon_dict(count=4))
    spec = sc.robot("r01")
    state = StateAssembler(spec, spec.team(sc.robot_ids))
    assert state.accepts("r02", "mybeacon") and not state.accepts("r02", "d1")
    state.set_sensors({f: 0.0 for f in state.sensor_features})
    state.receive("r02", {"mybeacon": 2.0})
    state.receive("r03", {"mybeacon": 2.0})
    state.receive("r04", {"mybeacon": -1.0})
    named = dict(zip(state.names, state.vector(), strict=True))
    assert (named["n1"], named["n2"], named["n3"]) == (0.0, 2.0, 0.0)
    state.receive("r03", {"mybeacon": 3.0})  # r03 moved on
    named = dict(zip(state.names, state.vector(), strict=True))
    assert (named["n2"], named["n3"]) == (1.0, 1.0)


def test_team_features_must_be_declared_team_counts():
    data = _beacon_dict()
    data["robots"][0]["features"]["team"] = ["n1", "n2", "n3", "n4"]
    with pytest.raises(ConfigError, match=r"features\.team"):
        scenario_from_dict(data)
    data = _beacon_dict()
    data["robots"][0]["derived"][0]["feature"] = "nothing_shared"
    with pytest.raises(ConfigError, match=r"robots\[0\].derived"):
        scenario_from_dict(data)


def test_pooling_robots_need_the_same_state_features():
    data = _beacon_dict(group="fleet")
    other = dict(data["robots"][0], id="x", group="fleet")
    other.pop("count")
    other["features"] = dict(other["features"], o=["d1", "d2", "d3", "a1", "a2"])
    data["robots"].append(other)
    with pytest.raises(ConfigError, match="same state features"):
        scenario_from_dict(data)


def _status(autonomy: float) -> Status:
    return Status(
        "autonomous", (), (), "", "", 1, 1, "confident", 0.9, 0.5, 0.1, 1.0,
        1, 0, 0, 0, 0, False, {}, 0, autonomy,
    )  # fmt: skip


def test_offset_start_holds_a_robot_until_those_before_it_have_autonomy(tmp_path):
    sc = load_scenario(BEACON + "beacon3-offset.toml", data_dir=str(tmp_path))
    s = memory_session(tmp_path, sc, with_hub=False)
    try:
        r2, r3 = s.robots["r02"].agent, s.robots["r03"].agent
        assert r2.predecessors == ("r01",) and r3.predecessors == ("r01", "r02")
        s.step(30)
        assert r2.mode is Mode.HELD and r2.acting is None  # sensing, not acting
        keys = Keys(sc.session)
        r3.handle(keys.status("r01"), encode(_status(0.9), "r01", 1, 1.0))
        r3.handle(keys.status("r02"), encode(_status(0.5), "r02", 1, 1.0))
        assert r3.mode is Mode.HELD  # r02 is not autonomous enough yet
        r3.handle(keys.status("r02"), encode(_status(0.85), "r02", 2, 1.0))
        assert r3.mode is Mode.STARTING
        s.step(30)
        assert r3.mode is not Mode.HELD and r3.n_requests > 0  # it asks: no data yet
    finally:
        s.close()


def test_common_policy_pools_demonstrations_and_a_late_joiner_fetches_them(tmp_path):
    sc = load_scenario(BEACON + "beacon3-common.toml", data_dir=str(tmp_path))
    s = memory_session(tmp_path, sc)
    try:
        assert s.run_until(lambda: sum(r.agent.n_demos for r in s.robots.values()) >= 6, 120)
        s.pump()
        own = {rid: r.agent.n_demos + r.agent.n_corrections for rid, r in s.robots.items()}
        for rid, robot in s.robots.items():
            kinds = robot.store.counts()
            assert kinds["pooled"] == sum(n for o, n in own.items() if o != rid), (rid, kinds)
            assert len(robot.agent.y) == sum(own.values())  # learns from all of them
        # a robot whose store was lost rejoins and fetches the others' demonstrations
        robot = s.robots["r03"]
        robot.store._db.execute("DELETE FROM demos")
        agent = robot.agent
        agent.X, agent.y = [], []
        fetched = agent.fetch_pool(timeout=1.0)
        assert fetched == own["r01"] + own["r02"]
        assert robot.store.counts()["pooled"] == fetched
        # a pooled demonstration that does not fit is rejected and counted
        bad = PooledDemo("x-1", "r01", "request", "Fly", agent.features, (0.0,) * 10)
        before = agent.rejections.count
        agent.handle(Keys(sc.session).group_demos("fleet"), encode(bad, "r01", 9, 1.0))
        assert agent.rejections.count == before + 1
    finally:
        s.close()
