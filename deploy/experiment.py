"""``flexmlfd experiment``: each scenario for N trials with different seeds, over the real
distributed processes (one ``flexmlfd up`` per trial, faster than real time), with a
progress bar; writes results.json, results.md and PNG plots.

Reported per scenario (mean ± sd over trials, per robot): requested demonstrations and
corrections to learn, learning time, coordination messages (shared-state updates and
communication actions) per evaluation episode of the learned policies, and their
autonomous accuracy against the oracle on those fresh episodes.
"""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import psutil
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from protocol.errors import ConfigError
from protocol.scenario import load_scenario
from teacher_hub.seats import MAX_TEACHERS


@dataclass(frozen=True)
class ExperimentConfig:
    scenarios: tuple[str, ...]
    trials: int = 10
    speed: float = 20.0
    first_seed: int = 1
    out_dir: str = "results/experiment"
    trial_timeout: float = 900.0
    teacher_model: str = ""  # fast or human; "": each scenario's own
    mistake_rate: float | None = None  # None: the teacher model's own
    answer_withdrawn: bool = False  # the scripted teacher answers withdrawn requests (late)
    teachers: int = 1  # scripted teachers per trial: the hub's own and teachers - 1 attached

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise ConfigError("scenarios", "name at least one scenario file")
        for path in self.scenarios:
            load_scenario(path, mistake_rate=self.mistake_rate)  # a bad file or rate fails here
        if self.trials < 1:
            raise ConfigError("trials", f"must be >= 1, got {self.trials}")
        if not 0 < self.speed <= 1000:
            raise ConfigError("speed", f"must be in (0, 1000], got {self.speed}")
        if self.trial_timeout <= 0:
            raise ConfigError("trial_timeout", f"must be > 0, got {self.trial_timeout}")
        if not 1 <= self.teachers <= MAX_TEACHERS:
            raise ConfigError("teachers", f"must be 1..{MAX_TEACHERS}, got {self.teachers}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_trial(
    scenario: str,
    seed: int,
    out: Path,
    cfg: ExperimentConfig,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """One `flexmlfd up` run; returns its summary (with ``ok`` False if it failed). When
    ``stop`` is set the run is interrupted (SIGINT: `up` stops its processes and writes
    what it has), and the caller should not count it as a trial."""
    name = Path(scenario).stem
    session = f"exp-{name}-{seed}"
    argv = [
        sys.executable,
        "-m",
        "deploy.cli",
        "up",
        scenario,
        "--speed",
        str(cfg.speed),
        "--seed",
        str(seed),
        "--session",
        session,
        "--data-dir",
        str(out),
        "--router-endpoint",
        f"tcp/127.0.0.1:{_free_port()}",
        "--no-live",
        "--timeout",
        str(cfg.trial_timeout),
    ]
    if cfg.teacher_model:
        argv += ["--teacher-model", cfg.teacher_model]
    if cfg.mistake_rate is not None:
        argv += ["--mistake-rate", str(cfg.mistake_rate)]
    if cfg.answer_withdrawn:
        argv.append("--answer-withdrawn")
    if cfg.teachers > 1:
        argv += ["--teachers", str(cfg.teachers)]
    out.parent.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    with out.with_name(f"{out.name}-up.log").open("wb") as log:  # `up` clears ``out``
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        peak = TreeMemory(proc.pid)
        interrupted = False
        while proc.poll() is None:
            if stop is not None and stop.is_set() and not interrupted:
                proc.send_signal(signal.SIGINT)
                interrupted = True
            peak.sample()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=MEMORY_SAMPLE_PERIOD)
    summary_file = out / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    resources = {"wall_s": time.monotonic() - started, **peak.report()}
    ok = proc.returncode == 0 and summary.get("phase") == "done"
    return {"seed": seed, "ok": ok, **summary, "resources": resources}


MEMORY_SAMPLE_PERIOD = 1.0  # wall seconds


