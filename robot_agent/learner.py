"""Confidence-Based Autonomy (CBA) learner: one robot's policy and its autonomy gate.

The learner answers, for the robot's current state, which action the demonstrations
recommend and whether the robot may take it on its own (docs/method.md §2, Confident
Execution). The contract follows scikit-learn: hyperparameters are stored untouched in
``__init__`` and validated in :meth:`CBALearner.fit`, learned state ends in ``_``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache, partial
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.special import expit, logsumexp
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.model_selection import StratifiedKFold
from sklearn.svm import (
    SVC,
    _libsvm,  # type: ignore[attr-defined]
)
from sklearn.utils import check_random_state

from protocol.errors import ConfigError, LearnerError, NotFittedError
from robot_agent.policy import (
    EXACT_FAR,
    EXACT_UNITS,
    Decision,
    NearestIndex,
    Policy,
    Proba,
    Reason,
    _gmm_posterior,
    _reordered_proba,
    _svm_binary,
    _svm_coupled,
    _svm_multiclass,
    couple_pairwise,
)

__all__ = [
    "CBALearner",
    "CalibratedSVC",
    "Decision",
    "GaussianMixtureClassifier",
    "OneVsRestSVC",
    "Policy",
    "Reason",
    "boundary_thresholds",
    "build_distance_index",
    "platt_sigmoid",
    "platt_sigmoids",
]


def _platt_loss(
    f: NDArray[np.float64], t: NDArray[np.float64], valid: NDArray[np.bool_], a: Any, b: Any
) -> NDArray[np.float64]:
    """Per row, the cross-entropy of targets t against 1 / (1 + exp(a f + b)) over its
    valid entries, overflow-free."""
    z = a[:, None] * f + b[:, None]
    loss = np.where(z >= 0, t * z, (t - 1) * z) + np.log1p(np.exp(-np.abs(z)))
    return np.where(valid, loss, 0.0).sum(axis=1)


def platt_sigmoids(
    f: NDArray[np.float64],
    positive: NDArray[np.bool_],
    valid: NDArray[np.bool_],
    max_iter: int = 100,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Platt's sigmoid P(positive | f) = 1 / (1 + exp(a f + b)) for each row of decision
    values ``f`` (its ``valid`` entries; rows padded to one length), all rows at once.

    Newton's method with a backtracking line search on Platt's prior-corrected targets,
    (n+ + 1)/(n+ + 2) and 1/(n- + 2) (Lin, Lin and Weng, 2007; libsvm's own fit): a few
    O(n) steps, where scikit-learn's L-BFGS fit of the same loss took most of a re-learn.
    Each row stops on its own (gradient under 1e-5, or no step of at least 1e-10 lowers
    its loss); a re-learn fits one sigmoid per pair of actions, and one numpy pass over
    all of them costs what one pass over one did.

    Returns
    -------
    a, b : ndarray of shape (n_rows,)
        Slopes and offsets, in scikit-learn's convention (``expit(-(a * f + b))``).
    """
    f = np.where(valid, f, 0.0)
    n_pos = (positive & valid).sum(axis=1)
    n_neg = valid.sum(axis=1) - n_pos
    t = np.where(positive, ((n_pos + 1.0) / (n_pos + 2.0))[:, None], (1.0 / (n_neg + 2.0))[:, None])
    a = np.zeros(len(f))
    b = np.log((n_neg + 1.0) / (n_pos + 1.0))
    loss = _platt_loss(f, t, valid, a, b)
    active = np.ones(len(f), dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):  # rows already stopped
        for _ in range(max_iter):
            p = expit(-(a[:, None] * f + b[:, None]))
            w = np.where(valid, p * (1.0 - p), 0.0)
            h11, h22, h21 = (
                1e-12 + (f * f * w).sum(axis=1),
                1e-12 + w.sum(axis=1),
                (f * w).sum(axis=1),
            )
            residual = np.where(valid, t - p, 0.0)
            g1, g2 = (f * residual).sum(axis=1), residual.sum(axis=1)
            active &= (np.abs(g1) >= 1e-5) | (np.abs(g2) >= 1e-5)
            if not active.any():
                break
            det = h11 * h22 - h21 * h21
            da, db = -(h22 * g1 - h21 * g2) / det, -(-h21 * g1 + h11 * g2) / det
            slope = g1 * da + g2 * db
            step = np.ones(len(f))
            searching = active.copy()
            while searching.any():
                trial = _platt_loss(f, t, valid, a + step * da, b + step * db)
                better = searching & (trial < loss + 1e-4 * step * slope)
                a = np.where(better, a + step * da, a)
                b = np.where(better, b + step * db, b)
                loss = np.where(better, trial, loss)
                searching &= ~better
                step = np.where(searching, step / 2.0, step)
                spent = searching & (step < 1e-10)  # at the optimum to rounding
                active &= ~spent
                searching &= ~spent
    return a, b


def platt_sigmoid(
    f: NDArray[np.float64], positive: NDArray[np.bool_], max_iter: int = 100
) -> tuple[float, float]:
    """Platt's sigmoid for one set of decision values (:func:`platt_sigmoids`).

    Returns
    -------
    a, b : float
        Slope and offset, in scikit-learn's convention (``expit(-(a * f + b))``).
    """
    a, b = platt_sigmoids(f[None, :], positive[None, :], np.ones((1, len(f)), dtype=bool), max_iter)
    return float(a[0]), float(b[0])


def _stratified_folds(
    y_idx: NDArray[np.intp], n_classes: int, n_splits: int, rng: np.random.RandomState
) -> NDArray[np.intp]:
    """Fold id per point: each class shuffled and dealt round-robin across the folds.

    Unlike StratifiedKFold it accepts classes smaller than the number of folds (no
    warning, no error); their points simply sit in fewer folds.
    """
    folds = np.empty(len(y_idx), dtype=np.intp)
    dealt = 0
    for c in range(n_classes):
        members = rng.permutation(np.flatnonzero(y_idx == c))
        folds[members] = (np.arange(len(members)) + dealt) % n_splits
        dealt += len(members)
    return folds


