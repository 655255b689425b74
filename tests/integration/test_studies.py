"""The study commands (`flexmlfd experiment`, `flexmlfd scale`) over real processes: each
trial is a whole `flexmlfd up` run, and the tables, JSON and plots come from its summary."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tomllib

import psutil
import pytest

from tests.fixtures.processes import REPO, exit_code, jsonl_rows, wait_until

pytestmark = pytest.mark.integration


def flexmlfd(*args: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "deploy.cli", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.mark.slow  # runs the scalability study in small
def test_scale_runs_each_cell_and_reports_load_time_and_memory(tmp_path):
    out = tmp_path / "scale"
    done = flexmlfd(
        "scale",
        "world_sim/tasks/beacon/scenarios/beacon3.toml",
        *("--robots", "1,2", "--modes", "synchronous,common", "--trials", "1"),
        *("--speed", "10", "--max-sim-time", "40", "--out", str(out)),
        *("--mode-scenario", "common=world_sim/tasks/beacon/scenarios/beacon3-common.toml"),
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    report = json.loads((out / "results.json").read_text())
    common = tomllib.loads((out / "n2-common-random" / "scenario-seed-1.toml").read_text())
    assert common["robots"][0]["learner"]["C"] == 10.0, "from the common mode's own file"
    assert common["robots"][0]["group"] == "fleet" and common["robots"][0]["count"] == 2
    rows = {r["n"]: r for r in report["rows"] if r["mode"] == "synchronous"}
    assert set(rows) == {1, 2}
    for n, row in rows.items():
        (trial,) = row["runs"]
        assert len(trial["robots"]) == n, "each robot of the variant ran and reported"
        assert trial["metrics"]["demos_total"] > 0, "the scripted teacher taught in 40 sim s"
        assert 0 < trial["metrics"]["busy_share"] <= 1
        res = trial["resources"]
        # up, router, world, hub and n robots, each its own OS process
        assert res["peak_processes"] >= 4 + n
        assert res["wall_s"] >= 40 / 10, "40 sim s at speed 10 take at least 4 wall s"
        assert 30 < res["peak_robot_rss_mb"] < res["peak_rss_mb"]
        assert row["peak_rss_mb"]["mean"] == pytest.approx(res["peak_rss_mb"])
    # more robots, more processes and memory: the figures are measured, not copied
    assert (
        rows[2]["runs"][0]["resources"]["peak_processes"]
        > rows[1]["runs"][0]["resources"]["peak_processes"]
    )
    table = (out / "results.md").read_text()
    assert "peak memory, all processes (MB)" in table
    assert table.count("| synchronous |") == 2 and table.count("| common |") == 2
    assert (out / "scale.png").stat().st_size > 10_000


@pytest.mark.slow  # runs trials to completion
def test_experiment_tabulates_trials_of_a_task(tmp_path):
    out = tmp_path / "exp"
    done = flexmlfd(
        "experiment",
        "world_sim/tasks/ballsort/scenarios/task1.toml",
        *("--trials", "2", "--speed", "20", "--out", str(out)),
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    report = json.loads((out / "results.json").read_text())
    (row,) = [r for r in report["rows"] if r["scenario"] == "task1"]
    assert row["completed"] == 2, "both trials learned to completion"
    assert row["seeds"] == [1, 2]
    assert row["demonstrations"]["n"] == 4, "two robots in each of two trials"
    table = (out / "results.md").read_text()
    assert table.count("| task1 |") == 2  # the results, and where the requests went
    assert row["requests_by_reason"]["no_data"]["mean"] >= 1  # every robot's first request
    assert row["wrong_labels_stored"]["mean"] == 0  # the fast teacher makes no mistakes
    assert (out / "results.png").stat().st_size > 10_000


def test_a_stopped_experiment_ends_its_running_trial_and_records_no_trial(tmp_path, processes):
    """SIGTERM to `flexmlfd experiment` while a trial runs: the trial's `up` is stopped
    with all its processes at once (not left to finish), the interrupted run is not
    recorded as a failed trial, and no further trial starts."""
    out = tmp_path / "exp"
    proc = processes.start(
        "experiment",
        *("experiment", "world_sim/tasks/ballsort/scenarios/task1.toml"),
        *("--trials", "3", "--speed", "20", "--out", str(out)),
    )
    first = out / "task1" / "seed-1" / "decisions.jsonl"
    assert wait_until(lambda: len(jsonl_rows(first)) > 20, 120), processes.log("experiment")
    tree = psutil.Process(proc.pid).children(recursive=True)
    assert len(tree) >= 5, tree  # up, router, world, hub and the robots are running
    proc.send_signal(signal.SIGTERM)
    assert exit_code(proc, 60) == 128 + signal.SIGTERM, processes.log("experiment")
    assert "stopped by SIGTERM" in processes.log("experiment")
    assert wait_until(lambda: not any(p.is_running() and p.status() != "zombie" for p in tree), 10)
    report = json.loads((out / "results.json").read_text())
    assert report["trials"] == {} and report["rows"] == []
    assert not (out / "task1" / "seed-2").exists(), "no trial after the stop"
