"""``flexmlfd scale``: the scalability study of docs/method.md §10 (beacon homing), over real
processes: for each number of robots N and each learning mode, several trials of
``flexmlfd up`` (every robot its own OS process), then tables and plots of each metric
against N, one line per mode; and a comparison of the teacher's selection functions at
one N.

A trial's scenario is the base scenario file with its (single) robot template repeated
N times (``count``), the learning mode applied, and the beacons' "at" radius widened so
that m = ceil(N/3) robots fit at one beacon (see ``variant``). Each variant is written
beside the trial's data directory, so every trial can be rerun by hand.
"""

from __future__ import annotations

import json
import math
import statistics
import threading
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from deploy.experiment import ExperimentConfig, run_trial
from protocol.errors import ConfigError
from protocol.scenario import SELECTIONS, scenario_from_dict

MODES = ("synchronous", "offset", "common")
METRICS = (  # (key, label) of each per-trial figure, in table and plot order
    ("demos_total", "demonstrations (total)"),
    ("demos_per_robot", "demonstrations per robot"),
    ("learning_time", "learning time (sim s)"),
    ("busy_share", "teacher busy share"),
    ("wait_mean", "request wait, mean (s)"),
    ("wait_p95", "request wait, p95 (s)"),
    ("queue_mean", "simultaneous requests, mean"),
    ("queue_max", "simultaneous requests, max"),
    ("idle_per_robot", "robot idle (waiting) time (s)"),
    ("return_on_effort", "return on effort (correct autonomous actions per teacher-second)"),
    ("eval_success", "eval episodes solved (share)"),
    ("wall_s", "wall time (s)"),
    ("peak_rss_mb", "peak memory, all processes (MB)"),
)


@dataclass(frozen=True)
class ScaleConfig:
    scenario: str
    robots: tuple[int, ...] = (1, 3, 5, 7)
    modes: tuple[str, ...] = MODES
    trials: int = 2
    selections: tuple[str, ...] = ()  # compared at selection_robots in selection_modes
    selection_robots: int = 7
    selection_modes: tuple[str, ...] = ("synchronous",)
    speed: float = 5.0
    first_seed: int = 1
    out_dir: str = "results/scale"
    trial_timeout: float = 1800.0
    max_sim_time: float = 0.0  # > 0: every trial stops there (a fixed teaching budget)
    # (mode, scenario file): that mode's cells start from this file instead of ``scenario``
    # (e.g. the common policy's own learner and stop settings, beacon3-common.toml)
    mode_scenarios: tuple[tuple[str, str], ...] = ()
    teachers: int = 1  # scripted teachers per trial (flexmlfd up --teachers)
    teacher_model: str = ""  # fast or human for every trial; "": the scenario's own

    def __post_init__(self) -> None:
        for mode, _ in self.mode_scenarios:
            if mode not in MODES:
                raise ConfigError("mode_scenarios", f"unknown mode {mode!r}; known: {MODES}")
        for mode in (*self.modes, *self.selection_modes):
            if mode not in MODES:
                raise ConfigError("modes", f"unknown {mode!r}; known: {', '.join(MODES)}")
            if len(self.base(mode).get("robots", [])) != 1:
                raise ConfigError(
                    "scenario", f"{self.scenario_of(mode)} needs exactly one [[robots]] entry"
                )
        if not self.robots or any(n < 1 for n in self.robots):
            raise ConfigError("robots", f"must be numbers >= 1, got {self.robots}")
        for name in self.selections:
            if name not in SELECTIONS:
                raise ConfigError("selections", f"unknown {name!r}; known: {SELECTIONS}")
        if self.trials < 1:
            raise ConfigError("trials", f"must be >= 1, got {self.trials}")
        for n in set(self.robots) | {self.selection_robots}:
            for mode in {*self.modes, *self.selection_modes}:  # every variant must be valid
                scenario_from_dict(variant(self.base(mode), n, mode, ""))

    def scenario_of(self, mode: str) -> str:
        return dict(self.mode_scenarios).get(mode, self.scenario)

    def base(self, mode: str) -> dict[str, Any]:
        return _load(self.scenario_of(mode))


def _load(path: str) -> dict[str, Any]:
    try:
        return tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError("scenario", f"{path}: {exc}") from None


def at_distance_for(n: int, base: float = 450.0) -> float:
    """The beacons' "at" radius for N robots: wide enough for m = ceil(N/3) robots of
    radius 100 mm to stand at one beacon (about 190 mm * sqrt(m); measured: 30 robots
    need 600 mm), never below the base scenario's."""
    m = math.ceil(n / 3)
    return max(base, round(190.0 * math.sqrt(m)))


