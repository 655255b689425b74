"""Remedies for one wrong label, tried offline against held-out states (docs/learner.md,
"One wrong label").

Training data: the stores of a run whose teacher made no mistakes (``TRAIN``, e.g.
``flexmlfd experiment ... --teacher-model human --mistake-rate 0 --out TRAIN``). Test
states: the stores of another run of the same scenarios (``TEST``, e.g. the fast
teacher's), whose labels are the oracle's; they are the states robots asked about, so
the hard ones. Each robot-run's data is refitted as its process fits it, clean and then
with one label changed to another of its actions (``--flips`` times), under each remedy.
Printed per scenario and remedy, on the test states: the share the robot would act on
without asking (autonomy), the share of those it gets right (accuracy) and how many it
gets wrong; autonomy on its own training states with a wrong label; how many correct
labels the remedy set aside (flagged) and how many wrong ones it caught.

The remedies are what-ifs on the learner's internals, substituted for the length of
this script only, each against the scenario's learner without doubted labels
(``min_label_probability`` off): the learner now doubts what the last ones set aside,
and asks about it rather than acting (docs/learner.md says why, after two live
measurements).

Run ``python benchmarks/wrong_label_remedies.py TRAIN TEST`` (``--flips 3``,
``--seed 0``); each folder holds one folder per scenario
(``task3-shared/seed-1/robot-A.sqlite``, ...).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import ClassVar

import numpy as np
from scipy.special import expit

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wrong_label_study import SCENARIOS, load_demos  # this folder, first on sys.path

import robot_agent.learner as learner_module
from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from robot_agent.node import RobotConfig, make_learner_factory

SHIPPED = {
    "contradicted_labels": learner_module.contradicted_labels,
    "boundary_thresholds": learner_module.boundary_thresholds,
    "platt_sigmoids": learner_module.platt_sigmoids,
    "_RBFMachine": learner_module._RBFMachine,
}


@contextmanager
def substituted(**parts: object) -> Iterator[None]:
    """The learner module with some of its parts replaced, restored on exit."""
    shipped = {name: getattr(learner_module, name) for name in parts}
    try:
        for name, part in parts.items():
            setattr(learner_module, name, part)
        yield
    finally:
        for name, part in shipped.items():
            setattr(learner_module, name, part)


def local_label_noise(neighbours: int, radius_factor: float) -> Callable[..., np.ndarray]:
    """The label-noise test with fewer neighbours, judged within a fraction of the
    distance threshold."""

    def test(points, y_idx, radius, share, _min_neighbours):
        shipped = SHIPPED["contradicted_labels"]
        return shipped(points, y_idx, radius * radius_factor, share, neighbours)

    return test


def thresholds_ignoring_lone_errors(
    proba, y_idx, classes, default, ceiling=1.0, support=0, floor=0.0, ignored=None
):
    """Per-boundary thresholds, a boundary with a single error taking the default."""
    thresholds, errors = SHIPPED["boundary_thresholds"](
        proba, y_idx, classes, default, ceiling, support, floor, ignored
    )
    return {pair: default if errors[pair] == 1 else t for pair, t in thresholds.items()}, errors


def _weighted_platt(f, positive, w, start):
    """Platt's sigmoid with per-point weights (Newton with backtracking)."""
    n_pos = int(positive.sum())
    n_neg = len(f) - n_pos
    t = np.where(positive, (n_pos + 1.0) / (n_pos + 2.0), 1.0 / (n_neg + 2.0))

    def loss(a, b):
        z = a * f + b
        terms = np.where(z >= 0, t * z, (t - 1) * z) + np.log1p(np.exp(-np.abs(z)))
        return float(np.sum(w * terms))

    a, b = start
    current = loss(a, b)
    for _ in range(100):
        p = expit(-(a * f + b))
        q = w * p * (1 - p)
        h11, h22, h21 = 1e-12 + (f * f * q).sum(), 1e-12 + q.sum(), (f * q).sum()
        g1, g2 = (w * f * (t - p)).sum(), (w * (t - p)).sum()
        if abs(g1) < 1e-5 and abs(g2) < 1e-5:
            break
        det = h11 * h22 - h21 * h21
        da, db = -(h22 * g1 - h21 * g2) / det, -(-h21 * g1 + h11 * g2) / det
        step = 1.0
        while step >= 1e-10:
            trial = loss(a + step * da, b + step * db)
            if trial < current + 1e-4 * step * (g1 * da + g2 * db):
                a, b, current = a + step * da, b + step * db, trial
                break
            step /= 2
        else:
            break
    return a, b


