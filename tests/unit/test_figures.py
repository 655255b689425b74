"""The experiment plot: a value that was not measured is not drawn as a zero bar, and an
all-zero panel still reads as zero (its axis runs 0..1, not ±0.04)."""

from __future__ import annotations

import json
import math

import matplotlib.pyplot as plt
import pytest

from deploy.figures import experiment_figure, plot_teachers, teachers_figure


def _stat(mean, sd=0.0):
    return {"mean": mean, "sd": None if mean is None else sd}


def _row(name, demos, corrections, messages, learning, completed=10, trials=10):
    return {
        "scenario": name,
        "trials": trials,
        "completed": completed,
        "demonstrations": _stat(demos, 1.0),
        "corrections": _stat(corrections, 0.5),
        "coordination_messages": _stat(messages),
        "learning_time": _stat(learning, 10.0),
    }


@pytest.fixture
def rows():
    return [
        _row("task1", 9.0, 0.3, 0.0, 100.0),
        _row("task2-shared", 10.0, 4.0, 0.0, 150.0),
        _row("task2-comm", None, None, None, None, completed=0),
    ]


def test_unmeasured_scenarios_have_no_bar_and_say_so(rows):
    fig = experiment_figure(rows)
    demos, messages, learning = fig.axes
    for ax in (demos, messages, learning):
        heights = [p.get_height() for p in ax.patches]
        assert len(heights) == (4 if ax is demos else 2), "two measured scenarios only"
        labels = [t.get_text() for t in ax.texts]
        assert labels == ["10/10", "10/10", "no data (0/10)"]
    assert [p.get_height() for p in learning.patches] == [100.0, 150.0]
    plt.close(fig)


def test_an_all_zero_panel_runs_from_zero_to_one_and_others_from_zero(rows):
    fig = experiment_figure(rows)
    demos, messages, learning = fig.axes
    assert messages.get_ylim() == (0.0, 1.0)
    low, high = learning.get_ylim()
    assert low == 0.0 and high > 160.0  # room for the label above 150 + 10
    assert demos.get_ylim()[0] == 0.0
    plt.close(fig)


def test_teachers_plot_draws_no_bar_for_a_scenario_a_teacher_did_not_learn(rows, tmp_path):
    fast = [*rows[:2], _row("task2-comm", 20.0, 10.0, 3.0, 300.0)]
    runs = {}
    for label, data in (("fast", fast), ("human", rows)):
        (tmp_path / label).mkdir()
        (tmp_path / label / "results.json").write_text(json.dumps({"rows": data}))
        runs[label] = tmp_path / label
    fig = teachers_figure(runs)
    for ax in fig.axes:  # taught, learning time: 3 scenarios x 2 teachers, one not measured
        heights = [p.get_height() for p in ax.patches]
        assert sum(1 for h in heights if not math.isnan(h)) == 5, heights
        assert [t.get_text() for t in ax.texts].count("no data (0/10)") == 1
        assert ax.get_ylim()[0] == 0.0
    plt.close(fig)
    assert plot_teachers(runs, tmp_path / "teachers.png").stat().st_size > 10_000


def test_fleet_progress_counts_robots_learned_and_labels_stored(tmp_path):
    """A robot that loses its learned status counts no more; answers and corrections both
    count as labels; each cell's trials draw one line each."""
    from deploy.figures import fleet_progress, progress_figure, save

    rows = [
        {"t": 1.0, "kind": "status", "robot": "a", "learned": False},
        {"t": 2.0, "kind": "request", "robot": "a"},
        {"t": 3.0, "kind": "correction", "robot": "b"},
        {"t": 4.0, "kind": "status", "robot": "a", "learned": True},
        {"t": 4.5, "kind": "status", "robot": "a", "learned": True},
        {"t": 5.0, "kind": "status", "robot": "b", "learned": True},
        {"t": 6.0, "kind": "status", "robot": "a", "learned": False},
    ]
    for seed in (1, 2):
        trial = tmp_path / "cell" / f"seed-{seed}"
        trial.mkdir(parents=True)
        (trial / "decisions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    learned, labels = fleet_progress(tmp_path / "cell" / "seed-1" / "decisions.jsonl")
    assert learned == [(0.0, 0), (1.0, 0), (4.0, 1), (5.0, 2), (6.0, 1)]
    assert labels == [(0.0, 0), (2.0, 1), (3.0, 2)]
    fig = progress_figure({"random": tmp_path / "cell"})
    assert len(fig.axes[0].lines) == 2  # one per trial
    assert save(fig, tmp_path / "progress.png").stat().st_size > 10_000