@lru_cache(maxsize=64)
def _pairs(n_classes: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The classes of each one-vs-one pair, in libsvm's order (0,1), (0,2), ..., (1,2), ...
    (cached, read-only: a re-learn asks for them a dozen times)."""
    first, second = (a.astype(np.intp) for a in np.triu_indices(n_classes, k=1))
    first.flags.writeable = second.flags.writeable = False
    return first, second


@dataclass(frozen=True)
class _RBFMachine:
    """An RBF C-SVC as libsvm returns it: one-vs-one, coefficients and intercepts in
    libsvm's signs (a pair's decision value is positive for its first class).

    Fitted and evaluated by the same libsvm calls, with the same arguments, as
    ``SVC(C=C, gamma=gamma).fit`` and ``decision_function`` (tested equal), without
    scikit-learn's per-call validation of data :class:`CBALearner` has already checked:
    at a hundred demonstrations that validation was four fifths of an SVC fit, and a
    re-learn fits one per calibration fold and one on all data.
    """

    support: NDArray[np.int32]
    support_vectors: NDArray[np.float64]
    n_support: NDArray[np.int32]
    dual_coef: NDArray[np.float64]
    intercept: NDArray[np.float64]
    gamma: float

    @classmethod
    def fit(
        cls,
        X: NDArray[np.float64],
        y_idx: NDArray[np.intp],
        C: float,
        gamma: str | float,
        sample_weight: NDArray[np.float64] | None = None,
    ) -> tuple[_RBFMachine, NDArray[np.intp]]:
        """The machine fitted on ``X`` and class indices ``y_idx`` (each point's C scaled
        by its ``sample_weight``, as SVC's), and the classes present (the machine's class
        i is ``present[i]``)."""
        present, y = np.unique(y_idx, return_inverse=True)
        X = np.ascontiguousarray(X, dtype=np.float64)
        if gamma == "scale":  # SVC's, on this data
            var = X.var()
            g = 1.0 / (X.shape[1] * var) if var != 0 else 1.0
        elif gamma == "auto":
            g = 1.0 / X.shape[1]
        else:
            g = float(gamma)
        _libsvm.set_verbosity_wrap(0)  # as SVC(verbose=False) sets it before each fit
        support, sv, n_sv, coef, intercept, _, _, _, _ = _libsvm.fit(
            X,
            y.astype(np.float64),
            svm_type=0,
            sample_weight=np.empty(0) if sample_weight is None else sample_weight.astype(float),
            class_weight=np.ones(len(present)),
            kernel="rbf",
            C=float(C),
            gamma=g,
            cache_size=200.0,
            tol=1e-3,
            random_seed=0,
        )
        return cls(support, sv, n_sv, coef, intercept, g), present

    def one_vs_one(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """Decision values, (n, pairs), pairs in libsvm's order (:func:`_pairs`)."""
        return _libsvm.decision_function(
            np.ascontiguousarray(X, dtype=np.float64),
            self.support,
            self.support_vectors,
            self.n_support,
            self.dual_coef,
            self.intercept,
            np.empty(0),
            np.empty(0),
            svm_type=0,
            kernel="rbf",
            gamma=self.gamma,
            cache_size=200.0,
        ).reshape(len(X), -1)


class _CalibratedRBF(ClassifierMixin, BaseEstimator):
    """The parameters both SVM calibrations take: the RBF SVC's ``C`` and ``gamma``, the
    calibration folds ``cv`` and their shuffle's ``random_state``."""

    def __init__(
        self,
        C: float = 1.0,
        gamma: str | float = "scale",
        cv: int = 5,
        random_state: int | None = None,
    ) -> None:
        self.C = C
        self.gamma = gamma
        self.cv = cv
        self.random_state = random_state


class CalibratedSVC(_CalibratedRBF):
    """RBF SVC with libsvm's pairwise-coupled probabilities, without the deprecated
    ``SVC(probability=True)``, and its out-of-fold probabilities as a by-product.

    One Platt sigmoid per pair of classes, fitted on the out-of-fold one-vs-one decision
    values of the pair's points, and the pairwise probabilities coupled into class
    probabilities (:func:`~robot_agent.policy.couple_pairwise`), as libsvm does. The
    folds are ``min(cv, n)`` stratified folds dealt round-robin (a class smaller than
    the number of folds simply sits in fewer), and the SVC is fitted on all data:
    ``cv`` + 1 SVC fits. A point whose fold's training part lacks one of a pair's classes
    contributes its in-sample value (so a single example of an action is calibrated on
    itself, and Platt's prior-corrected targets, (n+1)/(n+2), keep its probability
    modest, so the robot asks).

    ``oof_proba_`` holds each point's class probabilities from its fold's SVC through
    the fitted sigmoids (classes absent from that fold's training part at 0): what
    :class:`CBALearner` sets its thresholds from, without fitting the folds again.
    Pairwise coupling was chosen over normalised one-vs-rest sigmoids by measurement
    (docs/learner.md): with many actions the latter seldom exceed 0.9.
    """

    def fit(self, X: ArrayLike, y: ArrayLike) -> CalibratedSVC:
        """Fit the SVC, its pairwise sigmoids and ``oof_proba_`` (needs two classes)."""
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y)
        self.classes_, y_idx = np.unique(y, return_inverse=True)
        k, n = len(self.classes_), len(y)
        first, second = _pairs(k)
        pair_of = {(int(i), int(j)): p for p, (i, j) in enumerate(zip(first, second, strict=True))}
        self.svm_, _ = _RBFMachine.fit(X, y_idx, self.C, self.gamma)
        n_splits = min(self.cv, n)
        folds = _stratified_folds(y_idx, k, n_splits, check_random_state(self.random_state))
        fold_parts = [
            (np.flatnonzero(folds == f), np.unique(y_idx[folds != f])) for f in range(n_splits)
        ]
        if all(len(present) == k for _, present in fold_parts):
            decision = np.empty((n, len(first)))  # every value is replaced out of fold
        else:
            decision = self.svm_.one_vs_one(X)  # in-sample where a pair is missing
        for f, (test, present) in enumerate(fold_parts):
            if len(present) < 2 or len(test) == 0:
                continue
            local_first, local_second = _pairs(len(present))
            cols = [
                pair_of[(int(present[i]), int(present[j]))]
                for i, j in zip(local_first, local_second, strict=True)
            ]
            model, _ = _RBFMachine.fit(X[folds != f], y_idx[folds != f], self.C, self.gamma)
            decision[np.ix_(test, cols)] = model.one_vs_one(X[test])
        # one sigmoid per pair, on its two actions' points, padded to one length
        members = [np.flatnonzero(y_idx == c) for c in range(k)]
        width = max(len(members[i]) + len(members[j]) for i, j in zip(first, second, strict=True))
        rows = np.zeros((len(first), width), dtype=np.intp)
        valid = np.zeros((len(first), width), dtype=bool)
        for p, (i, j) in enumerate(zip(first, second, strict=True)):
            both = np.concatenate([members[i], members[j]])
            rows[p, : len(both)], valid[p, : len(both)] = both, True
        values = decision[rows, np.arange(len(first))[:, None]]
        self.slope_, self.offset_ = platt_sigmoids(
            values, valid & (y_idx[rows] == first[:, None]), valid
        )
        self.oof_folds_ = folds
        self.oof_proba_ = np.zeros((n, k))
        for test, present in fold_parts:
            if len(test) == 0:
                continue
            if len(present) == 1:
                self.oof_proba_[test, present[0]] = 1.0  # as the learner with one action
                continue
            # coupled over the fold's classes: an absent class's pairs hold in-sample values
            self.oof_proba_[np.ix_(test, present)] = self._coupled(decision[test], present)
        return self

    def _pairwise(self, decision: NDArray[np.float64]) -> NDArray[np.float64]:
        """r[:, i, j] = P(i | i or j) from one-vs-one decision values (n, pairs)."""
        k = len(self.classes_)
        first, second = _pairs(k)
        r = np.full((len(decision), k, k), 0.5)
        pair = expit(-(self.slope_ * decision + self.offset_))
        r[:, first, second] = pair
        r[:, second, first] = 1.0 - pair
        return r

    def _coupled(
        self, decision: NDArray[np.float64], among: NDArray[np.intp] | None = None
    ) -> NDArray[np.float64]:
        """Coupled class probabilities from decision values, over the classes ``among``
        (all by default)."""
        r = self._pairwise(decision)
        if among is not None:
            r = r[:, among[:, None], among[None, :]]
        return couple_pairwise(r)

    def predict_proba(self, X: ArrayLike) -> NDArray[np.float64]:
        """Coupled class probabilities, columns in ``classes_`` order."""
        return self._coupled(self.svm_.one_vs_one(np.asarray(X, dtype=np.float64)))


