"""Smoke test of the messaging and hub benchmarks: each runs in --quick mode as a
subprocess and writes its JSON with every figure present, finite and positive. No timing
is asserted (figures depend on the machine)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.integration


def run_bench(script: str, out: Path, *extra: str) -> dict:
    proc = subprocess.run(
        [sys.executable, f"benchmarks/{script}", "--quick", "--out", str(out), *extra],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "ratio" in proc.stdout  # the table was printed
    return json.loads(out.read_text())


def positive(x: object) -> bool:
    return isinstance(x, int | float) and math.isfinite(x) and x > 0


def test_messaging_bench_quick(tmp_path: Path):
    report = run_bench("messaging_bench.py", tmp_path / "messaging.json")
    assert report["quick"] is True
    assert set(report["kinds"]) == {"request", "demo", "shared"}
    for kind, r in report["kinds"].items():
        assert positive(r["payload_bytes"]), kind
        for path in ("project", "bare", "bare_inbox", "project_until_callback"):
            assert r[path]["n"] > 0, (kind, path)
            for stat in ("p50_us", "p99_us"):
                assert positive(r[path][stat]), (kind, path, stat)
        assert positive(r["ratio_p50"]) and positive(r["ratio_p99"]), kind
        assert set(r["lost"]) == {"bare", "bare_inbox", "project"}
    assert positive(report["worst_ratio_p50"])
    assert report["rejected"] == 0
    assert isinstance(report["pass"], bool)


@pytest.mark.slow
def test_hub_bench_quick(tmp_path: Path):
    report = run_bench("hub_bench.py", tmp_path / "hub.json")
    assert report["quick"] is True
    cases = {(c["robots"], c["think_ms"], c["mode"]) for c in report["cases"]}
    assert cases == {(10, t, m) for t in (0, 20) for m in ("bare", "project")}
    for c in report["cases"]:
        where = (c["robots"], c["think_ms"], c["mode"])
        assert positive(c["requests_per_s"]), where
        assert positive(c["answered_in_window"]), where
        for figure in ("hub_queue_latency", "robot_round_trip"):
            assert positive(c[figure]["p50_us"]) and positive(c[figure]["p99_us"]), where
        assert positive(c["hub_cpu_us_per_request"]), where
        assert c["per_robot_done_min"] > 0, where  # every robot was served
        assert c["hub_rejected"] == 0 and c["robot_rejected"] == 0, where
    assert len(report["comparisons"]) == 2
    for comp in report["comparisons"]:
        for key in ("throughput_ratio", "hub_latency_ratio_p99", "round_trip_ratio_p99"):
            assert positive(comp[key]), (comp["think_ms"], key)


@pytest.mark.slow
def test_scale_bench_quick(tmp_path: Path):
    """Two robot processes, taught by a hub, and two bare ones in beacon homing for a
    few seconds."""
    report = run_bench("scale_bench.py", tmp_path / "scale.json", "--teach")
    assert report["quick"] is True
    runs = {r["kind"]: r for r in report["runs"]}
    assert set(runs) == {"robot", "bare"}
    for kind, r in runs.items():
        assert "error" not in r, (kind, r.get("error"))
        assert r["robots"] == 2 and not r["died"], kind
        assert positive(r["real_time_factor"]), kind
        for k in ("rss_mb_mean", "uss_mb_mean", "pss_mb_mean"):
            assert positive(r["memory"][k]), (kind, k)
        assert positive(r["cpu_share"]["world"]), kind
        assert r["probe_rejected"] == 0, kind
    assert runs["robot"]["demos"]["per_robot"] > 0
    assert runs["robot"]["fit_processes"] == 1, "the two robots share one fit pool"
    assert runs["robot"]["taught"] and not runs["bare"]["taught"]
    with_fit = runs["robot"]["memory_per_robot_with_fitting"]["rss_mb"]
    assert with_fit > runs["robot"]["memory"]["rss_mb_mean"], "the pool's memory is counted"
    bare = runs["bare"]  # a fixed action on every observation after an action: it acts
    assert bare["decisions"] > 0 and bare["robots_acting"] == 2
    assert math.isfinite(bare["latency"]["p50_ms"]) and math.isfinite(bare["met_deadline"])
    assert len(report["comparisons"]) == 1
    assert positive(report["comparisons"][0]["rss_ratio"])
    assert isinstance(report["verdict"]["pass"], bool)


@pytest.mark.slow
def test_decision_bench_quick(tmp_path: Path):
    """The decision cycle in process (30 and 100 demonstrations) and over zenoh (100)."""
    report = run_bench("decision_bench.py", tmp_path / "decision.json")
    assert report["quick"] is True
    assert [r["demos"] for r in report["in_process"]] == [30, 100]
    for r in report["in_process"]:
        for part in ("decide", "agent"):
            assert positive(r[part]["p50_us"]) and positive(r[part]["p99_us"]), (r["demos"], part)
    kinds = sorted(r["kind"] for r in report["over_zenoh"])
    assert kinds == ["bare", "robot"]
    for r in report["over_zenoh"]:
        assert not r["died"] and positive(r["real_time_factor"]), r["kind"]
    bare = next(r for r in report["over_zenoh"] if r["kind"] == "bare")
    assert bare["decisions"] > 0 and math.isfinite(bare["latency"]["p50_ms"])


def test_fit_bench_quick(tmp_path: Path):
    """Two robot processes per fitting mode; the pool is one process for both."""
    report = run_bench("fit_bench.py", tmp_path / "fit.json")
    runs = {r["mode"]: r for r in report["runs"]}
    assert set(runs) == {"process", "pool", "thread"}
    assert runs["pool"]["processes"] == 3, "two robots and their one pool"
    assert runs["process"]["processes"] >= 4, "two robots and a worker each"
    for mode, r in runs.items():
        assert r["fit"]["n"] == 4 and positive(r["fit"]["p50_ms"]), mode
        assert positive(r["rss_mb_per_robot_with_fitting"]), mode
    pool, process = runs["pool"], runs["process"]
    assert pool["rss_mb_per_robot_with_fitting"] < process["rss_mb_per_robot_with_fitting"]
