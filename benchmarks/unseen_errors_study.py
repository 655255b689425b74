"""Whether a robot would have been right to act where it asked, with and without the
errors its fold never saw in the thresholds (docs/learner.md, "The first of an action").

Each robot-run's stored demonstrations are replayed in order: fitted on the first n, as
its process fits them, the learner decides at the state of demonstration n + 1, once
with ``count_unseen_errors`` true (the method as published) and once false. Each
decision is right (acting, the stored label), confidently wrong (acting, another
action) or unsure (asking). Learner parameters can be overridden for both, e.g. the
distance ceiling the shipped Task 1 scenarios set.

Run ``python benchmarks/unseen_errors_study.py SCENARIO DIR [DIR ...] [--set K=V]``;
each DIR holds ``seed-N/robot-R.sqlite`` for that scenario, as ``flexmlfd experiment
--out`` writes them (``results/F/task1``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wrong_label_study import SCENARIOS, load_demos  # this folder, first on sys.path

from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from robot_agent.node import RobotConfig, make_learner_factory


def replay(scenario: str, dirs: list[Path], overrides: dict) -> dict[bool, list[int]]:
    """{count_unseen_errors: [right, confidently wrong, unsure]} over every store."""
    sc = load_scenario(SCENARIOS / f"{scenario}.toml")
    tally = {True: [0, 0, 0], False: [0, 0, 0]}
    for d in dirs:
        for store in sorted(d.glob("seed-*/robot-*.sqlite")):
            rid = store.stem.split("-", 1)[1]
            X, y = load_demos(store, sc, rid)
            make = make_learner_factory(RobotConfig(sc, rid, SessionConfig(session="study")))
            for count in (True, False):
                for n in range(1, len(y)):
                    learner = make().set_params(count_unseen_errors=count, **overrides)
                    decision = learner.fit(X[:n], y[:n]).decide(X[n])
                    if not decision.autonomous:
                        tally[count][2] += 1
                    else:
                        tally[count][0 if decision.action == y[n] else 1] += 1
    return tally


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", help="a ball-sorting scenario's name, e.g. task1")
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="K=V",
        help="a learner parameter for both, its value as JSON",
    )
    args = ap.parse_args()
    overrides = {k: json.loads(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    tally = replay(args.scenario, args.dirs, overrides)
    print("| count_unseen_errors | right | confidently wrong | unsure |")
    print("|---|---|---|---|")
    for count, (right, wrong, unsure) in tally.items():
        print(f"| {str(count).lower()} | {right} | {wrong} | {unsure} |")


if __name__ == "__main__":
    main()
