"""TLS and access control (deploy/acl.py, deploy/zenoh/, docs/deploy.md).

Certificates are made in the test with deploy/zenoh/make-certs.sh (openssl): a CA, a
router certificate whose subjectAltName is the address the clients dial, and one client
certificate per identity of task1 (robot-A, robot-B, hub-hub, world, viewer) plus an
``intruder`` the CA signed but the ACL does not know. The router and client configs
are the ones ``python -m deploy.acl`` writes for the scenario.

Raw zenoh sessions with those configs show, for both ways of identifying a client
(certificate common name, user/password), that unauthorised publications are dropped
(zero delivered to a subscriber) while authorised traffic flows; then the project's own
processes learn Task 1 over TLS with the ACL while an impostor tries to teach a robot.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from deploy.acl import Bundle, Fleet, access_control, fleet_from_scenario, main, write_bundle
from deploy.launcher import wait_for_port
from protocol.errors import ConfigError
from protocol.keys import Keys
from protocol.messages import Demonstration, Request, Status, decode, encode
from tests.fixtures.paths import BALLSORT
from tests.fixtures.processes import REPO, exit_code, free_port, wait_until

TASK1 = REPO / BALLSORT / "task1.toml"
MAKE_CERTS = REPO / "deploy/zenoh/make-certs.sh"
CLIENTS = ("robot-A", "robot-B", "hub-hub", "world", "viewer")


def make_certs(out: Path, *specs: str) -> Path:
    res = subprocess.run(
        ["bash", str(MAKE_CERTS), str(out), *specs], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stdout + res.stderr
    return out


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    specs = ["router=IP:127.0.0.1,DNS:localhost", "router-1=IP:127.0.0.1", "router-2=IP:127.0.0.1"]
    specs.append("router-wrong=DNS:elsewhere.example")  # not the address the clients dial
    return make_certs(out, *specs, *CLIENTS, "intruder")


def _bundle(session: str, certs: Path, identity: str, **kw) -> Bundle:
    routers = kw.pop("routers", ("router",))
    fleet = Fleet(session, ("A", "B"), ("hub",), routers)
    passwords = {}
    if identity == "user":
        passwords = {n: f"pw-{n}" for n in (*fleet.clients, *fleet.routers)}
    return Bundle(fleet, str(certs), identity, passwords, **kw)


def _open(path: Path, *, listen: str = "", connect: str = "") -> zenoh.Session:
    conf = zenoh.Config.from_file(str(path))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(conf)


def _refused(path: Path, endpoint: str, **inserts: object) -> bool:
    """Does a client with config ``path`` (plus ``inserts``) fail to open a session?"""
    conf = zenoh.Config.from_file(str(path))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    for key, value in inserts.items():
        conf.insert_json5(key.replace("__", "/"), json.dumps(value))
    try:
        session = zenoh.open(conf)
    except zenoh.ZError:
        return True
    session.close()
    return False


class Sink:
    """A subscriber on the whole session that records (key, payload)."""

    def __init__(self, session: zenoh.Session, keyexpr: str) -> None:
        self._lock = threading.Lock()
        self.samples: list[tuple[str, bytes]] = []
        self._sub = session.declare_subscriber(keyexpr, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def count(self, marker: bytes) -> int:
        with self._lock:
            return sum(1 for _, p in self.samples if p.startswith(marker))


@contextlib.contextmanager
def secure_network(conf: dict[str, Path], names: tuple[str, ...]) -> Iterator[dict]:
    """A router on a fresh TLS port and one client session per name in ``names``."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    sessions: dict[str, zenoh.Session] = {}
    router = _open(conf["router"], listen=endpoint)
    try:
        for name in names:
            sessions[name] = _open(conf[name], connect=endpoint)
        yield {"endpoint": endpoint, **sessions}
    finally:
        for s in sessions.values():
            s.close()
        router.close()


# -- what may be published by whom ------------------------------------------------------------

