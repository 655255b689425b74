"""The CBA learner: decisions, thresholds, edge cases and the scikit-learn contract."""

from __future__ import annotations

import dataclasses
import math
import pickle
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from sklearn.base import clone
from sklearn.linear_model import LogisticRegression
from sklearn.neighbors import KNeighborsClassifier

from protocol.errors import ConfigError, LearnerError, NotFittedError
from protocol.scenario import load_scenario, scenario_from_dict
from robot_agent.learner import (
    CalibratedSVC,
    CBALearner,
    Decision,
    OneVsRestSVC,
    Reason,
    _RBFMachine,
    boundary_thresholds,
    build_distance_index,
    contradicted_labels,
    platt_sigmoid,
)
from robot_agent.node import RobotConfig, exact_features, feature_widths, make_learner_factory
from robot_agent.policy import Policy, couple_pairwise
from tests.fixtures.paths import BALLSORT, BEACON

CLASSIFIERS = ["svm", "gmm"]
SLOW = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def clusters(centres: np.ndarray, per: int, noise: float, seed: int) -> tuple[np.ndarray, list]:
    """``per`` noisy points around each centre, labelled a0, a1, ..."""
    rng = np.random.default_rng(seed)
    X = np.concatenate([c + rng.normal(0.0, noise, (per, len(c))) for c in centres])
    y = [f"a{i}" for i in range(len(centres)) for _ in range(per)]
    return X, y


def two_halves(gap: float = 0.02) -> tuple[np.ndarray, list]:
    """Dense 1-D data: action a left of 1.0, b right of it; the boundary is near data."""
    x = np.linspace(0.0, 2.0, 81)
    x = x[np.abs(x - 1.0) > gap]
    return x[:, None], ["a" if v < 1.0 else "b" for v in x]


def _separated_where_the_learner_looks(centres: list, noise: float = 1.0) -> bool:
    """Well separated in the units the learner works in: it standardises every feature by
    the data's spread, so a feature that only carries noise weighs as much as one that
    separates. Centres count as separated when every pair is 6 noise radii apart there.
    (Separated in raw units only, e.g. by 15 along one feature of three, the clusters
    overlap after standardising: the raw-units case is the distance scale's open work.)"""
    c = np.array(centres, dtype=float)
    spread = np.sqrt(c.var(axis=0) + noise**2)  # per feature, over the generated data
    radius = float(np.linalg.norm(noise / spread))
    scaled = c / spread
    return min(math.dist(a, b) for i, a in enumerate(scaled) for b in scaled[i + 1 :]) > (
        6 * radius
    )


separated_centres = st.integers(2, 4).flatmap(
    lambda k: st.lists(st.tuples(*[st.floats(-100, 100)] * 3), min_size=k, max_size=k).filter(
        lambda cs: (
            min(math.dist(a, b) for i, a in enumerate(cs) for b in cs[i + 1 :]) > 15.0
            and _separated_where_the_learner_looks(cs)
        )
    )
)


@pytest.mark.parametrize("kind", CLASSIFIERS)
@SLOW
@given(centres=separated_centres, seed=st.integers(0, 2**16))
# found in CI: the GMM's confidence at a1 was 0.99990 against a threshold of 0.99995
# (saturated posteriors), before thresholds were capped at max_confidence_threshold
@example(
    centres=[(0.0, 0.0, 0.0), (37.0, 0.0, 75.0), (-95.0, 0.0, 0.0), (22.0, -1.0, 86.0)], seed=1
)
def test_confident_near_well_separated_data(kind: str, centres: list, seed: int) -> None:
    X, y = clusters(np.array(centres), per=15, noise=1.0, seed=seed)
    learner = CBALearner(kind, random_state=seed).fit(X, y)
    for i, c in enumerate(centres):
        d = learner.decide(np.array(c))
        assert d.autonomous, d
        assert d.reason is Reason.CONFIDENT
        assert d.action == f"a{i}"
        assert d.distance <= d.distance_threshold
        assert d.confidence > d.confidence_threshold


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_far_from_data_asks_even_if_classifier_is_sure(kind: str) -> None:
    X, y = clusters(np.array([[0.0, 0, 0], [20, 0, 0]]), per=20, noise=1.0, seed=1)
    learner = CBALearner(kind, random_state=0).fit(X, y)
    beyond = learner.decide([-20.0, 0.0, 0.0])  # past a0, away from a1
    assert beyond.action == "a0"
    assert beyond.confidence > beyond.confidence_threshold
    assert beyond.distance > beyond.distance_threshold
    assert beyond.reason is Reason.FAR_FROM_DATA
    assert not beyond.autonomous
    assert learner.decide([-200.0, 50.0, 0.0]).reason is Reason.FAR_FROM_DATA


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_low_confidence_at_boundary_between_two_actions(kind: str) -> None:
    X, y = two_halves()
    learner = CBALearner(kind, random_state=0).fit(X, y)
    at_boundary = learner.decide([1.0])
    assert at_boundary.reason is Reason.LOW_CONFIDENCE
    assert at_boundary.distance <= at_boundary.distance_threshold
    assert set(at_boundary.boundary) == {"a", "b"}
    assert at_boundary.confidence < 0.6
    inside = learner.decide([0.2])
    assert inside.reason is Reason.CONFIDENT
    assert inside.action == "a"


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_thresholds_recomputed_as_data_grows(kind: str) -> None:
    X, y = clusters(np.array([[0.0, 0], [10, 10]]), per=20, noise=1.0, seed=3)
    before = CBALearner(kind, random_state=0).fit(X, y)
    assert before.boundary_errors_[("a0", "a1")] == 0
    assert before.confidence_thresholds_[("a0", "a1")] == before.default_confidence_threshold
    # Conflicting demonstrations around the midpoint: the classifier now errs there.
    rng = np.random.default_rng(4)
    mid = np.array([5.0, 5.0]) + rng.normal(0, 0.5, (20, 2))
    after = CBALearner(kind, random_state=0).fit(np.vstack([X, mid]), y + ["a0", "a1"] * 10)
    assert after.boundary_errors_[("a0", "a1")] > 0
    assert after.confidence_thresholds_ != before.confidence_thresholds_
    assert after.distance_threshold_ != before.distance_threshold_
    assert after.n_samples_ == before.n_samples_ + 20


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_no_data_always_asks(kind: str) -> None:
    learner = CBALearner(kind).fit(np.empty((0, 3)), [])
    d = learner.decide([1.0, 2.0, 3.0])
    assert d == Decision(None, 0.0, None, 0.7, math.inf, 0.0, Reason.NO_DATA)
    assert not d.autonomous
    assert learner.confidence_thresholds_ == {}
    with pytest.raises(LearnerError):
        learner.decide([1.0, 2.0])


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_one_action_is_gated_by_distance_only(kind: str) -> None:
    X, y = clusters(np.array([[0.0, 0.0]]), per=10, noise=1.0, seed=5)
    learner = CBALearner(kind).fit(X, y)
    near = learner.decide(X[0] + 0.01)
    assert near.reason is Reason.CONFIDENT
    assert (near.action, near.confidence, near.boundary) == ("a0", 1.0, None)
    assert near.confidence_threshold == 0.0
    assert learner.classifier_ is None
    assert learner.decide([100.0, 100.0]).reason is Reason.FAR_FROM_DATA


def test_single_distinct_state_acts_only_exactly_there_without_a_floor() -> None:
    learner = CBALearner(min_distance_threshold=0.0).fit([[0.0, 0.0, 0.0]] * 3, ["Wait"] * 3)
    assert learner.distance_threshold_ == 0.0
    assert learner.decide([0.0, 0.0, 0.0]).autonomous
    assert learner.decide([0.0, 0.0, 0.1]).reason is Reason.FAR_FROM_DATA


