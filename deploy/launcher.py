"""``flexmlfd up``: start router, robots, hub and world as separate OS processes, supervise
them, show live progress, stop them all cleanly, and print the summary.

The launcher starts every child before it opens its own (monitoring) zenoh session:
zenoh must never be forked (GOTCHAS.md); children are spawned with fork+exec anyway.

Supervision (:class:`RestartPolicy`): a child that dies unexpectedly — killed by a
signal or exiting with a non-zero code — is started again with the same command line if
its role is in the policy (robots by default), after a backoff that doubles with each
restart, at most ``max_restarts`` times per child; the restart is logged here and in the
child's own log. A robot resumes from its database, a world resumes its clock, a hub
recovers the pending requests (docs/faults.md). A clean exit (code 0) is never
restarted: the hub's ends the run, any other ends it as a failure, as does a death that
is not restarted.

Teachers (``LaunchConfig.teacher``): ``scripted`` runs the hub as a child with its log in a
file; ``tui`` runs it as the terminal UI on the launcher's own terminal (the launcher then
logs to DATA_DIR/logs/up.log and shows no live table, so nothing garbles the UI, and
prints the summary once the UI has quit and released the terminal); ``none`` starts no
hub and runs until a hub attached from elsewhere reports its evaluation done.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from deploy.figures import plot_confidence
from deploy.preflight import check_scenario
from deploy.report import print_summary, progress_table
from protocol.errors import ConfigError, FlexmlfdError, TransportError
from protocol.keys import KeyKind, Keys
from protocol.messages import Status, TeacherStatus, decode
from protocol.runtime import interrupted_exit_code, stopped_by
from protocol.scenario import Scenario
from protocol.transport import ZenohTransport
from robot_agent import fit_pool
from robot_agent.fit_pool import POOL_ENV
from teacher_hub.node import TEACHERS
from teacher_hub.seats import MAX_TEACHERS
from teacher_hub.views import Phase

log = logging.getLogger(__name__)


#: ``up --view MODE``: save the .rrd only, or also serve the web viewer / spawn the desktop one.
VIEW_MODES = ("save", "serve", "spawn")

#: Roles of the children that a restart policy may name (the viewer is optional anyway).
ROLES = ("robot", "world", "hub", "router")

#: Wall seconds the launcher waits, after an attached hub reported its evaluation done,
#: for the hub to write the summary (the hub writes it once it has closed its session).
SUMMARY_WAIT = 10.0


@dataclass(frozen=True)
class RestartPolicy:
    """Which children are restarted when they die unexpectedly, how often and how soon.

    The n-th restart of a child waits ``min(backoff * factor**(n-1), backoff_max)`` wall
    seconds; after ``max_restarts`` restarts of one child its next death ends the run.
    ``roles=()`` (or ``max_restarts=0``) restores fail-fast supervision.
    """

    roles: tuple[str, ...] = ("robot", "hub")
    max_restarts: int = 3
    backoff: float = 1.0
    factor: float = 2.0
    backoff_max: float = 30.0

    def __post_init__(self) -> None:
        unknown = [r for r in self.roles if r not in ROLES]
        if unknown:
            raise ConfigError(
                "restart", f"unknown role(s) {unknown}; choose from {', '.join(ROLES)}"
            )
        if self.max_restarts < 0:
            raise ConfigError("max_restarts", f"must be >= 0, got {self.max_restarts}")
        if not 0 <= self.backoff <= self.backoff_max:
            raise ConfigError(
                "restart_backoff",
                f"must be in [0, {self.backoff_max}] seconds, got {self.backoff}",
            )
        if self.factor < 1:
            raise ConfigError("factor", f"must be >= 1, got {self.factor}")

    @classmethod
    def parse(cls, roles: str, max_restarts: int = 3, backoff: float = 1.0) -> RestartPolicy:
        """From ``up --restart robot,world --max-restarts N --restart-backoff S``;
        ``none`` (or an empty list) restarts nothing."""
        names = tuple(r.strip() for r in roles.split(",") if r.strip())
        if names == ("none",):
            names = ()
        return cls(names, max_restarts, backoff)

    def restarts(self, child: Child) -> bool:
        return child.role in self.roles and child.restarts < self.max_restarts

    def delay(self, restart: int) -> float:
        """Wall seconds before the ``restart``-th restart (1-based) of a child."""
        return min(self.backoff * self.factor ** (restart - 1), self.backoff_max)


@dataclass(frozen=True)
class LaunchConfig:
    scenario: Scenario
    child_args: list[str] = field(default_factory=list)  # scenario path + override flags
    fresh: bool = True
    live: bool = True
    timeout: float = 0.0
    view: str = ""  # start the viewer bridge too: one of VIEW_MODES ("" for none)
    restart: RestartPolicy = field(default_factory=RestartPolicy)
    teacher: str = ""  # "" = the scenario's teacher.kind; else one of teacher_hub.node.TEACHERS
    report: bool = True  # print on stdout: the attach command, the summary (and plot) at the end
    # scripted teachers in all: the hub's own and teachers - 1 attached ones (t2, t3, ...)
    teachers: int = 1

    def __post_init__(self) -> None:
        if self.timeout < 0:
            raise ConfigError("timeout", f"must be >= 0, got {self.timeout}")
        if self.view and self.view not in VIEW_MODES:
            raise ConfigError("view", f"must be one of {', '.join(VIEW_MODES)}, got {self.view!r}")
        if self.teacher and self.teacher not in TEACHERS:
            raise ConfigError(
                "teacher", f"must be one of {', '.join(TEACHERS)}, got {self.teacher!r}"
            )
        if not (isinstance(self.teachers, int) and 1 <= self.teachers <= MAX_TEACHERS):
            raise ConfigError("teachers", f"must be 1..{MAX_TEACHERS}, got {self.teachers!r}")
        if self.teachers > 1 and self.teacher_kind != "scripted":
            raise ConfigError(
                "teachers", f"more than one needs the scripted teacher, not {self.teacher_kind!r}"
            )

    @property
    def teacher_kind(self) -> str:
        """Who teaches: the hub's scripted oracle, a person at this terminal (tui), or a
        hub attached from elsewhere (none: the launcher starts no hub)."""
        return self.teacher or self.scenario.teacher.kind

    @property
    def attach_command(self) -> str:
        """The command that attaches a hub with the terminal UI to this run (teacher none)."""
        return shlex.join(["flexmlfd", "hub", *self.child_args, "--teacher", "tui"])

    @property
    def recording(self) -> Path:
        """Where the viewer bridge saves the session (every mode also saves)."""
        return self.scenario.data_path / "session.rrd"


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    optional: bool = False  # its exit does not end the run (the viewer)
    role: str = ""  # one of ROLES (or "view"); what a RestartPolicy names
    restarts: int = 0  # how often the launcher restarted it
    restart_at: float | None = None  # monotonic time of a scheduled restart
    # it inherits the launcher's terminal (the teacher UI); it writes its own log_path
    terminal: bool = False
    env: dict[str, str] | None = None  # added to the launcher's environment

    def start(self, note: str = "") -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with self.log_path.open("ab") as logf:
            if note:
                logf.write(f"--- flexmlfd up: {note} ---\n".encode())
                logf.flush()
            env = {**os.environ, **self.env} if self.env else None
            if self.terminal:
                self.proc = subprocess.Popen(self.argv, env=env)
            else:
                self.proc = subprocess.Popen(
                    self.argv,
                    stdout=logf,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    env=env,
                )

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def died(self) -> bool:
        """Gone with a non-zero code or by a signal (a clean exit is code 0)."""
        return self.proc is not None and self.proc.poll() not in (None, 0)

    def exit_description(self) -> str:
        """How the process ended, with the last error line of its log when it has one,
        so the launcher's own output says why (not only where to look)."""
        code = self.proc.returncode if self.proc is not None else None
        if code is not None and code < 0:
            try:
                how = f"killed by {signal.Signals(-code).name}"
            except ValueError:
                how = f"killed by signal {-code}"
        else:
            how = f"exited with code {code}"
        last = last_error_line(self.log_path)
        return f"{how} ({last})" if last else how


