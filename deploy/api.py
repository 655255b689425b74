"""Teach a fleet from Python (a notebook, a script): start a session, teach it, read the
result and the demonstrations. docs/api.md walks through it.

A :class:`Session` is ``flexmlfd up`` run from a background thread of this process
(deploy.launcher: router, world and robots as child processes, supervised and stopped
the same way). Who teaches:

- ``"scripted"``: the scenario's scripted teacher, in the launcher's hub process;
- a function: the hub runs in this process, on a thread of its own with its own zenoh
  session (teacher_hub.node.run), and asks the function about each request
  (teacher_hub.function); the launcher starts no hub (teacher ``none``);
- ``"none"``: nobody here; attach a hub yourself (:attr:`Session.attach_command`).

Children are spawned with fork+exec by the launcher before any zenoh session of this
process is opened; the hub's session is opened after the launcher has started them.
Every session is closed by :meth:`Session.close` (also at interpreter exit).
"""

from __future__ import annotations

import atexit
import dataclasses
import json
import os
import threading
import time
from pathlib import Path
from typing import Any

from deploy import launcher
from deploy.cli import ENV_DATA_DIR, ENV_ROUTER
from deploy.export import table
from protocol.errors import ConfigError, FlexmlfdError
from protocol.scenario import Scenario, load_scenario
from teacher_hub import node
from teacher_hub.function import TeacherFunctionError, TeachFunction, TeachRequest

__all__ = [
    "RunFailedError",
    "Session",
    "TeachRequest",
    "TeacherFunctionError",
    "WaitTimeout",
    "start",
]

#: Wall seconds :func:`start` waits for the launcher to have spawned every process.
START_TIMEOUT = 60.0


class RunFailedError(FlexmlfdError):
    """The run ended without the hub finishing: a process died, or the wall-clock
    timeout of :func:`start` was reached."""


class WaitTimeout(FlexmlfdError, TimeoutError):
    """:meth:`Session.wait` gave up; the session goes on."""