def test_single_distinct_state_acts_within_the_floor_of_its_declared_ranges() -> None:
    learner = CBALearner(feature_widths=[255.0, 255.0, 255.0]).fit(
        [[0.0, 0.0, 0.0]] * 3, ["Wait"] * 3
    )
    assert learner.distance_threshold_ == learner.min_distance_threshold
    assert learner.decide([0.0, 0.0, 10.0]).autonomous  # 4 % of the range
    assert learner.decide([0.0, 0.0, 15.0]).reason is Reason.FAR_FROM_DATA  # 6 %


def test_the_gate_does_not_shrink_below_the_floor_as_noisy_readings_pile_up() -> None:
    """One noisy feature (a lamp: dark reads 0, lit 1, noise sd 0.05 in a declared range
    of width 2): with the data's mean nearest-neighbour distance alone the gate narrows
    like 1/n, and the readings beyond the extremes seen so far are asked about for ever.
    The floor keeps nearly every fresh reading inside."""
    rng = np.random.default_rng(11)
    level = rng.integers(2, size=400).astype(float)
    X = (level + rng.normal(0, 0.05, 400))[:, None]
    y = ["SwitchOff" if v else "Wait" for v in level]
    bare = CBALearner("gmm", min_distance_threshold=0.0, feature_widths=[2.0], random_state=0)
    floored = CBALearner("gmm", feature_widths=[2.0], random_state=0)
    fresh = (np.repeat([0.0, 1.0], 1000) + rng.normal(0, 0.05, 2000))[:, None]

    def far(learner: CBALearner) -> float:
        learner.fit(X, y)
        return np.mean([learner.decide(x).reason is Reason.FAR_FROM_DATA for x in fresh])

    assert bare.fit(X, y).distance_threshold_ < floored.fit(X, y).distance_threshold_
    assert floored.distance_threshold_ == pytest.approx(0.05)
    assert far(bare) > 0.01
    assert far(floored) < 0.002


def test_a_ceiling_calls_an_unseen_combination_of_clusters_novel() -> None:
    """One demonstration per (colour, flag) cluster: the mean nearest-neighbour distance
    is the step between clusters (0.8-1 widths), so 3 times it also covers a red ball
    with the flag set, never shown. Half a width as the ceiling asks there, and still
    acts on a noisy reading of a cluster it knows."""
    X = [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [200.0, 40.0, 40.0, 0.0], [40, 60, 200, 0]]
    y = ["Wait", "Wait", "SortLeft", "SortRight"]
    widths = [255.0, 255.0, 255.0, 1.0]
    bare = CBALearner("gmm", feature_widths=widths, random_state=0).fit(X, y)
    capped = CBALearner(
        "gmm", feature_widths=widths, max_distance_threshold=0.5, random_state=0
    ).fit(X, y)
    assert bare.distance_threshold_ > 2.0
    assert capped.distance_threshold_ == 0.5
    unseen = [200.0, 40.0, 40.0, 1.0]
    assert 0.5 < bare.decide(unseen).distance < bare.distance_threshold_  # 0.82: no ball
    assert bare.decide(unseen).reason is not Reason.FAR_FROM_DATA
    assert capped.decide(unseen).reason is Reason.FAR_FROM_DATA
    assert capped.decide([210.0, 40.0, 40.0, 0.0]).distance <= 0.5


def test_declared_widths_set_the_distance_units() -> None:
    X = np.array([[0.0, 0.0], [0.0, 1.0], [100.0, 0.0], [100.0, 1.0]])
    y = ["a", "a", "b", "b"]
    spread = CBALearner("gmm", random_state=0).fit(X, y)
    declared = CBALearner("gmm", feature_widths=[255.0, None], random_state=0).fit(X, y)
    assert list(spread.distance_scale_) == [50.0, 0.5]
    assert list(declared.distance_scale_) == [255.0, 0.5]
    # 30 units of the first feature: 0.6 of its spread, 0.12 of its declared width
    assert declared.decide([30.0, 0.0]).distance == pytest.approx(30 / 255)
    assert spread.decide([30.0, 0.0]).distance == pytest.approx(0.6)


def _parked_and_searching() -> tuple[NDArray[np.float64], list[str]]:
    """Beacon homing, smaller: distance to the beacon (mm), five bearings, the beacon the
    robot is at (1, or -1 for none) and how many teammates are there. Parked alone:
    Stop; searching far away, with 0 or 1 teammates at the beacon. Sparse in seven
    continuous dimensions, so the gate is wide against one step of the count."""
    rng = np.random.default_rng(5)

    def states(n: int, low: float, high: float, mine: float, count: ArrayLike):
        bearings = rng.uniform(-1.8, 1.8, (n, 5))
        return np.column_stack([rng.uniform(low, high, n), bearings, np.full(n, mine), count])

    parked = states(20, 0, 60, 1, np.zeros(20))
    search = states(40, 1500, 4000, -1, rng.integers(2, size=40))
    return np.vstack([parked, search]), ["Stop"] * 20 + ["Search"] * 40


def test_an_exact_feature_never_demonstrated_at_that_value_is_far_from_data() -> None:
    X, y = _parked_and_searching()
    alone, overfull = np.r_[30.0, np.zeros(5), 1, 0], np.r_[30.0, np.zeros(5), 1, 1]
    loose = CBALearner(random_state=0).fit(X, y)
    exact = CBALearner(exact_features=[6, 7], random_state=0).fit(X, y)
    # one teammate more is within the gate in units of the count's spread: a sure Stop
    assert loose.decide(overfull).autonomous and loose.decide(overfull).action == "Stop"
    far = exact.decide(overfull)
    assert far.reason is Reason.FAR_FROM_DATA and far.distance == math.inf
    assert exact.neighbour_labels(overfull, 3) == []
    assert exact.decide(alone).autonomous and exact.decide(alone).action == "Stop"
    # every (mybeacon, count) seen has neighbours: the gate's width is not theirs to set
    assert exact.distance_threshold_ == pytest.approx(loose.distance_threshold_, rel=0.5)


def test_a_state_alone_with_its_exact_values_leaves_the_mean_distance_alone() -> None:
    X = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [50.0, 1.0]])
    learner = CBALearner("gmm", exact_features=[1], feature_widths=[10.0, 1.0]).fit(
        X, ["a", "a", "a", "b"]
    )
    assert learner.mean_nn_distance_ == pytest.approx(0.1)  # 1 of 10 among the three


@pytest.mark.parametrize("exact", ["1", [1, 1], [-1], [0.5], [True], 3])
def test_bad_exact_features_name_the_parameter(exact) -> None:
    with pytest.raises(ConfigError, match="exact_features"):
        CBALearner(exact_features=exact).fit([[0.0, 0.0]], ["a"])


def test_exact_features_beyond_the_state_are_refused() -> None:
    with pytest.raises(LearnerError, match="exact_features names feature 2 of 2"):
        CBALearner(exact_features=[2]).fit([[0.0, 0.0]], ["a"])


@pytest.mark.parametrize("widths", [[0.0, 1.0], [-1.0, 1.0], ["wide", 1.0], "12", math.inf])
def test_bad_feature_widths_name_the_parameter(widths) -> None:
    with pytest.raises(ConfigError, match="feature_widths"):
        CBALearner(feature_widths=widths).fit([[0.0, 0.0]], ["a"])


def test_feature_widths_of_another_length_are_refused() -> None:
    with pytest.raises(LearnerError, match="2 entries for 3 features"):
        CBALearner(feature_widths=[1.0, 1.0]).fit([[0.0, 0.0, 0.0]], ["a"])


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_boundary_without_errors_gets_default_threshold(kind: str) -> None:
    X, y = clusters(np.array([[0.0, 0], [30, 0], [0, 30]]), per=15, noise=1.0, seed=6)
    learner = CBALearner(kind, default_confidence_threshold=0.65, random_state=0).fit(X, y)
    assert len(learner.confidence_thresholds_) == 6
    assert all(n == 0 for n in learner.boundary_errors_.values())
    assert set(learner.confidence_thresholds_.values()) == {0.65}
    assert learner.decide(X[0]).confidence_threshold == 0.65