ERROR_MARKERS = ("ERROR", "CRITICAL", "Error:", "error:")


def last_error_line(log_path: Path, tail_bytes: int = 16384) -> str:
    """The last line of a child's log that reports an error (a log record at ERROR or
    above, the last line of a traceback, a CLI error), or ""."""
    try:
        with log_path.open("rb") as f:
            f.seek(max(0, log_path.stat().st_size - tail_bytes))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return ""
    for line in reversed(lines):
        if any(marker in line for marker in ERROR_MARKERS):
            return line.strip()[:300]
    return ""


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "deploy.cli", *args]


def _endpoint_host_port(endpoint: str) -> tuple[str, int]:
    _proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    host = "127.0.0.1" if host in ("0.0.0.0", "") else host.strip("[]")
    return host, int(port)


def wait_for_port(endpoint: str, deadline: float) -> bool:
    host, port = _endpoint_host_port(endpoint)
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)  # polling a port that is not open yet
    return False


#: Wall seconds a child waits for the router (``--wait``). The router's port is open
#: before any client starts; the margin is for a hundred processes starting at once on
#: a small machine, and for a child restarted while the router restarts too.
CHILD_ROUTER_WAIT = 30.0


def session_fit_pool(sc: Scenario) -> Path | None:
    """The fit pool of the session's robots with ``fit_in = "pool"``: the session's own
    (so its memory is the session's, and it stops with it), unless the user named one."""
    if os.environ.get(POOL_ENV) or all(sc.robot(r).fit_in != "pool" for r in sc.robot_ids):
        return None
    return fit_pool.default_address(sc.session)


