"""One fitting interpreter per host, shared by its robots (``learner.fit_in = "pool"``).

A robot's fits need scikit-learn (about 65 MB of resident memory per interpreter); its
decisions do not (:class:`robot_agent.policy.Policy`). So the robots of one host send
their fits to one pool process over a Unix socket and keep only the policies that come
back. Each robot still owns its data, its policy and its thresholds: a fit request
carries the robot's learner factory and dataset, and the pool keeps nothing between
requests.

The first robot that finds no pool starts one, detached (``python -m
robot_agent.fit_pool``: fork and exec, safe before or beside a zenoh session); a lock
file makes that one start however many robots come up at once. The pool fits up to
``workers`` datasets at a time, in threads (libsvm releases the GIL while it trains), and
exits ``linger`` seconds after its last robot disconnected. It lives in a per-user
directory (mode 0700) and clients authenticate with a key kept there (mode 0600), since
requests are pickles. The socket's name is keyed by the interpreter and the code's
location and version, so a worktree's robots never get a pool running other code.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import logging
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from multiprocessing.connection import Client, Connection, Listener
from pathlib import Path
from typing import Any

from protocol.errors import LearnerError

__all__ = ["POOL_ENV", "FitPoolClient", "default_address", "serve", "stop"]

POOL_ENV = "FLEXMLFD_FIT_POOL"  # a socket path: overrides default_address()
START_TIMEOUT = 30.0  # wall seconds for a new pool to listen (a crowded start)
LINGER = 30.0  # seconds the pool outlives its last robot: the next trial reuses it
MAX_CLIENTS = 1024  # robot connections one pool serves at once (a thread each)
_PACKAGES = ("robot_agent", "protocol")  # what a request or a reply unpickles

log = logging.getLogger(__name__)


def _code_stamp() -> str:
    """Where the code is and when it last changed: a pool serves exactly this code."""
    root = Path(__file__).resolve().parents[1]
    newest = max(p.stat().st_mtime_ns for pkg in _PACKAGES for p in (root / pkg).glob("*.py"))
    return f"{sys.executable}\0{root}\0{newest}"


def default_address(session: str = "") -> Path:
    """The host's pool for this interpreter and code: ``$FLEXMLFD_FIT_POOL``, else a
    socket in ``$XDG_RUNTIME_DIR`` (or the temporary directory) /flexmlfd-<uid>/; with
    ``session``, that session's own pool there (what ``flexmlfd up`` gives its robots)."""
    if os.environ.get(POOL_ENV) and not session:
        return Path(os.environ[POOL_ENV])
    base = Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir())
    key = hashlib.sha256(f"{_code_stamp()}\0{session}".encode()).hexdigest()[:16]
    return base / f"flexmlfd-{os.getuid()}" / f"fit-pool-{key}.sock"


def stop(address: Path) -> int | None:
    """Stop the pool at ``address`` if one runs (a session's, at the session's end);
    returns its pid, or None when none answered."""
    with _locked(address):
        try:
            conn = Client(str(address), family="AF_UNIX", authkey=_authkey(address))
        except (OSError, EOFError):
            return None
        with conn:
            conn.send((None, ()))
            _, pid = conn.recv()
    os.kill(pid, signal.SIGTERM)  # it stops listening at once and exits within a second
    return int(pid)


def _authkey(address: Path) -> bytes:
    """The pool's key, created on first use; only this user can read it."""
    address.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    path = address.with_suffix(".key")
    with contextlib.suppress(FileExistsError):
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(secrets.token_bytes(32))
    key = path.read_bytes()
    if len(key) != 32:  # a key file still being written by a concurrent first start
        raise OSError(f"fit pool key {path} is incomplete")
    return key


