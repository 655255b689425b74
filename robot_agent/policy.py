"""A fitted CBA policy and its decisions, without scikit-learn.

What a robot needs to decide (docs/method.md §2): the classifier's probabilities as
plain-numpy kernels, the per-boundary thresholds, the distance index. Fitting lives in
:mod:`robot_agent.learner`; a robot that fits in a worker process imports only this.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocol.errors import LearnerError

__all__ = ["Decision", "NearestIndex", "Policy", "Reason", "couple_pairwise"]

#: A classifier's probabilities for one standardised state, in the policy's class order
#: (a list: a decision reads a handful of numbers, in plain Python).
Proba = Callable[[NDArray[np.float64]], list[float]]

#: From this many points a distance index is a scipy KD-tree; below, a numpy scan, as
#: fast as the tree's query up to about 2,000 points, and without importing scipy
#: (about 0.5 s of CPU at every robot's start).
KD_TREE_FROM = 2048

#: An exact feature's unit in the distance is its width over this: one step of it, of
#: at least 1e-6 of its width, outweighs any distance in the others, so the nearest
#: demonstration always shares the state's exact values if any does.
EXACT_UNITS = 1e12
#: A nearest distance this large comes only from exact values no demonstration shares
#: (an ordinary feature would have to be a thousand widths or spreads away).
EXACT_FAR = 1e3


def _expit(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """The logistic function, stable for any z (scipy.special.expit without scipy)."""
    return 0.5 * (1.0 + np.tanh(0.5 * z))


class NearestIndex:
    """The stored points nearest a query, by Euclidean distance: a numpy scan of all of
    them, or a KD-tree once there are ``KD_TREE_FROM`` (built where the index is made,
    which is the fitting process)."""

    __slots__ = ("points", "tree")

    def __init__(self, points: NDArray[np.float64]) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.tree: Any = None
        if len(self.points) >= KD_TREE_FROM:
            from scipy.spatial import cKDTree  # only a robot with this much data pays for it

            self.tree = cKDTree(self.points)

    def __len__(self) -> int:
        return len(self.points)

    def __getstate__(self) -> tuple[NDArray[np.float64], Any]:
        return self.points, self.tree

    def __setstate__(self, state: tuple[NDArray[np.float64], Any]) -> None:
        self.points, self.tree = state

    def nearest(self, x: NDArray[np.float64]) -> float:
        """Distance from ``x`` to the nearest point."""
        if self.tree is not None:
            return float(self.tree.query(x)[0])
        diff = self.points - x
        return math.sqrt(float(np.einsum("ij,ij->i", diff, diff).min()))

    def k_nearest(self, x: NDArray[np.float64], k: int) -> tuple[NDArray[np.float64], NDArray]:
        """Distances and indices of the ``k`` nearest points (at most all), nearest first;
        equal distances in index order."""
        k = min(k, len(self.points))
        if self.tree is not None:
            dist, idx = self.tree.query(x, k=k)
            return np.atleast_1d(dist), np.atleast_1d(idx)
        diff = self.points - x
        squared = np.einsum("ij,ij->i", diff, diff)
        if k < len(squared):  # the k smallest and everything tied with the k-th
            candidates = np.flatnonzero(squared <= np.partition(squared, k - 1)[k - 1])
        else:
            candidates = np.arange(len(squared))
        idx = candidates[np.lexsort((candidates, squared[candidates]))][:k]
        return np.sqrt(squared[idx]), idx


class Reason(StrEnum):
    """Why a decision is, or is not, autonomous (shown to the teacher)."""

    CONFIDENT = "confident"
    LOW_CONFIDENCE = "low_confidence"
    FAR_FROM_DATA = "far_from_data"
    NO_DATA = "no_data"
    NOTHING_NEW = "nothing_new"  # a confident send of values the teammate already has
    DOUBTED_LABEL = "doubted_label"  # believing a doubted label could change the decision


@dataclass(frozen=True, slots=True)
class Decision:
    """One answer of the policy, with everything the teacher needs to judge it."""

    action: str | None
    confidence: float
    boundary: tuple[str, str] | None
    confidence_threshold: float
    distance: float
    distance_threshold: float
    reason: Reason

    @property
    def autonomous(self) -> bool:
        """True when the robot may act without asking."""
        return self.reason is Reason.CONFIDENT


def _rbf(sv: NDArray[np.float64], gamma: float, xs: NDArray[np.float64]) -> NDArray[np.float64]:
    """The RBF kernel between ``xs`` and each support vector, in three numpy calls: a
    decision's cost on a cold cache grows with the calls more than with the data."""
    diff = sv - xs
    return np.exp(np.einsum("ij,ij->i", diff, diff) * -gamma)


