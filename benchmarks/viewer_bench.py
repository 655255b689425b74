"""Throughput of the viewer bridge: does it keep up with a session's full traffic?

1. In process: the cost of ``ViewerBridge.handle`` per message type (decode and log to
   an .rrd file), on real message payloads.
2. End to end: a ``flexmlfd view`` process listens on loopback and saves an .rrd; a probe
   zenoh session publishes a session-like mix (the proportions of a recorded Task 1 run:
   per simulated second about 20 observations, 20 clock ticks, 10 world snapshots,
   3 statuses, 2 actions, 2 action-done, 2 teacher statuses and a request: 60 messages,
   20 kB) at a fixed rate for a few seconds, then a marker message on a fresh key. The
   bridge handles samples in arrival order, so the time until it logs the marker ("first
   message on ...") is how far behind it is. A rate is *sustained* when that lag stays
   under 0.25 s. Last, a burst as fast as the probe can publish gives the bridge's
   maximum processing rate.

Run ``python benchmarks/viewer_bench.py`` (``--quick`` for shorter runs). Prints tables
and writes benchmarks/results/viewer.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import rerun as rr
from rich.console import Console
from rich.table import Table

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from deploy.viewer import ViewerBridge  # noqa: E402
from protocol.keys import Keys  # noqa: E402
from protocol.messages import (  # noqa: E402
    ActionCommand,
    ActionDone,
    Clock,
    Message,
    Observation,
    Request,
    Status,
    TeacherStatus,
    WorldSnapshot,
    decode,
    encode,
)
from protocol.scenario import load_scenario  # noqa: E402
from protocol.session import SessionConfig  # noqa: E402
from protocol.transport import ZenohTransport  # noqa: E402
from world_sim.tasks.ballsort.world import BallSortParams, BallSortWorld  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "viewer.json"
SCENARIO = REPO / "world_sim/tasks/ballsort/scenarios/task1.toml"
LAG_OK = 0.25  # seconds: the bridge kept up
MSGS_PER_SIM_SECOND = 60  # of the mix below; a session at speed s sends about 60 s msg/s


def status(rid: str, n: int) -> Status:
    return Status(
        "autonomous",
        ("R", "G", "B"),
        (201.5, 44.2, 39.8),
        "SortLeft",
        "SortLeft",
        n,
        8,
        "confident",
        0.93,
        0.7,
        4.2,
        18.0,
        3,
        8,
        0,
        12,
        2,
        False,
        {"status": n, "act": n, "request": 12, "ack": 8},
        0,
    )


class Mix:
    """One simulated second of a Task 1 session per 10 ticks, as (key, payload) pairs."""

    def __init__(self, session: str) -> None:
        self.keys = Keys(session)
        self.world = BallSortWorld(BallSortParams(seed=1), ("A", "B"))
        for _ in range(90):  # balls on the ramps
            self.world.step()
        self.seq = 0
        self.tick = 0

    def _msg(self, key: str, body: Message, sender: str, t: float) -> tuple[str, bytes]:
        self.seq += 1
        return key, encode(body, sender, self.seq, t)

    def next_tick(self) -> list[tuple[str, bytes]]:
        """0.1 s of simulated time: six messages on average."""
        k, i = self.keys, self.tick
        self.tick += 1
        t = i * 0.1
        w = self.world
        for _ in range(6):
            w.step()
        out = [
            self._msg(k.clock, Clock(20.0, 1, 0), "world", t),
            self._msg(k.clock, Clock(20.0, 1, 0), "world", t + 0.05),
            self._msg(k.obs("A"), Observation(w.observe("A"), 1), "world", t),
            self._msg(k.obs("B"), Observation(w.observe("B"), 1), "world", t),
            self._msg(k.snapshot, WorldSnapshot("ballsort", 1, w.snapshot()), "world", t),
        ]
        phase = i % 10
        if phase in (0, 3, 6):
            rid = "A" if phase != 3 else "B"
            out.append(self._msg(k.status(rid), status(rid, i), rid, t))
        if phase in (1, 6):
            rid = "A" if phase == 1 else "B"
            act = ActionCommand("SortLeft", i, "autonomous", i)
            done = ActionDone("SortLeft", i, "autonomous", True, "", t, True)
            out.append(self._msg(k.act(rid), act, rid, t))
            out.append(self._msg(k.act_done(rid), done, "world", t))
        if phase in (2, 7):
            teacher = TeacherStatus("scripted", "A", ("B",), 0.3, 5, 0, "learning")
            out.append(self._msg(k.teacher("hub"), teacher, "hub", t))
        if phase == 4:
            req = Request(i, True, "low_confidence", ("R",), (1.0,), ("Wait",), "Wait", 0.4, t)
            out.append(self._msg(k.request("B"), req, "B", t))
        return out

    def take(self, n: int) -> list[tuple[str, bytes]]:
        """The next ``n`` messages (made before a timed run, so the probe only publishes)."""
        out: list[tuple[str, bytes]] = []
        while len(out) < n:
            out.extend(self.next_tick())
        return out


# -- 1. in process ---------------------------------------------------------------------------


def in_process(n: int) -> list[dict[str, Any]]:
    sc = load_scenario(SCENARIO, session="bench")
    mix = Mix("bench")
    by_type: dict[str, list[tuple[str, bytes]]] = {}
    while min((len(v) for v in by_type.values()), default=0) < n or len(by_type) < 8:
        for key, payload in mix.next_tick():
            by_type.setdefault(decode(payload).body.TYPE, []).append((key, payload))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        rec = rr.RecordingStream("flexmlfd-bench", recording_id="bench")
        rec.save(str(Path(tmp) / "bench.rrd"))
        bridge = ViewerBridge(sc, rec)
        for kind, samples in sorted(by_type.items()):
            samples = samples[:n]
            t0 = time.perf_counter()
            for key, payload in samples:
                bridge.handle(key, payload)
            dt = time.perf_counter() - t0
            size = sum(len(p) for _, p in samples) / len(samples)
            rows.append(
                {
                    "type": kind,
                    "n": len(samples),
                    "us_per_msg": dt / len(samples) * 1e6,
                    "bytes": size,
                }
            )
        rec.flush()
        rec.disconnect()
    return rows


# -- 2. end to end ---------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class BridgeProcess:
    def __init__(self, session: str, endpoint: str, rrd: Path, log: Path) -> None:
        self.log_path = log
        self._log = log.open("wb")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "deploy.cli",
                "view",
                str(SCENARIO),
                "--session",
                session,
                "--listen",
                endpoint,
                "--no-multicast",
                "--save",
                str(rrd),
            ],
            cwd=REPO,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )

    def text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_for(self, needle: str, timeout: float) -> float | None:
        """Monotonic time at which ``needle`` appeared in the log (polled every 2 ms)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if needle in self.text():
                return time.monotonic()
            time.sleep(0.002)
        return None

    def stop(self) -> str:
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=60)
        self._log.close()
        return self.text()


