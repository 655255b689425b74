"""How the Gaussian mixture's width (``reg_covar``) changes a finished robot's decisions
(docs/learner.md, the ``gmm`` classifier).

Each robot-run's stored demonstrations (edited ones left out) are refitted as its
process fits them, once per ``reg_covar``, and the policy is asked about every state its
run judged (``decisions.jsonl``: the state and the actions the task's oracle accepted
there). Per width: how many of those states it acts on, and how many of those actions
the oracle refuses, with the robot-runs that err.

Run ``python benchmarks/gmm_width_study.py DIR [DIR ...] [--widths 0.01 0.1]``; each
DIR holds one folder per scenario (``task2-comm/seed-1/robot-A.sqlite``, ...), as
``flexmlfd experiment --out`` writes them. Scenarios that do not use ``gmm`` are left out.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wrong_label_study import SCENARIOS, load_demos  # this folder, first on sys.path

from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from robot_agent.node import RobotConfig, make_learner_factory

WIDTHS = (0.01, 0.03, 0.1, 0.3)


@dataclass
class Tally:
    judged: int = 0
    autonomous: int = 0
    wrong: int = 0
    erring: list[str] = field(default_factory=list)


def judged_states(seed_dir: Path, rid: str, names: tuple[str, ...]):
    """(state, accepted actions) of every decision the run judged for robot ``rid``."""
    with open(seed_dir / "decisions.jsonl") as f:
        for line in f:
            row = json.loads(line)
            if row["kind"] == "judged" and row["robot"] == rid:
                yield np.array([row["state"][k] for k in names]), row["accepted"]


def study(dirs: list[Path], widths: tuple[float, ...]) -> dict[float, Tally]:
    tallies = {w: Tally() for w in widths}
    for out_dir in dirs:
        for scen_dir in sorted(p for p in out_dir.iterdir() if p.is_dir()):
            sc = load_scenario(SCENARIOS / f"{scen_dir.name}.toml")
            for db in sorted(scen_dir.glob("seed-*/robot-*.sqlite")):
                rid = db.stem.removeprefix("robot-")
                make = make_learner_factory(RobotConfig(sc, rid, SessionConfig(session="study")))
                if make().classifier != "gmm":
                    continue
                X, y = load_demos(db, sc, rid)
                judged = list(judged_states(db.parent, rid, sc.state_names(rid)))
                for w in widths:
                    policy = make().set_params(reg_covar=w).fit(X, y)
                    t = tallies[w]
                    wrong = 0
                    for x, accepted in judged:
                        d = policy.decide(x)
                        t.judged += 1
                        t.autonomous += d.autonomous
                        wrong += d.autonomous and d.action not in accepted
                    t.wrong += wrong
                    if wrong:
                        t.erring.append(f"{out_dir.name}/{scen_dir.name}/{db.parent.name}/{rid}")
    return tallies


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path, help="experiment output folders")
    p.add_argument("--widths", nargs="+", type=float, default=WIDTHS)
    args = p.parse_args()
    print("| reg_covar | judged states | autonomous | confidently wrong | robot-runs erring |")
    print("|---|---|---|---|---|")
    for w, t in study(args.dirs, tuple(args.widths)).items():
        share = 100.0 * t.autonomous / max(1, t.judged)
        print(
            f"| {w:g} | {t.judged} | {t.autonomous} ({share:.1f} %) | {t.wrong} | "
            f"{', '.join(t.erring) or '—'} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