def _svm_binary(
    sv: NDArray[np.float64],
    gamma: float,
    w: NDArray[np.float64],
    b: float,
    slope: float,
    offset: float,
    xs: NDArray[np.float64],
) -> list[float]:
    p1 = float(_expit(-(slope * (w @ _rbf(sv, gamma, xs) + b) + offset)))
    return [1.0 - p1, p1]


def _svm_multiclass(
    sv: NDArray[np.float64],
    gamma: float,
    W: NDArray[np.float64],
    intercept: NDArray[np.float64],
    pairs: tuple[tuple[int, int], ...],
    half_slope: tuple[float, ...],
    half_offset: tuple[float, ...],
    xs: NDArray[np.float64],
) -> list[float]:
    dec = W @ _rbf(sv, gamma, xs)
    dec += intercept  # one-vs-one decision values, libsvm's pair order
    # The rest is a few dozen numbers: plain Python, which a cold cache slows far less
    # than a dozen more numpy calls. sklearn's _ovr_decision_function: votes won (a
    # pair's decision >= 0 for its first class, < 0 for its second) plus the decision
    # sum squashed into (-1/3, 1/3); then the sigmoids 1 / (1 + exp(slope * ovr +
    # offset)) = (1 + tanh(z)) / 2, z = -(slope * ovr + offset) / 2, whose common 1/2
    # the normalisation drops.
    n = len(half_slope)
    votes, total = [0.0] * n, [0.0] * n
    for (i, j), d in zip(pairs, dec.tolist(), strict=True):
        total[i] += d
        total[j] -= d
        votes[i if d >= 0 else j] += 1.0
    p = [
        1.0 + math.tanh(half_slope[c] * (votes[c] + t / (3.0 * (abs(t) + 1.0))) + half_offset[c])
        for c, t in enumerate(total)
    ]
    s = sum(p)  # at least each share: none exceeds 1
    return [v / s for v in p] if s != 0 else [1.0 / n] * n


#: Pairwise probabilities are clipped to [PAIR_EPS, 1 - PAIR_EPS] before coupling, as
#: libsvm does: the coupling's linear system is then never singular.
PAIR_EPS = 1e-7