class OneVsRestSVC(_CalibratedRBF):
    """RBF SVC with one-vs-rest Platt sigmoids, normalised: what
    ``CalibratedClassifierCV(SVC(), ensemble=False)`` computes, without its per-fold
    overhead (``CBALearner(calibration="one_vs_rest")``; the beacon scenarios use it).

    The per-class sigmoids are fitted on out-of-fold decision values (stratified,
    ``min(cv, smallest class)`` folds) and the SVC on all data: ``cv`` + 1 SVC fits.
    While some action has a single example no stratified split exists, so the sigmoids
    are fitted in-sample; Platt's prior-corrected targets, (n+1)/(n+2), keep such tiny
    classes' probabilities modest, so the robot asks.
    """

    def fit(self, X: ArrayLike, y: ArrayLike) -> OneVsRestSVC:
        """Fit the SVC and its calibration (needs at least two classes)."""
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y)
        self.classes_, y_idx, counts = np.unique(y, return_inverse=True, return_counts=True)
        smallest = int(counts.min())
        # fitted on class indices: the same model as on the labels, without the cost of
        # validating string targets in every fit
        self.svc_ = SVC(C=self.C, gamma=self.gamma).fit(X, y_idx)
        width = len(self.classes_) if len(self.classes_) > 2 else 1
        if smallest >= 2:
            splitter = StratifiedKFold(
                n_splits=min(self.cv, smallest), shuffle=True, random_state=self.random_state
            )
            # cross_val_predict's folds, without its per-fold overhead (most of a small
            # fit); every class is in every training part (folds <= smallest class)
            decision = np.empty((len(y), width))
            for train, test in splitter.split(X, y_idx):
                fold = SVC(C=self.C, gamma=self.gamma).fit(X[train], y_idx[train])
                decision[test] = fold.decision_function(X[test]).reshape(len(test), width)
        else:
            decision = self.svc_.decision_function(X)
        decision = decision.reshape(len(y), -1)  # binary: one column, the second class's
        columns = range(len(self.classes_)) if decision.shape[1] > 1 else [1]
        sigmoids = [platt_sigmoid(decision[:, i], y_idx == k) for i, k in enumerate(columns)]
        self.slope_ = np.array([a for a, _ in sigmoids])
        self.offset_ = np.array([b for _, b in sigmoids])
        return self

    def _calibrated(self, decision: NDArray[np.float64]) -> NDArray[np.float64]:
        """Class probabilities from decision values (columns: classes, or the second
        class's alone when binary), normalised as CalibratedClassifierCV does."""
        p = expit(-(self.slope_ * decision + self.offset_))
        if p.shape[1] == 1:
            return np.column_stack([1.0 - p[:, 0], p[:, 0]])
        total = p.sum(axis=1, keepdims=True)
        uniform = np.full_like(p, 1.0 / p.shape[1])
        p = np.divide(p, total, out=uniform, where=total != 0)
        p[(p > 1.0) & (p <= 1.0 + 1e-5)] = 1.0
        return p

    def predict_proba(self, X: ArrayLike) -> NDArray[np.float64]:
        """Calibrated class probabilities, columns in ``classes_`` order."""
        decision = self.svc_.decision_function(np.asarray(X, dtype=np.float64))
        return self._calibrated(decision.reshape(len(decision), -1))


class GaussianMixtureClassifier(ClassifierMixin, BaseEstimator):
    """One GaussianMixture per action; the posterior over actions by Bayes' rule.

    Each action's mixture has ``min(n_components, distinct states of that action)``
    components, so duplicates never ask for more clusters than exist; ``reg_covar`` (in
    standardised units) keeps constant features and single points non-singular. An
    action with one example is fitted on that example twice: the same Gaussian (mean at
    the point, covariance ``reg_covar``), because GaussianMixture refuses one sample.

    The default 0.1 (sd 0.32 of a feature's spread) is a little wider than the ball
    readings' noise: narrower, an action shown at one or two states is a spike that a broader
    mixture of another action outvotes a short way from its example (docs/learner.md).
    """

    def __init__(
        self,
        n_components: int = 3,
        reg_covar: float = 0.1,
        random_state: int | None = None,
    ) -> None:
        self.n_components = n_components
        self.reg_covar = reg_covar
        self.random_state = random_state

    def fit(self, X: ArrayLike, y: ArrayLike) -> GaussianMixtureClassifier:
        """Fit one full-covariance mixture per class and the class priors."""
        from sklearn.mixture import GaussianMixture  # here: SVM robots never load it (~7 MB)

        X = np.asarray(X, dtype=np.float64)
        self.classes_, y_idx, counts = np.unique(
            np.asarray(y), return_inverse=True, return_counts=True
        )
        self.mixtures_ = []
        for c in range(len(self.classes_)):
            Xc = X[y_idx == c]
            if len(Xc) == 1:
                Xc = np.repeat(Xc, 2, axis=0)
            m = min(self.n_components, len(np.unique(Xc, axis=0)))
            gmm = GaussianMixture(
                n_components=m,
                covariance_type="full",
                reg_covar=self.reg_covar,
                random_state=self.random_state,
            )
            self.mixtures_.append(gmm.fit(Xc))
        self.log_prior_ = np.log(counts / counts.sum())
        return self

    def predict_proba(self, X: ArrayLike) -> NDArray[np.float64]:
        """Posterior probability of each action given the state."""
        X = np.asarray(X, dtype=np.float64)
        joint = np.column_stack([g.score_samples(X) for g in self.mixtures_]) + self.log_prior_
        return np.exp(joint - logsumexp(joint, axis=1, keepdims=True))


def _svm_fast_proba(clf: CalibratedSVC) -> Proba:
    """Single-row ``clf.predict_proba`` in plain numpy, without sklearn's per-call checks.

    Re-derives libsvm's one-vs-one RBF decision values, the pairwise sigmoids and their
    coupling; equal to ``predict_proba`` up to float rounding (tested).
    """
    svm = clf.svm_
    sv = np.ascontiguousarray(svm.support_vectors)
    gamma = svm.gamma
    n_classes = len(clf.classes_)
    first, second = _pairs(n_classes)
    # W[p] holds, for pair p = (i, j), the coefficients of class i's and class j's SVs.
    starts = np.concatenate([[0], np.cumsum(svm.n_support)])
    W = np.zeros((len(first), len(sv)))
    for p, (i, j) in enumerate(zip(first, second, strict=True)):
        W[p, starts[i] : starts[i + 1]] = svm.dual_coef[j - 1, starts[i] : starts[i + 1]]
        W[p, starts[j] : starts[j + 1]] = svm.dual_coef[i, starts[j] : starts[j + 1]]
    intercept = svm.intercept.copy()
    return partial(
        _svm_coupled,
        sv,
        gamma,
        W,
        intercept,
        clf.slope_.copy(),
        clf.offset_.copy(),
        first,
        second,
        n_classes,
    )


