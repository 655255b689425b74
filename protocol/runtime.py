"""Process plumbing shared by every entry point: logging and a clean stop on SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import signal
import threading


def setup_logging(name: str, level: str = "INFO") -> None:
    """One log format for every process, prefixed by the process's role and id."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )


class StopEvent(threading.Event):
    """A stop event that remembers the signal that set it (``signum``; None if code set
    it), so a process can say how it was stopped and exit with ``128 + signum``."""

    signum: int | None = None


#: Exit code of a run stopped by code rather than by a signal (as if by Ctrl-C).
STOPPED_BY_CODE = 130


def stopped_by(stop: threading.Event) -> str:
    """What stopped a run: the signal's name (``SIGTERM``), or "request" if code did."""
    signum = getattr(stop, "signum", None)
    return signal.Signals(signum).name if signum else "request"


def interrupted_exit_code(stop: threading.Event) -> int:
    """``128 + signum`` for a run a signal stopped, else STOPPED_BY_CODE."""
    signum = getattr(stop, "signum", None)
    return 128 + signum if signum else STOPPED_BY_CODE


def stop_on_signals(stop: threading.Event | None = None) -> threading.Event:
    """Return an Event set by SIGINT or SIGTERM so main loops can exit and close sessions.

    The signals are blocked in every thread and taken by one waiting thread
    (``sigwait``), so no blocking call of the main thread (a timed queue wait, a zenoh
    call) is interrupted and no zenoh thread receives them. Call this before opening a
    zenoh session: threads inherit the mask when they are created. A handler that sets
    the same event stays installed for threads that unblock them again
    (multiprocessing's resource tracker does so in the thread that starts it).
    """
    stop = stop or StopEvent()
    signals = {signal.SIGINT, signal.SIGTERM}

    def on_signal(signum: int) -> None:
        logging.getLogger(__name__).info("signal %d: stopping", signum)
        if isinstance(stop, StopEvent) and stop.signum is None:
            stop.signum = signum  # the first signal is the one that stopped the process
        stop.set()

    for sig in signals:
        signal.signal(sig, lambda signum, _frame: on_signal(signum))
    signal.pthread_sigmask(signal.SIG_BLOCK, signals)

    def wait_for_signal() -> None:
        while True:
            on_signal(signal.sigwait(signals))

    threading.Thread(target=wait_for_signal, name="signals", daemon=True).start()
    return stop