def contaminated_platt(eps: float) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    """Platt's sigmoids (``platt_sigmoids``: one per row of decision values) under a
    contaminated likelihood, (1 - eps) sigmoid + eps / 2 (Copas, 1988), by EM: a
    confidently wrong point weighs little in the slope."""

    def one(f, positive):
        n_pos = int(positive.sum())
        a, b = _weighted_platt(
            f, positive, np.ones(len(f)), (0.0, math.log((len(f) - n_pos + 1.0) / (n_pos + 1.0)))
        )
        for _ in range(10):
            p = expit(-(a * f + b))
            own = np.where(positive, p, 1 - p)
            w = (1 - eps) * own / ((1 - eps) * own + eps / 2)
            a, b = _weighted_platt(f, positive, w, (a, b))
        return a, b

    def fit(f, positive, valid, max_iter=100):
        ab = [one(f[r][valid[r]], positive[r][valid[r]]) for r in range(len(f))]
        return np.array([a for a, _ in ab]), np.array([b for _, b in ab])

    return fit


class _WeightedMachine(learner_module._RBFMachine):
    """The learner's SVM, whose fit weighs the rows listed in ``weights`` (keyed by row
    and class)."""

    weights: ClassVar[dict[tuple[bytes, int], float]] = {}

    @classmethod
    def fit(cls, X, y_idx, C, gamma, sample_weight=None):
        if cls.weights:
            sample_weight = np.array(
                [cls.weights.get((X[i].tobytes(), int(y_idx[i])), 1.0) for i in range(len(y_idx))]
            )
        return super().fit(X, y_idx, C, gamma, sample_weight)


def _contradicted(model, y: list[str], least: float) -> np.ndarray:
    """Which kept labels the out-of-fold classifier predicts otherwise, at >= ``least``."""
    keep = np.flatnonzero(~model.label_noise_)
    y_idx = np.searchsorted(model.classes_, np.array(y)[keep])
    proba = model.oof_proba_
    predicted = proba.argmax(axis=1)
    rows = np.flatnonzero((predicted != y_idx) & (proba[np.arange(len(keep)), predicted] >= least))
    return keep[rows], y_idx[rows]


def _unlikely(model, y: list[str], below: float) -> np.ndarray:
    """Which kept labels the out-of-fold classifier gives less than ``below`` probability
    of their own action, among actions with at least ``cv`` examples
    (:func:`robot_agent.learner.unlikely_labels`)."""
    keep = np.flatnonzero(~model.label_noise_)
    y_idx = np.searchsorted(model.classes_, np.array(y)[keep])
    return keep[learner_module.unlikely_labels(model.oof_proba_, y_idx, below, model.cv)]


def _refit_without(select: Callable) -> Callable:
    """Refit without the labels ``select(model, y)`` picks from a first fit (kept in the
    distance index, as the label-noise test's)."""

    def fit(make, X, y):
        model = make().fit(X, y)
        if model.oof_proba_ is None:
            return model
        rows = select(model, y)
        if not len(rows):
            return model
        mask = np.zeros(len(y), dtype=bool)
        mask[rows] = True
        shipped = SHIPPED["contradicted_labels"]
        with substituted(contradicted_labels=lambda *args: shipped(*args) | mask):
            return make().fit(X, y)

    return fit


def exclude_unlikely(below: float) -> Callable:
    """Refit without the labels whose out-of-fold probability is below ``below``: the
    self-confidence rank of confident learning (Northcutt, Jiang and Chuang, JAIR 2021)
    with a fixed cut."""
    return _refit_without(lambda model, y: _unlikely(model, y, below))


def exclude_contradicted(least: float) -> Callable:
    """Refit without the labels the out-of-fold classifier contradicts at >= ``least``."""
    return _refit_without(lambda model, y: _contradicted(model, y, least)[0])


def downweight_contradicted(weight: float) -> Callable:
    """Refit with the labels the out-of-fold classifier contradicts weighing ``weight``
    in every SVC fit."""

    def fit(make, X, y):
        model = make().fit(X, y)
        if model.oof_proba_ is None:
            return model
        rows, y_idx = _contradicted(model, y, 0.0)
        if not len(rows):
            return model
        scaled = (X[rows] - model.mean_) / model.scale_  # the rows the SVC sees
        _WeightedMachine.weights = {
            (row.tobytes(), int(c)): weight for row, c in zip(scaled, y_idx, strict=True)
        }
        try:
            with substituted(_RBFMachine=_WeightedMachine):
                return make().fit(X, y)
        finally:
            _WeightedMachine.weights = {}

    return fit


def _plain(make, X, y):
    return make().fit(X, y)


def _with(**parts: object) -> Callable:
    def fit(make, X, y):
        with substituted(**parts):
            return make().fit(X, y)

    return fit


REMEDIES: dict[str, Callable] = {
    "as shipped": _plain,
    "label-noise test, 2 neighbours": _with(contradicted_labels=local_label_noise(2, 1.0)),
    "label-noise test, 2 neighbours within the mean NN distance": _with(
        contradicted_labels=local_label_noise(2, 0.2)
    ),
    "label-noise test, 3 neighbours within half the threshold": _with(
        contradicted_labels=local_label_noise(3, 0.5)
    ),
    "a boundary's lone error sets no threshold": _with(
        boundary_thresholds=thresholds_ignoring_lone_errors
    ),
    "contaminated Platt sigmoid, eps 0.1": _with(platt_sigmoids=contaminated_platt(0.1)),
    "exclude labels the out-of-fold classifier contradicts at >= 0.7": exclude_contradicted(0.7),
    "down-weight (0.1) labels the out-of-fold classifier contradicts": downweight_contradicted(0.1),
    **{
        f"refit without labels the out-of-fold classifier gives < {p}": exclude_unlikely(p)
        for p in (0.05, 0.1, 0.15)
    },
}