#: (identity, key under flexmlfd/<session>/) the router must drop
UNAUTHORISED = [
    ("robot-A", "robot/B/status"),  # another robot's keys
    ("robot-A", "robot/B/act"),
    ("robot-A", "robot/A/demo"),  # teaching itself
    ("robot-A", "robot/B/demo"),  # teaching another robot
    ("robot-A", "robot/A/edit"),  # changing what it was taught
    ("robot-B", "robot/A/edit/ack"),
    ("world", "robot/A/edit"),
    ("robot-A", "robot/A/obs"),  # faking its own sensors
    ("robot-A", "robot/A/act/done"),
    ("robot-A", "world/clock"),
    ("robot-A", "hub/hub/teacher"),
    ("robot-B", "robot/A/ack"),
    ("world", "robot/A/demo"),
    ("world", "robot/A/status"),
    ("hub-hub", "robot/A/status"),
    ("hub-hub", "robot/A/ack"),
    ("hub-hub", "world/clock"),
    ("hub-hub", "other/key"),
]
#: (identity, key) the router must deliver; the last key of each identity is sent last
#: and fences its unauthorised puts (same link, same priority: delivered in order)
AUTHORISED = [
    ("robot-A", "robot/A/act"),
    ("robot-A", "robot/A/request"),
    ("robot-A", "robot/A/ack"),
    ("robot-A", "robot/A/edit/ack"),
    ("robot-A", "robot/A/shared/Holding"),
    ("robot-A", "robot/A/comm/Ask"),
    ("robot-A", "robot/A/status"),
    ("robot-B", "robot/B/status"),
    ("world", "robot/A/obs"),
    ("world", "robot/B/act/done"),
    ("world", "world/snapshot"),
    ("world", "world/clock"),
    ("hub-hub", "robot/A/demo"),  # demonstrations and corrections go on demo
    ("hub-hub", "robot/B/demo"),
    ("hub-hub", "robot/A/edit"),  # forget and relabel
    ("hub-hub", "hub/hub/teacher"),
]
N = 3  # puts per case


def _marker(kind: str, i: int) -> bytes:
    return f"{kind}-{i:03d}|".encode()


def _put_all(net: dict, root: str, cases: list[tuple[str, str]], kind: str) -> list[bytes]:
    markers = []
    for i, (who, key) in enumerate(cases):
        pub = net[who].declare_publisher(f"{root}/{key}")
        # the router tells a known client about the subscriber, so this put is really sent
        assert wait_until(lambda p=pub: p.matching_status.matching, 10), (who, key)
        marker = _marker(kind, i)
        for _ in range(N):
            pub.put(marker + b"x")
        markers.append(marker)
        pub.undeclare()
    return markers


@pytest.mark.parametrize("identity", ["cert", "user"])
def test_acl_drops_unauthorised_publications_and_delivers_authorised_ones(
    tmp_path, certs, session_name, identity
):
    bundle = _bundle(session_name, certs, identity)
    conf = write_bundle(bundle, tmp_path / "conf")
    stranger = "intruder"
    conf[stranger] = _intruder_config(conf, identity)
    root = Keys(session_name).root
    conf["viewer-sink"], conf["intruder-sink"] = conf["viewer"], conf[stranger]
    with secure_network(conf, (*CLIENTS, stranger, "viewer-sink", "intruder-sink")) as net:
        sink = Sink(net["viewer-sink"], f"{root}/**")
        stranger_sink = Sink(net["intruder-sink"], f"{root}/**")
        bad = _put_all(net, root, UNAUTHORISED, "bad")
        good = _put_all(net, root, AUTHORISED, "good")
        assert wait_until(lambda: all(sink.count(m) == N for m in good), 10), [
            (case, sink.count(m)) for case, m in zip(AUTHORISED, good, strict=True)
        ]
        delivered = {case: sink.count(m) for case, m in zip(UNAUTHORISED, bad, strict=True)}
        assert delivered == dict.fromkeys(UNAUTHORISED, 0)
        # the viewer publishes nothing (its puts are sent: it learns of the subscribers)
        viewer_pub = net["viewer"].declare_publisher(f"{root}/robot/A/demo")
        assert wait_until(lambda: viewer_pub.matching_status.matching, 10)
        viewer_pub.put(b"viewer-demo|")
        # an unknown client: its session opens (its certificate or password is valid) but
        # it may do nothing: the router tells it of no subscriber, so its publisher never
        # matches, and it receives nothing of what flows
        pub = net[stranger].declare_publisher(f"{root}/robot/A/demo")
        for key in ("robot/A/demo", "robot/A/status", "world/clock"):
            net[stranger].put(f"{root}/{key}", b"stranger|")
        token = net[stranger].liveliness().declare_token(f"{root}/robot/Z")
        impostor_token = net["robot-A"].liveliness().declare_token(f"{root}/robot/B")
        real_token = net["robot-A"].liveliness().declare_token(f"{root}/robot/A")
        fence = _marker("fence", 0)
        net["robot-A"].put(f"{root}/robot/A/status", fence)
        assert wait_until(lambda: sink.count(fence) == 1, 10)

        def tokens() -> set[str]:
            replies = net["hub-hub"].liveliness().get(f"{root}/robot/*", timeout=2)
            return {str(r.ok.key_expr).rsplit("/", 1)[1] for r in replies if r.ok is not None}

        assert wait_until(lambda: tokens() == {"A"}, 10), tokens()
        assert not pub.matching_status.matching
        assert not wait_until(lambda: sink.count(b"stranger|") + sink.count(b"viewer-demo|"), 1)
        assert stranger_sink.samples == []
        # queries: a robot answers only for itself; an unknown client gets no answer
        qa = net["robot-A"].declare_queryable(
            f"{root}/robot/A/request", lambda q: q.reply(f"{root}/robot/A/request", b"A")
        )
        qb = net["robot-B"].declare_queryable(
            f"{root}/robot/A/request", lambda q: q.reply(f"{root}/robot/A/request", b"B-impostor")
        )

        def answers(who: str) -> list[bytes]:
            replies = net[who].get(f"{root}/robot/*/request", timeout=2)
            return sorted(r.ok.payload.to_bytes() for r in replies if r.ok is not None)

        assert wait_until(lambda: answers("hub-hub") == [b"A"], 10), answers("hub-hub")
        assert answers("viewer") == [b"A"]
        assert answers(stranger) == []
        for handle in (qa, qb, token, impostor_token, real_token, pub, viewer_pub):
            handle.undeclare()


