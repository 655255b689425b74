"""Plots of a run, from the hub's decision log (``decisions.jsonl`` beside the summary)."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display is needed or wanted
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from protocol.errors import ConfigError

REASON_STYLE = {
    "confident": ("tab:green", "acted on its own"),
    "low_confidence": ("tab:orange", "asked: low confidence"),
    "far_from_data": ("tab:red", "asked: far from data"),
    "doubted_label": ("tab:brown", "asked: a doubted label could change it"),
    "no_data": ("tab:gray", "asked: no data"),
    "nothing_new": ("tab:purple", "asked: a send with nothing new"),
}


def read_decisions(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise ConfigError("decisions", f"no decision log at {path}")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def plot_confidence(data_dir: str | Path, out: str | Path | None = None) -> Path:
    """Confidence of every decision against its boundary's threshold, per robot, with
    the demonstrations and corrections that changed the policy."""
    data_dir = Path(data_dir)
    rows = read_decisions(data_dir / "decisions.jsonl")
    by_robot: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        by_robot[row["robot"]].append(row)
    robots = sorted(by_robot)
    fig, axes = plt.subplots(
        len(robots), 1, figsize=(10, 3.2 * len(robots)), sharex=True, squeeze=False
    )
    for ax, rid in zip(axes[:, 0], robots, strict=True):
        status = [r for r in by_robot[rid] if r["kind"] == "status" and r["policy_size"] > 0]
        for reason, (colour, label) in REASON_STYLE.items():
            pts = [r for r in status if r["reason"] == reason]
            if pts:
                ax.scatter(
                    [r["t"] for r in pts],
                    [r["confidence"] for r in pts],
                    s=9,
                    color=colour,
                    label=label,
                    zorder=3,
                )
        ax.step(
            [r["t"] for r in status],
            [r["confidence_threshold"] for r in status],
            where="post",
            color="black",
            lw=1,
            label="threshold of the boundary",
        )
        for kind, marker, colour in (("request", "v", "tab:blue"), ("correction", "x", "purple")):
            ts = [r["t"] for r in by_robot[rid] if r["kind"] == kind]
            if ts:
                ax.scatter(
                    ts,
                    [1.04] * len(ts),
                    marker=marker,
                    color=colour,
                    s=30,
                    label=f"{'demonstration' if kind == 'request' else kind} ({len(ts)})",
                    clip_on=False,
                    zorder=4,
                )
        learned = next((r["t"] for r in status if r["learned"]), None)
        if learned is not None:
            ax.axvline(learned, color="tab:green", ls="--", lw=1, label="learned")
        ax.set_ylim(0, 1.08)
        ax.set_ylabel(f"robot {rid}\nconfidence")
        ax.legend(loc="lower right", fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("simulation time (s)")
    fig.suptitle("Confidence of each decision vs the threshold of its decision boundary")
    fig.tight_layout()
    out = Path(out) if out else data_dir / "confidence.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_teachers(runs: dict[str, Path], out: str | Path) -> Path:
    """:func:`teachers_figure`, saved to ``out``."""
    return save(teachers_figure(runs), out)


def teachers_figure(runs: dict[str, Path]) -> Figure:
    """The same scenarios taught by several teachers (one ``flexmlfd experiment`` output
    directory each, by label): demonstrations + corrections per robot and learning time,
    mean ± sd, bars grouped by scenario. Only scenarios every run has are drawn; a teacher
    with no measured value for one gets no bar there but a "no data" label."""
    reports = {}
    for label, path in runs.items():
        f = Path(path) / "results.json"
        if not f.is_file():
            raise ConfigError("runs", f"no results.json in {path}")
        reports[label] = {r["scenario"]: r for r in json.loads(f.read_text())["rows"]}
    scenarios = [s for s in next(iter(reports.values())) if all(s in r for r in reports.values())]
    if not scenarios:
        raise ConfigError("runs", "the runs have no scenario in common")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.8 / len(reports)

    def taught(r: dict[str, Any]) -> tuple[float | None, float | None]:
        return _sum_stat(r, "demonstrations", "corrections")

    def learning(r: dict[str, Any]) -> tuple[float | None, float | None]:
        return r["learning_time"]["mean"], r["learning_time"]["sd"]

    panels = (("demonstrations + corrections per robot", taught), ("learning time (s)", learning))
    for ax, (title, stat) in zip(axes, panels, strict=True):
        tops: list[float] = []
        for i, (label, rows) in enumerate(reports.items()):
            xs = [j + (i - (len(reports) - 1) / 2) * width for j in range(len(scenarios))]
            means, sds = zip(*(stat(rows[s]) for s in scenarios), strict=True)
            heights = [m if m is not None else math.nan for m in means]  # nan: no bar
            ax.bar(xs, heights, width, yerr=[sd or 0.0 for sd in sds], capsize=3, label=label)
            for x, m, sd, s in zip(xs, means, sds, scenarios, strict=True):
                done = f"{rows[s]['completed']}/{rows[s]['trials']}"
                tops.append(0.0 if m is None else m + (sd or 0.0))
                ax.annotate(
                    f"no data ({done})" if m is None else done,
                    (x, tops[-1]), ha="center", va="bottom", fontsize=7,
                )  # fmt: skip
        _from_zero(ax, max(tops, default=0.0))
        ax.set_xticks(range(len(scenarios)), scenarios)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        "The same scenarios and seeds, run by different teachers or learners "
        "(labels: trials completed)"
    )
    fig.tight_layout()
    return fig


EXPERIMENT_PANELS = (
    ("demonstrations + corrections per robot", ("demonstrations", "corrections")),
    ("coordination messages per robot per eval episode", ("coordination_messages",)),
    ("learning time (s)", ("learning_time",)),
)


def experiment_figure(rows: list[dict[str, Any]]) -> Figure:
    """One ``flexmlfd experiment``'s scenarios side by side, mean ± sd per panel, each bar
    labelled with its trials completed. A scenario with no measured value gets no bar but
    a "no data" label (an empty bar would read as a measured zero), and an axis whose
    values are all zero still runs from 0 to 1."""
    names = [r["scenario"] for r in rows]
    fig, axes = plt.subplots(1, len(EXPERIMENT_PANELS), figsize=(13, 4))
    for ax, (title, keys) in zip(axes, EXPERIMENT_PANELS, strict=True):
        top = [0.0] * len(rows)
        measured = [all(r[k]["mean"] is not None for k in keys) for r in rows]
        drawn = [i for i, ok in enumerate(measured) if ok]
        for key in keys:
            means = [rows[i][key]["mean"] for i in drawn]
            sds = [rows[i][key]["sd"] or 0.0 for i in drawn]
            ax.bar(drawn, means, yerr=sds, bottom=[top[i] for i in drawn], capsize=3, label=key)
            for i, m, sd in zip(drawn, means, sds, strict=True):
                top[i] += m + (sd if key == keys[-1] else 0.0)
        for i, r in enumerate(rows):
            done = f"{r['completed']}/{r['trials']}"
            ax.annotate(
                done if measured[i] else f"no data ({done})",
                (i, top[i]), ha="center", va="bottom", fontsize=7,
            )  # fmt: skip
        ax.set_xticks(range(len(rows)), names, rotation=30, ha="right")
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
        _from_zero(ax, max(top, default=0.0))
        if len(keys) > 1:
            ax.legend(fontsize=8)
    fig.suptitle("per scenario, mean ± sd (labels: trials completed)", fontsize=10)
    fig.tight_layout()
    return fig


def fleet_progress(decisions: Path) -> tuple[list[tuple[float, int]], list[tuple[float, int]]]:
    """From a trial's ``decisions.jsonl``: (sim time, robots that count as learned) at
    each change, and (sim time, labels stored so far: answers and corrections)."""
    learned: dict[str, bool] = {}
    robots_learned: list[tuple[float, int]] = [(0.0, 0)]
    labels: list[tuple[float, int]] = [(0.0, 0)]
    for row in read_decisions(decisions):
        if row["kind"] == "status" and learned.get(row["robot"]) != row["learned"]:
            learned[row["robot"]] = row["learned"]
            robots_learned.append((row["t"], sum(learned.values())))
        elif row["kind"] in ("request", "correction"):
            labels.append((row["t"], labels[-1][1] + 1))
    return robots_learned, labels


def progress_figure(runs: dict[str, Path]) -> Figure:
    """Several study cells (a folder of ``seed-*`` trial directories each, by label), one
    line per trial: robots learned against simulated time, and labels stored."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (label, cell) in enumerate(runs.items()):
        trials = sorted(Path(cell).glob("seed-*/decisions.jsonl"))
        if not trials:
            raise ConfigError("runs", f"no seed-*/decisions.jsonl in {cell}")
        for j, path in enumerate(trials):
            for ax, series in zip(axes, fleet_progress(path), strict=True):
                ax.step(
                    *zip(*series, strict=True),
                    where="post",
                    color=colours[k % len(colours)],
                    alpha=0.85,
                    label=label if j == 0 else None,
                )
    for ax, title in zip(
        axes, ("robots learned", "labels stored (answers + corrections)"), strict=True
    ):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("simulated time (s)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Fleet progress, one line per trial")
    fig.tight_layout()
    return fig


def save(fig: Figure, out: str | Path) -> Path:
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _from_zero(ax, highest: float) -> None:
    """Counts and times are never negative: the axis starts at 0, with room for the
    labels above the highest bar, and 0..1 when everything is 0."""
    ax.set_ylim(0.0, highest * 1.12 if highest > 0 else 1.0)


def _sum_stat(row: dict[str, Any], *names: str) -> tuple[float | None, float | None]:
    """Mean and sd of a sum of per-robot figures (sd: as if independent)."""
    stats = [row[n] for n in names]
    if any(s["mean"] is None for s in stats):
        return None, None
    return sum(s["mean"] for s in stats), sum(s["sd"] ** 2 for s in stats) ** 0.5


if __name__ == "__main__":  # python -m deploy.figures [--progress] OUT.png LABEL=DIR ...
    import sys

    args = sys.argv[1:]
    progress = args[:1] == ["--progress"]
    target, *pairs = args[1:] if progress else args
    runs = dict(p.split("=", 1) for p in pairs)
    print(save(progress_figure(runs), target) if progress else plot_teachers(runs, target))
