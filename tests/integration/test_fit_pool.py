"""The host's fit pool: real pool processes on real Unix sockets, shared by learners and
by the robots of a session."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from multiprocessing.connection import Client
from pathlib import Path

import numpy as np
import psutil
import pytest

from protocol.errors import ConfigError, LearnerError
from robot_agent import fit_pool
from robot_agent.background import BackgroundLearner, LearnerFactory
from robot_agent.fit_pool import POOL_ENV, FitPoolClient
from tests.fixtures.durability import uses_sklearn
from tests.fixtures.paths import BALLSORT
from tests.fixtures.processes import REPO, exit_code, free_port, wait_until

TIMEOUT = 60.0
MAKE = LearnerFactory((("classifier", "svm"), ("random_state", 0)))


@pytest.fixture
def pool_address(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A pool of this test's own (a short path: Unix socket paths stop at 108 bytes);
    whatever pool it started is stopped afterwards."""
    home = Path(tempfile.mkdtemp(prefix="fp-"))
    address = home / "pool.sock"
    monkeypatch.setenv(POOL_ENV, str(address))
    yield address
    for proc in pools_at(address):
        proc.kill()
    shutil.rmtree(home, ignore_errors=True)


def pools_at(address: Path) -> list[psutil.Process]:
    """The pool processes serving ``address`` (their command line names it)."""
    named = str(address)
    return [p for p in psutil.process_iter(["cmdline"]) if named in (p.info["cmdline"] or ())]


def dataset(shift: float = 0.0) -> tuple[np.ndarray, list[str]]:
    rng = np.random.default_rng(0)
    X = np.vstack([rng.normal(c, 1.0, (20, 3)) for c in (0.0, 5.0 + shift)])
    return X, ["a"] * 20 + ["b"] * 20


def test_learners_of_one_host_share_one_pool_and_get_the_policy_a_local_fit_gives(
    pool_address: Path,
) -> None:
    X, y = dataset()
    local = MAKE().fit(X, y)
    with (
        BackgroundLearner(MAKE, fit_in="pool") as first,
        BackgroundLearner(MAKE, fit_in="pool") as second,
    ):
        assert first._pool.pool_pid == second._pool.pool_pid, "two pools on one host"
        pool = psutil.Process(first._pool.pool_pid)
        assert str(pool_address) in pool.cmdline()
        first.wait_ready(TIMEOUT)
        assert first.wait_for(first.submit(X, y), TIMEOUT)
        assert second.wait_for(second.submit(*dataset(shift=3.0)), TIMEOUT)
        for x in X[:10] + 0.3:
            assert first.current.decide(x) == local.decide(x)
        assert first.current.n_samples == second.current.n_samples == 40
        assert first.current.decide(X[-1]) != second.current.decide(X[-1]), "their own data"
        good = first.generation
        bad = first.submit(np.full((3, 3), np.nan), ["a", "b", "c"])  # raises in the pool
        assert not first.wait_for(bad, TIMEOUT)
        assert isinstance(first.last_error, LearnerError) and first.generation == good
        assert "NaN" in str(first.last_error)


def test_a_bad_learner_parameter_is_raised_by_wait_ready(pool_address: Path) -> None:
    make = LearnerFactory((("classifier", "svm"), ("C", -1.0)))
    with BackgroundLearner(make, fit_in="pool") as bg, pytest.raises(ConfigError, match="C"):
        bg.wait_ready(TIMEOUT)


def test_starts_at_once_make_one_pool(pool_address: Path) -> None:
    clients = [FitPoolClient() for _ in range(6)]
    threads = [threading.Thread(target=c.connect) for c in clients]
    for t in threads:
        t.start()
    for t in threads:
        t.join(TIMEOUT)
    assert len({c.pool_pid for c in clients}) == 1
    for c in clients:
        c.close()


def test_a_killed_pool_costs_one_fit_and_the_next_fit_starts_another(pool_address: Path) -> None:
    X, y = dataset()
    with BackgroundLearner(MAKE, fit_in="pool") as bg:
        assert bg.wait_for(bg.submit(X, y), TIMEOUT)
        old = bg._pool.pool_pid
        os.kill(old, signal.SIGKILL)
        assert wait_until(lambda: not psutil.pid_exists(old) or _zombie(old), TIMEOUT)
        lost = bg.submit(X, y)
        assert not bg.wait_for(lost, TIMEOUT), "a fit sent to a dead pool cannot succeed"
        assert isinstance(bg.last_error, LearnerError) and "went away" in str(bg.last_error)
        assert bg.wait_for(bg.submit(X[:30], y[:30]), TIMEOUT), repr(bg.last_error)
        assert bg._pool.pool_pid != old and bg.current.n_samples == 30