def plan_children(cfg: LaunchConfig) -> list[Child]:
    sc = cfg.scenario
    logs = sc.data_path / "logs"
    children = []
    common = [*cfg.child_args, "--wait", f"{CHILD_ROUTER_WAIT:g}"]
    if sc.network.router:
        children.append(
            Child(
                "router",
                _cli("router", "--listen", sc.network.router_listen, "--no-multicast"),
                logs / "router.log",
                role="router",
            )
        )
    pool = session_fit_pool(sc)
    for rid in sc.robot_ids:
        children.append(
            Child(
                f"robot-{rid}",
                _cli("robot", *common, "--id", rid),
                logs / f"robot-{rid}.log",
                role="robot",
                env={POOL_ENV: str(pool)} if pool else None,
            )
        )
    kind = cfg.teacher_kind
    if kind == "tui":  # the UI owns the terminal; the hub logs to the file it is given
        hub_log = logs / "hub.log"
        argv = _cli("hub", *common, "--quiet", "--teacher", kind, "--log-file", str(hub_log))
        children.append(Child("hub", argv, hub_log, role="hub", terminal=True))
    elif kind != "none":
        argv = _cli("hub", *common, "--quiet", "--teacher", kind)
        children.append(Child("hub", argv, logs / "hub.log", role="hub"))
    for i in range(2, cfg.teachers + 1):  # attached teachers: the run goes on without them
        name = f"t{i}"
        argv = _cli("teacher", *common, "--name", name, "--teacher-seed", str(i))
        log_path = logs / f"teacher-{name}.log"
        children.append(Child(f"teacher-{name}", argv, log_path, optional=True, role="teacher"))
    if cfg.view:
        outputs = ["--save", str(cfg.recording)] + ([f"--{cfg.view}"] if cfg.view != "save" else [])
        children.append(
            Child(
                "view",
                _cli("view", *common, *outputs),
                logs / "view.log",
                optional=True,
                role="view",
            )
        )
    children.append(Child("world", _cli("world", *common), logs / "world.log", role="world"))
    return children


class Monitor:
    """Collects robots' and the teacher's telemetry for the live table."""

    def __init__(self, scenario: Scenario) -> None:
        self.keys = Keys(scenario.session)
        self.status: dict[str, Status] = {}
        self.teacher: TeacherStatus | None = None
        self.time = 0.0
        self._lock = threading.Lock()

    def on_sample(self, key: str, payload: bytes) -> None:
        try:
            parsed = self.keys.parse(key)
            env = decode(payload, (Status, TeacherStatus))
        except FlexmlfdError:
            return
        with self._lock:
            self.time = max(self.time, env.time)
            if parsed.kind is KeyKind.STATUS and isinstance(env.body, Status):
                self.status[parsed.owner] = env.body
            elif isinstance(env.body, TeacherStatus):
                self.teacher = env.body

    def table(self, scenario: Scenario):
        with self._lock:
            return progress_table(scenario, self.time, dict(self.status), self.teacher)

    def finished(self, scenario: Scenario) -> bool:
        """A hub reported its evaluation done, or the scenario's time limit is reached
        (where a hub stops by itself: teacher_hub.node.HubRuntime.finished)."""
        with self._lock:
            done = self.teacher is not None and self.teacher.phase == Phase.DONE
            return done or self.time >= scenario.stop.max_sim_time