def _score(model, X_test, y_test, X_own) -> tuple[float, float, int, float]:
    decisions = [model.decide(x) for x in X_test]
    acting = np.array([d.autonomous for d in decisions])
    right = np.array([d.action == t for d, t in zip(decisions, y_test, strict=True)])
    own = float(np.mean([model.decide(x).autonomous for x in X_own]))
    accuracy = float((right & acting).sum() / max(acting.sum(), 1))
    return float(acting.mean()), accuracy, int((acting & ~right).sum()), own


def _rank(model, y: list[str], i: int) -> int:
    """How many of the robot's labels the out-of-fold classifier finds less likely than
    label ``i`` (0: it is the least likely)."""
    keep = np.flatnonzero(~model.label_noise_)
    if not model.label_noise_[i]:
        y_idx = np.searchsorted(model.classes_, np.array(y)[keep])
        own = model.oof_proba_[np.arange(len(keep)), y_idx]
        return int((own < own[np.searchsorted(keep, i)]).sum())
    return 0  # set aside already: ranked first


def study(train: Path, test: Path, flips: int, rng: np.random.Generator) -> list[dict]:
    rows = []
    for scen_dir in sorted(p for p in train.iterdir() if p.is_dir()):
        sc = load_scenario(SCENARIOS / f"{scen_dir.name}.toml")
        runs = []
        for db in sorted(scen_dir.glob("seed-*/robot-*.sqlite")):
            rid = db.stem.removeprefix("robot-")
            X, y = load_demos(db, sc, rid)
            held = [
                load_demos(t, sc, rid)
                for t in sorted(test.glob(f"{scen_dir.name}/seed-*/{db.name}"))
            ]
            X_test = np.vstack([h[0] for h in held])
            y_test = [a for h in held for a in h[1]]
            wrong = []
            for _ in range(flips):
                i = int(rng.integers(len(y)))
                wrong.append((i, str(rng.choice(sorted({a for a in y if a != y[i]})))))
            scenario_learner = make_learner_factory(
                RobotConfig(sc, rid, SessionConfig(session="study"))
            )

            def make(scenario_learner=scenario_learner):
                return scenario_learner().set_params(min_label_probability=None)

            runs.append((make, X, y, X_test, y_test, wrong))
        for name, fit in REMEDIES.items():
            clean, flipped, flagged, caught, ranks = [], [], 0, 0, []
            for make, X, y, X_test, y_test, wrong in runs:
                model = fit(make, X, y)
                flagged += int(model.label_noise_.sum())
                clean.append(_score(model, X_test, y_test, X))
                for i, label in wrong:
                    labels = list(y)
                    labels[i] = label
                    model = fit(make, X, labels)
                    caught += bool(model.label_noise_[i])
                    flipped.append(_score(model, X_test, y_test, X))
                    if name == "as shipped" and model.oof_proba_ is not None:
                        ranks.append(_rank(model, labels, i))
            c, f = np.array(clean).mean(axis=0), np.array(flipped).mean(axis=0)
            rows.append(
                {
                    "scenario": scen_dir.name,
                    "remedy": name,
                    "robot_runs": len(runs),
                    "clean": dict(zip(("autonomy", "accuracy", "wrong"), c[:3], strict=True)),
                    "flipped": dict(zip(("autonomy", "accuracy", "wrong", "own"), f, strict=True)),
                    "flagged": flagged,
                    "caught": caught,
                    "flips": len(flipped),
                }
            )
            print(
                f"{scen_dir.name:15s} {name:66s} clean: autonomy {c[0]:.3f} accuracy {c[1]:.3f} "
                f"wrong {c[2]:5.1f} | one wrong label: autonomy {f[0]:.3f} accuracy {f[1]:.3f} "
                f"wrong {f[2]:5.1f} own {f[3]:.3f} | correct labels flagged {flagged}, "
                f"wrong caught {caught}/{len(flipped)}",
                flush=True,
            )
            if ranks:
                print(
                    f"{scen_dir.name:15s} the wrong label by out-of-fold probability of its "
                    f"action: its robot's least likely in {sum(r == 0 for r in ranks)}, among "
                    f"the three least likely in {sum(r <= 2 for r in ranks)} of {len(ranks)}",
                    flush=True,
                )
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("train", type=Path, help="experiment output of a teacher without mistakes")
    p.add_argument("test", type=Path, help="experiment output of the same scenarios")
    p.add_argument("--flips", type=int, default=3, help="wrong labels tried per robot-run")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    study(args.train, args.test, args.flips, np.random.default_rng(args.seed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