def variant(
    base: dict[str, Any], n: int, mode: str, selection: str, max_sim_time: float = 0.0
) -> dict[str, Any]:
    """The base scenario with N robots in the given learning mode (and selection)."""
    data = json.loads(json.dumps(base))  # a deep copy of plain TOML data
    if max_sim_time > 0:
        data.setdefault("stop", {})["max_sim_time"] = max_sim_time
    template = data["robots"][0]
    template["count"] = n
    params = data.setdefault("world", {}).setdefault("params", {})
    params["at_distance"] = at_distance_for(n, float(params.get("at_distance", 450.0)))
    learning = data.setdefault("learning", {})
    learning["start"] = "offset" if mode == "offset" else "together"
    params["join_on_first_action"] = mode == "offset"
    if mode == "common":
        template["group"] = "fleet"
    else:
        template.pop("group", None)
    if selection:
        data.setdefault("teacher", {})["selection"] = selection
    return data


def trial_metrics(summary: dict[str, Any]) -> dict[str, float | None]:
    robots = list(summary.get("robots", {}).values())
    teacher = summary.get("teacher", {})
    demos = [r["demonstrations"] + r["corrections"] for r in robots]
    outcomes = summary.get("eval_outcomes", {})
    judged = outcomes.get("success", 0) + outcomes.get("timeout", 0)
    return {
        "demos_total": float(sum(demos)) if robots else None,
        "demos_per_robot": statistics.fmean(demos) if robots else None,
        "learning_time": summary.get("learning_time"),
        "busy_share": teacher.get("busy_share"),
        "wait_mean": teacher.get("wait_mean"),
        "wait_p95": teacher.get("wait_p95"),
        "queue_mean": teacher.get("queue_mean"),
        "queue_max": teacher.get("queue_max"),
        "idle_per_robot": statistics.fmean(r.get("waiting_time", 0.0) for r in robots)
        if robots
        else None,
        "return_on_effort": _return_on_effort(summary.get("teachers", {})),
        "eval_success": outcomes.get("success", 0) / judged if judged else None,
        "wall_s": summary.get("resources", {}).get("wall_s"),
        "peak_rss_mb": summary.get("resources", {}).get("peak_rss_mb"),
    }


def _return_on_effort(teachers: dict[str, dict[str, Any]]) -> float | None:
    """The fleet's: its correct autonomous actions per second any teacher was busy (each
    teacher's return, docs/protocol.md, weighted by its busy time)."""
    busy = sum(t.get("busy_time") or 0.0 for t in teachers.values())
    earned = sum(
        (t.get("return_on_effort") or 0.0) * (t.get("busy_time") or 0.0) for t in teachers.values()
    )
    return earned / busy if busy > 0 else None


def _mean_sd(values: list[float]) -> dict[str, float | None]:
    values = [v for v in values if v is not None]
    if not values:
        return {"mean": None, "sd": None, "n": 0}
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return {"mean": statistics.fmean(values), "sd": sd, "n": len(values)}


