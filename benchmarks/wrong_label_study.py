"""What one wrong label does to a finished robot's policy, offline.

For each robot-run of an experiment (``flexmlfd experiment --out DIR``), the robot's
stored demonstrations are refitted as its process would (``make_learner_factory``), then
refitted again with one label changed to another of the robot's actions, ``--flips``
times per robot at random. Printed per flip and in total: autonomy on the robot's own
demonstrated states (the share of them it would act on without asking) before and
after, whether the learner's label-noise test caught the wrong label
(``CBALearner.label_noise_``), and the boundaries whose confidence threshold moved by
more than 0.05.

Run ``python benchmarks/wrong_label_study.py DIR [DIR ...]`` (``--flips 3``,
``--robot-runs 6`` per scenario, ``--seed 0``); each DIR holds one folder per scenario
(``task3-shared/seed-1/robot-A.sqlite``, ...).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.scenario import Scenario, load_scenario
from protocol.session import SessionConfig
from robot_agent.node import RobotConfig, make_learner_factory
from robot_agent.store import DemoStore

SCENARIOS = Path(__file__).resolve().parents[1] / "world_sim/tasks/ballsort/scenarios"
MOVED = 0.05  # a threshold change worth reporting


def load_demos(db: Path, scenario: Scenario, rid: str) -> tuple[np.ndarray, list[str]]:
    """A stopped robot's current demonstrations (edited ones left out): states, actions."""
    store = DemoStore(db, scenario.state_names(rid))
    try:
        demos = [d for d in store.all() if not d.edited]
    finally:
        store.close()
    return np.array([d.state for d in demos]), [d.action for d in demos]


def _autonomy(make, X: np.ndarray, y: list[str]):
    model = make().fit(X, y)
    return float(np.mean([model.decide(x).autonomous for x in X])), model


def study(out_dir: Path, flips: int, robot_runs: int, rng: np.random.Generator) -> list[dict]:
    rows = []
    for scen_dir in sorted(p for p in out_dir.iterdir() if p.is_dir()):
        sc = load_scenario(SCENARIOS / f"{scen_dir.name}.toml")
        for db in sorted(scen_dir.glob("seed-*/robot-*.sqlite"))[:robot_runs]:
            rid = db.stem.removeprefix("robot-")
            X, y = load_demos(db, sc, rid)
            make = make_learner_factory(RobotConfig(sc, rid, SessionConfig(session="study")))
            before, base = _autonomy(make, X, y)
            for _ in range(flips):
                i = int(rng.integers(len(y)))
                wrong = list(y)
                wrong[i] = str(rng.choice(sorted({a for a in y if a != y[i]})))
                after, model = _autonomy(make, X, wrong)
                moved = {
                    pair: (base.confidence_thresholds_[pair], t)
                    for pair, t in model.confidence_thresholds_.items()
                    if pair[0] < pair[1]
                    and abs(t - base.confidence_thresholds_.get(pair, t)) > MOVED
                }
                rows.append(
                    {
                        "run": f"{scen_dir.name}/{db.parent.name}/{rid}",
                        "demos": len(y),
                        "before": before,
                        "after": after,
                        "label": f"{y[i]} -> {wrong[i]}",
                        "caught": bool(model.label_noise_[i]),
                        "moved": moved,
                    }
                )
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path, help="experiment output folders")
    p.add_argument("--flips", type=int, default=3, help="wrong labels tried per robot-run")
    p.add_argument("--robot-runs", type=int, default=6, help="robot-runs per scenario")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    rows = [r for d in args.dirs for r in study(d, args.flips, args.robot_runs, rng)]
    for r in rows:
        moved = ", ".join(f"{a}|{b} {t0:.2f}->{t1:.2f}" for (a, b), (t0, t1) in r["moved"].items())
        print(
            f"{r['run']:28s} {r['demos']:4d} demos  autonomy {r['before']:.2f} -> "
            f"{r['after']:.2f}  {r['label']:28s} caught {r['caught']!s:5s}  {moved}"
        )
    if rows:
        after = [r["after"] for r in rows]
        print(
            f"{len(rows)} wrong labels: autonomy on own states "
            f"{statistics.mean(r['before'] for r in rows):.3f} -> {statistics.mean(after):.3f}"
            f" (lowest {min(after):.2f}); caught by the label-noise test: "
            f"{sum(r['caught'] for r in rows)}; a threshold moved > {MOVED}: "
            f"{sum(bool(r['moved']) for r in rows)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