def _ovr_fast_proba(clf: OneVsRestSVC) -> Proba:
    """Single-row ``clf.predict_proba`` in numpy and plain Python, without sklearn's
    per-call checks.

    Re-derives libsvm's one-vs-one RBF decision values, sklearn's OvO→OvR transform and
    the per-class sigmoids; equal to ``predict_proba`` up to float rounding (tested).
    """
    svc = clf.svc_
    sv = np.ascontiguousarray(svc.support_vectors_)
    gamma = float(svc._gamma)
    slope, offset = clf.slope_, clf.offset_
    n_classes = len(svc.classes_)
    if n_classes == 2:
        w = svc.dual_coef_[0].copy()
        b = float(svc.intercept_[0])
        return partial(_svm_binary, sv, gamma, w, b, float(slope[0]), float(offset[0]))

    # W[p] holds, for pair p = (i, j), the coefficients of class i's and class j's SVs.
    starts = np.concatenate([[0], np.cumsum(svc.n_support_)])
    pairs = tuple((i, j) for i in range(n_classes) for j in range(i + 1, n_classes))
    W = np.zeros((len(pairs), len(sv)))
    for p, (i, j) in enumerate(pairs):
        W[p, starts[i] : starts[i + 1]] = svc.dual_coef_[j - 1, starts[i] : starts[i + 1]]
        W[p, starts[j] : starts[j + 1]] = svc.dual_coef_[i, starts[j] : starts[j + 1]]
    intercept = svc.intercept_.copy()
    half_slope = tuple(-0.5 * a for a in slope.tolist())
    half_offset = tuple(-0.5 * b for b in offset.tolist())
    return partial(_svm_multiclass, sv, gamma, W, intercept, pairs, half_slope, half_offset)


def _gmm_fast_proba(clf: GaussianMixtureClassifier) -> Proba:
    """Single-row posterior with all classes' components stacked into a few arrays."""
    means = np.concatenate([g.means_ for g in clf.mixtures_])
    chol = np.concatenate([g.precisions_cholesky_ for g in clf.mixtures_])
    d = means.shape[1]
    const = (
        np.concatenate([np.log(g.weights_) for g in clf.mixtures_])
        + np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        - 0.5 * d * np.log(2 * np.pi)
    )
    sizes = [g.n_components for g in clf.mixtures_]
    starts = np.cumsum([0, *sizes[:-1]])
    group = np.repeat(np.arange(len(sizes)), sizes)
    return partial(_gmm_posterior, means, chol, const, starts, group, clf.log_prior_.copy())


def _fast_proba(clf: Any, classes: NDArray[np.str_]) -> Proba:
    """A picklable single-row probability function for the fitted classifier.

    Any other classifier goes through its own ``predict_proba``, columns reordered to
    the learner's classes.
    """
    if type(clf) is CalibratedSVC:
        return _svm_fast_proba(clf)
    if type(clf) is OneVsRestSVC:
        return _ovr_fast_proba(clf)
    if type(clf) is GaussianMixtureClassifier:
        return _gmm_fast_proba(clf)
    cols = np.searchsorted(classes, np.asarray(clf.classes_).astype(str))
    return partial(_reordered_proba, clf, cols, len(classes))


def build_distance_index(
    points: NDArray[np.float64], far: float = math.inf
) -> tuple[NearestIndex, float]:
    """KD-tree over the distinct states and their mean nearest-neighbour distance.

    Each distinct state's distance to its nearest *other* distinct state, averaged: exact
    repeats (an empty queue reads (0, 0, 0) every time) would otherwise pull the mean
    towards 0. Distances of ``far`` or more (a state alone with its values of the exact
    features) are left out: they say nothing of how close demonstrations lie. O(n log n):
    a lexicographic sort, a tree build and n two-neighbour queries. With fewer than two
    distinct states, or none with a neighbour nearer than ``far``, the mean is 0.
    """
    distinct = np.unique(points, axis=0)
    index = NearestIndex(distinct)
    if len(distinct) < 2:
        return index, 0.0
    tree = index.tree if index.tree is not None else cKDTree(distinct)
    dist, _ = tree.query(distinct, k=2)
    near = dist[:, 1][dist[:, 1] < far]
    return index, float(near.mean()) if len(near) else 0.0


def contradicted_labels(
    points: NDArray[np.float64],
    y_idx: NDArray[np.intp],
    radius: float,
    share: float,
    min_neighbours: int,
) -> NDArray[np.bool_]:
    """Which demonstrations are contradicted by their neighbourhood: at least
    ``min_neighbours`` other demonstrations around one, and at least ``share`` of them
    carry one and the same action other than its own. Around a state repeated exactly
    at least ``min_neighbours`` times means its repeats; otherwise everything within
    ``radius``.

    Such a point is a mislabel (a wrong key, a label stored with a later state), not a
    boundary: the same situation was shown, nearly always, with another action. This is
    Wilson's edited nearest neighbour rule (IEEE Trans. SMC 1972), asking for a
    consensus of the neighbours rather than a plain majority, so that a state shown
    with mixed labels stays a boundary. Exact repeats (an empty queue reads the same
    every time) are judged among themselves, not diluted by the different states that
    happen to lie within ``radius``; a rare state that is right (a pass when the
    teammate's queue is empty) has no such repeats and keeps the wider, more tolerant
    neighbourhood, where its few like it still count. ``radius`` 0 counts exact repeats
    only.
    """
    n = len(y_idx)
    if n <= min_neighbours:
        return np.zeros(n, dtype=bool)
    k = int(y_idx.max()) + 1

    def per_action(of: NDArray[np.intp], other: NDArray[np.intp]) -> NDArray[np.intp]:
        """(n, k): for each point in ``of``, one count for the action of its ``other``."""
        return np.bincount(of * k + y_idx[other], minlength=n * k).reshape(n, k)

    # exact repeats: the demonstrations of each distinct state, less the point itself
    _, group = np.unique(points, axis=0, return_inverse=True)
    group = group.ravel()
    by_state = np.bincount(group * k + y_idx, minlength=(group.max() + 1) * k).reshape(-1, k)
    repeats = by_state[group]
    repeats[np.arange(n), y_idx] -= 1
    # every other demonstration within radius: each pair (i < j) counts for both
    if radius > 0:
        pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
        around = per_action(pairs[:, 0], pairs[:, 1]) + per_action(pairs[:, 1], pairs[:, 0])
    else:
        around = repeats
    judged = np.where((repeats.sum(axis=1) >= min_neighbours)[:, None], repeats, around)
    total = judged.sum(axis=1)
    top = judged.argmax(axis=1)  # the first of tied actions, as bincount's argmax
    return (total >= min_neighbours) & (top != y_idx) & (judged[np.arange(n), top] >= share * total)


def unlikely_labels(
    proba: NDArray[np.float64], y_idx: NDArray[np.intp], least: float, support: int
) -> NDArray[np.bool_]:
    """Which demonstrations the classifier, fitted without them, gives less than
    ``least`` probability of their own action, among actions with at least ``support``
    examples.

    In sparse data with sharp label steps (Task 3) a wrong key has no consensus of
    neighbours against it (:func:`contradicted_labels`), but the out-of-fold classifier
    ranks it last or nearly so: of 90 wrong labels put into finished Task 3 robots'
    data, it was its robot's least likely label in 54 and among its three least likely
    in 71 (docs/learner.md, "One wrong label in sparse data"). This is the out-of-fold
    "self-confidence" rank of confident learning (Northcutt, Jiang and Chuang, JAIR
    2021) with a fixed cut. An action with fewer examples is not judged: there a low
    probability means "too few examples" (its first example has none of its kind in
    the other folds).
    """
    known = np.bincount(y_idx, minlength=proba.shape[1])[y_idx] >= support
    return known & (proba[np.arange(len(y_idx)), y_idx] < least)


