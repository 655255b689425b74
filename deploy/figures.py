"""Plots of a run, from the hub's decision log (``decisions.jsonl`` beside the summary)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display is needed or wanted
import matplotlib.pyplot as plt

from protocol.errors import ConfigError

REASON_STYLE = {
    "confident": ("tab:green", "acted on its own"),
    "low_confidence": ("tab:orange", "asked: low confidence"),
    "far_from_data": ("tab:red", "asked: far from data"),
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
    """The same scenarios taught by several teachers (one ``flexmlfd experiment`` output
    directory each, by label): demonstrations + corrections per robot and learning time,
    mean ± sd, bars grouped by scenario. Only scenarios every run has are drawn."""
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
        for i, (label, rows) in enumerate(reports.items()):
            xs = [j + (i - (len(reports) - 1) / 2) * width for j in range(len(scenarios))]
            means, sds = zip(*(stat(rows[s]) for s in scenarios), strict=True)
            drawn = [m if m is not None else 0.0 for m in means]
            bars = ax.bar(xs, drawn, width, yerr=[sd or 0.0 for sd in sds], capsize=3, label=label)
            for bar, m, s in zip(bars, means, scenarios, strict=True):
                done = f"{rows[s]['completed']}/{rows[s]['trials']}"
                ax.annotate(
                    "not run" if m is None else done,
                    (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                    ha="center", va="bottom", fontsize=7,
                )  # fmt: skip
        ax.set_xticks(range(len(scenarios)), scenarios)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        "The same scenarios and seeds, taught by different teachers (labels: trials completed)"
    )
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _sum_stat(row: dict[str, Any], *names: str) -> tuple[float | None, float | None]:
    """Mean and sd of a sum of per-robot figures (sd: as if independent)."""
    stats = [row[n] for n in names]
    if any(s["mean"] is None for s in stats):
        return None, None
    return sum(s["mean"] for s in stats), sum(s["sd"] ** 2 for s in stats) ** 0.5


if __name__ == "__main__":  # python -m deploy.figures OUT.png LABEL=DIR ...
    import sys

    target, *pairs = sys.argv[1:]
    print(plot_teachers(dict(p.split("=", 1) for p in pairs), target))