def test_errors_made_at_low_confidence_never_lower_a_threshold_below_its_floor() -> None:
    # seven actions in a ring of overlapping clusters: the coupled SVM's errors sit well
    # under 0.5, and a robot whose threshold followed them would act at worse than even odds
    centres = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 8)[:-1]])
    X, y = clusters(3.0 * centres, per=12, noise=1.5, seed=11)
    params = {"default_confidence_threshold": 0.5, "random_state": 0}
    bare = CBALearner(**params).fit(X, y)
    low = {k: t for k, t in bare.confidence_thresholds_.items() if bare.boundary_errors_[k]}
    assert min(low.values()) < 0.5  # the mean of the errors alone would go under
    floored = CBALearner(min_confidence_threshold=0.5, **params).fit(X, y)
    for pair, t in low.items():
        assert floored.confidence_thresholds_[pair] == max(t, 0.5)
    bold = [x for x in X if bare.decide(x).autonomous and bare.decide(x).confidence < 0.5]
    assert bold and not any(floored.decide(x).autonomous for x in bold)


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_duplicate_states_with_different_labels_make_the_robot_ask(kind: str) -> None:
    X, y = clusters(np.array([[-5.0, 0], [5, 0]]), per=10, noise=0.5, seed=7)
    X = np.vstack([X, [[0.0, 0.0], [0.0, 0.0]]])
    y = [*y, "a0", "a1"]
    learner = CBALearner(kind, random_state=0).fit(X, y)
    d = learner.decide([0.0, 0.0])
    assert d.distance == 0.0
    assert d.reason is Reason.LOW_CONFIDENCE
    assert d.confidence < 0.6


def test_one_mislabelled_demonstration_does_not_make_the_robot_ask_forever() -> None:
    """Task 1 as recorded in a failed run: Wait at the empty reading (exactly 0, 0, 0),
    SortLeft at blue readings, and one Wait recorded with a blue reading (the ball
    arrived while the teacher answered). Held out, that point is SortLeft at
    confidence ≈ 1.0; as the mean of its boundary's errors that was a threshold no
    confidence could exceed, and the robot asked at every blue ball."""
    rng = np.random.default_rng(0)
    blue = np.array([40.0, 70.0, 205.0]) + rng.normal(0.0, 12.0, (40, 3))
    X = np.vstack([np.zeros((10, 3)), blue])
    y = ["Wait"] * 10 + ["SortLeft"] * 39 + ["Wait"]
    readings = np.array([40.0, 70.0, 205.0]) + rng.normal(0.0, 12.0, (50, 3))

    def autonomous_share(learner: CBALearner) -> float:
        decisions = [learner.decide(r) for r in readings]
        assert all(d.action == "SortLeft" for d in decisions if d.autonomous)
        return float(np.mean([d.autonomous for d in decisions]))

    # the ceiling alone, with Gaussians as narrow as then (0.01): at the default the
    # mislabel's own Gaussian spreads over the blue cluster and lowers its confidence
    raw = {"label_noise_share": None, "random_state": 0, "reg_covar": 0.01}
    unbounded = CBALearner("gmm", max_confidence_threshold=1.0, **raw).fit(X, y)
    assert unbounded.confidence_thresholds_[("SortLeft", "Wait")] > 0.999
    bounded = CBALearner("gmm", **raw).fit(X, y)
    assert bounded.confidence_thresholds_[("SortLeft", "Wait")] == 0.95
    assert autonomous_share(unbounded) == 0.0 and autonomous_share(bounded) > 0.9
    # With fewer SortLeft examples than folds the same error means "too few examples":
    # it keeps its full confidence (the threshold is above the ceiling).
    few = CBALearner("gmm", **raw).fit(np.vstack([X[:14], X[-1:]]), [*y[:14], "Wait"])
    assert few.confidence_thresholds_[("SortLeft", "Wait")] > 0.95
    # By default the point is also a mislabel (39 SortLeft around it): not learned from
    edited = CBALearner("gmm", random_state=0).fit(X, y)
    assert np.flatnonzero(edited.label_noise_).tolist() == [len(y) - 1]
    assert ("SortLeft", "Wait") not in edited.boundary_errors_ or not any(
        edited.boundary_errors_.values()
    )
    assert autonomous_share(edited) > 0.9


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_wrong_keys_at_a_repeated_state_are_label_noise_not_a_boundary(kind: str) -> None:
    """Task 1 with the human-like teacher (seed 9): the empty reading (0, 0, 0) was
    labelled Wait 83 times and, by wrong keys or answers stored with a later state,
    SortLeft twice, SortRight twice and Leave once. Those five errors set the boundary
    thresholds at the ceiling, 0.95, above the 83/88 = 0.94 the classifier can give
    there: the robot asked at every empty reading. The errors are contradicted by their
    neighbourhood, so they are label noise: the thresholds stay at the default."""
    rng = np.random.default_rng(3)
    colours = {"SortLeft": (40.0, 70.0, 205.0), "SortRight": (200.0, 180.0, 50.0)}
    X = [np.zeros((88, 3))]
    y = ["Wait"] * 83 + ["SortLeft"] * 2 + ["SortRight"] * 2 + ["Leave"]
    for action, centre in colours.items():
        X.append(np.array(centre) + rng.normal(0.0, 10.0, (8, 3)))
        y += [action] * 8
    learner = CBALearner(kind, random_state=0).fit(np.vstack(X), y)
    assert learner.label_noise_.sum() == 5
    assert all(v == 0 for v in learner.boundary_errors_.values())
    empty = learner.decide(np.zeros(3))
    assert empty.action == "Wait" and empty.autonomous, empty
    unfiltered = CBALearner(kind, label_noise_share=None, random_state=0).fit(np.vstack(X), y)
    # 83 of 87 is not unanimous: counted, the errors put the threshold at 0.93-0.95,
    # within a hair of the 0.93-0.94 the classifier gives there
    assert unfiltered.boundary_errors_[("Wait", "SortLeft")] == 2
    assert unfiltered.confidence_thresholds_[("Wait", "SortLeft")] > 0.92


def test_a_repeated_state_is_judged_by_its_repeats_not_by_the_states_around_it() -> None:
    """Task 2 shared with the human-like teacher at 10 % wrong labels (seed 2): robot B's
    (0, 0, 0, 1, 1) was labelled Wait 16 times and Leave twice by mistake. The distance
    gate is wide there (0/1 flags), so everything within it also held the Wait-or-Pass
    states next door and only 72 % of it was Wait: no consensus, the two Leaves counted
    as a boundary, and B asked and withdrew there hundreds of times. Its exact repeats
    are 16 of 17 Wait: the Leaves are label noise."""
    rng = np.random.default_rng(5)
    repeated = np.zeros((18, 2))
    y = ["Wait"] * 16 + ["Leave"] * 2
    around = np.array([1.0, 0.0]) + rng.normal(0.0, 0.05, (10, 2))  # within the gate
    X = np.vstack([repeated, around])
    y += ["PassRamp"] * 10
    idx = np.unique(y, return_inverse=True)[1]
    radius = 1.5
    flagged = contradicted_labels(X, idx, radius, 0.8, 5)
    assert flagged.tolist() == [False] * 16 + [True] * 2 + [False] * 10
    # everything within the radius: 15 Wait of 27 others for a Leave, 56 %, no consensus
    within = [j for j in range(len(X)) if np.linalg.norm(X[j] - X[16]) <= radius and j != 16]
    assert sum(y[j] == "Wait" for j in within) / len(within) < 0.8