def gainsaid_labels(
    points: NDArray[np.float64],
    labels: NDArray[np.str_],
    which: NDArray[np.intp],
    radius: float,
) -> NDArray[np.bool_]:
    """For each demonstration in ``which``: whether a demonstration of another action lies
    within ``radius`` of it.

    A low out-of-fold probability means "wrong" only where nearby data shows another
    action; far from every other action's demonstrations, the label is merely new. A
    Gaussian mixture fitted without a lone state's label gives it next to nothing
    whatever it is, right or wrong (docs/learner.md, "One wrong label in sparse data").
    """
    out = np.zeros(len(which), dtype=bool)
    for k, i in enumerate(which):
        near = np.linalg.norm(points - points[i], axis=1) <= radius
        out[k] = bool((labels[near] != labels[i]).any())
    return out


def confirmed_labels(
    points: NDArray[np.float64], labels: NDArray[np.str_], which: NDArray[np.intp]
) -> NDArray[np.bool_]:
    """For each demonstration in ``which``: whether another demonstration shows the very
    same state (distance 0) with the same action. A label the teacher has given twice
    for one state is believed, however unlikely the classifier finds it."""
    out = np.zeros(len(which), dtype=bool)
    for k, i in enumerate(which):
        same = (points == points[i]).all(axis=1) & (labels == labels[i])
        out[k] = same.sum() > 1
    return out


def boundary_thresholds(
    proba: NDArray[np.float64],
    y_idx: NDArray[np.intp],
    classes: Sequence[str],
    default: float,
    ceiling: float = 1.0,
    support: int = 0,
    floor: float = 0.0,
    ignored: NDArray[np.bool_] | None = None,
) -> tuple[dict[tuple[str, str], float], dict[tuple[str, str], int]]:
    """Per-boundary confidence thresholds from out-of-fold probabilities, O(n·k).

    A point is misclassified when its out-of-fold prediction p differs from its label t:
    the classifier got it wrong on the boundary between p and t. A boundary's threshold
    is the mean confidence (probability of p) of the points misclassified on it
    (Chernova & Veloso, HRI 2008; JAIR 2009), pooling a-taken-for-b and b-taken-for-a
    since both cross the same boundary; ``default`` where there are none; never below
    ``floor`` (errors made at low confidence must not make the robot bolder). An error whose
    predicted action has at least ``support`` examples counts at most ``ceiling``: a
    classifier that knows an action that well and is still sure of it against the label
    has met a mislabelled point, not a boundary. Returns thresholds and error counts,
    each keyed by every ordered pair of classes (the (predicted, runner-up) pair of a
    decision looks its threshold up directly). Errors at ``ignored`` points do not count.
    """
    k = len(classes)
    predicted = proba.argmax(axis=1)
    missed = predicted != y_idx
    wrong = np.flatnonzero(missed if ignored is None else missed & ~ignored)
    p, t = predicted[wrong], y_idx[wrong]
    key = np.minimum(p, t) * k + np.maximum(p, t)
    conf = proba[wrong, p]
    known = np.bincount(y_idx, minlength=k)[p] >= support
    conf = np.where(known, np.minimum(conf, ceiling), conf)
    sums = np.bincount(key, weights=conf, minlength=k * k)
    counts = np.bincount(key, minlength=k * k)
    thresholds: dict[tuple[str, str], float] = {}
    errors: dict[tuple[str, str], int] = {}
    for i in range(k):
        for j in range(i + 1, k):
            n = int(counts[i * k + j])
            t = max(float(sums[i * k + j] / n), floor) if n else default
            for pair in ((classes[i], classes[j]), (classes[j], classes[i])):
                thresholds[pair] = t
                errors[pair] = n
    return thresholds, errors