def couple_pairwise(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Class probabilities from pairwise ones (Wu, Lin and Weng, 2004, method 2; what
    libsvm's ``SVC(probability=True)`` computes).

    Parameters
    ----------
    r : ndarray of shape (m, k, k)
        ``r[:, i, j]`` = P(class i | class i or j, x), with ``r[:, j, i] = 1 - r[:, i, j]``;
        the diagonal is ignored.

    Returns
    -------
    ndarray of shape (m, k)
        The p minimising sum over i, j != i of (r_ji p_i - r_ij p_j)^2 with sum(p) = 1,
        solved directly (libsvm iterates to a tolerance); a consistent r (r_ij =
        p_i / (p_i + p_j)) gives p back exactly.
    """
    m, k, _ = r.shape
    r = np.clip(r, PAIR_EPS, 1.0 - PAIR_EPS)
    rt = np.swapaxes(r, 1, 2)  # rt[:, i, j] = r_ji
    off = ~np.eye(k, dtype=bool)
    q = -rt * r
    q[:, np.arange(k), np.arange(k)] = np.where(off, rt * rt, 0.0).sum(axis=2)
    system = np.ones((m, k + 1, k + 1))
    system[:, :k, :k] = q
    system[:, k, k] = 0.0
    rhs = np.zeros((m, k + 1, 1))
    rhs[:, k, 0] = 1.0
    p = np.linalg.solve(system, rhs)[:, :k, 0]
    p = np.clip(p, 0.0, None)  # rounding only: the solution is non-negative (ibid.)
    return p / p.sum(axis=1, keepdims=True)


def _svm_coupled(
    sv: NDArray[np.float64],
    gamma: float,
    W: NDArray[np.float64],
    intercept: NDArray[np.float64],
    slope: NDArray[np.float64],
    offset: NDArray[np.float64],
    first: NDArray[np.intp],
    second: NDArray[np.intp],
    n_classes: int,
    xs: NDArray[np.float64],
) -> list[float]:
    dec = W @ _rbf(sv, gamma, xs)
    dec += intercept  # one-vs-one decision values, libsvm's pair order, > 0: first
    r = np.empty((1, n_classes, n_classes))
    pair = _expit(-(slope * dec + offset))
    r[0, first, second] = pair
    r[0, second, first] = 1.0 - pair
    return couple_pairwise(r)[0].tolist()


def _gmm_posterior(
    means: NDArray[np.float64],
    chol: NDArray[np.float64],
    const: NDArray[np.float64],
    starts: NDArray[np.intp],
    group: NDArray[np.intp],
    log_prior: NDArray[np.float64],
    xs: NDArray[np.float64],
) -> list[float]:
    y = np.einsum("md,mde->me", xs - means, chol)
    lp = const - 0.5 * (y * y).sum(axis=1)  # log weight + log density of each component
    top = np.maximum.reduceat(lp, starts)
    joint = top + np.log(np.add.reduceat(np.exp(lp - top[group]), starts)) + log_prior
    joint -= joint.max()
    p = np.exp(joint)
    return (p / p.sum()).tolist()


def _reordered_proba(
    clf: Any, cols: NDArray[np.intp], n_classes: int, xs: NDArray[np.float64]
) -> list[float]:
    out = np.zeros(n_classes)
    out[cols] = clf.predict_proba(xs.reshape(1, -1))[0]
    return out.tolist()


RUNNER_UP_TIE = 1e-6  # probabilities this close to the runner-up's tie with it


def _check_finite(x: NDArray[np.float64]) -> None:
    if not np.isfinite(x).all():
        raise LearnerError("state contains NaN or inf")


@dataclass(frozen=True, slots=True)
class Policy:
    """A fitted CBA policy: everything a decision reads, in numpy.

    :meth:`CBALearner.fit` builds one as ``policy_`` and swaps it in as one object. It
    pickles without scikit-learn (its probability kernels are this module's functions
    over plain arrays), so a robot that fits in a worker process receives only this and
    never imports scikit-learn itself. A user-supplied classifier is the exception: its
    own ``predict_proba`` comes along.
    """

    n_features: int
    n_samples: int
    mean: NDArray[np.float64]
    scale: NDArray[np.float64]
    distance_scale: NDArray[np.float64]
    tree: NearestIndex | None  # the distinct demonstrated states
    distance_threshold: float
    classes: tuple[str, ...]
    proba: Proba | None
    thresholds: tuple[tuple[float, ...], ...]
    default_threshold: float
    labelled: tuple[NearestIndex, NDArray[np.str_]] | None  # every demonstration, repeats too
    # a nearest distance from here on means exact values never demonstrated: reported inf
    exact_far: float = math.inf
    # the open doubted labels' states, every other demonstrated state and the policy of
    # the classifier that believes the doubted labels (all three or none)
    doubted: NearestIndex | None = None
    trusted: NearestIndex | None = None
    believing: Policy | None = None
    doubted_actions: tuple[str, ...] = ()  # the doubted labels, in ``doubted``'s order

    def decide(self, x: ArrayLike) -> Decision:
        """The policy's answer for state ``x`` (raw feature units, shape (d,))."""
        if type(x) is not np.ndarray or x.dtype != np.float64:
            try:
                x = np.asarray(x, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise LearnerError(f"state must be a vector of numbers: {exc}") from exc
        if x.shape != (self.n_features,):
            raise LearnerError(f"state must have shape ({self.n_features},), got {x.shape}")
        if self.tree is None:
            _check_finite(x)
            return Decision(None, 0.0, None, self.default_threshold, math.inf, 0.0, Reason.NO_DATA)
        try:
            distance = self.tree.nearest(x / self.distance_scale)
        except ValueError:  # the KD-tree refuses NaN and inf
            _check_finite(x)
            raise
        if not math.isfinite(distance):  # NaN or inf in x (or a distance past float)
            _check_finite(x)
        if distance >= self.exact_far:
            distance = math.inf
        if self.proba is None:
            action, confidence, boundary, threshold = self.classes[0], 1.0, None, 0.0
        else:
            # a handful of classes: the argmax and the runner-up in plain Python
            probs = self.proba((x - self.mean) / self.scale)
            n = len(probs)
            i = max(range(n), key=probs.__getitem__)  # the first of equals, as argmax
            confidence = probs[i]
            others = [k for k in range(n) if k != i] or [i]
            second = max(probs[k] for k in others)
            row = self.thresholds[i]
            # runner-ups tied with the best of them (saturated posteriors, all ≈ 0) name no
            # boundary: take the most cautious, not whichever rounding put first
            tied = [k for k in others if probs[k] >= second - RUNNER_UP_TIE]
            j = max(tied, key=row.__getitem__)  # the first of equal thresholds
            action = self.classes[i]
            boundary = (action, self.classes[j])
            threshold = row[j]
        if distance > self.distance_threshold:
            reason = Reason.FAR_FROM_DATA
        elif confidence <= threshold:
            reason = Reason.LOW_CONFIDENCE
        elif self._doubt_would_change(x, action):
            reason = Reason.DOUBTED_LABEL
        else:
            reason = Reason.CONFIDENT
        return Decision(
            action, confidence, boundary, threshold, distance, self.distance_threshold, reason
        )

    def _doubt_would_change(self, x: NDArray[np.float64], action: str | None) -> bool:
        """Whether believing the doubted labels could change the decision at ``x``: a
        doubted label lies within the distance threshold, and either it is nearer than
        every other demonstration (a tie goes to the others: a later answer at the
        doubted state settles it) or, at a state not demonstrated itself, the policy
        that believes the doubted labels would propose another action than ``action``."""
        if self.doubted is None or self.trusted is None:
            return False
        xd = x / self.distance_scale
        near = self.doubted.nearest(xd)
        if near > self.distance_threshold or near >= self.exact_far:
            return False
        trusted = self.trusted.nearest(xd) if len(self.trusted) else math.inf
        if near < trusted:
            return True
        if trusted == 0 or self.believing is None:  # the teacher's own word for this state
            return False
        # its lower confidence alone is no reason: the doubted labels count as its errors
        return self.believing.decide(x).action != action

    def doubted_near(self, x: ArrayLike) -> tuple[NDArray[np.float64], str] | None:
        """The open doubted label nearest state ``x``, if one lies within the distance
        threshold: what a ``doubted_label`` decision there is about.

        Parameters
        ----------
        x : array-like of shape (n_features,)
            A state in raw feature units.

        Returns
        -------
        (state, action) or None
            The doubted demonstration's state in distance units (raw state divided by
            ``distance_scale``, as the learner computed it) and its label.
        """
        if self.doubted is None or not self.doubted_actions:
            return None
        xd = np.asarray(x, dtype=np.float64) / self.distance_scale
        dist, idx = self.doubted.k_nearest(xd, 1)
        if not len(idx) or dist[0] > self.distance_threshold:
            return None
        i = int(idx[0])
        return self.doubted.points[i], self.doubted_actions[i]

    def neighbour_labels(self, x: ArrayLike, k: int) -> list[str]:
        """The actions of the ``k`` stored demonstrations nearest state ``x`` that lie
        within the distance threshold, nearest first (fewer when fewer lie that close);
        label noise included: what the robot has been told there.

        Parameters
        ----------
        x : array-like of shape (n_features,)
            A state in raw feature units.
        k : int
            How many neighbours at most.

        Returns
        -------
        list of str
        """
        if self.labelled is None or k < 1:
            return []
        tree, labels = self.labelled
        xd = np.asarray(x, dtype=np.float64) / self.distance_scale
        dist, idx = tree.k_nearest(xd, k)
        return [
            str(labels[i]) for d, i in zip(dist, idx, strict=True) if d <= self.distance_threshold
        ]