def _intruder_config(conf: dict[str, Path], identity: str) -> Path:
    """A client config for ``intruder``: a certificate of the CA (cert), or an account the
    routers accept (user) — but a name the ACL does not know."""
    path = conf["viewer"].with_name("intruder.json5")
    text = conf["viewer"].read_text()
    if identity == "cert":
        path.write_text(text.replace("/viewer.", "/intruder."))
    else:
        with conf["users"].open("a") as f:
            f.write("intruder:pw-intruder\n")
        path.write_text(text.replace('"viewer"', '"intruder"').replace("pw-viewer", "pw-intruder"))
    return path


def test_router_drops_what_an_unknown_client_really_sends(tmp_path, certs, session_name):
    """With the router telling everyone which subscribers exist (a test-only rule), the
    unknown client's publisher matches and really sends: the router still drops it all."""
    conf = write_bundle(_bundle(session_name, certs, "cert", announce_to_unknown=True), tmp_path)
    conf["intruder"] = _intruder_config(conf, "cert")
    root = Keys(session_name).root
    with secure_network(conf, ("viewer", "intruder", "hub-hub")) as net:
        sink = Sink(net["viewer"], f"{root}/**")
        pubs = [
            net["intruder"].declare_publisher(f"{root}/{key}")
            for key in ("robot/A/demo", "robot/A/status", "world/clock", "hub/hub/teacher")
        ]
        for pub in pubs:
            assert wait_until(lambda p=pub: p.matching_status.matching, 10)
            for _ in range(N):
                pub.put(b"intruder|")
        net["hub-hub"].put(f"{root}/robot/A/demo", b"hub|")
        assert wait_until(lambda: sink.count(b"hub|") == 1, 10)
        assert not wait_until(lambda: sink.count(b"intruder|") > 0, 1.0)