def test_a_rare_right_label_among_similar_states_is_not_label_noise() -> None:
    """Task 2 shared with the fast teacher (no mistakes): a yellow ball is passed when
    only the teammate's queue is empty, and sorted right otherwise; the pass is rare. Its
    5 nearest demonstrations are mostly yellow balls sorted right (the flag is one
    feature of five), so a nearest-neighbour rule took the right label for noise and
    fitted without it (one robot in 6 of 10 stores). Without exact repeats a state is
    judged among everything within the distance threshold, where the pass has company."""
    rng = np.random.default_rng(2)
    parts, y = [], []
    for centre, flag, action, n in (
        ((1.0, 0.0, 0.0), 0.0, "SortRight", 8),
        ((1.0, 0.0, 0.0), 1.0, "PassRamp", 2),
        ((0.0, 1.0, 0.0), 0.0, "SortLeft", 8),
        ((0.0, 1.0, 0.0), 1.0, "PassRamp", 3),
        ((0.0, 0.0, 1.0), 0.0, "PassRamp", 8),
    ):
        parts.append(np.column_stack([np.array(centre) + rng.normal(0, 0.05, (n, 3)), [flag] * n]))
        y += [action] * n
    X = np.vstack(parts)
    idx = np.unique(y, return_inverse=True)[1]
    assert not contradicted_labels(X, idx, 3.0, 0.8, 5).any()
    nearest = cKDTree(X).query(X[8:10], k=6)[1][:, 1:]  # the two yellow passes' 5 nearest
    assert all(sum(y[j] == "SortRight" for j in row) >= 4 for row in nearest)


def _contradicted_by_brute_force(
    X: NDArray[np.float64], idx: NDArray[np.intp], radius: float, share: float, least: int
) -> NDArray[np.bool_]:
    """contradicted_labels' rule read straight off its docstring, from all distances."""
    dist = np.linalg.norm(X[:, None, :] - X[None, :, :], axis=2)
    np.fill_diagonal(dist, np.inf)
    out = np.zeros(len(X), dtype=bool)
    for i in range(len(X)):
        repeats = np.flatnonzero(dist[i] == 0)
        near = repeats if len(repeats) >= least else np.flatnonzero(dist[i] <= radius)
        if len(near) < least:
            continue
        counts = np.bincount(idx[near], minlength=idx.max() + 1)
        top = counts.argmax()
        out[i] = top != idx[i] and counts[top] >= share * len(near)
    return out


@SLOW
@given(
    seed=st.integers(0, 2**16),
    n=st.integers(0, 60),
    radius=st.sampled_from([0.0, 0.3, 1.0, 5.0]),
)
def test_contradicted_labels_follow_their_rule_on_any_data(
    seed: int, n: int, radius: float
) -> None:
    """Against every pairwise distance: a coarse grid (so states repeat exactly) with
    random labels, the rule's repeats, its radius and its consensus."""
    rng = np.random.default_rng(seed)
    X = rng.integers(0, 3, (n, 2)).astype(float) * 0.5
    idx = rng.integers(0, 3, n)
    if n and rng.random() < 0.5:
        idx[rng.random(n) < 0.8] = 0  # mostly one action: consensus somewhere
    expected = _contradicted_by_brute_force(X, idx, radius, 0.8, 5) if n > 5 else np.zeros(n, bool)
    np.testing.assert_array_equal(contradicted_labels(X, idx, radius, 0.8, 5), expected)


def test_a_state_shown_with_two_actions_alike_still_asks() -> None:
    """Not noise: a state labelled both ways about equally is a real boundary (the
    papers' duplicate-state case), and the robot keeps asking there."""
    X = np.vstack([np.zeros((20, 2)), np.full((10, 2), 5.0)])
    y = ["a", "b"] * 10 + ["c"] * 10
    learner = CBALearner("gmm", random_state=0).fit(X, y)
    assert not learner.label_noise_.any()
    assert not learner.decide(np.zeros(2)).autonomous


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_a_first_value_of_a_feature_constant_so_far_is_far_from_data(kind: str) -> None:
    """A feature constant in the data (an Empty flag never yet seen set) still counts in
    the distance, in raw units: its first new value is novel, so the robot asks."""
    X, y = clusters(np.array([[0.0, 0], [10, 0]]), per=10, noise=1.0, seed=8)
    X = np.column_stack([X, np.full(len(X), 7.0)])  # a feature that never changes
    learner = CBALearner(kind, random_state=0).fit(X, y)
    assert learner.scale_[2] == 1.0
    assert learner.distance_scale_[2] == 1.0
    assert all(np.isfinite(v) for v in learner.confidence_thresholds_.values())
    same = learner.decide(X[0])
    moved = learner.decide(X[0] + [0.0, 0.0, 5.0])
    assert same.autonomous
    assert moved.reason is Reason.FAR_FROM_DATA
    assert moved.distance == pytest.approx(5.0)
    assert math.isfinite(moved.confidence)


def test_all_features_constant_but_labels_differ() -> None:
    learner = CBALearner().fit([[1.0, 1.0]] * 4, ["a", "b", "a", "b"])
    d = learner.decide([1.0, 1.0])
    assert d.reason is Reason.LOW_CONFIDENCE
    assert d.confidence == pytest.approx(0.5, abs=0.05)


@pytest.mark.parametrize(
    ("X", "y", "message"),
    [
        ([[0.0, float("nan")], [1.0, 1.0]], ["a", "b"], "NaN or inf"),
        ([[0.0, float("inf")], [1.0, 1.0]], ["a", "b"], "NaN or inf"),
        ([[0.0, 1.0], [1.0, 1.0]], ["a"], "2 rows but y has 1"),
        ([0.0, 1.0], ["a", "b"], "shape"),
        ([[0.0], ["x"]], ["a", "b"], "numbers"),
        ([[0.0], [1.0]], ["a", 3], "str action labels"),
    ],
)
def test_bad_data_raises_learner_error(X: list, y: list, message: str) -> None:
    with pytest.raises(LearnerError, match=message):
        CBALearner().fit(X, y)


def test_decide_before_fit_and_bad_states() -> None:
    learner = CBALearner()
    with pytest.raises(NotFittedError):
        learner.decide([0.0, 0.0])
    learner.fit([[0.0, 0.0], [1.0, 1.0], [0.1, 0.0], [1.0, 0.9]], ["a", "b", "a", "b"])
    with pytest.raises(LearnerError, match="shape"):
        learner.decide([0.0, 0.0, 0.0])
    with pytest.raises(LearnerError, match="NaN"):
        learner.decide([0.0, float("nan")])
    with pytest.raises(LearnerError, match="numbers"):
        learner.decide(["x", 0.0])
    assert learner.decide([0, 0]).action == "a"  # ints and lists are fine


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"classifier": "tree"}, "classifier"),
        ({"classifier": object()}, "classifier"),
        ({"distance_multiplier": 0.0}, "distance_multiplier"),
        ({"distance_multiplier": float("inf")}, "distance_multiplier"),
        ({"default_confidence_threshold": 1.5}, "default_confidence_threshold"),
        ({"max_confidence_threshold": 1.01}, "max_confidence_threshold"),
        ({"max_confidence_threshold": 0.6}, "max_confidence_threshold"),  # < the default
        ({"min_confidence_threshold": -0.1}, "min_confidence_threshold"),
        ({"min_confidence_threshold": 0.8}, "min_confidence_threshold"),  # > the default
        ({"label_noise_share": 0.5}, "label_noise_share"),
        ({"label_noise_share": True}, "label_noise_share"),
        ({"label_noise_share": 1.5}, "label_noise_share"),
        ({"min_label_probability": 0.0}, "min_label_probability"),
        ({"min_label_probability": 0.5}, "min_label_probability"),
        ({"min_label_probability": True}, "min_label_probability"),
        ({"min_distance_threshold": -0.1}, "min_distance_threshold"),
        ({"min_distance_threshold": 1.0}, "min_distance_threshold"),
        ({"max_distance_threshold": 0.05}, "max_distance_threshold"),  # not above the floor
        ({"max_distance_threshold": math.inf}, "max_distance_threshold"),
        ({"max_distance_threshold": True}, "max_distance_threshold"),
        ({"cv": 1}, "cv"),
        ({"cv": True}, "cv"),
        ({"random_state": "seed"}, "random_state"),
        ({"C": -1.0}, "C"),
        ({"gamma": "wide"}, "gamma"),
        ({"gamma": 0.0}, "gamma"),
        ({"calibration": "sigmoid"}, "calibration"),
        ({"classifier": "gmm", "n_components": 0}, "n_components"),
        ({"classifier": "gmm", "reg_covar": 0.0}, "reg_covar"),
    ],
)
def test_invalid_hyperparameters_fail_in_fit_naming_the_field(params: dict, field: str) -> None:
    learner = CBALearner(**params)  # the constructor stores, never validates
    assert all(learner.get_params()[k] is v for k, v in params.items())
    with pytest.raises(ConfigError) as info:
        learner.fit([[0.0], [1.0]], ["a", "b"])
    assert info.value.field == field