def aggregate(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Figures over every trial that produced a summary (learned or stopped by the
    budget: the teacher's load in a fixed time is a result too); ``completed`` counts
    the trials whose robots all learned and were evaluated."""
    ran = [t for t in trials if t.get("robots")]
    row: dict[str, Any] = {"trials": len(trials), "completed": sum(t["ok"] for t in trials)}
    for key, _ in METRICS:
        row[key] = _mean_sd([t["metrics"][key] for t in ran])
    row["learned_robots"] = _mean_sd(
        [float(sum(r["learned"] for r in t["robots"].values())) for t in ran]
    )
    return row


def _fmt(stat: dict[str, Any]) -> str:
    if stat["mean"] is None:
        return "—"
    digits = 2 if abs(stat["mean"]) < 10 else 0
    return f"{stat['mean']:.{digits}f} ± {stat['sd']:.{digits}f}"


def markdown(rows: list[dict[str, Any]], command: str, cfg: ScaleConfig) -> str:
    head = ["N", "mode", "selection", "completed", "robots learned"]
    head += [label for _, label in METRICS]
    lines = [
        f"Command: `{command}`",
        "",
        f"Speed factor {cfg.speed:g}; seeds from {cfg.first_seed}; mean ± sd over the trials"
        " (completed: every robot learned and the evaluation ran)"
        + (f"; each trial stopped at {cfg.max_sim_time:g} sim s" if cfg.max_sim_time else "")
        + ". Every robot is its own OS process.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in rows:
        cells = [str(r["n"]), r["mode"], r["selection"], f"{r['completed']}/{r['trials']}"]
        cells.append(_fmt(r["learned_robots"]))
        cells += [_fmt(r[key]) for key, _ in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], out: Path, default_selection: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    by_mode = [r for r in rows if r["selection"] == default_selection]
    grid = -(-len(METRICS) // 4)  # rows of four panels
    fig, axes = plt.subplots(grid, 4, figsize=(17, 3.4 * grid))
    for ax in axes.flat[len(METRICS) :]:
        ax.set_visible(False)
    for ax, (key, label) in zip(axes.flat, METRICS, strict=False):
        for mode in MODES:
            pts = sorted(
                (r["n"], r[key])
                for r in by_mode
                if r["mode"] == mode and r[key]["mean"] is not None
            )
            if pts:
                ax.errorbar(
                    [n for n, _ in pts],
                    [s["mean"] for _, s in pts],
                    yerr=[s["sd"] for _, s in pts],
                    marker="o",
                    capsize=3,
                    label=mode,
                )
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("robots N")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "scale.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    for mode in MODES:
        compared = [r for r in rows if r["mode"] == mode and r["n"] == rows[0]["sel_n"]]
        if len({r["selection"] for r in compared}) > 1:
            name = "selection.png" if mode == "synchronous" else f"selection-{mode}.png"
            paths.append(_selection_figure(compared, mode, out / name))
    return paths


def _selection_figure(compared: list[dict[str, Any]], mode: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    wanted = (
        *("demos_total", "learning_time", "wait_mean", "wait_p95", "idle_per_robot"),
        *("busy_share", "return_on_effort"),
    )
    # a fixed budget ends every trial before learning does: no learning-time panel
    keys = [k for k in wanted if any(r[k]["mean"] is not None for r in compared)]
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.8))
    names = [r["selection"] for r in compared]
    for ax, key in zip(axes, keys, strict=True):
        ax.bar(
            names,
            [r[key]["mean"] or 0.0 for r in compared],
            yerr=[r[key]["sd"] or 0.0 for r in compared],
            capsize=3,
        )
        ax.set_title(dict(METRICS)[key], fontsize=10)
        ax.tick_params(axis="x", rotation=30)
    fig.suptitle(f"selection functions, N = {compared[0]['sel_n']}, {mode}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _default_selection(cfg: ScaleConfig) -> str:
    return cfg.base("synchronous").get("teacher", {}).get("selection", "random")


def plan_cells(cfg: ScaleConfig) -> list[tuple[int, str, str]]:
    """The (robots, mode, selection) cells in run order: every N in every mode with the
    scenario's selection, then the compared functions at ``selection_robots`` in each
    selection mode, beside that mode's baseline."""
    default = _default_selection(cfg)
    cells = [(n, mode, default) for n in cfg.robots for mode in cfg.modes]
    for mode in cfg.selection_modes if cfg.selections else ():
        for selection in (default, *cfg.selections):
            if (cfg.selection_robots, mode, selection) not in cells:
                cells.append((cfg.selection_robots, mode, selection))
    return cells


def run(cfg: ScaleConfig, stop: threading.Event | None = None, command: str = "") -> dict:
    stop = stop or threading.Event()
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    default_selection = _default_selection(cfg)
    cells = plan_cells(cfg)
    exp = ExperimentConfig(
        scenarios=(cfg.scenario,),
        speed=cfg.speed,
        trial_timeout=cfg.trial_timeout,
        teachers=cfg.teachers,
        teacher_model=cfg.teacher_model,
    )
    results: list[dict[str, Any]] = []
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, TimeElapsedColumn()) as progress:
        task = progress.add_task("trials", total=len(cells) * cfg.trials)
        for n, mode, selection in cells:
            trials = []
            for k in range(cfg.trials):
                if stop.is_set():
                    break
                seed = cfg.first_seed + k
                progress.update(task, description=f"N={n} {mode} {selection} seed {seed}")
                cell = out / f"n{n}-{mode}-{selection}"
                where = cell / f"seed-{seed}"  # the run's data directory, which up clears
                cell.mkdir(parents=True, exist_ok=True)
                path = cell / f"scenario-seed-{seed}.toml"
                scenario = variant(cfg.base(mode), n, mode, selection, cfg.max_sim_time)
                path.write_text(tomli_w.dumps(scenario))
                trial = run_trial(str(path), seed, where, exp, stop)
                if stop.is_set():  # interrupted: not a trial that failed
                    break
                trial["metrics"] = trial_metrics(trial)
                trials.append(trial)
                progress.advance(task)
            if trials:
                row = {"n": n, "mode": mode, "selection": selection, "sel_n": cfg.selection_robots}
                results.append({**row, **aggregate(trials), "runs": trials})
                report = _report(cfg, command, results)
                (out / "results.json").write_text(json.dumps(report, indent=2))
            if stop.is_set():
                break
    rows = [{k: v for k, v in r.items() if k != "runs"} for r in results]
    (out / "results.md").write_text(markdown(rows, command, cfg))
    if rows:
        plot(rows, out, default_selection)
    return _report(cfg, command, results)


def _report(cfg: ScaleConfig, command: str, results: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "config": {
            "scenario": cfg.scenario,
            "robots": list(cfg.robots),
            "modes": list(cfg.modes),
            "trials": cfg.trials,
            "selections": list(cfg.selections),
            "selection_robots": cfg.selection_robots,
            "speed": cfg.speed,
            "first_seed": cfg.first_seed,
            "max_sim_time": cfg.max_sim_time,
            "mode_scenarios": dict(cfg.mode_scenarios),
        },
        "command": command,
        "rows": results,
    }
