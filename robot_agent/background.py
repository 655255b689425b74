"""Re-learning off the control loop: a decision never waits for training."""

from __future__ import annotations

import gc
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike
from threadpoolctl import ThreadpoolController

from protocol.errors import LearnerError
from robot_agent.fit_pool import FitPoolClient
from robot_agent.policy import Policy

if TYPE_CHECKING:
    from robot_agent.learner import CBALearner

__all__ = ["FIT_MODES", "BackgroundLearner", "LearnerFactory", "check_learner"]

FIT_MODES = ("thread", "process", "pool")


@dataclass(frozen=True)
class LearnerFactory:
    """A fresh, unfitted CBALearner with these keyword arguments, on each call.

    Picklable, and it imports the learner (and so scikit-learn) only when called: a
    robot that fits in a worker process sends this there and never imports scikit-learn
    itself, about 60 MB of resident memory per robot.
    """

    params: tuple[tuple[str, Any], ...]

    def __call__(self) -> CBALearner:
        from robot_agent.learner import CBALearner  # paid for by the fitting process only

        return CBALearner(**dict(self.params))


def _fit_in_worker(
    make_learner: Callable[[], CBALearner], X: np.ndarray, y: list[str], native_threads: int | None
) -> Policy:
    """Runs in the fit process: fit and send back only the policy (numpy arrays)."""
    with ThreadpoolController().limit(limits=native_threads):
        return make_learner().fit(X, y).policy_


def check_learner(make_learner: Callable[[], CBALearner]) -> None:
    """Build the learner and validate its parameters: TypeError for an unknown one,
    ConfigError naming a bad value. Run in the fit process, it also imports what a fit
    needs, so the first fit takes a fit's time, not a start's."""
    make_learner().check_params()