class TreeMemory:
    """Peak resident memory of a run: `up` and every process it started, sampled."""

    def __init__(self, pid: int) -> None:
        self._root = psutil.Process(pid)
        self.peak_rss = 0
        self.peak_processes = 0
        self.peak_robot_rss = 0

    def sample(self) -> None:
        try:
            procs = [self._root, *self._root.children(recursive=True)]
        except psutil.Error:
            return
        total, robot = 0, 0
        for p in procs:
            try:
                rss = p.memory_info().rss
                total += rss
                if "robot" in p.cmdline()[3:5]:  # python -m deploy.cli robot ...
                    robot = max(robot, rss)
            except psutil.Error:  # it ended meanwhile
                continue
        self.peak_rss = max(self.peak_rss, total)
        self.peak_processes = max(self.peak_processes, len(procs))
        self.peak_robot_rss = max(self.peak_robot_rss, robot)

    def report(self) -> dict[str, float]:
        mb = 1024 * 1024
        return {
            "peak_rss_mb": self.peak_rss / mb,
            "peak_processes": self.peak_processes,
            "peak_robot_rss_mb": self.peak_robot_rss / mb,
        }


COORDINATION = ("shared", "comm")


REASONS = ("no_data", "far_from_data", "low_confidence", "doubted_label", "nothing_new")


def _per_robot(trials: list[dict[str, Any]], metric) -> list[float]:
    return [metric(r) for t in trials if t["ok"] for r in t["robots"].values()]


def _mean_sd(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "sd": None, "n": 0}
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return {"mean": statistics.fmean(values), "sd": sd, "n": len(values)}


