"""``flexmlfd``: one command, one subcommand per process. Each is a thin layer over a
library ``run(config)`` so tests and the launcher call the same code."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from deploy.acl import add_arguments as add_acl_arguments
from deploy.acl import run_cli as acl_cli
from deploy.demos import ACTIONS as DEMO_ACTIONS
from deploy.demos import add_arguments as add_demos_arguments
from protocol.errors import FlexmlfdError
from protocol.keys import Keys
from protocol.runtime import interrupted_exit_code, setup_logging, stop_on_signals, stopped_by
from protocol.scenario import Scenario, load_scenario
from protocol.session import SessionConfig, add_session_arguments, session_from_args

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")

#: The common settings a shell may set once instead of on every command (docs/deploy.md);
#: a flag given on the command line wins.
ENV_ROUTER = "FLEXMLFD_ROUTER"
ENV_DATA_DIR = "FLEXMLFD_DATA_DIR"
ENV_LOG_LEVEL = "FLEXMLFD_LOG_LEVEL"
LOG_LEVEL_HELP = f"DEBUG, INFO (default), WARNING or ERROR (env {ENV_LOG_LEVEL})"


def _env(name: str, default: str | None = None) -> str | None:
    return os.environ.get(name) or default


def log_level(text: str) -> str:
    """An argparse type: a log level by name, any case; anything else is refused."""
    level = text.upper()
    if level not in LOG_LEVELS:
        raise argparse.ArgumentTypeError(f"{text!r} is not one of {', '.join(LOG_LEVELS)}")
    return level


def _scenario_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "scenario", help="scenario file (TOML), e.g. world_sim/tasks/ballsort/scenarios/task1.toml"
    )
    g = p.add_argument_group("scenario overrides (the launcher passes the same to every process)")
    g.add_argument(
        "--session",
        dest="scenario_session",
        default=None,
        help="session name: key namespace and data directory",
    )
    g.add_argument("--speed", type=float, default=None, help="simulation speed factor")
    g.add_argument("--seed", type=int, default=None, help="random seed")
    g.add_argument(
        "--data-dir",
        default=_env(ENV_DATA_DIR),
        help=f"where databases, logs and the summary go (env {ENV_DATA_DIR})",
    )
    g.add_argument(
        "--router-endpoint",
        default=_env(ENV_ROUTER),
        help=f"endpoint of the run's router (the scenario's network.router_listen; env "
        f"{ENV_ROUTER})",
    )
    g.add_argument(
        "--teacher-model",
        choices=("fast", "human"),
        default=None,
        help="the scripted teacher's model: fast, or human-like (docs/scenarios.md)",
    )
    g.add_argument(
        "--mistake-rate",
        type=float,
        default=None,
        help="the scripted teacher's share of wrong labels (overrides its model's)",
    )
    g.add_argument(
        "--answer-withdrawn",
        action="store_const",
        const=True,
        default=None,
        help="the scripted teacher answers a request withdrawn after it read it (late)",
    )
    g.add_argument(
        "--log-level", default=_env(ENV_LOG_LEVEL, "INFO"), type=log_level, help=LOG_LEVEL_HELP
    )


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    sc = load_scenario(
        args.scenario,
        session=args.scenario_session,
        speed=args.speed,
        seed=args.seed,
        data_dir=args.data_dir,
        teacher_model=args.teacher_model,
        mistake_rate=args.mistake_rate,
        answer_withdrawn=args.answer_withdrawn,
    )
    if args.router_endpoint:
        sc = dataclasses.replace(
            sc, network=dataclasses.replace(sc.network, router_listen=args.router_endpoint)
        )
    return sc


def scenario_override_args(args: argparse.Namespace) -> list[str]:
    """The override flags to pass on to child processes."""
    out = [args.scenario]
    for flag, value in (
        ("--session", args.scenario_session),
        ("--speed", args.speed),
        ("--seed", args.seed),
        ("--data-dir", args.data_dir),
        ("--router-endpoint", args.router_endpoint),
        ("--teacher-model", args.teacher_model),
        ("--mistake-rate", args.mistake_rate),
        ("--log-level", args.log_level),
    ):
        if value is not None:
            out += [flag, str(value)]
    if args.answer_withdrawn:
        out.append("--answer-withdrawn")
    return out


def _network(args: argparse.Namespace, sc: Scenario) -> SessionConfig:
    return session_from_args(args, sc.network_config())


def cmd_router(args: argparse.Namespace) -> int:
    from protocol.router import RouterConfig, run

    setup_logging("router", args.log_level)
    base = SessionConfig(mode="router", listen=("tcp/0.0.0.0:7447",), multicast=False)
    net = session_from_args(args, base)
    run(RouterConfig(dataclasses.replace(net, mode="router")), stop_on_signals())
    return 0


def cmd_world(args: argparse.Namespace) -> int:
    from world_sim.node import WorldConfig, run

    sc = scenario_from_args(args)
    setup_logging("world", args.log_level)
    run(WorldConfig(sc, _network(args, sc), speed=sc.speed), stop_on_signals())
    return 0


def cmd_robot(args: argparse.Namespace) -> int:
    from robot_agent.node import RobotConfig, run

    sc = scenario_from_args(args)
    setup_logging(f"robot-{args.id}", args.log_level)
    run(RobotConfig(sc, args.id, _network(args, sc), db_path=args.db or ""), stop_on_signals())
    return 0


def _log_to_file(given: str | None, default: Path, args: argparse.Namespace) -> None:
    """The terminal belongs to the UI: the log goes to a file."""
    log_file = Path(given or default)
    log_file.parent.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(
        filename=log_file,
        level=getattr(logging, args.log_level.upper(), logging.INFO),
        format=f"%(asctime)s {log_file.stem} %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )


def cmd_hub(args: argparse.Namespace) -> int:
    from deploy.report import print_summary
    from teacher_hub.node import HubConfig
    from teacher_hub.node import run as run_headless
    from teacher_hub.tui import run_tui

    sc = scenario_from_args(args)
    teacher = args.teacher or ""
    with_ui = (teacher or sc.teacher.kind) == "tui"
    if with_ui:
        _log_to_file(args.log_file, sc.data_path / "logs" / f"hub-{args.id}.log", args)
    else:
        setup_logging(f"hub-{args.id}", args.log_level)
    cfg = HubConfig(
        sc,
        _network(args, sc),
        hub_id=args.id,
        summary_path=args.summary or "",
        exit_when_done=not args.no_exit,
        teacher=teacher,
    )
    summary = (run_tui if with_ui else run_headless)(cfg, stop_on_signals())
    if not args.quiet:
        print_summary(summary)
    return 0


def cmd_teacher(args: argparse.Namespace) -> int:
    from teacher_hub.client import TeacherClientConfig, run
    from teacher_hub.tui import run_attached_tui

    sc = scenario_from_args(args)
    if args.tui:
        _log_to_file(args.log_file, sc.data_path / "logs" / f"teacher-{args.name}.log", args)
    else:
        setup_logging(f"teacher-{args.name}", args.log_level)
    cfg = TeacherClientConfig(sc, _network(args, sc), args.name, seed=args.teacher_seed)
    summary = (run_attached_tui if args.tui else run)(cfg, stop_on_signals())
    print(json.dumps(summary))
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from deploy.launcher import LaunchConfig, RestartPolicy, run

    sc = scenario_from_args(args)
    setup_logging("up", args.log_level)
    cfg = LaunchConfig(
        sc,
        scenario_override_args(args),
        fresh=not args.resume,
        live=not args.no_live,
        timeout=args.timeout,
        view=args.view or "",
        restart=RestartPolicy.parse(args.restart, args.max_restarts, args.restart_backoff),
        teacher=args.teacher or "",
        teachers=args.teachers,
    )
    return run(cfg, stop_on_signals())


def cmd_view(args: argparse.Namespace) -> int:
    from deploy.viewer import ViewerConfig, default_save_path, has_display, run

    sc = scenario_from_args(args)
    setup_logging("view", args.log_level)
    save, spawn = args.save or "", args.spawn
    if not (save or args.serve or spawn or args.rerun_url):
        # no output asked for: the desktop viewer if there is a display, else a file
        spawn = has_display()
        save = "" if spawn else default_save_path(sc)
    cfg = ViewerConfig(
        sc,
        _network(args, sc),
        save=save,
        serve=args.serve,
        spawn=spawn,
        rerun_url=args.rerun_url or "",
        grpc_port=args.grpc_port,
        web_port=args.web_port,
        open_browser=args.open_browser,
        recording_id=args.recording_id or "",
        viewer_id=args.viewer_id,
    )
    run(cfg, stop_on_signals())
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from deploy.experiment import ExperimentConfig, run

    setup_logging("experiment", args.log_level)
    cfg = ExperimentConfig(
        tuple(args.scenarios),
        trials=args.trials,
        speed=args.speed,
        first_seed=args.seed,
        out_dir=args.out,
        trial_timeout=args.trial_timeout,
        teacher_model=args.teacher_model or "",
        mistake_rate=args.mistake_rate,
        answer_withdrawn=bool(args.answer_withdrawn),
        teachers=args.teachers,
    )
    stop = stop_on_signals()
    report = run(cfg, stop, command="flexmlfd " + " ".join(sys.argv[1:]))
    print((Path(cfg.out_dir) / "results.md").read_text())
    failed = sum(r["trials"] - r["completed"] for r in report["rows"])
    print(
        f"results in {cfg.out_dir}/ (results.md, results.json, results.png); "
        f"{failed} trial(s) did not complete"
    )
    return _study_stopped("experiment", stop) if stop.is_set() else 0


def _study_stopped(command: str, stop: threading.Event) -> int:
    """A study stopped before its last trial: say so, and exit as an interrupted run."""
    print(
        f"flexmlfd {command}: stopped by {stopped_by(stop)}; the trials finished before"
        " are reported, the one then running is not"
    )
    return interrupted_exit_code(stop)


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 1,3,5, got {text!r}") from None


def _name_list(text: str) -> tuple[str, ...]:
    return tuple(x for x in text.split(",") if x)


def _mode_file(text: str) -> tuple[str, str]:
    mode, sep, path = text.partition("=")
    if not sep or not mode or not path:
        raise argparse.ArgumentTypeError(f"expected MODE=FILE, got {text!r}")
    return mode, path


def cmd_scale(args: argparse.Namespace) -> int:
    from deploy.scaling import ScaleConfig, run

    setup_logging("scale", args.log_level)
    cfg = ScaleConfig(
        args.scenario,
        robots=args.robots,
        modes=args.modes,
        trials=args.trials,
        selections=args.selections,
        selection_robots=args.selection_robots,
        selection_modes=args.selection_modes,
        speed=args.speed,
        first_seed=args.seed,
        out_dir=args.out,
        trial_timeout=args.trial_timeout,
        max_sim_time=args.max_sim_time,
        mode_scenarios=tuple(args.mode_scenario),
        teachers=args.teachers,
        teacher_model=args.teacher_model or "",
    )
    stop = stop_on_signals()
    report = run(cfg, stop, command="flexmlfd " + " ".join(sys.argv[1:]))
    print((Path(cfg.out_dir) / "results.md").read_text())
    failed = 0 if cfg.max_sim_time else sum(r["trials"] - r["completed"] for r in report["rows"])
    print(f"results in {cfg.out_dir}/ (results.md, results.json, scale.png, selection.png)")
    if stop.is_set():
        return _study_stopped("scale", stop)
    return 1 if failed else 0


def cmd_acl(args: argparse.Namespace) -> int:
    return acl_cli(args)


def cmd_check(args: argparse.Namespace) -> int:
    from deploy.preflight import check_scenario, undeclared_ranges

    sc = scenario_from_args(args)
    check_scenario(sc)
    print(
        f"{args.scenario}: scenario {sc.name!r} OK — robots {', '.join(sc.robot_ids)}, "
        f"world {sc.world.kind}, teacher {sc.teacher.kind} ({sc.teacher.selection})"
    )
    for features, robots in undeclared_ranges(sc).items():
        print(
            f"note: no declared range for {', '.join(features)} (robots {_listed(robots)}):"
            " the distance gate measures them by their spread so far; declare"
            " features.ranges (docs/scenarios.md)"
        )
    return 0


def _listed(ids: list[str], most: int = 4) -> str:
    """``A, B`` or ``r01, r02, r03, r04 and 26 more``."""
    shown = ", ".join(ids[:most])
    return shown if len(ids) <= most else f"{shown} and {len(ids) - most} more"


def cmd_demos(args: argparse.Namespace) -> int:
    from deploy.demos import run

    sc = scenario_from_args(args)
    setup_logging("demos", args.log_level)
    return run(sc, _network(args, sc), args)


def cmd_echo(args: argparse.Namespace) -> int:
    from deploy.traffic import EchoOptions, echo

    sc = scenario_from_args(args)
    setup_logging("echo", args.log_level)
    opts = EchoOptions(
        args.key, args.robot, args.kind, args.json, args.count, args.duration or math.inf
    )
    echo(_network(args, sc), Keys(sc.session), opts, stop_on_signals())
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    from deploy.traffic import list_session

    sc = scenario_from_args(args)
    setup_logging("list", args.log_level)
    stop_on_signals()
    rows = list_session(_network(args, sc), Keys(sc.session), args.listen_for)
    return 0 if rows else 1


def cmd_hz(args: argparse.Namespace) -> int:
    from deploy.traffic import hz

    sc = scenario_from_args(args)
    setup_logging("hz", args.log_level)
    hz(
        _network(args, sc),
        Keys(sc.session),
        args.key,
        stop_on_signals(),
        every=args.every,
        duration=args.duration or math.inf,
    )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from deploy.export import export

    sc = scenario_from_args(args)
    robots = sc.robot_ids if args.robot == "all" else (args.robot,)
    sc.robot(robots[0])  # a ConfigError names an unknown robot
    out = Path(args.out or sc.data_path / f"demonstrations.{args.format}")
    n = export(sc, robots, args.format, out, active=args.active)
    print(f"wrote {n} demonstration(s) of {', '.join(robots)} to {out}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from deploy.figures import plot_confidence

    print(f"wrote {plot_confidence(args.data_dir, args.out)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flexmlfd",
        description="Teach many robots at once by demonstration (CBA over zenoh).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("router", help="run a zenoh router (needed across hosts)")
    add_session_arguments(p)
    p.add_argument(
        "--log-level", default=_env(ENV_LOG_LEVEL, "INFO"), type=log_level, help=LOG_LEVEL_HELP
    )
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("world", help="run the world simulator")
    _scenario_arguments(p)
    add_session_arguments(p, with_session=False)
    p.set_defaults(func=cmd_world)

    p = sub.add_parser("robot", help="run one robot (its own CBA learner)")
    _scenario_arguments(p)
    p.add_argument("--id", required=True, help="robot id from the scenario")
    p.add_argument("--db", default=None, help="demonstration database (default in the data dir)")
    add_session_arguments(p, with_session=False)
    p.set_defaults(func=cmd_robot)

    p = sub.add_parser("hub", help="run the teacher hub")
    _scenario_arguments(p)
    p.add_argument("--id", default="hub", help="hub id")
    p.add_argument("--summary", default=None, help="where to write the session summary (JSON)")
    p.add_argument("--no-exit", action="store_true", help="keep running after the evaluation")
    p.add_argument("--quiet", action="store_true", help="do not print the summary table")
    p.add_argument(
        "--teacher",
        default=None,
        choices=("scripted", "tui", "none"),
        help="who answers: the scenario's scripted oracle, a person at this terminal (tui, "
        "docs/tui.md) or nobody (watch and measure only); default: the scenario's teacher",
    )
    p.add_argument(
        "--log-file",
        default=None,
        help="with --teacher tui: where the log goes (default DATA_DIR/logs/hub-ID.log)",
    )
    add_session_arguments(p, with_session=False)
    p.set_defaults(func=cmd_hub)

    p = sub.add_parser(
        "teacher",
        help="attach a teacher to a session's hub: scripted (fast or human-like) or, with "
        "--tui, a person at this terminal",
    )
    _scenario_arguments(p)
    p.add_argument("--name", required=True, help="the teacher's name, unique in the session")
    p.add_argument(
        "--teacher-seed", type=int, default=0, help="seed of its reaction times and mistakes"
    )
    p.add_argument(
        "--tui",
        action="store_true",
        help="a person teaches through the terminal UI (docs/tui.md) instead of the script",
    )
    p.add_argument(
        "--log-file",
        default=None,
        help="with --tui: where the log goes (default DATA_DIR/logs/teacher-NAME.log)",
    )
    add_session_arguments(p, with_session=False)
    p.set_defaults(func=cmd_teacher)

    p = sub.add_parser("up", help="start a whole run (router, world, robots, hub) and supervise it")
    _scenario_arguments(p)
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the robots' databases from an earlier run of this session",
    )
    p.add_argument("--no-live", action="store_true", help="no live progress table")
    p.add_argument(
        "--teacher",
        default=None,
        choices=("scripted", "tui", "none"),
        help="who answers: the scenario's scripted oracle (a hub child), a person at this "
        "terminal (tui: the hub's UI runs here, the launcher logs to DATA_DIR/logs/up.log) or "
        "nobody started here (none: attach a hub from elsewhere; the run ends when its "
        "evaluation is done); default: the scenario's teacher",
    )
    p.add_argument(
        "--teachers",
        type=int,
        default=1,
        metavar="M",
        help="scripted teachers in all: the hub's own and M-1 attached to it over the network "
        "(flexmlfd teacher, named t2..tM; docs/protocol.md, Teachers)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=0.0,
        help="wall-clock seconds after which the run is stopped (0: none)",
    )
    p.add_argument(
        "--view",
        nargs="?",
        const="save",
        default=None,
        choices=("save", "serve", "spawn"),
        metavar="MODE",
        help="also run the Rerun viewer bridge: save (DATA_DIR/session.rrd, the default), "
        "serve (web viewer, and save) or spawn (desktop viewer, and save)",
    )
    g = p.add_argument_group("supervision (docs/faults.md)")
    g.add_argument(
        "--restart",
        default="robot,hub",
        metavar="ROLES",
        help="comma-separated roles whose processes are restarted when they die "
        "unexpectedly (signal or non-zero exit): robot, world, hub, router, or none "
        "(default: robot,hub)",
    )
    g.add_argument(
        "--max-restarts", type=int, default=3, help="restarts per process before giving up"
    )
    g.add_argument(
        "--restart-backoff",
        type=float,
        default=1.0,
        metavar="SECONDS",
        help="wait before the first restart of a process; doubles each time, at most 30 s",
    )
    p.set_defaults(func=cmd_up)

    p = sub.add_parser("view", help="show a (running) session live in the Rerun viewer")
    _scenario_arguments(p)
    g = p.add_argument_group(
        "rerun output",
        "combinable; default: --spawn with a display, else --save DATA_DIR/session.rrd",
    )
    g.add_argument("--save", default=None, metavar="FILE.rrd", help="write the recording to a file")
    g.add_argument(
        "--serve", action="store_true", help="serve the web viewer (and gRPC) from this process"
    )
    g.add_argument("--spawn", action="store_true", help="start the desktop viewer")
    g.add_argument(
        "--rerun-url",
        default=None,
        metavar="URL",
        help="log to a running viewer or server, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    g.add_argument("--grpc-port", type=int, default=9876, help="gRPC port (--serve, --spawn)")
    g.add_argument("--web-port", type=int, default=9090, help="web viewer port (--serve)")
    g.add_argument("--open-browser", action="store_true", help="open the web viewer (--serve)")
    g.add_argument(
        "--recording-id", default=None, help="Rerun recording id (default flexmlfd-SESSION)"
    )
    g.add_argument(
        "--viewer-id",
        default="",
        help="name of this bridge's presence token, shown by flexmlfd list (default view-PID)",
    )
    add_session_arguments(p, with_session=False)
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("plot", help="plot confidence vs threshold of a finished run")
    p.add_argument("data_dir", help="the run's data directory (holds decisions.jsonl)")
    p.add_argument("--out", default=None, help="PNG to write (default DATA_DIR/confidence.png)")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("experiment", help="run scenarios for N trials and tabulate the results")
    p.add_argument("scenarios", nargs="+", help="scenario files")
    p.add_argument("--trials", type=int, default=10, help="trials per scenario (10)")
    p.add_argument("--speed", type=float, default=20.0, help="simulation speed factor (20)")
    p.add_argument("--seed", type=int, default=1, help="first seed (trial k uses seed + k)")
    p.add_argument("--out", default="results/experiment", help="output directory")
    p.add_argument("--trial-timeout", type=float, default=900.0, help="wall seconds per trial")
    p.add_argument(
        "--teacher-model",
        choices=("fast", "human"),
        default=None,
        help="the scripted teacher's model for every trial (default: each scenario's own)",
    )
    p.add_argument(
        "--mistake-rate",
        type=float,
        default=None,
        help="the scripted teacher's share of wrong labels for every trial",
    )
    p.add_argument(
        "--answer-withdrawn",
        action="store_true",
        help="the scripted teacher answers a request withdrawn after it read it (late)",
    )
    p.add_argument(
        "--teachers", type=int, default=1, metavar="M", help="scripted teachers per trial (up)"
    )
    p.add_argument(
        "--log-level", default=_env(ENV_LOG_LEVEL, "INFO"), type=log_level, help=LOG_LEVEL_HELP
    )
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("check", help="validate a scenario file")
    _scenario_arguments(p)
    p.set_defaults(func=cmd_check)

    p = sub.add_parser(
        "demos", help="a robot's demonstrations: list, show, forget, relabel, check ranges"
    )
    p.add_argument("action", choices=DEMO_ACTIONS, help="what to do (docs/tui.md, Review)")
    _scenario_arguments(p)
    add_demos_arguments(p)
    add_session_arguments(p, with_session=False)
    p.set_defaults(func=cmd_demos)

    p = sub.add_parser("export", help="the demonstrations as a table: Parquet or CSV")
    _scenario_arguments(p)
    p.add_argument("--robot", default="all", help="robot id, or all (default)")
    p.add_argument("--format", choices=("parquet", "csv"), default="parquet")
    p.add_argument("--out", default="", help="file to write (DATA_DIR/demonstrations.FORMAT)")
    p.add_argument("--active", action="store_true", help="leave out forgotten demonstrations")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("echo", help="print a live session's messages, decoded (docs/protocol.md)")
    _scenario_arguments(p)
    p.add_argument("key", nargs="?", default="**", help="key glob under the session (**)")
    p.add_argument("--robot", default="", help="only this robot's keys")
    p.add_argument("--kind", default="", help="only this message type (demo, request, ...)")
    p.add_argument("--json", action="store_true", help="one JSON object a line")
    p.add_argument("--count", type=int, default=0, help="stop after N messages")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S wall seconds")
    add_session_arguments(p, with_session=False)
    p.set_defaults(func=cmd_echo)

    p = sub.add_parser("list", help="who is in a live session: robots, hubs, the world")
    _scenario_arguments(p)
    p.add_argument("--listen-for", type=float, default=2.0, help="wall seconds to listen (2)")
    add_session_arguments(p, with_session=False)
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("hz", help="messages and bytes per second of a live session's keys")
    _scenario_arguments(p)
    p.add_argument("key", help="key glob under the session, e.g. robot/A/obs or robot/*/status")
    p.add_argument("--every", type=float, default=1.0, help="seconds between reports (1)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S wall seconds")
    add_session_arguments(p, with_session=False)
    p.set_defaults(func=cmd_hz)

    p = sub.add_parser("scale", help="the scalability study: metrics against robot count")
    p.add_argument("scenario", help="base scenario (one [[robots]] template), e.g. beacon3")
    p.add_argument("--robots", type=_int_list, default=(1, 3, 5, 7), help="e.g. 1,3,5,7,15,30")
    p.add_argument(
        "--modes",
        type=_name_list,
        default=("synchronous", "offset", "common"),
        help="learning modes (all three)",
    )
    p.add_argument("--trials", type=int, default=2, help="trials per cell (2)")
    p.add_argument("--selections", type=_name_list, default=(), help="compare these f(D)")
    p.add_argument("--selection-robots", type=int, default=7, help="N for the comparison")
    p.add_argument(
        "--selection-modes",
        type=_name_list,
        default=("synchronous",),
        help="learning modes of the comparison (synchronous)",
    )
    p.add_argument("--speed", type=float, default=5.0, help="simulation speed factor (5)")
    p.add_argument("--seed", type=int, default=1, help="first seed (trial k uses seed + k)")
    p.add_argument("--out", default="results/scale", help="output directory")
    p.add_argument("--trial-timeout", type=float, default=1800.0, help="wall seconds per trial")
    p.add_argument(
        "--teachers", type=int, default=1, metavar="M", help="scripted teachers per trial (up)"
    )
    p.add_argument(
        "--teacher-model",
        choices=("fast", "human"),
        default=None,
        help="the scripted teachers' model for every trial (default: the scenario's own)",
    )
    p.add_argument(
        "--mode-scenario",
        type=_mode_file,
        action="append",
        default=[],
        metavar="MODE=FILE",
        help="start that mode's cells from FILE, e.g."
        " common=world_sim/tasks/beacon/scenarios/beacon3-common.toml",
    )
    p.add_argument(
        "--max-sim-time", type=float, default=0.0, help="stop every trial there (a fixed budget)"
    )
    p.add_argument(
        "--log-level", default=_env(ENV_LOG_LEVEL, "INFO"), type=log_level, help=LOG_LEVEL_HELP
    )
    p.set_defaults(func=cmd_scale)

    p = sub.add_parser("acl", help="write TLS + access-control zenoh configs for a fleet")
    add_acl_arguments(p)
    p.set_defaults(func=cmd_acl)
    return parser


def _check_environment(parser: argparse.ArgumentParser) -> None:
    """A bad value in the environment is named as such, not as a flag never given."""
    level = os.environ.get(ENV_LOG_LEVEL)
    if level and level.upper() not in LOG_LEVELS:
        parser.error(f"{ENV_LOG_LEVEL}={level!r} is not one of {', '.join(LOG_LEVELS)}")
    router = os.environ.get(ENV_ROUTER)
    if router and "/" not in router:
        parser.error(f"{ENV_ROUTER}={router!r} is not an endpoint like tcp/127.0.0.1:7447")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    _check_environment(parser)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except FlexmlfdError as exc:
        print(f"flexmlfd {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (| head): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