def test_the_pool_exits_after_its_linger_and_refuses_a_wrong_key(pool_address: Path) -> None:
    client = FitPoolClient(linger=1.0)
    client.connect()
    pid = client.pool_pid
    with pytest.raises(Exception, match="digest"):  # the key guards the pickles
        Client(str(pool_address), family="AF_UNIX", authkey=b"x" * 32)
    assert client.call(os.getpid) == pid, "a refused client does not stop the pool"
    assert pool_address.exists()
    client.close()
    assert wait_until(lambda: not psutil.pid_exists(pid) or _zombie(pid), TIMEOUT)
    assert not pool_address.exists(), "the pool removes its socket"


def _zombie(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_a_pool_started_by_a_robot_stops_on_sigterm(pool_address: Path) -> None:
    """A robot blocks SIGTERM in its threads (it waits for it with sigwait); the pool it
    starts inherits that mask, and must still stop when told to, removing its socket."""
    script = (
        "import signal, sys\n"
        "signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})\n"
        "from robot_agent.fit_pool import FitPoolClient\n"
        "c = FitPoolClient(); c.connect(); print(c.pool_pid)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=TIMEOUT
    )
    assert out.returncode == 0, out.stderr
    pool = psutil.Process(int(out.stdout))
    pool.terminate()
    pool.wait(TIMEOUT)
    assert not pool_address.exists()


def test_a_session_of_up_has_its_own_pool_that_stops_with_it(
    tmp_path: Path, processes, session_name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Task 1 with both robots fitting in a pool, taught to completion by the fast
    teacher: one pool for the session, a descendant of a robot (so the session's memory
    counts it), the robots without scikit-learn, and no pool left after ``up``."""
    monkeypatch.delenv(POOL_ENV, raising=False)
    text = (REPO / BALLSORT / "task1.toml").read_text()
    gmm = 'learner = { classifier = "gmm"'
    pooled = text.replace(gmm, 'learner = { fit_in = "pool", classifier = "gmm"')
    assert pooled.count('fit_in = "pool"') == 2
    scenario = tmp_path / "task1-pool.toml"
    scenario.write_text(pooled)
    address = fit_pool.default_address(session_name)
    data = tmp_path / "run"
    up = processes.up("up", str(scenario), session=session_name, data_dir=data, port=free_port())

    assert wait_until(lambda: len(pools_at(address)) == 1 or up.poll() is not None, TIMEOUT)
    (pool,) = pools_at(address)
    robots = [p for p in psutil.Process(up.pid).children() if "robot" in p.cmdline()]
    assert len(robots) == 2
    assert pool.ppid() in {r.pid for r in robots}, "started by a robot of the session"
    assert wait_until(lambda: uses_sklearn(pool.pid), TIMEOUT)
    assert not any(uses_sklearn(r.pid) for r in robots)
    assert exit_code(up, 300) == 0, processes.log("up")
    summary = json.loads((data / "summary.json").read_text())
    assert all(r["learned"] for r in summary["robots"].values())
    assert wait_until(lambda: not pools_at(address), TIMEOUT), "the session's pool outlived it"
    assert not address.exists()


def test_a_robot_with_a_bad_learner_parameter_stops_naming_it(
    tmp_path: Path, pool_address: Path, session_name: str
) -> None:
    text = (REPO / BALLSORT / "task1.toml").read_text()
    bad = text.replace(
        'learner = { classifier = "gmm"', 'learner = { cvv = 3, classifier = "gmm"', 1
    )
    scenario = tmp_path / "bad.toml"
    scenario.write_text(bad)
    robot = [sys.executable, "-m", "deploy.cli", "robot", str(scenario), "--id", "A"]
    robot += ["--session", session_name, "--data-dir", str(tmp_path / "data")]
    out = subprocess.run(robot, cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "robots[0].learner.cvv: not a parameter of the learner" in out.stderr
    assert "Traceback" not in out.stderr