@pytest.mark.parametrize("identity", ["cert", "user"])
def test_only_tls_and_known_credentials_get_in(tmp_path, certs, session_name, identity):
    conf = write_bundle(_bundle(session_name, certs, identity), tmp_path / "conf")
    with secure_network(conf, ()) as net:
        endpoint = net["endpoint"]
        plain = tmp_path / "plain.json5"
        plain.write_text('{mode: "client", scouting: {multicast: {enabled: false}}}')
        assert _refused(plain, endpoint.replace("tls/", "tcp/")), "plain TCP must not get in"
        assert not _refused(conf["robot-A"], endpoint)
        if identity == "cert":
            # no client certificate, or one from another CA: the router refuses (mutual TLS)
            assert _refused(conf["robot-A"], endpoint, transport__link__tls__enable_mtls=False)
            other = make_certs(tmp_path / "other-ca", "robot-A")
            forged = {
                "transport__link__tls__connect_certificate": str(other / "robot-A.pem"),
                "transport__link__tls__connect_private_key": str(other / "robot-A.key"),
            }
            assert _refused(conf["robot-A"], endpoint, **forged)
            # a client that trusts another CA refuses the router
            other_root = {"transport__link__tls__root_ca_certificate": str(other / "ca.pem")}
            assert _refused(conf["robot-A"], endpoint, **other_root)
        else:
            assert _refused(conf["robot-A"], endpoint, transport__auth__usrpwd__password="guess")
            assert _refused(
                conf["robot-A"],
                endpoint,
                transport__auth__usrpwd__user="nobody",
                transport__auth__usrpwd__password="pw-robot-A",
            )
    # a router certificate whose subjectAltName is not the address dialled: refused
    wrong = _bundle(session_name, certs, identity, routers=("router-wrong",))
    conf = write_bundle(wrong, tmp_path / "wrong")
    conf["router"] = conf["router-wrong"]
    with secure_network(conf, ()) as net:
        assert _refused(conf["robot-A"], net["endpoint"])


@pytest.mark.parametrize("identity", ["cert", "user"])
def test_acl_holds_across_two_meshed_routers(tmp_path, certs, session_name, identity):
    """Robots on router-1, hub and viewer on router-2 (meshed over TLS, trusting each
    other): the hub's demonstrations reach the robot's side, a robot's forged ones do not,
    and robot status crosses to the teacher's side."""
    bundle = _bundle(session_name, certs, identity, routers=("router-1", "router-2"))
    conf = write_bundle(bundle, tmp_path / "conf")
    root = Keys(session_name).root
    e1, e2 = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    r1 = _open(conf["router-1"], listen=e1)
    r2 = _open(conf["router-2"], listen=e2, connect=e1)
    net = {}
    try:
        for name, endpoint in (("robot-A", e1), ("world", e1), ("hub-hub", e2), ("viewer", e2)):
            net[name] = _open(conf[name], connect=endpoint)
        net["viewer-1"] = _open(conf["viewer"], connect=e1)
        sink1, sink2 = Sink(net["viewer-1"], f"{root}/**"), Sink(net["viewer"], f"{root}/**")
        # robot side -> teacher side
        forged = net["robot-A"].declare_publisher(f"{root}/robot/B/demo")
        assert wait_until(lambda: forged.matching_status.matching, 15)
        forged.put(b"forged|")
        net["robot-A"].put(f"{root}/robot/A/status", b"status|")
        assert wait_until(lambda: sink2.count(b"status|") == 1 == sink1.count(b"status|"), 15)
        # teacher side -> robot side
        demo = net["hub-hub"].declare_publisher(f"{root}/robot/A/demo")
        assert wait_until(lambda: demo.matching_status.matching, 15)
        net["hub-hub"].put(f"{root}/robot/B/status", b"hub-forged|")
        demo.put(b"demo|")
        assert wait_until(lambda: sink1.count(b"demo|") == 1 == sink2.count(b"demo|"), 15)
        for sink in (sink1, sink2):
            assert sink.count(b"forged|") == 0 and sink.count(b"hub-forged|") == 0
    finally:
        for s in net.values():
            s.close()
        r2.close()
        r1.close()


# -- configs --------------------------------------------------------------------------------


