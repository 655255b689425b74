"""Background re-learning: deciding never waits, swaps are atomic, requests coalesce."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import psutil
import pytest
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.linear_model import LogisticRegression

from protocol.errors import LearnerError
from protocol.keys import Keys
from protocol.transport import MemoryBus, MemoryTransport
from robot_agent.background import BackgroundLearner
from robot_agent.fit_pool import POOL_ENV
from robot_agent.hold import RelearnHold
from robot_agent.learner import CBALearner
from tests.fixtures.paths import BALLSORT
from tests.fixtures.processes import wait_until

REPO = Path(__file__).resolve().parents[2]
TIMEOUT = 30.0

# Gates live here, not in the estimator: clone() deep-copies parameters and a
# threading.Event cannot be copied.
GATES: dict[str, threading.Event] = {}
STARTED: dict[str, threading.Event] = {}


class GatedClassifier(ClassifierMixin, BaseEstimator):
    """A deliberately slow classifier: each fit blocks until its gate opens."""

    def __init__(self, gate: str = "") -> None:
        self.gate = gate

    def fit(self, X: np.ndarray, y: list) -> GatedClassifier:
        STARTED[self.gate].set()
        if not GATES[self.gate].wait(TIMEOUT):
            raise TimeoutError("gate never opened")
        self.model_ = LogisticRegression().fit(X, y)
        self.classes_ = self.model_.classes_
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return self.model_.predict_proba(X)


@pytest.fixture
def gate(request: pytest.FixtureRequest) -> Iterator[str]:
    name = request.node.name
    GATES[name] = threading.Event()
    STARTED[name] = threading.Event()
    yield name
    GATES.pop(name).set()
    STARTED.pop(name)


def dataset(n: int, shift: float = 0.0) -> tuple[np.ndarray, list[str]]:
    """Two separated actions; ``shift`` moves action b so models differ visibly."""
    rng = np.random.default_rng(n)
    half = n // 2
    X = np.vstack([rng.normal(0, 0.3, (half, 2)), rng.normal(5 + shift, 0.3, (n - half, 2))])
    return X, ["a"] * half + ["b"] * (n - half)


def test_decisions_use_previous_model_while_relearning(gate: str) -> None:
    with BackgroundLearner(lambda: CBALearner(GatedClassifier(gate), random_state=0)) as bg:
        GATES[gate].set()
        g1 = bg.submit(*dataset(20))
        assert bg.wait_for(g1, TIMEOUT)
        first = bg.current
        expected = first.decide([5.0, 5.0])

        GATES[gate].clear()
        STARTED[gate].clear()
        g2 = bg.submit(*dataset(40, shift=3.0))
        assert STARTED[gate].wait(TIMEOUT)  # the re-learn is now blocked inside fit
        assert bg.busy
        assert not bg.wait_for(g2, timeout=0.05)
        assert bg.current is first
        assert bg.generation == g1
        assert bg.current.decide([5.0, 5.0]) == expected

        GATES[gate].set()
        assert bg.wait_for(g2, TIMEOUT)
        assert bg.generation == g2
        assert bg.current is not first
        assert bg.current.n_samples == 40
        assert not bg.busy


def test_swap_is_atomic_and_generations_only_grow() -> None:
    seen: list[tuple[int, int | None]] = []
    stop = threading.Event()

    with BackgroundLearner(lambda: CBALearner(random_state=0)) as bg:

        def reader() -> None:
            while not stop.is_set():
                generation, model = bg.snapshot()
                seen.append((generation, None if model is None else model.n_samples))

        thread = threading.Thread(target=reader)
        thread.start()
        last = 0
        for g in range(1, 8):
            last = bg.submit(*dataset(10 + g))
        assert bg.wait_for(last, TIMEOUT)
        stop.set()
        thread.join(TIMEOUT)
        generation, model = bg.snapshot()  # the reader may not have run since the last swap
        seen.append((generation, None if model is None else model.n_samples))

    assert seen, "the reader never ran"
    generations = [g for g, _ in seen]
    assert generations == sorted(generations)
    first_model = next(i for i, (_, n) in enumerate(seen) if n is not None)  # exists: see above
    assert all(n is not None for _, n in seen[first_model:])
    # Generation g was fitted on 10 + g points: model and number always belong together.
    assert all(n == 10 + g for g, n in seen if n is not None)
    assert seen[-1] == (7, 17)


def test_requests_queued_during_a_fit_coalesce_to_the_newest(gate: str) -> None:
    made: list[int] = []

    def make() -> CBALearner:
        made.append(1)
        return CBALearner(GatedClassifier(gate), random_state=0)

    with BackgroundLearner(make) as bg:
        g1 = bg.submit(*dataset(10))
        assert STARTED[gate].wait(TIMEOUT)
        g2 = bg.submit(*dataset(12))
        g3 = bg.submit(*dataset(14))
        g4 = bg.submit(*dataset(16))
        GATES[gate].set()
        assert bg.wait_for(g4, TIMEOUT)
        assert (g1, g2, g3, g4) == (1, 2, 3, 4)
        assert len(made) == 2  # g1, then only g4
        assert bg.current.n_samples == 16
        assert bg.wait_for(g2, 0.0)  # superseded by a newer model: satisfied at once


def test_the_world_is_held_from_a_demonstration_until_its_policy_is_in(gate: str) -> None:
    """RelearnHold over the in-memory transport: the token is there from ``hold`` until
    the fit of that generation (or a newer) ends; an older fit ending does not release."""
    bus = MemoryBus()
    key = Keys("s").relearning_token("A")
    hold = RelearnHold(MemoryTransport(bus), key, limit=TIMEOUT)
    with BackgroundLearner(lambda: CBALearner(GatedClassifier(gate), random_state=0)) as bg:
        bg.notify(hold.installed)
        g1 = bg.submit(*dataset(10))
        assert STARTED[gate].wait(TIMEOUT)
        hold.hold(bg.submit(*dataset(12)))  # a new demonstration while g1 runs
        assert bus.tokens.get(key) == 1
        STARTED[gate].clear()
        GATES[gate].set()
        assert bg.wait_for(g1 + 1, TIMEOUT)
        assert not bus.tokens.get(key) and not hold.held


def test_a_hold_gives_up_after_its_limit_and_a_disabled_one_never_holds() -> None:
    bus = MemoryBus()
    key = Keys("s").relearning_token("A")
    hold = RelearnHold(MemoryTransport(bus), key, limit=0.05)
    hold.hold(3)
    hold.installed(2)  # an older fit
    assert hold.held
    hold.expire()  # too early
    assert hold.held
    assert wait_until(lambda: (hold.expire(), not hold.held)[1], TIMEOUT)
    assert not bus.tokens.get(key)
    off = RelearnHold(MemoryTransport(bus), key, limit=0.05, enabled=False)
    off.hold(1)
    assert not off.held and not bus.tokens.get(key)


def test_failing_fit_keeps_old_model_and_records_the_error() -> None:
    with BackgroundLearner(lambda: CBALearner(random_state=0)) as bg:
        good = bg.submit(*dataset(20))
        assert bg.wait_for(good, TIMEOUT)
        model = bg.current

        X, y = dataset(20)
        X[3, 1] = np.nan
        bad = bg.submit(X, y)
        started = time.monotonic()
        assert not bg.wait_for(bad, TIMEOUT)
        assert time.monotonic() - started < TIMEOUT / 2  # returned once the fit failed
        assert isinstance(bg.last_error, LearnerError)
        assert bg.current is model
        assert bg.generation == good

        again = bg.submit(*dataset(30))  # the worker survived
        assert bg.wait_for(again, TIMEOUT)
        assert bg.current.n_samples == 30


def test_close_joins_the_worker_and_is_idempotent() -> None:
    bg = BackgroundLearner(lambda: CBALearner(random_state=0))
    g = bg.submit(*dataset(10))
    assert bg.wait_for(g, TIMEOUT)
    bg.close()
    assert not bg._thread.is_alive()
    bg.close()
    with pytest.raises(LearnerError, match="closed"):
        bg.submit(*dataset(10))
    assert bg.current is not None  # the last model stays readable

    with BackgroundLearner(lambda: CBALearner()) as other:
        pass
    assert not other._thread.is_alive()


def test_fit_now_gives_the_same_decisions_immediately() -> None:
    X, y = dataset(30)
    reference = CBALearner(random_state=1).fit(X, y)
    with BackgroundLearner(lambda: CBALearner(random_state=1)) as bg:
        assert bg.current is None
        assert bg.generation == 0
        g = bg.fit_now(X, y)
        assert bg.generation == g == 1
        for state in ([0.0, 0.0], [5.0, 5.0], [2.5, 2.5], [40.0, 0.0]):
            assert bg.current.decide(state) == reference.decide(state)


def test_submitted_data_is_a_snapshot(gate: str) -> None:
    with BackgroundLearner(lambda: CBALearner(GatedClassifier(gate), random_state=0)) as bg:
        X, y = dataset(20)
        g = bg.submit(X, y)
        assert STARTED[gate].wait(TIMEOUT)
        X[:] = 1e6  # the caller keeps mutating its buffers
        y.append("c")
        GATES[gate].set()
        assert bg.wait_for(g, TIMEOUT)
        assert bg.current.n_samples == 20
        assert bg.current.decide([0.0, 0.0]).action == "a"


def test_an_older_background_fit_never_replaces_a_newer_fit_now(gate: str) -> None:
    calls: list[int] = []

    def make() -> CBALearner:
        calls.append(1)  # only the first learner (the background one) is slow
        return CBALearner(GatedClassifier(gate) if len(calls) == 1 else "svm", random_state=0)

    bg = BackgroundLearner(make)
    old = bg.submit(*dataset(20))
    assert STARTED[gate].wait(TIMEOUT)
    new = bg.fit_now(*dataset(30))
    assert (old, new) == (1, 2)
    assert bg.current.n_samples == 30
    GATES[gate].set()
    bg.close()  # joins the worker: the old fit has finished by now
    assert len(calls) == 2
    assert bg.generation == new
    assert bg.current.n_samples == 30


def test_fits_in_a_worker_process_give_the_same_policy_and_survive_errors() -> None:
    import functools
    import multiprocessing

    X, y = dataset(40)
    make = functools.partial(CBALearner, "svm", random_state=0)
    local = make().fit(X, y)
    with BackgroundLearner(make, fit_in="process") as bg:
        workers = multiprocessing.active_children()
        assert len(workers) == 1, "the worker is started with the learner"
        assert bg.wait_for(bg.submit(X, y), TIMEOUT)
        probe = X[:10] + 0.3
        for x in probe:
            assert bg.current.decide(x) == local.decide(x)
        good = bg.generation
        bad = bg.submit(np.full((3, 3), np.nan), ["a", "b", "c"])  # fit raises in the worker
        assert not bg.wait_for(bad, TIMEOUT)
        assert isinstance(bg.last_error, LearnerError) and bg.generation == good
    assert not workers[0].is_alive(), "close() ends the worker process"


def test_unknown_fit_mode_is_refused() -> None:
    with pytest.raises(LearnerError, match="fit_in"):
        BackgroundLearner(lambda: CBALearner(), fit_in="gpu")


@pytest.mark.parametrize("fit_in", ["process", "pool"])
def test_a_robot_that_fits_in_a_worker_never_imports_scikit_learn(fit_in: str) -> None:
    """The robot process decides from the worker's (or the host pool's) Policy alone
    (numpy only, scipy neither: its distance index is a numpy scan below
    ``KD_TREE_FROM`` points): run in a fresh interpreter, so the test's own imports
    cannot hide one."""
    script = """
