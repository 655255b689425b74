"""Helpers shared by the messaging and hub benchmarks: percentiles, machine facts, the
zenoh layout (a router process on loopback, multicast off), child processes, tables and
JSON results.

Every benchmark process is started with ``subprocess`` (never forked after
``zenoh.open``); children report one JSON object on their last stdout line.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

REPO = Path(__file__).resolve().parents[1]
RESULTS_DIR = REPO / "benchmarks" / "results"
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from protocol.session import SessionConfig  # noqa: E402

READY = "READY"


# -- statistics ------------------------------------------------------------------------------


_UNITS = {"us": 1e6, "ms": 1e3}


def percentiles(samples_s: Sequence[float] | np.ndarray, unit: str) -> dict[str, float]:
    """p50, p90, p99, mean and max in ``unit`` ("us" or "ms") of samples given in seconds."""
    a = np.asarray(samples_s, dtype=float) * _UNITS[unit]
    stats = {"p50": 50.0, "p90": 90.0, "p99": 99.0}
    if a.size == 0:
        return {"n": 0} | {f"{k}_{unit}": math.nan for k in (*stats, "mean", "max")}
    out: dict[str, float] = {"n": int(a.size)}
    out |= {f"{k}_{unit}": float(np.percentile(a, q)) for k, q in stats.items()}
    return out | {f"mean_{unit}": float(a.mean()), f"max_{unit}": float(a.max())}


def percentiles_us(samples_s: Sequence[float] | np.ndarray) -> dict[str, float]:
    return percentiles(samples_s, "us")


def ratio(ours: float, baseline: float) -> float:
    return ours / baseline if baseline > 0 and math.isfinite(baseline) else math.nan


# -- machine ---------------------------------------------------------------------------------


def machine_info() -> dict[str, Any]:
    import msgpack
    import zenoh

    return {
        "python": platform.python_version(),
        "zenoh": getattr(zenoh, "__version__", "?"),
        "msgpack": ".".join(map(str, msgpack.version)),
        "numpy": np.__version__,
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "load_average_start": os.getloadavg(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
    }


class LoadWatch:
    """Samples the 1-minute load average and this machine's CPU use while a run lasts."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.cpu0 = _cpu_times()
        self.load0 = os.getloadavg()[0]

    def stop(self) -> dict[str, float]:
        cpu1 = _cpu_times()
        busy = (cpu1[0] - self.cpu0[0]) / max(1e-9, cpu1[1] - self.cpu0[1])
        return {
            "load_average_before": self.load0,
            "load_average_after": os.getloadavg()[0],
            "machine_cpu_busy_share": busy,
            "wall_s": time.monotonic() - self.t0,
        }


def _cpu_times() -> tuple[float, float]:
    """(busy, total) jiffies of all CPUs from /proc/stat (Linux)."""
    try:
        with open("/proc/stat") as f:
            parts = [float(x) for x in f.readline().split()[1:]]
    except OSError:
        return (0.0, 1.0)
    idle = parts[3] + (parts[4] if len(parts) > 4 else 0.0)
    total = sum(parts)
    return (total - idle, total)


def process_cpu_s(pid: int | None = None) -> float:
    """User + system CPU seconds of a process (this one by default), from /proc."""
    if pid is None:
        t = os.times()
        return t.user + t.system
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# -- zenoh layout ----------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session_name(prefix: str) -> str:
    return f"{prefix}{os.getpid()}-{uuid.uuid4().hex[:6]}"


def bench_config(
    session: str, connect: Iterable[str] = (), listen: Iterable[str] = (), mode: str = "peer"
):
    """The processes' zenoh config: explicit loopback endpoints, no multicast."""
    return SessionConfig(
        session=session,
        mode=mode,
        connect=tuple(connect),
        listen=tuple(listen),
        multicast=False,
    )


def wait_port(port: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


class Children:
    """Child processes of one benchmark run; all stopped (SIGINT, then SIGKILL) at exit."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> Children:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()

    def start(
        self, args: Sequence[str], *, stdout: Any = subprocess.PIPE, stdin: Any = subprocess.DEVNULL
    ) -> subprocess.Popen:
        proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=REPO,
            stdout=stdout,
            stderr=None,  # inherit: a child's traceback shows in the benchmark's output
            stdin=stdin,
            text=True,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )
        self.procs.append(proc)
        return proc

    def router(self, port: int) -> subprocess.Popen:
        """The project's router (``flexmlfd router``) on loopback."""
        proc = self.start(
            [
                "-m",
                "deploy.cli",
                "router",
                "--listen",
                f"tcp/127.0.0.1:{port}",
                "--log-level",
                "WARNING",
            ],
            stdout=subprocess.DEVNULL,
        )
        wait_port(port)
        return proc

    def stop(self, proc: subprocess.Popen, timeout: float = 10.0) -> None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            self.stop(proc)


def wait_ready(proc: subprocess.Popen, word: str = READY) -> None:
    """Read the child's stdout until a line that is ``word`` (the child prints it when it
    is ready; a child that cannot start exits, which ends the wait)."""
    assert proc.stdout is not None
    while True:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"child {proc.args} exited ({proc.poll()}) before {word}")
        if line.strip() == word:
            return


def send_line(proc: subprocess.Popen, line: str) -> None:
    assert proc.stdin is not None
    proc.stdin.write(line + "\n")
    proc.stdin.flush()


def read_result(proc: subprocess.Popen, timeout: float) -> dict[str, Any]:
    """Wait for a child to exit and return the JSON object on its last stdout line."""
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise RuntimeError(f"child {proc.args} did not finish in {timeout} s") from None
    lines = [ln for ln in (out or "").splitlines() if ln.strip()]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"child {proc.args} failed (exit {proc.returncode}): {out!r}")
    return json.loads(lines[-1])


def report_child(result: dict[str, Any]) -> None:
    """A child's last act: its result as one JSON line on stdout."""
    sys.stdout.write(json.dumps(result) + "\n")
    sys.stdout.flush()


def signal_ready(word: str = READY) -> None:
    sys.stdout.write(word + "\n")
    sys.stdout.flush()


@contextlib.contextmanager
def profiled(directory: Path | None, name: str) -> Iterator[None]:
    """Run the block under pyinstrument (if ``directory``) and write ``<name>.txt`` and
    ``<name>.html`` there. pyinstrument is not a project dependency: pip install it."""
    if directory is None:
        yield
        return
    from pyinstrument import Profiler

    profiler = Profiler(interval=0.0005)
    profiler.start()
    try:
        yield
    finally:
        profiler.stop()
        directory.mkdir(parents=True, exist_ok=True)
        (directory / f"{name}.txt").write_text(profiler.output_text(unicode=True, show_all=False))
        (directory / f"{name}.html").write_text(profiler.output_html())


# -- output ----------------------------------------------------------------------------------


def console() -> Console:
    return Console(width=200)


def fmt(x: float, digits: int = 0) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:,.{digits}f}"


def fmt_ratio(x: float) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.2f}x"


def table(title: str, columns: Sequence[str], rows: Iterable[Sequence[str]]) -> Table:
    t = Table(title=title)
    for i, col in enumerate(columns):
        t.add_column(col, justify="left" if i == 0 else "right")
    for row in rows:
        t.add_row(*row)
    return t


def write_json(path: Path, report: dict[str, Any]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2, default=_json_default) + "\n")
    return path


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