def test_acl_is_derived_from_the_fleet():
    fleet = Fleet("s1", ("A", "B", "C"), ("hub", "h2"), teachers=("ann",))
    acl = access_control(fleet)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    granted: dict[str, set[tuple[str, str]]] = {}
    for policy in acl["policies"]:
        for subject in policy["subjects"]:
            for rid in policy["rules"]:
                rule = rules[rid]
                assert rule["permission"] == "allow"
                if rule["flows"] == ["ingress"]:
                    for m in rule["messages"]:
                        granted.setdefault(subject, set()).update((m, k) for k in rule["key_exprs"])
    puts = {who: {k for m, k in g if m == "put"} for who, g in granted.items()}
    demos = {f"flexmlfd/s1/robot/{r}/{k}" for r in "ABC" for k in ("demo", "edit")}
    for who, keys in puts.items():
        if who.startswith("hub-"):
            assert demos <= keys, who
        else:
            assert not keys & demos, f"{who} may publish demonstrations or edit them"
    queries = {who: {k for m, k in g if m == "query"} for who, g in granted.items()}
    assert all("flexmlfd/s1/robot/*/demos" in queries[h] for h in ("hub-hub", "hub-h2"))
    assert "flexmlfd/s1/robot/*/demos" not in queries.get("viewer", set())
    for rid in "ABC":
        own = puts[f"robot-{rid}"]
        assert own and all(k.startswith(f"flexmlfd/s1/robot/{rid}/") for k in own)
        assert not any(k.endswith(("/obs", "/act/done")) for k in own)
        assert f"flexmlfd/s1/robot/{rid}/obs" in puts["world"]
    assert not puts.get("viewer"), "the viewer publishes nothing"
    # an attached teacher teaches through the hub only: its replies, nothing of a robot's
    assert puts["teacher-ann"] == {"flexmlfd/s1/teacher/ann/reply"}
    tokens = {who: {k for m, k in g if m == "liveliness_token"} for who, g in granted.items()}
    assert tokens["teacher-ann"] == {"flexmlfd/s1/teacher/ann"}
    assert "flexmlfd/s1/hub/hub/offer/*" in puts["hub-hub"]
    names = {s["id"] for s in acl["subjects"]}
    clients = {"robot-A", "robot-B", "robot-C", "hub-hub", "hub-h2", "teacher-ann", "world"}
    clients |= {"viewer"}
    assert names == clients | {"router (certificate)"}
    assert all(s["link_protocols"] == ["tls"] for s in acl["subjects"])
    with pytest.raises(ConfigError, match="robot id"):
        Fleet("s1", ("A/*",))