def test_get_params_set_params_round_trip() -> None:
    p = {
        "classifier": "gmm",
        "distance_multiplier": 2.5,
        "min_distance_threshold": 0.05,
        "max_distance_threshold": 0.5,
        "feature_widths": (255.0, None),
        "exact_features": (1,),
        "default_confidence_threshold": 0.8,
        "min_confidence_threshold": 0.5,
        "max_confidence_threshold": 0.9,
        "label_noise_share": 0.9,
        "min_label_probability": 0.1,
        "count_unseen_errors": False,
        "cv": 3,
        "random_state": 42,
        "C": 10.0,
        "gamma": 0.5,
        "calibration": "one_vs_rest",
        "n_components": 2,
        "reg_covar": 0.05,
    }
    assert CBALearner(**p).get_params() == p
    learner = CBALearner().set_params(**p)
    assert learner.get_params() == p
    assert clone(learner).get_params() == p
    assert CBALearner().set_params(cv=7).cv == 7


@pytest.mark.parametrize("custom", [LogisticRegression(), KNeighborsClassifier(3)])
def test_custom_classifier_is_cloned_and_used(custom: object) -> None:
    X, y = clusters(np.array([[0.0, 0], [10, 0]]), per=15, noise=1.0, seed=9)
    learner = CBALearner(custom, random_state=0).fit(X, y)
    assert learner.classifier_ is not custom
    assert not hasattr(custom, "classes_")  # the given instance is never fitted
    assert learner.decide(X[0]).action == "a0"
    assert learner.decide(X[-1]).action == "a1"
    xs = (X[3] - learner.mean_) / learner.scale_
    assert learner.decide(X[3]).confidence == learner.classifier_.predict_proba([xs])[0].max()


@pytest.mark.parametrize("kind", CLASSIFIERS)
def test_random_state_gives_identical_thresholds_on_refit(kind: str) -> None:
    X, y = clusters(np.array([[0.0, 0], [3, 0], [0, 3]]), per=20, noise=1.2, seed=10)
    first = CBALearner(kind, random_state=123).fit(X, y)
    second = CBALearner(kind, random_state=123).fit(X, y)
    assert sum(first.boundary_errors_.values()) > 0  # overlapping: thresholds are real
    assert first.confidence_thresholds_ == second.confidence_thresholds_
    np.testing.assert_array_equal(first.oof_proba_, second.oof_proba_)


@pytest.mark.parametrize("kind", [*CLASSIFIERS, LogisticRegression()])
def test_pickled_learner_decides_the_same(kind: object) -> None:
    X, y = clusters(np.array([[0.0, 0], [3, 0], [0, 3]]), per=10, noise=1.0, seed=11)
    learner = CBALearner(kind, random_state=0).fit(X, y)
    restored = pickle.loads(pickle.dumps(learner))
    for q in [*X, [40.0, 40.0], [1.5, 1.5]]:
        assert restored.decide(q) == learner.decide(q)


@pytest.mark.parametrize("kind", CLASSIFIERS)
@SLOW
@given(
    n_classes=st.integers(2, 4),
    seed=st.integers(0, 2**16),
    singleton=st.booleans(),
)
def test_fast_probability_path_equals_predict_proba(
    kind: str, n_classes: int, seed: int, singleton: bool
) -> None:
    rng = np.random.default_rng(seed)
    X, y = clusters(rng.uniform(-3, 3, (n_classes, 3)), per=12, noise=1.0, seed=seed)
    if singleton:  # one action with a single example: the in-sample calibration fallback
        X, y = np.vstack([X, [[9.0, 9.0, 9.0]]]), [*y, "lonely"]
    learner = CBALearner(kind, random_state=seed).fit(X, y)
    queries = np.vstack([X[:20], rng.normal(0, 4, (30, 3))])
    for q in queries:
        d = learner.decide(q)
        xs = (q - learner.mean_) / learner.scale_
        expected = learner.classifier_.predict_proba(xs[None, :])[0]
        fast = learner.policy_.proba(xs)
        np.testing.assert_allclose(fast, expected, rtol=0, atol=1e-12)
        assert d.confidence == pytest.approx(expected.max(), abs=1e-12)
        top = np.sort(expected)
        if top[-1] - top[-2] > 1e-9:
            assert d.action == learner.classes_[expected.argmax()]


@pytest.mark.parametrize("kind", CLASSIFIERS)
@settings(max_examples=40, deadline=None)
@given(
    points=st.lists(
        st.tuples(st.sampled_from([0.0, 1.0, 2.5]), st.sampled_from([0.0, 4.0])),
        min_size=1,
        max_size=9,
    ),
    labels=st.lists(st.sampled_from(["a", "b", "c"]), min_size=9, max_size=9),
    cv=st.integers(2, 6),
)
def test_fit_never_crashes_on_tiny_datasets(kind: str, points: list, labels: list, cv: int) -> None:
    y = labels[: len(points)]
    learner = CBALearner(kind, cv=cv, random_state=0).fit(points, y)
    for p in [*points, (1.0, 1.0)]:
        d = learner.decide(p)
        assert d.action in set(y)
        assert 0.0 <= d.confidence <= 1.0
        assert d.reason in (Reason.CONFIDENT, Reason.LOW_CONFIDENCE, Reason.FAR_FROM_DATA)
    assert all(0.0 <= t <= 1.0 for t in learner.confidence_thresholds_.values())


@settings(max_examples=60, deadline=None)
@given(
    proba=st.integers(1, 30).flatmap(
        lambda n: st.lists(
            st.lists(st.floats(0.01, 1.0), min_size=3, max_size=3), min_size=n, max_size=n
        )
    ),
    seed=st.integers(0, 100),
    ceiling=st.sampled_from([1.0, 0.9, 0.6]),
    support=st.integers(0, 12),
    floor=st.sampled_from([0.0, 0.4, 0.5]),
)
def test_boundary_thresholds_match_a_direct_count(
    proba: list, seed: int, ceiling: float, support: int, floor: float
) -> None:
    P = np.array(proba)
    P /= P.sum(axis=1, keepdims=True)
    y = np.random.default_rng(seed).integers(0, 3, len(P))
    names = ("a", "b", "c")
    thresholds, errors = boundary_thresholds(P, y, names, 0.5, ceiling, support, floor)
    examples = np.bincount(y, minlength=3)
    for i in range(3):
        for j in range(3):
            if i == j:
                continue
            confs = [
                min(P[r].max(), ceiling) if examples[P[r].argmax()] >= support else P[r].max()
                for r in range(len(P))
                if {int(P[r].argmax()), int(y[r])} == {i, j}
            ]
            assert errors[(names[i], names[j])] == len(confs)
            expected = max(float(np.mean(confs)), floor) if confs else 0.5
            assert thresholds[(names[i], names[j])] == pytest.approx(expected)


@settings(max_examples=60, deadline=None)
@given(points=st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3)), min_size=1, max_size=25))
def test_mean_nearest_neighbour_distance_over_distinct_states(points: list) -> None:
    X = np.array(points, dtype=float)
    _, mean_nn = build_distance_index(X)
    distinct = np.unique(X, axis=0)
    if len(distinct) < 2:
        assert mean_nn == 0.0
        return
    gaps = np.linalg.norm(distinct[:, None] - distinct[None], axis=2)
    np.fill_diagonal(gaps, np.inf)
    assert mean_nn == pytest.approx(gaps.min(axis=1).mean())