def run_rate(
    probe: ZenohTransport,
    bridge: BridgeProcess,
    mix: Mix,
    rate: float,
    count: int,
    tag: str,
) -> dict[str, Any]:
    """Publish ``count`` messages of the mix at ``rate`` msg/s (0: at once), then a marker."""
    messages = mix.take(count)
    sent = 0
    t0 = time.monotonic()
    for key, payload in messages:
        if rate:
            ahead = t0 + sent / rate - time.monotonic()
            if ahead > 0.002:
                time.sleep(ahead)
        probe.put(key, payload)
        sent += 1
    published = time.monotonic()
    marker = f"M{tag}"
    probe.put(mix.keys.status(marker), encode(status(marker, 1), marker, 1, mix.tick * 0.1))
    seen = bridge.wait_for(f"first message on robot/{marker}/status", timeout=120)
    lag = (seen - published) if seen else float("inf")
    return {
        "target_rate": rate,
        "published": sent + 1,
        "publish_rate": sent / (published - t0),
        "lag_s": lag,
        "processed_rate": (sent + 1) / (seen - t0) if seen else 0.0,
        "kept_up": lag < LAG_OK,
        "equivalent_speed": (sent / (published - t0)) / MSGS_PER_SIM_SECOND,
    }


def end_to_end(rates: list[float], seconds: float, burst: int) -> dict[str, Any]:
    session = f"bench{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "bench.rrd"
        bridge = BridgeProcess(session, endpoint, rrd, Path(tmp) / "view.log")
        try:
            if bridge.wait_for("viewer attached", 60) is None:
                raise SystemExit("the bridge did not start:\n" + bridge.text())
            net = SessionConfig(session=session, connect=(endpoint,), multicast=False)
            with ZenohTransport(net) as probe:
                mix = Mix(session)
                pub = probe.session.declare_publisher(mix.keys.clock)
                deadline = time.monotonic() + 20
                while not pub.matching_status.matching and time.monotonic() < deadline:
                    time.sleep(0.01)
                pub.undeclare()
                runs = [
                    run_rate(probe, bridge, mix, r, int(r * seconds), f"r{i}")
                    for i, r in enumerate(rates)
                ]
                fast = run_rate(probe, bridge, mix, 0, burst, "burst")
            total = sum(r["published"] for r in runs) + fast["published"]
        finally:
            log = bridge.stop()
        found = re.search(r"viewer stopped: (\d+) messages \((\d+) rejected\)", log)
        received = int(found.group(1)) if found else -1
        rejected = int(found.group(2)) if found else -1
        size = rrd.stat().st_size if rrd.exists() else 0
    return {
        "runs": runs,
        "burst": fast,
        "published": total,
        "received": received,
        "rejected": rejected,
        "rrd_bytes": size,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    args = parser.parse_args()
    console = Console(width=160)
    n, seconds, burst = (500, 2.0, 10_000) if args.quick else (3000, 5.0, 30_000)
    rates = [60, 600, 1200, 2400, 3600, 6000, 9000, 12000]
    load_before = os.getloadavg()[0]

    cost = in_process(n)
    table = Table(title="ViewerBridge.handle, in process, logging to an .rrd file")
    for col in ("type", "messages", "bytes", "µs/msg", "max msg/s"):
        table.add_column(col, justify="right")
    for r in cost:
        table.add_row(
            r["type"],
            str(r["n"]),
            f"{r['bytes']:.0f}",
            f"{r['us_per_msg']:.1f}",
            f"{1e6 / r['us_per_msg']:,.0f}",
        )
    console.print(table)

    e2e = end_to_end(rates, seconds, burst)
    table = Table(title="flexmlfd view process fed over zenoh (loopback), session-like mix")
    for col in ("target msg/s", "published msg/s", "≈ session speed", "lag s", "kept up"):
        table.add_column(col, justify="right")
    for r in [*e2e["runs"], e2e["burst"]]:
        table.add_row(
            f"{r['target_rate']:,.0f}" if r["target_rate"] else "burst",
            f"{r['publish_rate']:,.0f}",
            f"x{r['equivalent_speed']:.0f}",
            f"{r['lag_s']:.3f}",
            "yes" if r["kept_up"] else "no",
        )
    console.print(table)
    load_after = os.getloadavg()[0]
    sustained = max((r["publish_rate"] for r in e2e["runs"] if r["kept_up"]), default=0.0)
    console.print(
        f"sustained: {sustained:,.0f} msg/s (lag < {LAG_OK} s); burst processed at "
        f"{e2e['burst']['processed_rate']:,.0f} msg/s; {e2e['received']} of {e2e['published']} "
        f"messages received, {e2e['rejected']} rejected; .rrd {e2e['rrd_bytes'] / 1e6:.1f} MB; "
        f"load average {load_before:.1f} -> {load_after:.1f} on {os.cpu_count()} CPUs"
    )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "machine": {
                    "python": platform.python_version(),
                    "platform": platform.platform(),
                    "cpus": os.cpu_count(),
                    "rerun": rr.__version__,
                    "load_average_before": load_before,
                    "load_average_after": load_after,
                },
                "in_process": cost,
                "end_to_end": e2e,
                "sustained_msg_per_s": sustained,
                "lag_ok_s": LAG_OK,
            },
            indent=2,
        )
    )
    console.print(f"wrote {RESULTS.relative_to(REPO)}")


if __name__ == "__main__":
    main()
