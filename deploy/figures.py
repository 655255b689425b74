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