def test_runner_ups_tied_at_zero_take_the_most_cautious_boundary() -> None:
    """Deep inside a cluster a Gaussian mixture's posteriors saturate: the action at 1.0,
    every other at 0.0. Which of those is the "runner-up" was rounding, so the threshold
    flipped between readings of one state (Task 2 shared, human-like teacher, seed 6:
    robot A asked and withdrew 327 times, each time before the teacher answered). Tied
    runner-ups now name the boundary with the highest threshold, every time (here with
    Gaussians as narrow as then, so that the posteriors saturate)."""
    X, y = clusters(np.array([[0.0, 0], [30, 0], [0, 30]]), per=8, noise=1.0, seed=2)
    learner = CBALearner("gmm", reg_covar=0.01, random_state=0).fit(X, y)
    names = learner.policy_.classes
    a = names.index(y[0])
    table = [list(row) for row in learner.policy_.thresholds]
    for k in range(len(names)):
        if k != a:
            table[a][k] = 0.7
    probs = np.array(learner.policy_.proba((X[0] - learner.mean_) / learner.scale_))
    probs[a] = -1.0
    first = int(probs.argmax())  # the runner-up rounding picks: not the cautious one
    cautious = next(k for k in range(len(names)) if k not in (a, first))
    table[a][cautious] = 1.0
    learner.policy_ = dataclasses.replace(
        learner.policy_, thresholds=tuple(tuple(row) for row in table)
    )
    rng = np.random.default_rng(5)
    for reading in X[0] + rng.normal(0.0, 0.3, (20, 2)):
        d = learner.decide(reading)
        assert d.confidence == 1.0 and d.boundary == (names[a], names[cautious]), d
        assert d.confidence_threshold == 1.0 and not d.autonomous


def test_neighbour_labels_are_the_nearest_stored_actions_within_the_distance_threshold():
    X = np.array([[0.0, 0.0]] * 4 + [[0.1, 0.0], [10.0, 10.0], [10.0, 10.1]])
    y = ["Wait", "Wait", "Wait", "Leave", "Wait", "Sort", "Sort"]
    learner = CBALearner("gmm", random_state=0).fit(X, y)
    near = learner.neighbour_labels(np.zeros(2), 5)
    assert len(near) == 5 and near.count("Wait") == 4 and near.count("Leave") == 1
    assert learner.neighbour_labels(np.array([10.0, 10.05]), 3) == ["Sort", "Sort"]
    assert learner.neighbour_labels(np.array([50.0, -50.0]), 3) == []  # beyond the gate
    assert CBALearner("gmm").fit(np.zeros((0, 2)), []).neighbour_labels(np.zeros(2), 3) == []
    with pytest.raises(NotFittedError):
        CBALearner("gmm").neighbour_labels(np.zeros(2), 3)


def test_a_robot_measures_its_distance_in_the_declared_ranges_of_its_state() -> None:
    """Task 2 (comm): R, G, B in [0, 255], Empty, Empty_sent and the teammate's Empty in
    [0, 1]; a feature without a declared range is measured by its spread."""
    sc = load_scenario(BALLSORT + "task2-comm.toml")
    cfg = RobotConfig(sc, "A", sc.network_config())
    assert feature_widths(cfg) == (255.0, 255.0, 255.0, 1.0, 1.0, 1.0)
    assert make_learner_factory(cfg)().feature_widths == feature_widths(cfg)
    beacon = load_scenario(BEACON + "beacon3.toml")
    first = RobotConfig(beacon, beacon.robot_ids[0], beacon.network_config())
    assert set(feature_widths(first)) == {None}
    # mybeacon and the team counts n1..n3 are matched exactly; Task 2 matches nothing
    assert exact_features(first) == (6, 7, 8, 9)
    assert make_learner_factory(first)().exact_features == (6, 7, 8, 9)
    assert exact_features(cfg) == ()


def test_an_exact_feature_must_be_a_feature_of_the_robot() -> None:
    data = tomllib.loads(Path(BEACON + "beacon3.toml").read_text())
    data["robots"][0]["features"]["exact"] = ["mybeacon", "n4"]
    with pytest.raises(ConfigError, match=r"robots\[0\]\.features\.exact: 'n4' is not a"):
        scenario_from_dict(data)


@given(
    p=st.lists(st.floats(0.01, 1.0), min_size=2, max_size=8).map(lambda w: np.array(w) / np.sum(w))
)
def test_pairwise_coupling_gives_back_the_probabilities_a_consistent_r_comes_from(
    p: NDArray[np.float64],
) -> None:
    r = p[:, None] / (p[:, None] + p[None, :])
    np.testing.assert_allclose(couple_pairwise(r[None])[0], p, atol=1e-9)