import sys
import numpy as np
from protocol.scenario import load_scenario
from robot_agent.background import BackgroundLearner
from robot_agent.fit_pool import POOL_ENV
from robot_agent.node import RobotConfig, make_learner_factory

sc = load_scenario(sys.argv[1])
make = make_learner_factory(RobotConfig(sc, "A", sc.network_config()))
rng = np.random.default_rng(0)
X = np.vstack([rng.normal(c, 5.0, (8, 5)) for c in (0.0, 120.0, 240.0)])
y = [a for a in ("Wait", "SortLeft", "PassRamp") for _ in range(8)]
with BackgroundLearner(make, fit_in=sys.argv[2]) as bg:
    bg.fit_now(X[:12], y[:12])
    assert bg.wait_for(bg.submit(X, y), 60)
    decision = bg.current.decide(X[0])
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("sklearn", "scipy"))[:3]
print(decision.action, bg.current.n_samples, heavy)
"""
    task2 = REPO / BALLSORT / "task2-shared.toml"
    with tempfile.TemporaryDirectory(prefix="fp-") as home:  # a pool of the test's own
        pool = str(Path(home) / "pool.sock")
        proc = subprocess.run(
            [sys.executable, "-c", script, str(task2), fit_in],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
            env={**os.environ, POOL_ENV: pool},
        )
        for survivor in psutil.process_iter(["cmdline"]):
            if pool in (survivor.info["cmdline"] or []):
                survivor.kill()
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["Wait", "24", "[]"], proc.stdout