class Session:
    """A running session: its fleet, its teacher and, once it is over, its result.

    Made by :func:`start`; use it as a context manager, or call :meth:`close`.

    Attributes
    ----------
    scenario : Scenario
        The scenario with the overrides applied (``scenario.data_path`` holds the
        robots' stores, the logs and the summary).
    teacher : str
        ``"scripted"``, ``"function"`` or ``"none"``.
    """

    def __init__(
        self,
        scenario: Scenario,
        child_args: list[str],
        teacher: str | TeachFunction,
        timeout: float,
        fresh: bool,
    ) -> None:
        self.scenario = scenario
        self.teacher = teacher if isinstance(teacher, str) else node.FUNCTION_TEACHER
        self._answer = None if isinstance(teacher, str) else teacher
        self._launch = launcher.LaunchConfig(
            scenario,
            child_args,
            fresh=fresh,
            live=False,
            timeout=timeout,
            teacher="scripted" if self.teacher == "scripted" else "none",
            report=False,
        )
        self._stop = threading.Event()
        self._started = threading.Event()
        self._exit_code: int | None = None
        self._errors: list[BaseException] = []
        self._summary: dict[str, Any] | None = None
        self._fleet = threading.Thread(target=self._run_fleet, name="flexmlfd-fleet", daemon=True)
        self._hub: threading.Thread | None = None
        atexit.register(self.close)

    @property
    def attach_command(self) -> str:
        """The command that attaches a teacher UI to this session from a terminal."""
        return self._launch.attach_command

    @property
    def running(self) -> bool:
        """Whether the session's processes are still running."""
        return self._fleet.is_alive()

    @property
    def summary(self) -> dict[str, Any] | None:
        """The run's result (the hub's summary.json, docs/protocol.md) once :meth:`wait`
        returned, else None."""
        return self._summary

    def _start(self) -> None:
        self._fleet.start()
        deadline = time.monotonic() + START_TIMEOUT
        while not self._started.wait(0.1):
            if not self._fleet.is_alive():
                self._raise_errors()
                raise RunFailedError(f"the fleet did not start; see {self._logs}")
            if time.monotonic() >= deadline:
                self.close()
                raise RunFailedError(f"the fleet did not start in {START_TIMEOUT:.0f} s")
        if self._answer is not None:
            cfg = node.HubConfig(
                self.scenario,
                self.scenario.network_config(),
                teacher=node.FUNCTION_TEACHER,
                answer=self._answer,
            )
            self._hub = threading.Thread(
                target=self._run_hub, args=(cfg,), name="flexmlfd-hub", daemon=True
            )
            self._hub.start()

    def _run_fleet(self) -> None:
        try:
            self._exit_code = launcher.run(self._launch, self._stop, self._started)
        except BaseException as exc:  # re-raised in the caller's thread by wait()
            self._errors.append(exc)

    def _run_hub(self, cfg: node.HubConfig) -> None:
        try:
            node.run(cfg, self._stop)
        except BaseException as exc:  # the teacher failed: stop the fleet, report in wait()
            self._errors.append(exc)
            self._stop.set()

    @property
    def _logs(self) -> Path:
        return self.scenario.data_path / "logs"

    def _raise_errors(self) -> None:
        if self._errors:
            raise self._errors[0]

    def wait(self, timeout: float | None = None) -> dict[str, Any]:
        """Wait until the run is over: every robot learned and the hub evaluated
        ``stop.eval_episodes`` episodes (or the scenario's ``stop.max_sim_time`` came).

        Parameters
        ----------
        timeout : float, optional
            Wall seconds to wait at most; None waits as long as it takes.

        Returns
        -------
        dict
            The summary (also :attr:`summary`): ``phase`` is ``"done"`` when the
            evaluation finished; per robot under ``robots``, ``learned_at`` and
            ``autonomous`` accuracies; the teacher's load under ``teacher``.

        Raises
        ------
        WaitTimeout
            ``timeout`` passed first; the session goes on (wait again, or close it).
        TeacherFunctionError
            The teacher function raised or named an action the robot does not have.
        RunFailedError
            A process died or the run's wall-clock timeout was reached.
        """
        self._fleet.join(timeout)
        if self._fleet.is_alive():
            raise WaitTimeout(f"the session {self.scenario.session!r} is still running")
        self.close()
        self._raise_errors()
        if self._exit_code != 0:
            raise RunFailedError(
                f"the run ended with exit code {self._exit_code}; see {self._logs}"
            )
        summary_file = self.scenario.data_path / "summary.json"
        self._summary = json.loads(summary_file.read_text())
        return self._summary

    def demonstrations(self, robots: tuple[str, ...] = (), active: bool = False):
        """The robots' stored demonstrations as a ``pyarrow.Table`` (deploy/export.py).

        Parameters
        ----------
        robots : tuple of str, optional
            Robot ids; all of the scenario's by default.
        active : bool, optional
            Leave out forgotten demonstrations.

        Returns
        -------
        pyarrow.Table
            One row per demonstration: ``robot``, ``seq``, ``demo_id``, ``kind``,
            ``action``, ``teacher``, ``episode``, ``sim_time``, ``wall_time``,
            ``edited``, then one column per state feature. ``.to_pandas()`` or
            ``.to_pylist()`` converts it.
        """
        return table(self.scenario, robots or self.scenario.robot_ids, active)

    def close(self) -> None:
        """Stop every process of the session and close the hub's zenoh session; waits
        until they are gone. Idempotent."""
        self._stop.set()
        for thread in (self._hub, self._fleet):
            if thread is not None and thread.is_alive():
                thread.join()
        atexit.unregister(self.close)

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def start(
    scenario: str | Path,
    *,
    teacher: str | TeachFunction = "scripted",
    speed: float | None = None,
    seed: int | None = None,
    data_dir: str | Path | None = None,
    session: str | None = None,
    router_endpoint: str | None = None,
    timeout: float = 0.0,
    fresh: bool = True,
) -> Session:
    """Start a session from a scenario file: router, world and robots, and the teacher.

    Parameters
    ----------
    scenario : str or Path
        A scenario file (docs/scenarios.md).
    teacher : {"scripted", "none"} or callable, optional
        ``"scripted"`` (default): the scenario's scripted teacher. A callable: it gets
        a :class:`TeachRequest` for each request and returns an action name, or None
        to leave the request (teacher_hub/function.py). ``"none"``: no teacher; attach
        one with :attr:`Session.attach_command`.
    speed, seed : optional
        The scenario's speed factor and random seed.
    data_dir : str or Path, optional
        Where the stores, logs and summary go (default: ``$FLEXMLFD_DATA_DIR``, else the
        scenario's, e.g. runs/task1).
    session : str, optional
        Session name: the key namespace and the default data directory's name.
    router_endpoint : str, optional
        Where the run's router listens, e.g. ``tcp/127.0.0.1:7448`` (default:
        ``$FLEXMLFD_ROUTER``, else the scenario's ``network.router_listen``).
    timeout : float, optional
        Wall seconds after which the run is stopped as failed (0: none).
    fresh : bool, optional
        Remove an earlier run's data directory first (False resumes from it).

    Returns
    -------
    Session
        Running; :meth:`Session.wait` waits for the result.

    Raises
    ------
    ConfigError
        A bad scenario field or argument (the message names it).
    RunFailedError
        The processes did not start.
    """
    if isinstance(teacher, str) and teacher not in ("scripted", "none"):
        raise ConfigError("teacher", f"must be 'scripted', 'none' or a function, got {teacher!r}")
    path = Path(scenario).resolve()
    data_dir = data_dir or os.environ.get(ENV_DATA_DIR) or None
    router_endpoint = router_endpoint or os.environ.get(ENV_ROUTER) or None
    sc = load_scenario(
        path, speed=speed, seed=seed, session=session, data_dir=str(data_dir) if data_dir else None
    )
    if router_endpoint:
        sc = dataclasses.replace(
            sc, network=dataclasses.replace(sc.network, router_listen=router_endpoint)
        )
    data = sc.data_path.resolve()
    sc = dataclasses.replace(sc, data_dir=str(data))  # children may run elsewhere than here
    child_args = [str(path), "--session", sc.session, "--speed", str(sc.speed)]
    child_args += ["--seed", str(sc.seed), "--data-dir", str(data)]
    child_args += ["--router-endpoint", sc.network.router_listen]
    run = Session(sc, child_args, teacher, timeout, fresh)
    run._start()
    return run
