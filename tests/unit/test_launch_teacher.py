"""``up --teacher``: the launcher's children per teacher and the field's validation."""

from __future__ import annotations

import pytest

from deploy.launcher import LaunchConfig, plan_children
from protocol.errors import ConfigError
from protocol.scenario import load_scenario

TASK1 = "world_sim/tasks/ballsort/scenarios/task1.toml"


def _config(tmp_path, teacher: str) -> LaunchConfig:
    sc = load_scenario(TASK1, data_dir=str(tmp_path))
    return LaunchConfig(sc, [TASK1, "--data-dir", str(tmp_path)], teacher=teacher)


def test_each_teacher_gets_its_hub_or_none(tmp_path):
    scripted = {c.name: c for c in plan_children(_config(tmp_path, ""))}
    assert scripted["hub"].argv[-2:] == ["--teacher", "scripted"]  # the scenario's kind
    assert not scripted["hub"].terminal
    tui = {c.name: c for c in plan_children(_config(tmp_path, "tui"))}
    assert tui["hub"].terminal and "tui" in tui["hub"].argv
    assert tui["hub"].argv[tui["hub"].argv.index("--log-file") + 1] == str(tui["hub"].log_path)
    assert not any(c.terminal for name, c in tui.items() if name != "hub")
    none = {c.name for c in plan_children(_config(tmp_path, "none"))}
    assert none == {"router", "robot-A", "robot-B", "world"}
    assert _config(tmp_path, "none").attach_command == (
        f"flexmlfd hub {TASK1} --data-dir {tmp_path} --teacher tui"
    )


def test_an_unknown_teacher_is_refused_naming_the_field(tmp_path):
    with pytest.raises(ConfigError, match=r"^teacher: must be one of scripted, tui, none, got 'x'"):
        _config(tmp_path, "x")


def test_more_teachers_are_attached_children_named_t2_and_on(tmp_path):
    sc = load_scenario(TASK1, data_dir=str(tmp_path))
    cfg = LaunchConfig(sc, [TASK1, "--data-dir", str(tmp_path)], teachers=3)
    children = {c.name: c for c in plan_children(cfg)}
    assert {"hub", "teacher-t2", "teacher-t3"} <= set(children)
    t3 = children["teacher-t3"]
    assert t3.argv[t3.argv.index("teacher") :][-4:] == ["--name", "t3", "--teacher-seed", "3"]
    assert t3.optional and t3.role == "teacher"  # the run goes on without it
    with pytest.raises(ConfigError, match=r"^teachers: more than one needs the scripted"):
        LaunchConfig(sc, [TASK1], teacher="tui", teachers=2)
    with pytest.raises(ConfigError, match=r"^teachers: must be 1\.\.64, got 0"):
        LaunchConfig(sc, [TASK1], teachers=0)