def test_acl_cli_writes_the_checked_in_task1_configs(tmp_path, monkeypatch, capsys):
    """deploy/zenoh/task1/ is exactly what the generator writes for task1."""
    monkeypatch.chdir(REPO)
    assert main([BALLSORT + "task1.toml", "--names"]) == 0
    assert capsys.readouterr().out.split() == list(CLIENTS)
    assert (
        main(
            [
                BALLSORT + "task1.toml",
                "--certs",
                "certs",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    shipped = REPO / "deploy/zenoh/task1"
    written = sorted(p.name for p in tmp_path.glob("*.json5"))
    assert written == sorted(p.name for p in shipped.glob("*.json5"))
    for name in written:
        assert (tmp_path / name).read_text() == (shipped / name).read_text(), (
            f"deploy/zenoh/task1/{name} is stale: regenerate it (docs/deploy.md)"
        )
    fleet = fleet_from_scenario(TASK1)
    assert (fleet.session, fleet.robot_ids) == ("task1", ("A", "B"))
    assert main([str(TASK1)]) == 2  # no --out


def test_every_shipped_zenoh_config_parses():
    files = sorted((REPO / "deploy/zenoh").rglob("*.json5"))
    assert len(files) >= 12
    for path in files:
        conf = zenoh.Config.from_file(str(path))
        assert json.loads(conf.get_json("mode")) in ("router", "client"), path


# -- the project's processes over TLS and the ACL ----------------------------------------------


def _impostor_demo(i: int) -> bytes:
    body = Demonstration(f"impostor-{i}", "correction", "SortLeft", 0, 1)
    return encode(body, "hub", i, 0.0)


def _hostile_own_keys(i: int) -> tuple[bytes, bytes]:
    """What robot A's credentials may publish (its own status and request keys) but that
    does not fit the scenario: 3 feature names and 1 value (hostile-input case 2)."""
    status = Status(
        "autonomous", ("R", "G", "B"), (1.0,), "Wait", "Wait", i, 1, "confident",
        0.9, 0.5, 0.1, 1.0, 1, 1, 0, 1, 0, False, {}, 0,
    )  # fmt: skip
    request = Request(i, True, "low_confidence", ("x",), (1.0, 2.0), ("Wait",), "", 0.1, 0.0)
    return encode(status, "A", i, 0.0), encode(request, "A", i, 0.0)


@pytest.mark.integration
def test_task1_learns_over_tls_with_access_control(tmp_path, certs, session_name, processes):
    """Router, robots A and B, hub and world, each with its own identity from the generated
    configs, learn Task 1 over TLS with the ACL on. Meanwhile robot A's identity (a
    compromised robot) and an unknown client keep trying to teach the robots: nothing of
    it reaches anyone, while every demonstration of the hub does."""
    conf = write_bundle(_bundle(session_name, certs, "cert"), tmp_path / "conf")
    conf["intruder"] = _intruder_config(conf, "cert")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    data = tmp_path / "data"
    common = ["--session", session_name, "--speed", "20", "--data-dir", str(data)]

    def net(name: str) -> list[str]:
        flags = ["--mode", "client", "--connect", endpoint, "--no-multicast"]
        return [*flags, "--zenoh-config", str(conf[name])]

    router_args = ["--listen", endpoint, "--no-multicast", "--zenoh-config", str(conf["router"])]
    processes.start("router", "router", *router_args)
    assert wait_for_port(endpoint, time.monotonic() + 30), processes.log("router")
    for rid in ("A", "B"):
        robot_args = ["--id", rid, *common, *net(f"robot-{rid}")]
        processes.start(f"robot-{rid}", "robot", str(TASK1), *robot_args)
    summary_path = tmp_path / "summary.json"
    hub_args = [*common, *net("hub-hub"), "--quiet", "--summary", str(summary_path)]
    hub = processes.start("hub", "hub", str(TASK1), *hub_args)
    assert wait_until(lambda: "robot B online" in processes.log("hub"), 60), processes.log("hub")

    root = Keys(session_name).root
    with contextlib.ExitStack() as stack:
        probe = stack.enter_context(_open(conf["viewer"], connect=endpoint))
        impostor = stack.enter_context(_open(conf["robot-A"], connect=endpoint))
        intruder = stack.enter_context(_open(conf["intruder"], connect=endpoint))
        sink = Sink(probe, f"{root}/robot/*/demo")
        forged = [impostor.declare_publisher(f"{root}/robot/{r}/demo") for r in ("A", "B")]
        own = [impostor.declare_publisher(f"{root}/robot/A/{k}") for k in ("status", "request")]
        for pub in forged + own:  # it knows who listens: its messages are really sent
            assert wait_until(lambda p=pub: p.matching_status.matching, 20)
        stop, sent = threading.Event(), [0]

        def attack() -> None:
            while not stop.is_set():
                for pub in forged:
                    pub.put(_impostor_demo(sent[0]))
                intruder.put(f"{root}/robot/B/demo", _impostor_demo(sent[0]))
                for pub, payload in zip(own, _hostile_own_keys(sent[0]), strict=True):
                    pub.put(payload)  # allowed by the ACL: the hub must refuse it itself
                sent[0] += 1
                stop.wait(0.02)  # pacing the attack, not synchronising

        attacker = threading.Thread(target=attack, daemon=True)
        attacker.start()
        try:
            processes.start("world", "world", str(TASK1), *common, *net("world"))
            assert exit_code(hub, 400) == 0, processes.log("hub")
        finally:
            stop.set()
            attacker.join(10)

        delivered = [decode(p, (Demonstration,)).body.demo_id for _, p in sink.samples]
    summary = json.loads(summary_path.read_text())
    assert summary["phase"] == "done", summary
    acked = 0
    for rid, r in summary["robots"].items():
        assert r["learned"], (rid, r)
        assert r["demonstrations"] == r["robot_reported_demos"] > 0, (rid, r)
        assert r["corrections"] == r["robot_reported_corrections"], (rid, r)
        assert r["rejected"] == 0, (rid, r)  # not one forged message reached a robot
        acked += r["demonstrations"] + r["corrections"]
    assert sent[0] > 20, "the attack did not run"
    # every hostile status and request on robot A's own keys reached the hub and was
    # rejected there (the attack stops only after the hub has exited: a lower bound)
    assert summary["hub_rejected"] >= 2 * (sent[0] - 50), (summary["hub_rejected"], sent[0])
    forged_seen = [d for d in delivered if d.startswith("impostor-")]
    assert forged_seen == [], f"{len(forged_seen)} forged demonstrations delivered"
    assert len(set(delivered)) >= acked > 0  # every acknowledged demonstration flowed
    print(
        f"\nTLS+ACL session: {acked} demonstrations acknowledged, {len(delivered)} hub "
        f"demonstrations seen by a viewer; {2 * sent[0]} forged ones sent with robot A's "
        f"identity and {sent[0]} by an unknown client: 0 delivered; {2 * sent[0]} hostile "
        f"statuses and requests on A's own keys, {summary['hub_rejected']} rejected by the hub"
    )
