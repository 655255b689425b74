"""`flexmlfd check` loads what a launch loads and fails the way the launch would."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w

from deploy.cli import main
from tests.fixtures.paths import BALLSORT

TASK1 = Path(BALLSORT) / "task1.toml"


def _variant(tmp_path: Path, change) -> Path:
    data = tomllib.loads(TASK1.read_text())
    change(data)
    path = tmp_path / "variant.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def _set(*path_and_value):
    *path, value = path_and_value

    def change(data):
        node = data
        for part in path[:-1]:
            node = node[part]
        node[path[-1]] = value

    return change


def _one_robot(data):
    data["robots"] = data["robots"][:1]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (_set("world", "params", "balls_per_staton", 5), "world.params"),
        (_set("world", "params", "noise_sd", -1.0), "world.params.noise_sd"),
        (_set("world", "kind", "balsort"), "world.kind"),
        (_set("world", "kind", "nowhere.task"), "world.kind"),
        (_set("teacher", "oracle", "world_sim.tasks.ballsort.oracles:task9"), "teacher.oracle"),
        (_set("teacher", "oracle", "no_such_package.rules:task1"), "teacher.oracle"),
        (_one_robot, "robots"),
        (_set("robots", 0, "learner", {"classifier": "tree"}), "robots[0].learner.classifier"),
        (_set("robots", 1, "learner", {"gama": 0.1}), "robots[1].learner.gama"),
        (_set("robots", 0, "learner", {"cv": 1}), "robots[0].learner.cv"),
    ],
    ids=[
        "world-param-not-taken",
        "world-param-out-of-range",
        "misspelt-world-kind",
        "world-package-missing",
        "oracle-not-in-module",
        "oracle-does-not-import",
        "too-few-robots",
        "unknown-classifier",
        "unknown-learner-parameter",
        "learner-parameter-out-of-range",
    ],
)
def test_check_names_the_field_a_launch_would_fail_on(tmp_path, capsys, change, field):
    path = _variant(tmp_path, change)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"flexmlfd check: error: {field}:"), err
    assert "\n" not in err and "Traceback" not in err


def test_check_accepts_every_shipped_scenario(capsys):
    for path in sorted(Path("world_sim/tasks").glob("*/scenarios/*.toml")):
        assert main(["check", str(path)]) == 0, capsys.readouterr().err
        assert "OK" in capsys.readouterr().out


def test_check_notes_observed_features_without_a_declared_range(tmp_path, capsys):
    def drop_ranges(data):
        for robot in data["robots"]:
            robot["features"].pop("ranges")
        data["robots"][1]["features"]["ranges"] = {"R": [0, 255]}

    assert main(["check", str(TASK1)]) == 0
    assert "note:" not in capsys.readouterr().out
    assert main(["check", str(_variant(tmp_path, drop_ranges))]) == 0
    notes = [line for line in capsys.readouterr().out.splitlines() if line.startswith("note:")]
    assert notes == [
        "note: no declared range for R, G, B (robots A): the distance gate measures them by"
        " their spread so far; declare features.ranges (docs/scenarios.md)",
        "note: no declared range for G, B (robots B): the distance gate measures them by"
        " their spread so far; declare features.ranges (docs/scenarios.md)",
    ]


def test_up_refuses_a_bad_scenario_before_starting_anything(tmp_path):
    path = _variant(tmp_path, _set("world", "params", "balls_per_staton", 5))
    data = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "up", str(path), "--data-dir", str(data)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "world.params: the world takes no parameter 'balls_per_staton'" in done.stderr
    assert not (data / "logs").exists(), "no child was started"
