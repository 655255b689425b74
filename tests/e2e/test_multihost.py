"""Across hosts: router, world, robots, hub and viewer bridge each in its own network
namespace, joined by veth links to a bridge, so every message crosses a real network
interface (tests/netns.py). Every process is a zenoh client of a router's address on
the LAN (never loopback), multicast off, with the configs of deploy/zenoh/. The session
learns Task 1 to completion and the viewer bridge records it.

Needs root (``ip netns``); it fails, not skips, without it."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from tests.fixtures.netns import Host, Lab
from tests.fixtures.processes import REPO, exit_code, wait_until

pytestmark = pytest.mark.integration

TASK1 = REPO / "world_sim/tasks/ballsort/scenarios/task1.toml"
ZENOH = REPO / "deploy/zenoh"
PORT = 7447  # every lab has its own namespaces: the default port never clashes
FLEXMLFD = Path(sys.executable).parent / "flexmlfd"
RERUN = Path(sys.executable).parent / "rerun"


@pytest.fixture
def lab():
    with Lab() as lab:
        yield lab


class Fleet:
    """Starts flexmlfd processes on the lab's hosts, each a client of a router."""

    def __init__(self, lab: Lab, tmp: Path, session: str) -> None:
        self.lab, self.tmp, self.session = lab, tmp, session
        self.logs = tmp / "logs"
        self.data = tmp / "data"
        self.procs: dict[str, subprocess.Popen] = {}

    def log(self, name: str) -> str:
        path = self.logs / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def tails(self, lines: int = 12) -> str:
        """The end of every process's log: what a failure needs to be understood."""
        return "\n".join(
            f"--- {path.stem}\n" + "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
            for path in sorted(self.logs.glob("*.log"))
        )

    def start(self, name: str, host: Host, *args: str) -> subprocess.Popen:
        proc = host.popen(name, str(FLEXMLFD), *args, log=self.logs / f"{name}.log", cwd=REPO)
        self.procs[name] = proc
        return proc

    def router(self, name: str, host: Host, *, listen: list[str], connect=(), config: Path):
        args = ["router", "--zenoh-config", str(config), "--no-multicast"]
        args += [a for e in listen for a in ("--listen", e)]
        args += [a for e in connect for a in ("--connect", e)]
        proc = self.start(name, host, *args)
        for endpoint in listen:
            addr, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
            assert wait_until(lambda a=addr, p=int(port): host.can_connect(a, p), 30, 0.2), (
                self.log(name)
            )
        return proc

    def client(self, name: str, host: Host, command: str, router: str, *args: str):
        common = ["--session", self.session, "--speed", "20", "--data-dir", str(self.data)]
        net = ["--mode", "client", "--connect", f"tcp/{router}:{PORT}", "--no-multicast"]
        net += ["--zenoh-config", str(ZENOH / "client.json5")]
        return self.start(name, host, command, str(TASK1), *common, *net, *args)


def _assert_task1_learned(summary: dict) -> None:
    assert summary["phase"] == "done", summary
    assert set(summary["robots"]) == {"A", "B"}
    for rid, r in summary["robots"].items():
        assert r["learned"], f"robot {rid} did not learn: {r}"
        assert r["demonstrations"] == r["robot_reported_demos"] > 0, (rid, r)
        assert r["corrections"] == r["robot_reported_corrections"], (rid, r)
        assert r["rejected"] == 0, (rid, r)
        ev = r["autonomous"]["evaluating"]
        assert ev["ok"] + ev["wrong"] >= 10 and ev["accuracy"] >= 0.95, (rid, ev)