def _exit_with_parent(parent: int) -> None:
    """Worker initializer: end this process when the robot that spawned it is gone
    (a SIGKILLed robot cannot shut its pool down)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)  # polling the parent pid: there is no portable event for it
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


class BackgroundLearner:
    """Re-learns off the caller's thread and swaps the new policy in atomically.

    Every :meth:`submit` gets the next generation number. A worker thread fits a fresh
    learner from ``make_learner`` on a snapshot of the data and, when done, replaces
    ``(generation, model)`` as one tuple, so a reader sees either the old or the new
    model, never a half-fitted one and never ``None`` after the first success. Requests
    that queue up while a fit runs coalesce: only the newest is fitted next. A fit that
    raises leaves the previous model in place and is kept in :attr:`last_error`.

    With ``fit_in="thread"`` (this class's default; a scenario's is a process) the fit
    runs in a worker thread and shares the GIL with the control loop: sklearn releases
    it inside libsvm, but its pure-Python parts hold it for up to
    ``sys.getswitchinterval()`` (5 ms by default) at a time. Worse, measured on 2
    cores, were the native BLAS/OpenMP pools a fit spins up on every core, starving the
    control loop of CPU; so each fit runs with those pools limited to ``native_threads``
    (None: leave them alone).
    benchmarks/learner_bench.py measures the resulting tick jitter.

    ``fit_in="process"`` removes the GIL contention altogether: fits run in one worker
    process (spawned, never forked: safe beside a zenoh session), and only the fitted
    :class:`Policy` comes back, unpickled by the worker thread. It costs one Python
    process per robot (~136 MB) and a spawn at start-up. ``fit_in="pool"`` sends the fits
    to the host's shared fit pool instead (:mod:`robot_agent.fit_pool`), started by the
    first robot that finds none: one such process for all the robots of a host. Both
    need a picklable ``make_learner`` (:class:`LearnerFactory`, not a lambda).
    """

    def __init__(
        self,
        make_learner: Callable[[], CBALearner],
        native_threads: int | None = 1,
        fit_in: str = "thread",
    ) -> None:
        if fit_in not in FIT_MODES:
            raise LearnerError(f"fit_in must be one of {FIT_MODES}, got {fit_in!r}")
        self._make_learner = make_learner
        self._native_threads = native_threads
        self.fit_in = fit_in
        self._executor: ProcessPoolExecutor | None = None
        self._worker_ready: Future | None = None
        self._pool: FitPoolClient | None = None
        if fit_in == "pool":
            self._pool = FitPoolClient()
            self._pool.connect()  # starts the host's pool if none runs, before zenoh
        if fit_in == "process":
            self._executor = self._new_executor()
            # spawn (fork + exec) the worker now, before any zenoh session opens; submit
            # returns once the process exists, and it imports on its own (wait_ready)
            self._worker_ready = self._executor.submit(check_learner, make_learner)
        # where fits run in this process, built once after the first import of
        # scikit-learn (discovering the native libraries costs ~1-6 ms of GIL-holding work)
        self._native_pools: ThreadpoolController | None = None
        self._cond = threading.Condition()
        self._state: tuple[int, Policy | None] = (0, None)
        self._pending: tuple[int, np.ndarray, list[str]] | None = None
        self._issued = 0  # last generation number handed out
        self._processed = 0  # newest generation whose fit has finished, well or badly
        self._closed = False
        self.last_error: BaseException | None = None
        self._on_fitted: Callable[[int], None] | None = None
        self._thread = threading.Thread(target=self._run, name="cba-relearn", daemon=True)
        self._thread.start()

    @property
    def current(self) -> Policy | None:
        """The latest fitted policy (``CBALearner.policy_``); a plain read, never blocked
        by a fit."""
        return self._state[1]

    @property
    def generation(self) -> int:
        """Generation of :attr:`current` (0 before the first fit)."""
        return self._state[0]

    def snapshot(self) -> tuple[int, Policy | None]:
        """``(generation, model)`` read together, consistent with each other."""
        return self._state

    @staticmethod
    def _copy(X: ArrayLike, y: Sequence[str]) -> tuple[np.ndarray, list[str]]:
        """Copy the dataset so later changes by the caller cannot reach the worker."""
        return np.array(X, dtype=np.float64, copy=True), list(y)

    def submit(self, X: ArrayLike, y: Sequence[str]) -> int:
        """Ask for a re-learn on this dataset; returns its generation number."""
        X, labels = self._copy(X, y)
        with self._cond:
            if self._closed:
                raise LearnerError("BackgroundLearner is closed")
            self._issued += 1
            self._pending = (self._issued, X, labels)
            self._cond.notify_all()
            return self._issued

    def fit_now(self, X: ArrayLike, y: Sequence[str]) -> int:
        """Fit and wait for it (start-up: restore a policy at once), in the fit process
        when fits run there.

        The result becomes current under a new generation number; an older background
        fit finishing later does not replace it. Errors propagate to the caller.
        """
        X, labels = self._copy(X, y)
        with self._cond:
            self._issued += 1
            generation = self._issued
        policy = self._fit(X, labels)  # in the worker process too: this one stays lean
        self._install(generation, policy, None)
        return generation

    def clear(self) -> None:
        """No policy any more (every demonstration was forgotten): decisions ask, as
        before the first fit; a fit still running is superseded."""
        with self._cond:
            self._issued += 1
            self._pending = None
            self._state = (self._issued, None)
            self._processed = max(self._processed, self._issued)
            self._cond.notify_all()
            cleared = self._issued
        if self._on_fitted is not None:  # nothing left to wait for
            self._on_fitted(cleared)

    def notify(self, on_fitted: Callable[[int], None] | None) -> None:
        """Call ``on_fitted(generation)`` whenever a fit ends, well or badly, after its
        policy is installed (on the learner's thread), and when :meth:`clear` ends them
        all (on the caller's)."""
        self._on_fitted = on_fitted

    def _install(self, generation: int, policy: Policy | None, error: BaseException | None) -> None:
        with self._cond:
            if policy is not None and generation > self._state[0]:
                self._state = (generation, policy)
            if error is not None:
                self.last_error = error
            self._processed = max(self._processed, generation)
            self._cond.notify_all()
        if self._on_fitted is not None:
            self._on_fitted(generation)

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                generation, X, labels = self._pending
                self._pending = None
            try:
                policy = self._fit(X, labels)
            except Exception as exc:  # keep the worker and the previous model alive
                self._install(generation, None, exc)
            else:
                self._install(generation, policy, None)

    @staticmethod
    def _new_executor() -> ProcessPoolExecutor:
        executor = ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_exit_with_parent,
            initargs=(os.getpid(),),
        )
        return executor

    def wait_ready(self, timeout: float | None = None) -> None:
        """Wait until the fit worker has imported what a fit needs, so the first fit
        after it takes a fit's time, not a start's; raise what :func:`check_learner`
        raised there (in this process when fits run here)."""
        if self._pool is not None:
            self._pool.call(check_learner, self._make_learner, timeout=timeout)
        elif self._worker_ready is None:
            check_learner(self._make_learner)
        else:
            self._worker_ready.result(timeout=timeout)

    def _fit(self, X: np.ndarray, labels: list[str]) -> Policy:
        if self._pool is not None:
            return self._pool.call(
                _fit_in_worker, self._make_learner, X, labels, self._native_threads
            )
        if self.fit_in == "thread":
            learner = self._make_learner()  # the first call imports scikit-learn
            if self._native_pools is None:
                # found after that import, so it limits scikit-learn's OpenMP and BLAS
                # pools as well as numpy's: found before, it did not know them
                self._native_pools = ThreadpoolController()
            with self._native_pools.limit(limits=self._native_threads):
                return learner.fit(X, labels).policy_
        assert self._executor is not None  # the one mode left: a worker process
        future = self._executor.submit(
            _fit_in_worker, self._make_learner, X, labels, self._native_threads
        )
        try:
            return future.result()
        except BrokenProcessPool:  # the worker died (e.g. OOM-killed): start another
            self._executor = self._new_executor()
            raise

    def wait_for(self, generation: int, timeout: float) -> bool:
        """Wait until ``generation``'s fit (or a newer one) has finished.

        True if a model of that generation or newer is current; False on timeout or
        when that fit failed and nothing newer has succeeded.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._processed < generation and self._state[0] < generation:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            return self._state[0] >= generation

    @property
    def busy(self) -> bool:
        """True while a submitted generation has not finished yet."""
        with self._cond:
            return self._processed < self._issued and not self._closed

    def close(self, timeout: float | None = None) -> None:
        """Stop the worker: a running fit completes, a queued one is dropped. Idempotent."""
        with self._cond:
            self._closed = True
            self._pending = None
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
            gc.collect()  # finalise the pool's queues (their semaphores) before exit
        if self._pool is not None:
            self._pool.close()

    def __enter__(self) -> BackgroundLearner:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