def run(
    cfg: LaunchConfig,
    stop: threading.Event | None = None,
    started: threading.Event | None = None,
) -> int:
    """Run the whole session; returns a process exit code: 0 when the hub finished (or,
    with teacher none, an attached hub reported its evaluation done), 1 on a failure or
    the timeout, ``128 + signum`` when a signal stopped it (``stop`` from
    protocol.runtime.stop_on_signals), 130 when code set ``stop``. ``started`` is set
    once every child is spawned and the router's port is open."""
    stop = stop or threading.Event()
    sc = cfg.scenario
    check_scenario(sc)  # fail here, naming the field, rather than in a child
    data = sc.data_path
    if cfg.fresh and data.exists():
        shutil.rmtree(data)
    data.mkdir(parents=True, exist_ok=True)
    children = plan_children(cfg)
    started_at = time.monotonic()
    started_wall = time.time()
    tui = cfg.teacher_kind == "tui"
    own_log = data / "logs" / "up.log"
    if tui:
        print(f"flexmlfd up: the teacher UI takes this terminal; the launcher logs to {own_log}")
    elif cfg.teacher_kind == "none" and cfg.report:
        print(
            "flexmlfd up: no teacher hub started; attach one from another terminal "
            f"(from another host add --connect tcp/HOST:PORT of this router):\n"
            f"  {cfg.attach_command}",
            flush=True,
        )
    exit_code = 1
    with _log_to_file(own_log) if tui else contextlib.nullcontext():
        try:
            for child in children:
                child.start()
                log.info("started %s (pid %d), log %s", child.name, child.proc.pid, child.log_path)
                if child.name == "router" and not wait_for_port(
                    sc.network.router_listen, time.monotonic() + 15
                ):
                    raise FlexmlfdError(f"router did not open {sc.network.router_listen}")
            if started is not None:
                started.set()
            try:
                exit_code = _supervise(cfg, children, stop, started_at)
            except TransportError:
                # the launcher's own session failed: when a child died first (a router
                # that could not listen), that death is the cause worth naming
                dead = [c for c in children if c.died()]
                if not dead:
                    raise
                for c in dead:
                    log.error("%s %s; see %s", c.name, c.exit_description(), c.log_path)
                exit_code = 1
        finally:
            _stop_all(children)
            # the address the robots were given (the code's stamp may change meanwhile)
            for pool in {c.env[POOL_ENV] for c in children if c.env and POOL_ENV in c.env}:
                fit_pool.stop(Path(pool))
        summary_file = data / "summary.json"
        if exit_code == 0 and cfg.teacher_kind == "none":
            _wait_for_summary(summary_file, started_wall, stop)
    if not cfg.report:
        return exit_code
    has_summary = summary_file.exists() and summary_file.stat().st_mtime >= started_wall
    if has_summary and exit_code in (0, *_INTERRUPTED):
        print_summary(json.loads(summary_file.read_text()))
    if exit_code == 0:
        where = f"summary: {summary_file}   " if has_summary else ""
        if has_summary:
            where += f"plot: {plot_confidence(data)}   "
        print(f"{where}logs: {data / 'logs'}")
        if cfg.view and cfg.recording.exists():
            print(f"recording: {cfg.recording}   (open it with: rerun {cfg.recording})")
    elif exit_code in _INTERRUPTED:
        how = stopped_by(stop)
        print(
            f"flexmlfd up: stopped by {how} after {time.monotonic() - started_at:.0f} s; "
            f"every process stopped (exit code {exit_code}); logs: {data / 'logs'}"
        )
    return exit_code


#: Exit codes of a run that was stopped rather than failed: by SIGINT, SIGTERM or code.
_INTERRUPTED = (128 + signal.SIGINT, 128 + signal.SIGTERM)


def _wait_for_summary(path: Path, since: float, stop: threading.Event) -> None:
    """Give an attached hub (teacher none) time to write the run's summary into this
    data directory; a hub on another host writes it there instead."""
    deadline = time.monotonic() + SUMMARY_WAIT
    while not (path.exists() and path.stat().st_mtime >= since):
        if time.monotonic() >= deadline or stop.is_set():
            log.info("no summary in %s: the attached hub writes it where it runs", path)
            return
        time.sleep(0.1)  # polling for a file another process writes


@contextlib.contextmanager
def _log_to_file(path: Path):
    """While the teacher UI owns the terminal, the launcher's log records go to ``path``
    instead of the screen (a line written there would garble the UI)."""
    root = logging.getLogger()
    saved = root.handlers[:]
    path.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(path)
    formatter = next((h.formatter for h in saved if h.formatter is not None), None)
    handler.setFormatter(
        formatter or logging.Formatter("%(asctime)s up %(levelname)s: %(message)s")
    )
    root.handlers = [handler]
    try:
        yield
    finally:
        root.handlers = saved
        handler.close()