@pytest.mark.parametrize("n_classes", [2, 3, 6])
def test_coupling_libsvms_own_sigmoids_gives_svc_probability_true(n_classes: int) -> None:
    """The coupling is libsvm's (its iteration stops at a tolerance of 0.005 / k)."""
    import warnings

    from sklearn.svm import SVC

    rng = np.random.default_rng(n_classes)
    X = rng.normal(size=(240, 3))
    y = np.digitize(X[:, 0] + 0.5 * rng.normal(size=240), np.linspace(-1, 1, n_classes - 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # probability=True is deprecated
        libsvm = SVC(probability=True, decision_function_shape="ovo", random_state=0).fit(X, y)
        ours = CalibratedSVC(random_state=0).fit(X, y)
        ours.slope_, ours.offset_ = libsvm.probA_, libsvm.probB_  # the same machine as ours
    np.testing.assert_allclose(ours.predict_proba(X), libsvm.predict_proba(X), atol=0.01)


@pytest.mark.parametrize("n_classes", [2, 3, 6])
@pytest.mark.parametrize("gamma", ["scale", "auto", 0.7])
def test_the_machine_fitted_through_libsvm_is_the_svc_scikit_learn_fits(
    n_classes: int, gamma: str | float
) -> None:
    """The re-learn calls libsvm directly; its decision values are SVC's, to the bit, on
    class indices that skip one (a calibration fold without an action)."""
    from sklearn.svm import SVC

    rng = np.random.default_rng(n_classes)
    X = rng.normal(size=(150, 4)) * [1.0, 10.0, 100.0, 0.1]
    y = rng.integers(0, n_classes + 1, 150)
    y = y[y != 1] if n_classes > 2 else np.minimum(y, 1)
    X = X[: len(y)]
    machine, present = _RBFMachine.fit(X, y, 1000.0, gamma)
    svc = SVC(C=1000.0, gamma=gamma, decision_function_shape="ovo").fit(X, y)
    np.testing.assert_array_equal(present, svc.classes_)
    expected = svc.decision_function(X)
    if len(present) == 2:  # scikit-learn flips a binary SVC's sign; libsvm's is kept
        expected = -expected.reshape(-1, 1)
    np.testing.assert_array_equal(machine.one_vs_one(X), expected)


def test_out_of_fold_probabilities_come_from_svcs_that_never_saw_the_point() -> None:
    """A clean cluster with one point labelled otherwise: out of fold, that point is
    predicted as its cluster (an error that sets a threshold); in sample it is not."""
    X, y = clusters(np.array([[0.0, 0], [6, 6]]), per=20, noise=0.7, seed=3)
    y = list(y)
    y[0] = "a1"  # inside a0's cluster
    clf = CalibratedSVC(C=1000.0, cv=5, random_state=0).fit(X, y)
    assert clf.oof_proba_.shape == (40, 2)
    np.testing.assert_allclose(clf.oof_proba_.sum(axis=1), 1.0)
    assert clf.oof_proba_[0].argmax() == 0  # a0: the fold's SVC had no "a1" here
    assert clf.predict_proba(X[:1])[0].argmax() == 1  # C = 1000 fits the point itself
    learner = CBALearner("svm", C=1000.0, label_noise_share=None, random_state=0).fit(X, y)
    np.testing.assert_array_equal(learner.oof_proba_, learner.classifier_.oof_proba_)
    assert learner.boundary_errors_[("a0", "a1")] >= 1


def test_a_class_missing_from_a_folds_training_part_gets_probability_zero_there() -> None:
    X, y = clusters(np.array([[0.0, 0], [6, 0], [0, 6]]), per=10, noise=0.5, seed=4)
    X, y = X[:21], list(y[:21])  # a2 has a single example: one fold's training lacks it
    clf = CalibratedSVC(cv=5, random_state=0).fit(X, y)
    lone = y.index("a2")
    assert clf.oof_proba_[lone, 2] == 0.0
    np.testing.assert_allclose(clf.oof_proba_.sum(axis=1), 1.0)
    assert 0.0 < clf.predict_proba(X[lone : lone + 1])[0, 2] < 0.9  # calibrated in sample


@SLOW
@given(n_classes=st.integers(2, 4), seed=st.integers(0, 2**16), per=st.sampled_from([3, 12]))
def test_one_vs_rest_svc_predicts_as_sklearns_calibrated_classifier(
    n_classes: int, seed: int, per: int
) -> None:
    """The SVC and Platt sigmoids of ``CalibratedClassifierCV(SVC(), ensemble=False)``
    with the same folds, to the Platt fit's tolerance."""
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.model_selection import StratifiedKFold
    from sklearn.svm import SVC

    rng = np.random.default_rng(seed)
    X, y = clusters(rng.uniform(-3, 3, (n_classes, 3)), per=per, noise=1.0, seed=seed)
    ours = OneVsRestSVC(cv=5, random_state=seed).fit(X, y)
    folds = StratifiedKFold(min(5, per), shuffle=True, random_state=seed)
    theirs = CalibratedClassifierCV(SVC(), ensemble=False, cv=folds).fit(X, y)
    queries = np.vstack([X, rng.normal(0, 4, (20, 3))])
    np.testing.assert_allclose(
        ours.predict_proba(queries), theirs.predict_proba(queries), atol=1e-5
    )
    assert list(ours.classes_) == list(theirs.classes_)


@pytest.mark.parametrize("n_classes", [2, 4])
def test_the_one_vs_rest_learner_decides_as_its_classifier_and_cross_validates_it(
    n_classes: int,
) -> None:
    centres = np.array([[0.0, 0], [3, 0], [0, 3], [3, 3]])[:n_classes]
    X, y = clusters(centres, per=12, noise=1.1, seed=n_classes)
    learner = CBALearner("svm", calibration="one_vs_rest", random_state=0).fit(X, y)
    assert type(learner.classifier_) is OneVsRestSVC
    assert not hasattr(learner.classifier_, "oof_proba_")  # thresholds: a CV of their own
    kept = int((~learner.label_noise_).sum())
    assert learner.oof_proba_.shape == (kept, n_classes)
    for q in [*X[:10], [1.5, 1.5], [9.0, -4.0]]:
        xs = (np.asarray(q) - learner.mean_) / learner.scale_
        expected = learner.classifier_.predict_proba(xs[None])[0]
        np.testing.assert_allclose(learner.policy_.proba(xs), expected, rtol=0, atol=1e-12)
        assert learner.decide(q).confidence == pytest.approx(expected.max(), abs=1e-12)
    restored = pickle.loads(pickle.dumps(learner))
    assert restored.decide(X[0]) == learner.decide(X[0])


@pytest.mark.parametrize("n", [2, 10, 1000])
def test_platt_sigmoid_minimises_the_same_loss_as_sklearn(n: int) -> None:
    from sklearn.calibration import _sigmoid_calibration

    rng = np.random.default_rng(n)
    f = rng.normal(0, 3, n)
    positive = f + rng.normal(0, 2, n) > 0
    positive[0], positive[-1] = True, False  # both classes
    a, b = platt_sigmoid(f, positive)
    ref_a, ref_b = _sigmoid_calibration(f, positive.astype(float))
    assert a == pytest.approx(ref_a, abs=1e-4)
    assert b == pytest.approx(ref_b, abs=1e-4)


def _step_data(rng: np.random.Generator, n: int = 60) -> tuple[np.ndarray, list[str]]:
    """Sparse distinct states with a sharp step: action L below a = 5, R from it."""
    grid = np.array([(a, b) for a in range(11) for b in range(11)], dtype=float)
    X = grid[rng.choice(len(grid), n, replace=False)]
    return X, ["L" if a < 5 else "R" for a in X[:, 0]]


DOUBTING = {"C": 1000.0, "label_noise_share": None, "random_state": 0}


def test_a_lone_wrong_label_is_doubted_and_asked_about_where_believing_it_would_differ() -> None:
    X, y = _step_data(np.random.default_rng(1))
    i = int(np.argmin(X[:, 0]))  # deep on the L side
    wrong = list(y)
    wrong[i] = "R"
    believed = CBALearner("svm", **DOUBTING).fit(X, wrong)
    doubting = CBALearner("svm", min_label_probability=0.1, **DOUBTING).fit(X, wrong)
    assert not believed.doubted_labels_.any()
    assert np.flatnonzero(doubting.doubted_labels_).tolist() == [i]
    assert len(doubting.oof_proba_) == len(y) - 1  # refitted without it
    at = doubting.decide(X[i])
    assert (at.action, at.reason) == ("L", Reason.DOUBTED_LABEL)
    # at every other demonstrated state the teacher's own label stands
    others = [j for j in range(len(X)) if j != i]
    assert all(doubting.decide(X[j]).reason is not Reason.DOUBTED_LABEL for j in others)
    # between demonstrations, near the doubted one, it asks where believing the doubted
    # label would propose another action, though another demonstration is nearer
    grid = [np.array([a, b], dtype=float) for a in range(11) for b in range(11)]
    demonstrated = {tuple(p) for p in X}
    scale = doubting.distance_scale_
    asked = [p for p in grid if doubting.decide(p).reason is Reason.DOUBTED_LABEL]
    between = [p for p in asked if tuple(p) not in demonstrated]
    assert between
    nearer_others = 0
    for p in between:
        to_doubted = np.linalg.norm((p - X[i]) / scale)
        to_others = min(np.linalg.norm((p - X[j]) / scale) for j in others)
        assert to_doubted <= doubting.distance_threshold_
        nearer_others += to_others < to_doubted
        ours, theirs = doubting.decide(p), believed_policy(doubting).decide(p)
        assert theirs.action != ours.action
    assert nearer_others  # where asking only nearest the doubted label stayed silent
    # far from the doubted label nothing changes
    far = [p for p in grid if np.linalg.norm((p - X[i]) / scale) > doubting.distance_threshold_]
    assert all(doubting.decide(p).reason is not Reason.DOUBTED_LABEL for p in far)


def test_a_doubted_label_decision_names_the_label_it_doubts() -> None:
    """What a doubted_label request shows the teacher: the doubted demonstration's state
    (in distance units, as the learner computed it) and its label; nothing far from it."""
    X, y = _step_data(np.random.default_rng(1))
    i = int(np.argmin(X[:, 0]))
    wrong = list(y)
    wrong[i] = "R"
    doubting = CBALearner("svm", min_label_probability=0.1, **DOUBTING).fit(X, wrong)
    policy = doubting.policy_
    grid = [np.array([a, b], dtype=float) for a in range(11) for b in range(11)]
    asked = [p for p in grid if doubting.decide(p).reason is Reason.DOUBTED_LABEL]
    assert asked
    for p in asked:
        near = policy.doubted_near(p)
        assert near is not None
        point, action = near
        assert action == "R" and (point == X[i] / policy.distance_scale).all()
    far = [
        p
        for p in grid
        if np.linalg.norm((p - X[i]) / doubting.distance_scale_) > doubting.distance_threshold_
    ]
    assert far and all(policy.doubted_near(p) is None for p in far)
    assert CBALearner("svm", **DOUBTING).fit(X, wrong).policy_.doubted_near(X[i]) is None


def believed_policy(learner: CBALearner) -> Policy:
    assert learner.policy_.believing is not None
    return learner.policy_.believing


def test_answering_every_request_truthfully_ends_the_doubt() -> None:
    X, y = _step_data(np.random.default_rng(1))
    i = int(np.argmin(X[:, 0]))
    labels = list(y)
    labels[i] = "R"
    grid = [np.array([a, b], dtype=float) for a in range(11) for b in range(11)]
    for _ in range(15):
        learner = CBALearner("svm", min_label_probability=0.1, **DOUBTING).fit(X, labels)
        asked = [p for p in grid if learner.decide(p).reason is not Reason.CONFIDENT]
        if not asked:
            break
        X = np.vstack([X, asked[0]])
        labels.append("L" if asked[0][0] < 5 else "R")
    assert not asked, "the teacher is asked about the doubt without end"
    assert all(learner.decide(p).action == ("L" if p[0] < 5 else "R") for p in grid)


def test_an_answer_at_the_doubted_state_settles_the_doubt() -> None:
    X, y = _step_data(np.random.default_rng(1))
    i = int(np.argmin(X[:, 0]))
    wrong = list(y)
    wrong[i] = "R"
    # the teacher, asked there, gives the right action: nearest is now a trusted label
    answered = CBALearner("svm", min_label_probability=0.1, **DOUBTING).fit(
        np.vstack([X, X[i]]), [*wrong, "L"]
    )
    d = answered.decide(X[i])
    assert (d.action, d.reason) == ("L", Reason.CONFIDENT)
    assert answered.doubted_labels_[i], "still left out of the classifier"
    policy = answered.policy_
    assert (policy.doubted, policy.trusted, policy.believing) == (None, None, None)
    # or confirms the doubted one: the same state twice with one action is believed
    confirmed = CBALearner("svm", min_label_probability=0.1, **DOUBTING).fit(
        np.vstack([X, X[i]]), [*wrong, "R"]
    )
    assert not confirmed.doubted_labels_.any()


def test_a_label_no_other_action_is_near_is_new_not_doubted() -> None:
    # Task 2's shape: colour clusters and a flag, each declared one width wide; a
    # Gaussian mixture gives any lone state's label next to nothing out of fold
    rng = np.random.default_rng(3)

    def cluster(colour: float, flag: float, n: int) -> np.ndarray:
        return np.column_stack([colour + rng.normal(0, 3.0, n), np.full(n, flag)])

    X = np.vstack([cluster(50, 0, 12), cluster(200, 0, 12), cluster(50, 1, 6), [[200.0, 1.0]]])
    y = ["L"] * 12 + ["R"] * 12 + ["P"] * 6 + ["L"]  # the last: a right label, alone
    wrong = 3  # inside the L cluster, R there is a slip
    y[wrong] = "R"
    params = {"feature_widths": [255.0, 1.0], "max_distance_threshold": 0.5}
    params |= {"label_noise_share": None, "random_state": 0}  # the doubt alone
    learner = CBALearner("gmm", min_label_probability=0.1, **params).fit(X, y)
    believing = CBALearner("gmm", **params).fit(X, y)
    own = believing.oof_proba_[np.arange(len(y)), np.searchsorted(believing.classes_, y)]
    assert own[-1] < 0.1 and own[wrong] < 0.1  # the probability alone cannot tell them apart
    assert np.flatnonzero(learner.doubted_labels_).tolist() == [wrong]
    assert learner.decide(X[-1]).action == "L"


def test_an_action_with_few_examples_is_never_doubted() -> None:
    X, y = _step_data(np.random.default_rng(1))
    X = np.vstack([X, [[20.0, 0.0]]])  # a new action's first example: none like it in any fold
    y = [*y, "N"]
    learner = CBALearner("svm", min_label_probability=0.1, **DOUBTING).fit(X, y)
    assert not learner.doubted_labels_[-1]
    assert "N" in learner.classes_


def test_an_error_at_a_state_its_fold_never_saw_need_not_count() -> None:
    """Noiseless Task 1: four exact readings, one demonstration each. Held out, each is a
    state its fold's classifier was never shown and is predicted as another action; as
    the mean of those errors every boundary's threshold sits near the top, and the robot
    asks again at states it has been shown. Left out of the thresholds, the robot acts
    at every shown state. (With Gaussians as narrow as then: at the default width the
    held-out errors are less sure and the thresholds lower.)"""
    X = np.array([[0.0, 0.0, 0.0], [220.0, 40.0, 40.0], [40.0, 70.0, 205.0], [215.0, 200.0, 50.0]])
    y = ["Wait", "SortLeft", "PassRamp", "SortRight"]
    params = {
        "classifier": "gmm",
        "reg_covar": 0.01,
        "random_state": 0,
        "feature_widths": (255.0,) * 3,
    }
    counted = CBALearner(**params).fit(X, y)
    assert not all(counted.decide(x).autonomous for x in X)
    ignored = CBALearner(**params, count_unseen_errors=False).fit(X, y)
    assert ignored.unseen_in_fold_ is not None and ignored.unseen_in_fold_.all()
    assert not any(ignored.boundary_errors_.values())
    assert [ignored.decide(x).action for x in X] == y
    assert all(ignored.decide(x).autonomous for x in X)
    # a second reading near each: held out, each has its twin in another fold, and its
    # errors count again
    twins = np.vstack([X, X + 2.0])
    near = CBALearner(**params, count_unseen_errors=False).fit(twins, y + y)
    assert near.unseen_in_fold_ is not None and not near.unseen_in_fold_.any()


def test_count_unseen_errors_must_be_a_bool() -> None:
    with pytest.raises(ConfigError, match=r"^count_unseen_errors"):
        CBALearner(count_unseen_errors="no").fit(np.zeros((2, 1)), ["a", "b"])


def test_an_action_shown_at_few_states_is_not_outvoted_a_short_way_from_its_example() -> None:
    """Task 2 shared, human-like teacher, seed 4 at 82d389e: robot B's 14 demonstrations
    (rounded) and two yellow readings of its evaluation with both queues empty. Its one
    SortRight label for that flag combination lies 0.19 and 0.30 of a range away. With
    Gaussians 0.01 wide, PassRamp's broader mixture gave PassRamp at 0.994 there; at the
    default width the nearby example decides."""
    X = np.array(
        [
            [0.0, 0.0, 0.0, 0.0, 1.0],
            [36.4, 77.9, 219.2, 1.0, 1.0],
            [0.0, 0.0, 0.0, 1.0, 1.0],
            [0.0, 0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0],
            [198.9, 189.4, 47.3, 1.0, 0.0],
            [197.1, 188.1, 35.2, 0.0, 1.0],
            [33.9, 55.6, 182.5, 0.0, 1.0],
            [216.1, 44.9, 31.4, 1.0, 0.0],
            [181.2, 46.5, 35.5, 0.0, 0.0],
            [193.4, 49.0, 50.6, 0.0, 1.0],
            [39.2, 73.8, 198.4, 1.0, 0.0],
            [187.1, 35.6, 45.4, 1.0, 1.0],
            [191.7, 164.8, 42.0, 1.0, 1.0],
        ]
    )
    y = ["Wait", "SortLeft", "Wait", "Wait", "Wait", "SortRight", "PassRamp", "SortLeft"]
    y += ["PassRamp", "PassRamp", "PassRamp", "SortLeft", "PassRamp", "SortRight"]
    evaluated = np.array([[222.2, 202.5, 45.7, 1.0, 1.0], [243.4, 219.0, 55.0, 1.0, 1.0]])
    shipped = {  # task2-shared.toml's learner, with its declared widths
        "classifier": "gmm",
        "max_distance_threshold": 0.3,
        "min_label_probability": 0.1,
        "count_unseen_errors": False,
        "feature_widths": (255.0, 255.0, 255.0, 1.0, 1.0),
        "random_state": 0,
    }
    narrow = CBALearner(**shipped, reg_covar=0.01).fit(X, y)
    assert [narrow.decide(x).action for x in evaluated] == ["PassRamp", "PassRamp"]
    assert narrow.decide(evaluated[0]).confidence > 0.99
    learner = CBALearner(**shipped).fit(X, y)
    for x in evaluated:
        d = learner.decide(x)
        assert d.action == "SortRight" and d.autonomous, d