def _out_of_fold_proba(
    clf: Any,
    Xs: NDArray[np.float64],
    y_idx: NDArray[np.intp],
    classes: NDArray[np.str_],
    n_splits: int,
    rng: np.random.RandomState,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Each point's class probabilities from a clone fitted without its fold, and each
    point's fold.

    A fold whose training part holds a single action answers that action with
    confidence 1, as the learner itself does with one action.
    """
    proba = np.zeros((len(y_idx), len(classes)))
    folds = _stratified_folds(y_idx, len(classes), n_splits, rng)
    for f in range(n_splits):
        test = np.flatnonzero(folds == f)
        train = np.flatnonzero(folds != f)
        present = np.unique(y_idx[train])
        if len(present) == 1:
            proba[test, present[0]] = 1.0
            continue
        model = clone(clf).fit(Xs[train], classes[y_idx[train]])
        cols = np.searchsorted(classes, np.asarray(model.classes_).astype(str))
        proba[np.ix_(test, cols)] = model.predict_proba(Xs[test])
    return proba, folds


def unseen_in_fold(
    points: NDArray[np.float64], y_idx: NDArray[np.intp], folds: NDArray[np.intp], radius: float
) -> NDArray[np.bool_]:
    """Which points have no demonstration of their own action within ``radius`` outside
    their fold: held out, the fold's classifier had never been shown that action there."""
    unseen = np.ones(len(points), dtype=bool)
    for c in np.unique(y_idx):
        for f in np.unique(folds[y_idx == c]):
            test = (folds == f) & (y_idx == c)
            known = (folds != f) & (y_idx == c)
            if not known.any():
                continue
            index = NearestIndex(points[known])
            unseen[test] = [index.nearest(p) > radius for p in points[test]]
    return unseen


#: The SVM's probabilities (``CBALearner(calibration=...)``, docs/learner.md): pairwise
#: coupling, whose folds also give the thresholds (``cv`` + 1 SVC fits per re-learn), or
#: one-vs-rest sigmoids, whose thresholds need a cross-validation of their own (36 fits).
CALIBRATIONS: dict[str, type[CalibratedSVC] | type[OneVsRestSVC]] = {
    "pairwise": CalibratedSVC,
    "one_vs_rest": OneVsRestSVC,
}


class CBALearner(BaseEstimator):
    """A CBA policy: classifier, per-boundary confidence thresholds, distance threshold.

    Decision rule (docs/method.md §1-§4): for the state ``x``, the classifier's most probable
    action and its runner-up name the decision boundary; the robot acts on its own only
    if ``distance <= distance_threshold_`` and ``confidence > threshold of that
    boundary``, otherwise it asks. Distance is checked first: a state far from every
    demonstration is reported FAR_FROM_DATA even if the classifier is sure.

    Thresholds, recomputed from the data by every ``fit``:

    - distance: ``distance_multiplier`` times the mean nearest-neighbour distance among the
      distinct demonstrated states (KD-tree), never below ``min_distance_threshold`` and,
      if set, never above ``max_distance_threshold``.
      Every feature counts, in units of its width: ``feature_widths`` (the scenario's
      declared ranges, high - low), else its spread in the data, else 1 while it has
      been constant. Declared widths keep the gate's units fixed as data arrive, and the
      floor (5 % of every width by default) keeps it from shrinking below sensor noise
      as readings pile up in one place: without it, a one-feature robot whose readings
      are noisy asks about every reading beyond the extremes seen so far, for ever.
      ``exact_features`` (indices) must match: a state is near the data only if a
      demonstration has the same values of them, and within the threshold in the
      others (its distance is inf otherwise). For counts and flags where one step is a
      different situation (a teammate more at the robot's beacon), which a distance
      scaled by their spread or width would call near; the mean nearest-neighbour
      distance is then taken among states that share their exact values.
      ``max_distance_threshold`` (None: the method as published) is a ceiling in those
      declared widths: where the data sit in separate clusters (a ball's colour by flag
      combination), the mean nearest-neighbour distance is pulled up by the steps
      between clusters, and 3 times it exceeds one step (a flag flip is 1.0, a ball's
      arrival about 0.8), so an unseen combination would be called near.
    - confidence: ``cv``-fold stratified out-of-fold probabilities (shuffled with
      ``random_state``) of the same classifier (for ``"svm"``, those its calibration
      computes anyway: ``cv`` + 1 SVC fits per re-learn); per boundary, the mean confidence of the
      points misclassified on it (see :func:`boundary_thresholds`). A boundary with no
      such point gets ``default_confidence_threshold`` = 0.7: above the 0.5 of a state
      midway between two actions and the ≈1/3 near a three-way boundary, below what a
      calibrated classifier gives inside a cluster of a few examples. A boundary's
      threshold is never below ``min_confidence_threshold`` (0.0, the method as
      published): over many actions the errors' mean can fall under 0.5 (a top action
      at 0.3 of seven), where acting is a bet at worse than even odds. An error whose
      predicted action has at least ``cv`` examples counts at most
      ``max_confidence_threshold`` = 0.95: a mislabelled demonstration inside a
      well-known action's cluster is predicted as that action at confidence ≈ 1.0 (a
      Gaussian mixture's posteriors saturate), and a threshold of 1.0 can never be
      exceeded, so the robot would ask about that cluster forever. An action with fewer
      examples keeps its errors' full confidence: there an error means "too few
      examples", and the robot should keep asking. With ``count_unseen_errors=False``
      an error at a point with no demonstration of its action within the distance
      threshold outside its fold does not count (``unseen_in_fold_`` marks them): held
      out, it was the first of its action there, and its fold's classifier, never shown
      that, could not but err; the error says nothing of how sure the classifier is
      when wrong where it has been shown both actions. Near the first example of an
      action the classifier's own confidence decides, far from it the distance gate.
    - label noise: a demonstration with at least ``cv`` others within the distance
      threshold, ``label_noise_share`` = 0.8 of them or more of one other action, is a
      mislabel (:func:`contradicted_labels`; ``label_noise_`` marks them). It is kept
      (in the store and in the distance index) but the classifier, its cross-validation
      and so the thresholds are fitted without it: one wrong key neither teaches a wrong
      action nor sets a threshold the robot can never exceed. Repeated, it is believed:
      two or more such labels among five neighbours are a boundary. ``None`` turns
      this off.
    - doubted labels (``min_label_probability``, None: off): a demonstration whose action
      the out-of-fold classifier gives less than this probability, its action having at
      least ``cv`` examples (:func:`unlikely_labels`) and another action shown within the
      distance threshold of it (:func:`gainsaid_labels`), is doubted
      (``doubted_labels_``) unless the same state was shown with the same action again
      (:func:`confirmed_labels`). The classifier is refitted once without the doubted
      labels, and the robot asks (DOUBTED_LABEL) within the distance threshold of a
      doubted label wherever it is nearer than every other demonstration, and at states
      not demonstrated themselves where the first fit, which believes the doubted
      labels, would propose another action: a wrong key then teaches
      nothing, and a right label seen once at a rare state is asked about instead of
      being acted against. A doubt whose very state the teacher has labelled since is
      settled and asks nothing more. For sparse data with sharp label steps, where
      neighbours give no consensus against a wrong key.

    Edge cases:

    - no data (fit on an (0, d) array): every decision is NO_DATA; the robot asks.
    - one action only: no classifier; confidence 1.0, boundary None and confidence
      threshold 0.0, so only the distance gates autonomy.
    - fewer than two distinct states: no mean distance; the threshold is the floor, and
      with ``min_distance_threshold=0`` the robot acts only at exactly a demonstrated
      state (hence ``<=``: an exact repeat, distance 0, passes).
    - duplicate states with different labels: nothing special; the classifier's
      probability there is split between the labels and the boundary's threshold is set
      by those very errors, so the robot asks there.
    - constant features: scale 1 (no division by zero) unless a width is declared; the
      distance sees a first-ever value of one, the classifier sees it standardised.
    - NaN/inf in X, or X and y of different lengths: LearnerError.

    Classifiers (``classifier``): ``"svm"``, an RBF SVC (``C``, ``gamma``) whose
    probabilities ``calibration`` chooses: ``"pairwise"`` (:class:`CalibratedSVC`) or
    ``"one_vs_rest"`` (:class:`OneVsRestSVC`); ``"gmm"``, a
    :class:`GaussianMixtureClassifier` (``n_components``, ``reg_covar``); or any
    scikit-learn classifier with ``predict_proba``, cloned and fitted on standardised
    features.
    """

    def __init__(
        self,
        classifier: str | Any = "svm",
        distance_multiplier: float = 3.0,
        min_distance_threshold: float = 0.05,
        max_distance_threshold: float | None = None,
        feature_widths: Sequence[float | None] | None = None,
        exact_features: Sequence[int] = (),
        default_confidence_threshold: float = 0.7,
        min_confidence_threshold: float = 0.0,
        max_confidence_threshold: float = 0.95,
        label_noise_share: float = 0.8,
        min_label_probability: float | None = None,
        count_unseen_errors: bool = True,
        cv: int = 5,
        random_state: int | None = None,
        C: float = 1.0,
        gamma: str | float = "scale",
        calibration: str = "pairwise",
        n_components: int = 3,
        reg_covar: float = 0.1,
    ) -> None:
        self.classifier = classifier
        self.distance_multiplier = distance_multiplier
        self.min_distance_threshold = min_distance_threshold
        self.max_distance_threshold = max_distance_threshold
        self.feature_widths = feature_widths
        self.exact_features = exact_features
        self.default_confidence_threshold = default_confidence_threshold
        self.min_confidence_threshold = min_confidence_threshold
        self.max_confidence_threshold = max_confidence_threshold
        self.label_noise_share = label_noise_share
        self.min_label_probability = min_label_probability
        self.count_unseen_errors = count_unseen_errors
        self.cv = cv
        self.random_state = random_state
        self.C = C
        self.gamma = gamma
        self.calibration = calibration
        self.n_components = n_components
        self.reg_covar = reg_covar

    def check_params(self) -> None:
        """Raise ConfigError naming the first invalid hyperparameter (fit does the same)."""
        self._check_params()

    def _check_params(self) -> Any:
        """Validate hyperparameters (ConfigError naming the field); return the estimator."""

        def positive(name: str, value: Any) -> None:
            ok = isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value)
            if not ok or value <= 0:
                raise ConfigError(name, f"must be a finite number > 0, got {value!r}")

        positive("distance_multiplier", self.distance_multiplier)
        floor = self.min_distance_threshold
        if not (isinstance(floor, Real) and not isinstance(floor, bool) and 0 <= floor < 1):
            raise ConfigError("min_distance_threshold", f"must be in [0, 1), got {floor!r}")
        ceiling = self.max_distance_threshold
        if ceiling is not None and not (
            isinstance(ceiling, Real)
            and not isinstance(ceiling, bool)
            and floor < ceiling < math.inf
        ):
            raise ConfigError(
                "max_distance_threshold",
                f"must be None or a finite number above min_distance_threshold, got {ceiling!r}",
            )
        widths = self.feature_widths
        if widths is not None:
            entries = list(widths) if isinstance(widths, Sequence | np.ndarray) else [widths]
            bad = [
                w
                for w in entries
                if w is not None
                and not (isinstance(w, Real) and not isinstance(w, bool) and 0 < w < math.inf)
            ]
            if isinstance(widths, str) or bad:
                raise ConfigError(
                    "feature_widths",
                    f"must be None or a sequence of widths > 0 or None, got {widths!r}",
                )
        exact = self.exact_features
        indices = list(exact) if isinstance(exact, Sequence | np.ndarray) else None
        if (
            isinstance(exact, str)
            or indices is None
            or not all(isinstance(i, Integral) and not isinstance(i, bool) for i in indices)
            or min(indices, default=0) < 0
            or len(set(indices)) != len(indices)
        ):
            raise ConfigError(
                "exact_features", f"must be a sequence of distinct feature indices, got {exact!r}"
            )
        t = self.default_confidence_threshold
        if not (isinstance(t, Real) and not isinstance(t, bool) and 0.0 <= t <= 1.0):
            raise ConfigError("default_confidence_threshold", f"must be in [0, 1], got {t!r}")
        low = self.min_confidence_threshold
        if not (isinstance(low, Real) and not isinstance(low, bool) and 0.0 <= low <= t):
            raise ConfigError(
                "min_confidence_threshold",
                f"must be in [0, default_confidence_threshold] = [0, {t}], got {low!r}",
            )
        top = self.max_confidence_threshold
        if not (isinstance(top, Real) and not isinstance(top, bool) and t <= top <= 1.0):
            raise ConfigError(
                "max_confidence_threshold",
                f"must be in [default_confidence_threshold, 1] = [{t}, 1], got {top!r}",
            )
        share = self.label_noise_share
        is_share = isinstance(share, Real) and not isinstance(share, bool) and 0.5 < share <= 1
        if not (share is None or is_share):
            raise ConfigError("label_noise_share", f"must be None or in (0.5, 1], got {share!r}")
        least = self.min_label_probability
        if least is not None and (
            isinstance(least, bool) or not isinstance(least, Real) or not 0.0 < least < 0.5
        ):
            raise ConfigError(
                "min_label_probability", f"must be None or in (0, 0.5), got {least!r}"
            )
        if not isinstance(self.count_unseen_errors, bool):
            raise ConfigError(
                "count_unseen_errors", f"must be true or false, got {self.count_unseen_errors!r}"
            )
        if not (isinstance(self.cv, int) and not isinstance(self.cv, bool) and self.cv >= 2):
            raise ConfigError("cv", f"must be an int >= 2, got {self.cv!r}")
        rs = self.random_state
        if isinstance(rs, bool) or not (rs is None or isinstance(rs, Integral)):
            raise ConfigError("random_state", f"must be None or an int, got {rs!r}")
        seed = None if rs is None else int(rs)
        if self.classifier == "svm":
            positive("C", self.C)
            if not (self.gamma in ("scale", "auto") or isinstance(self.gamma, Real)):
                raise ConfigError("gamma", f"must be 'scale', 'auto' or > 0, got {self.gamma!r}")
            if isinstance(self.gamma, Real):
                positive("gamma", self.gamma)
            if self.calibration not in CALIBRATIONS:
                raise ConfigError(
                    "calibration",
                    f"must be one of {', '.join(CALIBRATIONS)}, got {self.calibration!r}",
                )
            svc = CALIBRATIONS[self.calibration]
            return svc(C=self.C, gamma=self.gamma, cv=self.cv, random_state=seed)
        if self.classifier == "gmm":
            n = self.n_components
            if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
                raise ConfigError("n_components", f"must be an int >= 1, got {n!r}")
            positive("reg_covar", self.reg_covar)
            return GaussianMixtureClassifier(
                n_components=n, reg_covar=self.reg_covar, random_state=seed
            )
        if isinstance(self.classifier, str):
            raise ConfigError("classifier", f"unknown classifier {self.classifier!r}")
        if not (hasattr(self.classifier, "fit") and hasattr(self.classifier, "predict_proba")):
            raise ConfigError("classifier", "needs fit and predict_proba")
        return clone(self.classifier)

    def _distance_scale(self, d: int, spread: NDArray[np.float64]) -> NDArray[np.float64]:
        """Each feature's unit in the distance: its declared width, else its spread in the
        data, else 1 (a feature constant so far, in raw units); an exact feature's unit
        that over EXACT_UNITS."""
        scale = np.where(spread > 0, spread, 1.0)
        if self.feature_widths is not None:
            widths = list(self.feature_widths)
            if len(widths) != d:
                raise LearnerError(f"feature_widths has {len(widths)} entries for {d} features")
            declared = np.array([np.nan if w is None else float(w) for w in widths])
            scale = np.where(np.isnan(declared), scale, declared)
        exact = list(self.exact_features)
        if exact and max(exact) >= d:
            raise LearnerError(f"exact_features names feature {max(exact)} of {d} features")
        scale[exact] /= EXACT_UNITS
        return scale

    @staticmethod
    def _check_data(X: ArrayLike, y: Sequence[str]) -> tuple[NDArray[np.float64], list[str]]:
        try:
            X = np.array(X, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise LearnerError(f"X must be a 2-D array of numbers: {exc}") from exc
        if X.ndim != 2 or X.shape[1] == 0:
            raise LearnerError(f"X must have shape (n_samples, n_features >= 1), got {X.shape}")
        labels = list(y)
        if len(labels) != len(X):
            raise LearnerError(f"X has {len(X)} rows but y has {len(labels)} labels")
        if not all(isinstance(a, str) for a in labels):
            raise LearnerError("y must contain str action labels")
        bad = ~np.isfinite(X).all(axis=1)
        if bad.any():
            rows = np.flatnonzero(bad)
            raise LearnerError(f"X has NaN or inf in {len(rows)} row(s), first at row {rows[0]}")
        return X, [str(a) for a in labels]

    def fit(self, X: ArrayLike, y: Sequence[str]) -> CBALearner:
        """Learn the policy and its thresholds from demonstrations (X states, y actions)."""
        estimator = self._check_params()
        X, labels = self._check_data(X, y)
        n, d = X.shape
        self.n_features_in_ = d
        self.n_samples_ = n
        classes, y_idx = np.unique(np.array(labels, dtype=str), return_inverse=True)
        self.classes_ = classes
        self.classifier_ = None
        self.oof_proba_ = None
        self.unseen_in_fold_ = None
        self.confidence_thresholds_: dict[tuple[str, str], float] = {}
        self.boundary_errors_: dict[tuple[str, str], int] = {}
        self.label_noise_ = np.zeros(n, dtype=bool)
        self.doubted_labels_ = np.zeros(n, dtype=bool)
        default = float(self.default_confidence_threshold)
        if n == 0:
            self.mean_ = np.zeros(d)
            self.scale_ = np.ones(d)
            self.distance_scale_ = self._distance_scale(d, np.zeros(d))
            self.mean_nn_distance_ = 0.0
            self.distance_threshold_ = 0.0
            self.policy_ = Policy(
                d,
                0,
                self.mean_,
                self.scale_,
                self.distance_scale_,
                None,
                0.0,
                (),
                None,
                (),
                default,
                None,
            )
            return self

        self.mean_ = X.mean(axis=0)
        spread = X.std(axis=0)
        self.scale_ = np.where(spread > 0, spread, 1.0)
        Xs = (X - self.mean_) / self.scale_
        # every feature counts in the distance, each in units of its declared width (else
        # of its spread so far, else raw): a first-ever value is far from everything seen
        self.distance_scale_ = self._distance_scale(d, spread)
        Xd = X / self.distance_scale_
        far = EXACT_FAR if len(self.exact_features) else math.inf
        tree, self.mean_nn_distance_ = build_distance_index(Xd, far)
        self.distance_threshold_ = max(
            float(self.distance_multiplier) * self.mean_nn_distance_,
            float(self.min_distance_threshold),
        )
        if self.max_distance_threshold is not None:
            self.distance_threshold_ = min(
                self.distance_threshold_, float(self.max_distance_threshold)
            )
        # every demonstration with its label, repeats included (neighbour_labels)
        labelled = (NearestIndex(Xd), np.array(labels, dtype=str))
        # mislabels stay in the distance index; the classifier and its thresholds are
        # fitted on the rest (classes_ and oof_proba_ are theirs)
        if self.label_noise_share is not None:
            self.label_noise_ = contradicted_labels(
                Xd,
                y_idx,
                self.distance_threshold_,
                float(self.label_noise_share),
                self.cv,
            )
        classes, y_idx = self._fit_classifier(estimator, Xs, Xd, labels)
        believing: Policy | None = None
        doubted_points: NDArray[np.float64] | None = None
        doubted_actions: tuple[str, ...] = ()
        trusted_points: NDArray[np.float64] | None = None
        if self.min_label_probability is not None and self.oof_proba_ is not None:
            # labels the classifier, fitted without them, finds unlikely: refitted without
            # them, and asked about where believing them would decide otherwise
            kept = np.flatnonzero(~self.label_noise_)
            unlikely = kept[
                unlikely_labels(self.oof_proba_, y_idx, float(self.min_label_probability), self.cv)
            ]
            named = np.array(labels, dtype=str)
            unlikely = unlikely[~confirmed_labels(Xd, named, unlikely)]
            unlikely = unlikely[gainsaid_labels(Xd, named, unlikely, self.distance_threshold_)]
            if len(unlikely):
                self.doubted_labels_[unlikely] = True
                others = np.unique(Xd[~self.doubted_labels_], axis=0)
                # a doubted label whose very state the teacher has labelled since is
                # settled: that answer is the nearer one and nothing is asked there again
                open_doubts, doubt_actions = Xd[unlikely], named[unlikely]
                if len(others):
                    index = NearestIndex(others)
                    still = np.array([index.nearest(p) > 0 for p in open_doubts], dtype=bool)
                    open_doubts, doubt_actions = open_doubts[still], doubt_actions[still]
                if len(open_doubts):
                    doubted_points, trusted_points = open_doubts, others
                    doubted_actions = tuple(str(a) for a in doubt_actions)
                    believing = self._policy(
                        classes, y_idx, d, tree, labelled, far, None, (), None, None
                    )
                classes, y_idx = self._fit_classifier(estimator, Xs, Xd, labels)
        self.policy_ = self._policy(
            classes,
            y_idx,
            d,
            tree,
            labelled,
            far,
            doubted_points,
            doubted_actions,
            trusted_points,
            believing,
        )
        return self

    def _policy(
        self,
        classes: NDArray[np.str_],
        y_idx: NDArray[np.intp],
        d: int,
        tree: NearestIndex,
        labelled: tuple[NearestIndex, NDArray[np.str_]],
        far: float,
        doubted: NDArray[np.float64] | None,
        doubted_actions: tuple[str, ...],
        trusted: NDArray[np.float64] | None,
        believing: Policy | None,
    ) -> Policy:
        """The policy of the classifier just fitted, with its boundaries' thresholds
        (``confidence_thresholds_``, ``boundary_errors_``), over the fitted distance
        gate."""
        default = float(self.default_confidence_threshold)
        names = tuple(str(c) for c in classes)
        proba: Proba | None = None
        table: tuple[tuple[float, ...], ...] = ()
        self.confidence_thresholds_, self.boundary_errors_ = {}, {}
        if self.classifier_ is not None:
            assert self.oof_proba_ is not None
            self.confidence_thresholds_, self.boundary_errors_ = boundary_thresholds(
                self.oof_proba_,
                y_idx,
                names,
                default,
                floor=float(self.min_confidence_threshold),
                ceiling=float(self.max_confidence_threshold),
                support=self.cv,
                ignored=self.unseen_in_fold_,
            )
            proba = _fast_proba(self.classifier_, classes)
            table = tuple(
                tuple(self.confidence_thresholds_.get((a, b), default) for b in names)
                for a in names
            )
        return Policy(
            n_features=d,
            n_samples=len(y_idx),
            mean=self.mean_,
            scale=self.scale_,
            distance_scale=self.distance_scale_,
            tree=tree,
            distance_threshold=self.distance_threshold_,
            classes=names,
            proba=proba,
            thresholds=table,
            default_threshold=default,
            labelled=labelled,
            exact_far=far,
            doubted=None if doubted is None else NearestIndex(doubted),
            trusted=None if trusted is None else NearestIndex(trusted),
            believing=believing,
            doubted_actions=doubted_actions,
        )

    def _fit_classifier(
        self,
        estimator: Any,
        Xs: NDArray[np.float64],
        Xd: NDArray[np.float64],
        labels: list[str],
    ) -> tuple[NDArray[np.str_], NDArray[np.intp]]:
        """Fit the classifier and its out-of-fold probabilities on the labels neither
        set aside as label noise nor doubted (no classifier with fewer than two actions);
        returns their classes and class indices."""
        keep = ~(self.label_noise_ | self.doubted_labels_)
        Xs = Xs[keep]
        classes, y_idx = np.unique(np.array(labels, dtype=str)[keep], return_inverse=True)
        self.classes_ = classes
        self.classifier_ = None
        self.oof_proba_ = None
        self.unseen_in_fold_ = None
        if len(classes) < 2:
            return classes, y_idx
        try:
            self.classifier_ = estimator.fit(Xs, classes[y_idx])
            if type(self.classifier_) is CalibratedSVC:  # its calibration's folds
                self.oof_proba_ = self.classifier_.oof_proba_
                folds = self.classifier_.oof_folds_
            else:
                rng = check_random_state(self.random_state)
                self.oof_proba_, folds = _out_of_fold_proba(
                    estimator, Xs, y_idx, classes, min(self.cv, len(y_idx)), rng
                )
        except Exception as exc:  # a user-supplied classifier may fail in any way
            raise LearnerError(f"classifier failed to fit: {exc}") from exc
        if not self.count_unseen_errors:
            self.unseen_in_fold_ = unseen_in_fold(Xd[keep], y_idx, folds, self.distance_threshold_)
        return classes, y_idx

    def neighbour_labels(self, x: ArrayLike, k: int) -> list[str]:
        """The actions of the ``k`` stored demonstrations nearest ``x`` within the distance
        threshold (:meth:`Policy.neighbour_labels`)."""
        return self._fitted_policy("neighbour_labels").neighbour_labels(x, k)

    def decide(self, x: ArrayLike) -> Decision:
        """The policy's answer for state ``x`` (raw feature units, shape (d,)); see
        :meth:`Policy.decide`."""
        return self._fitted_policy("decide").decide(x)

    def _fitted_policy(self, method: str) -> Policy:
        try:
            return self.policy_
        except AttributeError:
            raise NotFittedError(f"CBALearner.{method} called before fit") from None
