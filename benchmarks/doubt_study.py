"""Which labels a finished robot doubts, with and without the neighbour condition, and how
many of them are wrong (docs/learner.md, "One wrong label in sparse data").

Each robot-run's stored demonstrations are refitted as its process fits them, with
``min_label_probability`` at 0.1: once as shipped (an unlikely label is doubted only
where another action was shown within the distance threshold of it,
``gainsaid_labels``) and once by the out-of-fold cut alone. For the Task 2 scenarios a
label is judged by the task's oracle on its own state, the ball's colour being the
nearest of the colours the run's evaluated readings had (``decisions.jsonl``); other
scenarios are compared without judging.

Run ``python benchmarks/doubt_study.py DIR [DIR ...]``; each DIR holds one folder per
scenario (``task2-comm/seed-1/robot-A.sqlite``, ...), as ``flexmlfd experiment --out``
writes them.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wrong_label_remedies import substituted  # this folder, first on sys.path
from wrong_label_study import SCENARIOS, load_demos

from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from robot_agent.node import RobotConfig, make_learner_factory
from world_sim.tasks.ballsort.oracles import task2

CUT = 0.1


def _everywhere(points, labels, which, radius) -> np.ndarray:
    """The cut alone: every unlikely label counts as gainsaid."""
    return np.ones(len(which), dtype=bool)


def task2_truth(seed_dir: Path, rid: str, names: tuple[str, ...], X: np.ndarray) -> list[str]:
    """The oracle's action for each stored state: the colour is the nearest colour centre
    of the readings the run judged, the station and rule those of the run's truth."""
    readings: dict[str, list[list[float]]] = {}
    truth: dict = {}
    with open(seed_dir / "decisions.jsonl") as f:
        for line in f:
            row = json.loads(line)
            if row["kind"] == "judged" and row["robot"] == rid:
                truth, s = row["truth"], row["state"]
                readings.setdefault(truth["head"], []).append([s["R"], s["G"], s["B"]])
    centres = {c: np.mean(v, axis=0) for c, v in readings.items()}
    out = []
    for x in X:
        state = dict(zip(names, x, strict=True))
        rgb = np.array([state["R"], state["G"], state["B"]])
        head = min(centres, key=lambda c: float(np.linalg.norm(centres[c] - rgb)))
        out.append(
            task2(rid, {"head": head, "station": truth["station"], "rule": truth["rule"]}, state)
        )
    return out


def study(out_dir: Path) -> None:
    for scen_dir in sorted(p for p in out_dir.iterdir() if p.is_dir()):
        sc = load_scenario(SCENARIOS / f"{scen_dir.name}.toml")
        judged = scen_dir.name.startswith("task2")
        totals: Counter[str] = Counter()
        for db in sorted(scen_dir.glob("seed-*/robot-*.sqlite")):
            rid = db.stem.removeprefix("robot-")
            X, y = load_demos(db, sc, rid)
            make = make_learner_factory(RobotConfig(sc, rid, SessionConfig(session="study")))
            shipped = make().set_params(min_label_probability=CUT).fit(X, y).doubted_labels_
            with substituted(gainsaid_labels=_everywhere):
                alone = make().set_params(min_label_probability=CUT).fit(X, y).doubted_labels_
            totals["robot-runs"] += 1
            totals["labels"] += len(y)
            totals["doubted"] += int(shipped.sum())
            totals["doubted by the cut alone"] += int(alone.sum())
            totals["robot-runs that differ"] += int((shipped != alone).any())
            if judged:
                wrong = np.array(
                    [
                        a != t
                        for a, t in zip(
                            y, task2_truth(db.parent, rid, sc.state_names(rid), X), strict=True
                        )
                    ]
                )
                totals["wrong"] += int(wrong.sum())
                totals["wrong doubted"] += int((shipped & wrong).sum())
                totals["wrong doubted by the cut alone"] += int((alone & wrong).sum())
        print(
            f"{out_dir.name}/{scen_dir.name}: " + ", ".join(f"{k} {v}" for k, v in totals.items())
        )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path, help="experiment output folders")
    for d in p.parse_args().dirs:
        study(d)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