@contextlib.contextmanager
def _locked(address: Path) -> Iterator[None]:
    """Host-wide mutual exclusion for starting and stopping the pool at ``address``."""
    address.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    with open(address.with_suffix(".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


# -- the pool process ---------------------------------------------------------------------


class _Pool:
    """The server: one thread per robot connection, at most ``workers`` calls at once."""

    def __init__(self, address: Path, workers: int, linger: float) -> None:
        self.address = address
        self.linger = linger
        self.slots = threading.Semaphore(workers)
        self.lock = threading.Lock()
        self.clients = 0
        self.idle_since: float | None = time.monotonic()

    def serve_client(self, conn: Connection) -> None:
        with self.lock:
            self.clients += 1
            self.idle_since = None
        try:
            while True:
                try:
                    fn, args = conn.recv()
                except (EOFError, OSError):
                    return  # the robot closed its client or died
                except Exception as exc:  # read whole but not unpicklable here: say so
                    conn.send(("error", LearnerError(f"the fit pool cannot read it: {exc!r}")))
                    continue
                try:
                    if fn is None:  # hello: the pool's pid, once counted
                        reply: tuple[str, Any] = ("ok", os.getpid())
                    else:
                        with self.slots:
                            reply = ("ok", fn(*args))
                except Exception as exc:  # the robot's error to raise, not the pool's
                    reply = ("error", exc)
                try:
                    conn.send(reply)
                except (OSError, ValueError):
                    return
                except Exception as exc:  # an unpicklable error
                    conn.send(("error", LearnerError(f"{type(exc).__name__}: {exc}")))
        finally:
            conn.close()
            with self.lock:
                self.clients -= 1
                if self.clients == 0:
                    self.idle_since = time.monotonic()

    def idle_long_enough(self) -> bool:
        with self.lock:
            return self.idle_since is not None and time.monotonic() - self.idle_since > self.linger


def serve(
    address: Path,
    workers: int | None = None,
    linger: float = LINGER,
    stop: threading.Event | None = None,
) -> None:
    """Run the pool at ``address`` until it has had no robot for ``linger`` seconds, or
    until ``stop`` is set."""
    stop = stop or threading.Event()
    workers = workers or os.cpu_count() or 1
    pool = _Pool(address, workers, linger)
    listener = Listener(str(address), family="AF_UNIX", authkey=_authkey(address))
    os.chmod(address, 0o600)
    mine = address.stat().st_ino  # a successor may bind the same path if this one hangs
    log.info("fit pool %d at %s: %d workers", os.getpid(), address, workers)

    def accept() -> None:
        while not stop.is_set():
            try:
                conn = listener.accept()
            except Exception as exc:  # a wrong key, or a client gone mid-handshake: go on
                if not stop.is_set():
                    log.warning("fit pool refused a client: %r", exc)
                continue
            if pool.clients >= MAX_CLIENTS:
                log.warning("fit pool refused a client: %d connected", pool.clients)
                conn.close()
                continue
            threading.Thread(target=pool.serve_client, args=(conn,), daemon=True).start()

    threading.Thread(target=accept, name="accept", daemon=True).start()
    while not stop.wait(1.0):  # a linger of seconds: checked once a second
        if pool.idle_long_enough():
            with _locked(address):  # no robot is starting a connection meanwhile
                if pool.idle_long_enough():
                    log.info("fit pool %d: no robot for %.0f s, exiting", os.getpid(), linger)
                    stop.set()
                    _close(listener, address, mine)
                    return
    _close(listener, address, mine)


def _close(listener: Listener, address: Path, inode: int) -> None:
    """Stop listening; remove the socket unless a successor has bound the path since."""
    with contextlib.suppress(FileNotFoundError):
        if address.stat().st_ino == inode:
            address.unlink()
    listener.close()


# -- the robot's side ---------------------------------------------------------------------


class FitPoolClient:
    """A robot's connection to its host's pool, connected (and the pool started) on
    first use and again after the pool went away. Calls are serialised; each raises what
    the fit raised in the pool, or LearnerError naming the pool when it is unreachable."""

    def __init__(
        self,
        address: Path | None = None,
        start_timeout: float = START_TIMEOUT,
        linger: float = LINGER,
    ) -> None:
        self.address = address or default_address()
        self.start_timeout = start_timeout
        self.linger = linger
        self._conn: Connection | None = None
        self._lock = threading.Lock()
        self.pool_pid: int | None = None

    def connect(self) -> None:
        """Connect now, starting the pool if none listens (call before opening a zenoh
        session, as any process start should be)."""
        with self._lock:
            try:
                self._connected()
            except (OSError, EOFError) as exc:  # e.g. a directory this user cannot write
                raise LearnerError(f"cannot reach the fit pool at {self.address}: {exc}") from exc

    def _connected(self) -> Connection:
        if self._conn is not None:
            return self._conn
        with _locked(self.address):
            key = _authkey(self.address)
            try:
                conn = Client(str(self.address), family="AF_UNIX", authkey=key)
            except (OSError, EOFError):  # none, or one still dying: its socket accepts, then resets
                conn = self._start(key)
            conn.send((None, ()))  # hello: counted by the pool before the lock is released
            _, self.pool_pid = conn.recv()
        self._conn = conn
        return conn

    def _start(self, key: bytes) -> Connection:
        self.address.unlink(missing_ok=True)  # a pool that died without cleaning up
        log_path = self.address.with_suffix(".log")
        argv = [sys.executable, "-m", "robot_agent.fit_pool", str(self.address)]
        with open(log_path, "ab") as out:
            subprocess.Popen(
                [*argv, "--linger", str(self.linger)],
                cwd=Path(__file__).resolve().parents[1],
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=out,
                start_new_session=True,  # the pool outlives the robot that started it
                close_fds=True,
            )
        deadline = time.monotonic() + self.start_timeout
        while True:
            try:
                return Client(str(self.address), family="AF_UNIX", authkey=key)
            except (FileNotFoundError, ConnectionRefusedError) as exc:
                if time.monotonic() > deadline:
                    raise LearnerError(
                        f"the fit pool did not start within {self.start_timeout:.0f} s "
                        f"(see {log_path})"
                    ) from exc
                time.sleep(0.05)  # polling for the socket the new process binds

    def call(self, fn: Callable[..., Any], *args: Any, timeout: float | None = None) -> Any:
        """Run ``fn(*args)`` in the pool (both picklable) and return its result; after
        ``timeout`` seconds without one, LearnerError (and a new connection next time)."""
        with self._lock:
            try:
                conn = self._connected()
                conn.send((fn, args))
                if not conn.poll(timeout):
                    self._drop()  # a late reply must not answer the next call
                    raise LearnerError(
                        f"the fit pool at {self.address} gave no answer in {timeout} s"
                    )
                status, value = conn.recv()
            except (EOFError, OSError) as exc:
                self._drop()
                raise LearnerError(f"the fit pool at {self.address} went away: {exc!r}") from exc
        if status == "error":
            raise value
        return value

    def _drop(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None

    def close(self) -> None:
        """Disconnect; the pool exits once no robot has been connected for its linger."""
        with self._lock:
            self._drop()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m robot_agent.fit_pool")
    parser.add_argument("address", type=Path, help="the Unix socket to listen on")
    parser.add_argument("--workers", type=int, default=None, help="fits at once (cores)")
    parser.add_argument("--linger", type=float, default=LINGER, help="seconds without robots")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s fit-pool %(message)s")
    # started from a robot, whose threads block these (protocol.runtime waits for them)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    serve(args.address, args.workers, args.linger, stop)


if __name__ == "__main__":
    main()
