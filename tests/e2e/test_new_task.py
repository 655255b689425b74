"""A new task is one folder: copied into a package of its own, outside the repository's
packages, named by one scenario, it runs over real processes and is learned."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fixtures.learning import assert_learned
from tests.fixtures.processes import REPO, exit_code, free_port

pytestmark = pytest.mark.integration

TASK_FOLDER = REPO / "tests/fixtures/lamp_task"
PACKAGE = "lamps_plugin"  # a name no package of the repository has


def install_task(root: Path) -> Path:
    """Copy the task folder to ``root/PACKAGE``; return its scenario, pointed at it."""
    shutil.copytree(TASK_FOLDER, root / PACKAGE, ignore=shutil.ignore_patterns("__pycache__"))
    scenario = root / PACKAGE / "scenarios/lamps.toml"
    scenario.write_text(scenario.read_text().replace("PACKAGE", PACKAGE))
    return scenario


def test_a_task_added_as_one_folder_is_learned_over_real_processes(
    tmp_path, session_name, processes, monkeypatch
):
    plugins = tmp_path / "plugins"
    scenario = install_task(plugins)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(plugins), str(REPO)]))
    assert not (REPO / PACKAGE).exists()

    check = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "check", str(scenario)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert check.returncode == 0, check.stderr
    assert f"world {PACKAGE}" in check.stdout

    data = tmp_path / "run"
    up = processes.up(
        "up", str(scenario), session=session_name, data_dir=data, port=free_port(), timeout=300
    )
    assert exit_code(up, 320) == 0, processes.log("up")
    summary = json.loads((data / "summary.json").read_text())
    assert_learned(summary)
    assert set(summary["robots"]) == {"L1", "L2"}
