"""The study tables of `flexmlfd scale`: per-trial figures and the plots drawn from them."""

from __future__ import annotations

import pytest

from deploy.scaling import METRICS, ScaleConfig, aggregate, plan_cells, plot, trial_metrics
from protocol.errors import ConfigError

BEACON = "world_sim/tasks/beacon/scenarios"


def _summary(teachers: dict[str, tuple[float, float]], learned_at: float) -> dict:
    """A trial's summary: two robots, and (busy seconds, return on effort) per teacher."""
    robots = {
        rid: {"demonstrations": 10, "corrections": 2, "waiting_time": 30.0, "learned": True}
        for rid in ("r1", "r2")
    }
    return {
        "ok": True,
        "robots": robots,
        "learning_time": learned_at,
        "teacher": {"busy_share": 0.5},
        "teachers": {
            name: {"busy_time": busy, "return_on_effort": roe}
            for name, (busy, roe) in teachers.items()
        },
        "eval_outcomes": {"success": 3, "timeout": 1},
    }


def test_the_fleets_return_on_effort_weighs_each_teacher_by_its_busy_time():
    m = trial_metrics(_summary({"local": (100.0, 2.0), "t2": (300.0, 1.0)}, 500.0))
    assert m["return_on_effort"] == pytest.approx((200 + 300) / 400)
    assert m["demos_total"] == 24 and m["eval_success"] == 0.75
    idle = trial_metrics(_summary({"local": (0.0, None)}, 500.0))
    assert idle["return_on_effort"] is None  # nobody taught: no return to speak of


def test_every_figure_has_a_panel_and_the_selection_plot_compares_the_functions(tmp_path):
    rows = []
    for mode in ("synchronous", "common"):
        for selection, learned_at in (("random", 900.0), ("most_autonomous", 600.0)):
            trial = _summary({"local": (100.0, 2.0)}, learned_at)
            trial["metrics"] = trial_metrics(trial)
            rows.append({"n": 7, "mode": mode, "selection": selection, "sel_n": 7})
            rows[-1].update(aggregate([trial]))
    assert set(dict(METRICS)) <= set(rows[0])
    paths = plot(rows, tmp_path, "random")
    assert [p.name for p in paths] == ["scale.png", "selection.png", "selection-common.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_the_selection_comparison_runs_in_each_mode_asked_beside_its_baseline():
    cfg = ScaleConfig(
        f"{BEACON}/beacon3.toml",
        robots=(1, 7),
        modes=("synchronous",),
        selections=("fifo", "most_autonomous"),
        selection_modes=("synchronous", "common"),
        mode_scenarios=(("common", f"{BEACON}/beacon3-common.toml"),),
    )
    assert plan_cells(cfg) == [
        (1, "synchronous", "random"),
        (7, "synchronous", "random"),
        (7, "synchronous", "fifo"),
        (7, "synchronous", "most_autonomous"),
        (7, "common", "random"),
        (7, "common", "fifo"),
        (7, "common", "most_autonomous"),
    ]
    with pytest.raises(ConfigError, match="lockstep"):
        ScaleConfig(f"{BEACON}/beacon3.toml", selection_modes=("lockstep",))