def _supervise(
    cfg: LaunchConfig, children: list[Child], stop: threading.Event, started: float
) -> int:
    sc = cfg.scenario
    hub = next((c for c in children if c.name == "hub"), None)  # none with teacher none
    monitor = Monitor(sc)
    with ZenohTransport(sc.network_config()) as transport:
        keys = Keys(sc.session)
        transport.subscribe(keys.all_robots("status"), monitor.on_sample)
        transport.subscribe(keys.all_hub_tokens + "/teacher", monitor.on_sample)
        live = None if cfg.teacher_kind == "tui" else _live_display(cfg)
        next_line = 0.0
        gone: set[str] = set()
        try:
            while not stop.is_set():
                failed = _restart_or_fail(cfg.restart, children, stop)
                if failed is not None:
                    return failed
                if hub is None and monitor.finished(sc):
                    log.info("the attached hub's evaluation is done")
                    return 0
                if hub is not None and hub.restart_at is None and not hub.alive():
                    return 0 if hub.proc.returncode == 0 else 1
                for c in children:
                    if c.optional and c.proc is not None and not c.alive() and c.name not in gone:
                        gone.add(c.name)
                        log.warning(
                            "%s exited with code %s (the run goes on); see %s",
                            c.name,
                            c.proc.returncode,
                            c.log_path,
                        )
                dead = [
                    c
                    for c in children
                    if c is not hub and not c.optional and c.restart_at is None and not c.alive()
                ]
                if dead:
                    for c in dead:
                        log.error("%s %s; see %s", c.name, c.exit_description(), c.log_path)
                    return 1
                if cfg.timeout and time.monotonic() - started > cfg.timeout:
                    log.error("wall-clock timeout of %.0f s reached", cfg.timeout)
                    return 1
                if live is not None:
                    live.update(monitor.table(sc))
                elif time.monotonic() >= next_line:
                    next_line = time.monotonic() + 10
                    _log_progress(monitor)
                stop.wait(0.25)
            log.info("stopped by %s: stopping all processes", stopped_by(stop))
            return interrupted_exit_code(stop)
        finally:
            if live is not None:
                live.stop()


def _restart_or_fail(
    policy: RestartPolicy, children: list[Child], stop: threading.Event
) -> int | None:
    """Schedule the restart of children that died unexpectedly and start those that are
    due; 1 if one died that the policy does not (or no longer) restart, else None."""
    now = time.monotonic()
    for c in children:
        if c.optional or stop.is_set():
            continue
        if c.restart_at is None and c.died():
            if not policy.restarts(c):
                why = (
                    f"after {c.restarts} restart(s) (--max-restarts {policy.max_restarts})"
                    if c.role in policy.roles
                    else f"(role {c.role!r} is not restarted; see --restart)"
                )
                log.error(
                    "%s %s: giving up %s; see %s", c.name, c.exit_description(), why, c.log_path
                )
                return 1
            delay = policy.delay(c.restarts + 1)
            c.restart_at = now + delay
            log.warning(
                "%s %s; restarting it in %.1f s (restart %d of at most %d); see %s",
                c.name,
                c.exit_description(),
                delay,
                c.restarts + 1,
                policy.max_restarts,
                c.log_path,
            )
        if c.restart_at is not None and now >= c.restart_at:
            c.restarts += 1
            c.restart_at = None
            c.start(note=f"restart {c.restarts}: the previous process {c.exit_description()}")
            log.warning("restarted %s (pid %d), restart %d", c.name, c.proc.pid, c.restarts)
    return None


def _live_display(cfg: LaunchConfig):
    if not (cfg.live and sys.stdout.isatty()):
        return None
    from rich.live import Live

    live = Live(refresh_per_second=4, transient=False)
    live.start()
    return live


def _log_progress(monitor: Monitor) -> None:
    parts = [
        f"{rid}: {s.mode} demos={s.n_demos} corr={s.n_corrections} clean={s.clean_episodes}"
        f"{' LEARNED' if s.learned else ''}"
        for rid, s in sorted(monitor.status.items())
    ]
    log.info("t=%.0fs %s", monitor.time, " | ".join(parts) or "waiting for robots")


def _stop_all(children: list[Child], grace: float = 8.0) -> None:
    """SIGINT everyone (they close their sessions), then SIGKILL stragglers."""
    for child in reversed(children):
        if child.alive():
            child.proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + grace
    for child in children:
        if child.proc is None:
            continue
        try:
            child.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop in time; killing it", child.name)
            child.proc.kill()
            child.proc.wait()
