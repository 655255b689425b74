"""The offline wrong-label studies (benchmarks/wrong_label_study.py and
wrong_label_remedies.py) on small real stores: every remedy is tried, and the learner
module is as shipped afterwards."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import robot_agent.learner as learner_module
from protocol.scenario import load_scenario
from robot_agent.store import DemoStore

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import wrong_label_remedies
import wrong_label_study

SCENARIO = "task3-shared"
HEADS = {"SortLeft": (200.0, 30.0, 30.0), "PassRamp": (30.0, 30.0, 200.0), "Wait": (0.0, 0.0, 0.0)}


def _stores(root: Path, seed: int, n: int) -> None:
    """Robot A's stores with a rule the learner can learn: the head ball's colour."""
    sc = load_scenario(wrong_label_study.SCENARIOS / f"{SCENARIO}.toml")
    rng = np.random.default_rng(seed)
    folder = root / SCENARIO / "seed-1"
    folder.mkdir(parents=True)
    store = DemoStore(folder / "robot-A.sqlite", sc.state_names("A"))
    try:
        for i in range(n):
            action = list(HEADS)[i % len(HEADS)]
            rest = (float(rng.integers(0, 11)), float(rng.integers(0, 2)), 0.0, 0.0, 0.0)
            store.add(f"d{i}", "request", action, HEADS[action] + rest, float(i), i, "hub", 0)
    finally:
        store.close()


def test_every_remedy_is_scored_and_the_learner_is_restored(tmp_path, capsys):
    _stores(tmp_path / "train", 1, 24)
    _stores(tmp_path / "test", 2, 12)
    shipped = {name: getattr(learner_module, name) for name in wrong_label_remedies.SHIPPED}
    rows = wrong_label_remedies.study(
        tmp_path / "train", tmp_path / "test", 1, np.random.default_rng(0)
    )
    assert [r["remedy"] for r in rows] == list(wrong_label_remedies.REMEDIES)
    plain = rows[0]
    assert plain["clean"]["accuracy"] == 1.0, "the colour rule is learned on held-out states"
    assert all(r["flips"] == 1 and r["robot_runs"] == 1 for r in rows)
    assert {name: getattr(learner_module, name) for name in shipped} == shipped
    assert f"{SCENARIO:15s} as shipped" in capsys.readouterr().out


def test_the_flip_study_reports_each_wrong_label(tmp_path):
    _stores(tmp_path, 1, 24)
    rows = wrong_label_study.study(tmp_path, 2, 6, np.random.default_rng(0))
    assert len(rows) == 2
    for r in rows:
        before, after = r["label"].split(" -> ")
        assert before != after and {before, after} <= set(HEADS)


def test_the_unseen_errors_study_tallies_every_replayed_decision(tmp_path):
    import unseen_errors_study

    _stores(tmp_path, 1, 24)
    tally = unseen_errors_study.replay(SCENARIO, [tmp_path / SCENARIO], {})
    assert set(tally) == {True, False}
    assert all(sum(counts) == 23 for counts in tally.values()), tally  # one per prefix
    # with its first errors left out the robot acts at more of the states it was shown
    assert tally[False][0] >= tally[True][0]