def _run_task1(fleet: Fleet, hosts: dict[str, Host], routers: dict[str, str]) -> None:
    """Viewer, robots, hub and world (each on its host, a client of ``routers[name]``);
    the hub finishes the session; the viewer saved it."""
    rrd = fleet.tmp / "session.rrd"
    view = fleet.client("view", hosts["viewer"], "view", routers["view"], "--save", str(rrd))
    assert wait_until(lambda: "viewer attached" in fleet.log("view"), 60), fleet.log("view")
    for rid in ("A", "B"):
        name = f"robot-{rid}"
        fleet.client(name, hosts[name], "robot", routers[name], "--id", rid)
    summary_path = fleet.tmp / "summary.json"
    hub = fleet.client(
        "hub", hosts["hub"], "hub", routers["hub"], "--quiet", "--summary", str(summary_path)
    )
    fleet.client("world", hosts["world"], "world", routers["world"])
    assert wait_until(lambda: "running at speed" in fleet.log("world"), 90), fleet.log("world")
    assert exit_code(hub, 400) == 0, fleet.tails()
    summary = json.loads(summary_path.read_text())
    _assert_task1_learned(summary)
    hub_log = fleet.log("hub")
    assert "robot A online" in hub_log and "robot B online" in hub_log, hub_log

    view.send_signal(signal.SIGINT)  # the bridge closes its recording
    assert exit_code(view, 30) == 0, fleet.log("view")
    assert "Traceback" not in fleet.log("view")
    assert rrd.stat().st_size > 10_000
    res = subprocess.run(
        [str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stdout + res.stderr
    entities = {chunk.entity_path for chunk in RrdReader(rrd).store().stream().to_chunks()}
    assert {"/world/balls", "/robots/A/confidence/value", "/robots/B/state"} <= entities

    # every host sent its traffic over its veth link (there is no other way out)
    for name, host in hosts.items():
        sent = sum(host.tx_bytes().values())
        assert sent > 20_000, f"{name} sent only {sent} bytes on its links"


def test_task1_learns_across_hosts_through_one_router(lab, tmp_path, session_name):
    """Six hosts on one LAN (10.77.0.0/24); the router listens on its LAN address only."""
    lab.lan("lan", "10.77.0")
    router = lab.host("router", "lan")
    hosts = {n: lab.host(n, "lan") for n in ("world", "robot-A", "robot-B", "hub", "viewer")}
    fleet = Fleet(lab, tmp_path, session_name)
    fleet.router(
        "router", router, listen=[f"tcp/{router.ip}:{PORT}"], config=ZENOH / "router.json5"
    )
    assert not hosts["hub"].can_connect("127.0.0.1", PORT), "the router is not on loopback"
    _run_task1(
        fleet, hosts, dict.fromkeys(("view", "robot-A", "robot-B", "hub", "world"), router.ip)
    )
    assert "Traceback" not in fleet.log("router")


def test_task1_learns_across_two_meshed_routers(lab, tmp_path, session_name):
    """Robots and world on the robots' LAN with router 1; hub and viewer on the teacher's
    LAN with router 2; the routers meet on a third LAN. No namespace forwards IP: a robot
    cannot reach the teacher's LAN, so everything between them goes through the mesh."""
    lab.lan("backbone", "10.77.0")
    lab.lan("robots", "10.77.1")
    lab.lan("teacher", "10.77.2")
    r1 = lab.host("router-1", "backbone", "robots")
    r2 = lab.host("router-2", "backbone", "teacher")
    hosts = {n: lab.host(n, "robots") for n in ("world", "robot-A", "robot-B")}
    hosts |= {n: lab.host(n, "teacher") for n in ("hub", "viewer")}
    fleet = Fleet(lab, tmp_path, session_name)
    fleet.router(
        "router-1",
        r1,
        listen=[f"tcp/{r1.addr['robots']}:{PORT}", f"tcp/{r1.addr['backbone']}:{PORT}"],
        config=ZENOH / "mesh/router-1.json5",
    )
    fleet.router(
        "router-2",
        r2,
        listen=[f"tcp/{r2.addr['teacher']}:{PORT}"],
        connect=[f"tcp/{r1.addr['backbone']}:{PORT}"],
        config=ZENOH / "mesh/router-2.json5",
    )
    assert not hosts["robot-A"].can_connect(r2.addr["teacher"], PORT), "LANs are separate"
    routers = {n: r1.addr["robots"] for n in ("world", "robot-A", "robot-B")}
    routers |= {n: r2.addr["teacher"] for n in ("hub", "view")}
    _run_task1(fleet, hosts, routers)
    # both routers carried the session: each sent traffic on the backbone
    for r in (r1, r2):
        assert r.tx_bytes()["eth0"] > 20_000, (r.name, r.tx_bytes())