def aggregate(name: str, trials: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [t for t in trials if t["ok"]]

    def coordination(r: dict[str, Any]) -> float:
        per = r.get("eval_messages_per_episode", {})
        return sum(per.get(k, 0.0) for k in COORDINATION)

    def accuracy(r: dict[str, Any]) -> float:
        return r["autonomous"]["evaluating"]["accuracy"] or 0.0

    return {
        "scenario": name,
        "trials": len(trials),
        "completed": len(ok),
        "seeds": [t["seed"] for t in trials],
        "demonstrations": _mean_sd(_per_robot(trials, lambda r: r["demonstrations"])),
        "corrections": _mean_sd(_per_robot(trials, lambda r: r["corrections"])),
        "learning_time": _mean_sd([t["learning_time"] for t in ok if t["learning_time"]]),
        "coordination_messages": _mean_sd(_per_robot(trials, coordination)),
        "eval_accuracy": _mean_sd(_per_robot(trials, accuracy)),
        # wrong labels the scripted teacher gave on purpose, per robot (its mistake_rate),
        # and those the robots stored (the others reached a request no longer open)
        "wrong_labels": _mean_sd(
            [t["teacher"].get("wrong_labels", 0) / max(1, len(t["robots"])) for t in ok]
        ),
        "wrong_labels_stored": _mean_sd(
            _per_robot(trials, lambda r: r.get("wrong_labels_stored", 0))
        ),
        # of the stored ones, those the teacher saw the robot act on and relabelled
        "wrong_labels_repaired": _mean_sd(
            _per_robot(trials, lambda r: r.get("wrong_labels_repaired", 0))
        ),
        # requests opened although the robot's 3 nearest stored labels agreed there
        "hovering_requests": _mean_sd(_per_robot(trials, lambda r: r.get("hovering_requests", 0))),
        "hovering_max": max(
            (r.get("hovering_requests", 0) for t in trials for r in t.get("robots", {}).values()),
            default=0,
        ),
        # requests the robot withdrew (it became confident first), and of those the ones
        # its teacher still answered (late answers, stored and not executed)
        "withdrawn_requests": _mean_sd(
            _per_robot(trials, lambda r: r.get("withdrawn_requests", 0))
        ),
        "late_answers": _mean_sd(_per_robot(trials, lambda r: r.get("late_answers", 0))),
        # where the requests go: per robot, by the robot's reason for asking, and how
        # many of the answers named the action the robot had proposed
        "requests_by_reason": _by_reason(trials, "requests_by_reason"),
        "answered_as_proposed": _by_reason(trials, "answered_as_proposed"),
    }


def _by_reason(trials: list[dict[str, Any]], field: str) -> dict[str, dict[str, float | None]]:
    reasons = sorted({k for t in trials if t["ok"] for r in t["robots"].values()
                      for k in r.get(field, {})})  # fmt: skip
    return {k: _mean_sd(_per_robot(trials, lambda r, k=k: r.get(field, {}).get(k, 0)))
            for k in reasons}  # fmt: skip


def _fmt(stat: dict[str, Any], digits: int = 1, pct: bool = False) -> str:
    if stat["mean"] is None:
        return "—"
    k = 100 if pct else 1
    return f"{k * stat['mean']:.{digits}f} ± {k * stat['sd']:.{digits}f}"


def markdown(rows: list[dict[str, Any]], cfg: ExperimentConfig, command: str) -> str:
    lines = [
        f"Command: `{command}`",
        "",
        f"Speed factor {cfg.speed:g}; seeds {cfg.first_seed}..{cfg.first_seed + cfg.trials - 1}"
        " (one per trial, the same for every scenario); teacher model"
        f" {cfg.teacher_model or 'as in each scenario'}"
        + (f", mistake rate {cfg.mistake_rate:g}" if cfg.mistake_rate is not None else "")
        + (", answering withdrawn requests" if cfg.answer_withdrawn else "")
        + ". Per robot, mean ± sd over the"
        " completed trials.",
        "",
        "| scenario | completed | requested demos | corrections | learning time (s) |"
        " coordination msgs / eval episode | eval accuracy (%) | wrong labels given |"
        " wrong labels stored (repaired) | hovering requests (max) |"
        " withdrawn requests (answered late) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['completed']}/{r['trials']} | {_fmt(r['demonstrations'])}"
            f" | {_fmt(r['corrections'])} | {_fmt(r['learning_time'], 0)}"
            f" | {_fmt(r['coordination_messages'])} | {_fmt(r['eval_accuracy'], 1, pct=True)}"
            f" | {_fmt(r['wrong_labels'])} | {_fmt(r['wrong_labels_stored'])}"
            f" ({_fmt(r['wrong_labels_repaired'])})"
            f" | {_fmt(r['hovering_requests'])} ({r['hovering_max']})"
            f" | {_fmt(r['withdrawn_requests'])} ({_fmt(r['late_answers'])}) |"
        )
    lines += [
        "",
        "Where the requests go, per robot: requests by the robot's reason for asking, and"
        " in brackets the answers that named the action the robot had proposed (it was"
        " right, but unsure).",
        "",
        "| scenario | " + " | ".join(REASONS) + " |",
        "|---|" + "---|" * len(REASONS),
    ]
    for r in rows:
        cells = []
        for reason in REASONS:
            asked = r["requests_by_reason"].get(reason)
            same = r["answered_as_proposed"].get(reason)
            if asked is None or asked["mean"] is None:
                cells.append("—")
                continue
            cells.append(
                f"{asked['mean']:.1f} ({same['mean']:.1f})" if same and same["mean"] is not None
                else f"{asked['mean']:.1f}"
            )  # fmt: skip
        lines.append(f"| {r['scenario']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], out: Path) -> Path:
    """results.png beside results.md (deploy.figures.experiment_figure)."""
    from deploy.figures import experiment_figure, save

    return save(experiment_figure(rows), out / "results.png")


def run(cfg: ExperimentConfig, stop: threading.Event | None = None, command: str = "") -> dict:
    stop = stop or threading.Event()
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[dict[str, Any]]] = {}
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns) as progress:
        task = progress.add_task("trials", total=len(cfg.scenarios) * cfg.trials)
        for scenario in cfg.scenarios:
            name = Path(scenario).stem
            results[name] = []
            for k in range(cfg.trials):
                if stop.is_set():
                    break
                seed = cfg.first_seed + k
                progress.update(task, description=f"{name} seed {seed}")
                trial = run_trial(scenario, seed, out / name / f"seed-{seed}", cfg, stop)
                if stop.is_set():  # interrupted: not a trial that failed
                    break
                results[name].append(trial)
                progress.advance(task)
            if stop.is_set():
                break
    results = {name: trials for name, trials in results.items() if trials}
    rows = [aggregate(name, trials) for name, trials in results.items()]
    report = {
        "config": {
            "scenarios": list(cfg.scenarios),
            "trials": cfg.trials,
            "speed": cfg.speed,
            "first_seed": cfg.first_seed,
        },
        "command": command,
        "rows": rows,
        "trials": results,
    }
    (out / "results.json").write_text(json.dumps(report, indent=2))
    (out / "results.md").write_text(markdown(rows, cfg, command))
    if rows:
        plot(rows, out)
    return report
