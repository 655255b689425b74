"""Scenario files: every shipped one loads; a bad field fails with an error naming it."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from protocol.errors import ConfigError
from protocol.scenario import load_scenario, scenario_from_dict

SCENARIOS = sorted(Path("world_sim/tasks").glob("*/scenarios/*.toml"))
TASK1 = Path("world_sim/tasks/ballsort/scenarios/task1.toml")


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path):
    sc = load_scenario(path)
    assert sc.robots and sc.teacher.oracle


def _task1() -> dict:
    return tomllib.loads(TASK1.read_text())


def _set(data: dict, path: str, value) -> dict:
    node = data
    parts = path.split(".")
    for part in parts[:-1]:
        node = node[int(part)] if part.isdigit() else node[part]
    last = parts[-1]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value
    return data


_DELETE = object()


@pytest.mark.parametrize(
    ("path", "value", "named"),
    [
        ("speed", -1.0, "speed"),
        ("speed", "fast", "speed"),
        ("name", "has space", "name"),
        ("bogus", 1, "bogus"),
        ("robots.1.id", "A", "robots"),
        ("robots.1.features.o", [], "robots[1].features.o"),
        ("robots.0.features.o", ["R", "R"], "robots[0].features.o"),
        ("robots.0.features.x", ["R"], "robots[0].features.x"),
        ("robots.0.actions.p", "SortLeft", "robots[0].actions.p"),
        ("robots.0.learner", {"fit_in": "gpu"}, "robots[0].learner.fit_in"),
        ("robots.0.ask_after", -1.0, "robots[0].ask_after"),
        ("robots.0.withdraw_after", -0.5, "robots[0].withdraw_after"),
        ("teacher.selection", "psychic", "teacher.selection"),
        ("teacher.oracle", "no_colon", "teacher.oracle"),
        (
            "teacher.response_time",
            {"kind": "uniform", "low": 3.0, "high": 1.0},
            "teacher.response_time.high",
        ),
        ("teacher.response_time", {"kind": "zipf"}, "teacher.response_time.kind"),
        ("stop.clean_episodes", 0, "stop.clean_episodes"),
        ("world.obs_period", 0.0, "world.obs_period"),
        ("network.router_listen", "localhost", "network.router_listen"),
        ("teacher", _DELETE, "teacher"),
    ],
)
def test_bad_field_is_named(path, value, named):
    data = _set(_task1(), path, value)
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data)
    assert str(err.value).startswith(named), str(err.value)


def test_bad_toml_and_missing_file_are_config_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "missing.toml")


def test_bad_world_param_is_named():
    from world_sim.world import create_world

    sc = load_scenario(TASK1)
    with pytest.raises(ConfigError, match=r"^world.params.noise_sd"):
        create_world(sc.world.kind, {"noise_sd": -3.0}, sc.robot_ids, 0)
    with pytest.raises(ConfigError, match=r"^world.params"):
        create_world(sc.world.kind, {"nonsense": 1}, sc.robot_ids, 0)
    with pytest.raises(ConfigError, match=r"^world.kind"):
        create_world("nowhere.module:World", {}, sc.robot_ids, 0)


def test_overrides_apply():
    sc = load_scenario(TASK1, session="x1", speed=5.0)
    assert (sc.session, sc.speed) == ("x1", 5.0)
    assert str(sc.data_path) == "runs/x1"


TASK3_COMM = Path("world_sim/tasks/ballsort/scenarios/task3-comm.toml")


@pytest.mark.parametrize(
    ("exact", "named"),
    [
        (["Bogus_sent"], "robots[1].features.exact"),
        (["C.PassCount"], "robots[1].features.exact"),
        (["B.PassCount"], "robots[1].features.exact"),  # its own, not a teammate's
        (["A.Bogus"], "robots[1].features.exact"),
        (["A.has space"], "robots[1].features.exact[0]"),
        (["PassCount_sent", "PassCount_sent"], "robots[1].features.exact"),
    ],
)
def test_an_exact_feature_names_one_of_the_robots_state_features(exact, named):
    data = tomllib.loads(TASK3_COMM.read_text())
    data["robots"][1]["features"]["exact"] = exact
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data)
    assert str(err.value).startswith(named), str(err.value)


def test_an_exact_sent_value_or_teammate_copy_names_that_state_feature_alone():
    from protocol.session import SessionConfig
    from robot_agent.node import RobotConfig, exact_features

    data = tomllib.loads(TASK3_COMM.read_text())
    data["robots"][1]["features"]["exact"] = ["PassCount_sent", "A.PassCount"]
    sc = scenario_from_dict(data)
    names = sc.state_names("B")
    exact = [names[i] for i in exact_features(RobotConfig(sc, "B", SessionConfig(session="s")))]
    assert exact == ["PassCount_sent", "A.PassCount"]  # not B's own PassCount


def test_the_scenario_admits_every_selection_function_the_hub_has():
    """protocol cannot import teacher_hub, so it names the functions itself: a function
    added to the hub's table but not here would be refused in every scenario."""
    from protocol.scenario import SELECTIONS as ADMITTED
    from teacher_hub.selection import SELECTIONS as IMPLEMENTED

    assert ADMITTED == IMPLEMENTED
