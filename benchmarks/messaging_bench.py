"""One-way message latency over real zenoh sessions: the project's path against bare zenoh.

Three conversations, each measured on the project's own code and on bare zenoh with a
payload of the same size, interleaved in one run over the same two sessions:

- ``request``: robot → hub, a demonstration request (``Request``, open);
- ``demo``:    hub → robot, a demonstration (``Demonstration``, kind request);
- ``shared``:  robot → teammate, a shared-state change (``SharedUpdate``).

Project path: the sender calls ``Outbox.send`` (encode in the envelope, then
``ZenohTransport.put`` through a declared publisher, congestion control *block*); the
receiver is subscribed through ``ZenohTransport.subscribe`` with the key expression the
real receiver uses (``robot/*/request``, ``robot/A/demo``, ``robot/A/shared/*``) and an
``Inbox`` like every node; its main thread takes the sample from the inbox, parses the key
(``Rejections.parse``) and decodes it (``Rejections.decode``), and stamps the time there.
Bare path: ``publisher.put`` of the same number of bytes on the same session and a
subscriber callback that stamps the time as the sample arrives.

Layout: sender and receiver are separate processes (subprocess, never a fork after
``zenoh.open``), multicast off. ``--layout client`` (default, the deployment's layout
since processes are zenoh clients of the run's router): both are clients of the
project's router process on ``tcp/127.0.0.1:<port>``, so every sample goes through it;
``--layout router``: both are peers connected to that router (they may then link
directly); ``--layout peer``: no router, the receiver listens on a loopback port and the
sender connects to it. One-way latency is the receiver's ``time.monotonic()`` minus
the sender's (CLOCK_MONOTONIC, one clock for the whole machine on Linux), carried in the
message itself: the envelope's ``time`` field (the Outbox's clock) or the first bytes of
the bare payload. Messages are sent one at a time, ``--gap-us`` apart (so latency, not
queueing, is measured), in an order shuffled each round.

Run ``python benchmarks/messaging_bench.py`` (``--quick`` for a few seconds). Prints a
table and writes benchmarks/results/messaging.json. Target: project p50 within 2x of
bare zenoh.
"""

from __future__ import annotations

import argparse
import math
import random
import struct
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (
    RESULTS_DIR,
    Children,
    LoadWatch,
    bench_config,
    console,
    fmt,
    fmt_ratio,
    free_port,
    machine_info,
    percentiles_us,
    process_cpu_s,
    ratio,
    read_result,
    report_child,
    session_name,
    signal_ready,
    table,
    wait_ready,
    write_json,
)

from protocol import channel
from protocol.channel import Outbox, Rejections
from protocol.keys import Keys
from protocol.messages import (
    Demonstration,
    Message,
    Request,
    SharedUpdate,
    encode,
)
from protocol.transport import Inbox, ZenohTransport

RESULTS = RESULTS_DIR / "messaging.json"
TARGET_P50_RATIO = 2.0
KINDS = ("request", "demo", "shared")
PATHS = ("bare", "bare_inbox", "project")
ROBOT, TEAMMATE, HUB = "A", "B", "hub"
FEATURES = ("R", "G", "B")
ACTIONS = ("SortLeft", "SortRight", "PassRamp", "Wait", "Leave")
BARE_HEADER = struct.Struct("<Bd")  # warm-up flag, sender's monotonic time
END_KEY = "end"


def message(kind: str, i: int) -> Message:
    """The message a Task 1 robot or hub sends, as the cores build it."""
    if kind == "request":
        return Request(
            i,
            True,
            "low_confidence",
            FEATURES,
            (201.37 + i % 7, 44.21, 39.84),
            ACTIONS,
            "SortLeft",
            0.4273,
            12.5 + i,
        )
    if kind == "demo":
        return Demonstration(f"hub-1a2b3c4d-{i}", "request", "SortLeft", i, 0)
    return SharedUpdate("Empty", float(i % 2))


def sender_of(kind: str) -> str:
    return HUB if kind == "demo" else ROBOT


class Streams:
    """Keys of both paths, as the real sender and receiver name them."""

    def __init__(self, session: str) -> None:
        self.keys = k = Keys(session)
        self.project_key = {
            "request": k.request(ROBOT),
            "demo": k.demo(ROBOT),
            "shared": k.shared(ROBOT, "Empty"),
        }
        self.project_sub = {  # what the hub, the robot and its teammate subscribe to
            "request": k.all_robots("request"),
            "demo": k.demo(ROBOT),
            "shared": k.all_shared(ROBOT),
        }
        self.bare_key = {kind: f"{k.root}/bare/{kind}" for kind in KINDS}
        self.inbox_key = {kind: f"{k.root}/bare-inbox/{kind}" for kind in KINDS}
        self.end_key = f"{k.root}/{END_KEY}"

    def kind_of_project_key(self, key: str) -> str:
        if key.endswith("/request"):
            return "request"
        if key.endswith("/demo"):
            return "demo"
        return "shared"


def payload_sizes() -> dict[str, int]:
    """Encoded size of each message (seq and time as in the run), the bare payload size."""
    return {k: len(encode(message(k, 1000), sender_of(k), 1000, 1234.5)) for k in KINDS}


def _network(args: argparse.Namespace, listen: bool) -> Any:
    if args.layout == "client":
        return bench_config(args.session, connect=(args.endpoint,), mode="client")
    if args.layout == "router":
        return bench_config(args.session, connect=(args.endpoint,))
    if listen:
        return bench_config(args.session, listen=(args.endpoint,))
    return bench_config(args.session, connect=(args.endpoint,))


# -- receiver process ------------------------------------------------------------------------


def run_receiver(args: argparse.Namespace) -> None:
    streams = Streams(args.session)
    expect = {"request": Request, "demo": Demonstration, "shared": SharedUpdate}
    clock = time.monotonic
    lat: dict[str, dict[str, list[float]]] = {p: {k: [] for k in KINDS} for p in PATHS}
    arrivals: dict[str, list[float]] = {k: [] for k in KINDS}
    until_callback: dict[str, list[float]] = {k: [] for k in KINDS}
    hop: dict[str, list[float]] = {k: [] for k in KINDS}  # zenoh callback -> main thread
    codec: dict[str, list[float]] = {k: [] for k in KINDS}  # parse + decode on the main thread
    ended = threading.Event()
    rejections = Rejections("bench-receiver")
    inbox = Inbox()
    with ZenohTransport(_network(args, listen=True)) as transport:
        session = transport.session

        def bare_callback(kind: str):
            samples = lat["bare"][kind]

            def on_sample(sample: Any) -> None:
                t = clock()
                payload = sample.payload.to_bytes()
                warm, sent = BARE_HEADER.unpack_from(payload)
                if not warm:
                    samples.append(t - sent)

            return on_sample

        def project_handler(kind: str):
            stamps = arrivals[kind]

            def handler(key: str, payload: bytes) -> None:
                stamps.append(clock())  # arrival in the zenoh callback, for the breakdown
                inbox.push(key, payload)

            return handler

        handles: list[Any] = [
            session.declare_subscriber(streams.bare_key[k], bare_callback(k)) for k in KINDS
        ]
        # bare payloads through the project's receiving path minus the codec
        handles += [transport.subscribe(streams.inbox_key[k], inbox.push) for k in KINDS]
        handles += [transport.subscribe(streams.project_sub[k], project_handler(k)) for k in KINDS]
        handles.append(session.declare_subscriber(streams.end_key, lambda _s: ended.set()))
        signal_ready()
        inbox_kind = {v: k for k, v in streams.inbox_key.items()}
        seen = dict.fromkeys(KINDS, 0)
        cpu0 = process_cpu_s()
        while not ended.is_set():
            item = inbox.get(timeout=0.1)  # as the nodes' main loops do
            if item is None:
                continue
            t_got = clock()
            key, payload = item
            kind = inbox_kind.get(key)
            if kind is not None:  # bare payload, handed over like the project's
                t = clock()
                warm, sent = BARE_HEADER.unpack_from(payload)
                if not warm:
                    lat["bare_inbox"][kind].append(t - sent)
                continue
            if rejections.parse(streams.keys, key) is None:
                continue
            kind = streams.kind_of_project_key(key)
            env = rejections.decode(key, payload, expect[kind])
            if env is None:
                continue
            t = clock()
            i = seen[kind]
            seen[kind] += 1
            if env.seq > args.warmup:
                lat["project"][kind].append(t - env.time)
                until_callback[kind].append(arrivals[kind][i] - env.time)
                hop[kind].append(t_got - arrivals[kind][i])
                codec[kind].append(t - t_got)
        cpu = process_cpu_s() - cpu0
        for h in handles:
            if hasattr(h, "undeclare"):
                h.undeclare()
            else:
                h.close()
        info = session.info
        links = {"peers": len(list(info.peers_zid())), "routers": len(list(info.routers_zid()))}
    report_child(
        {
            "latency": lat,
            "project_until_callback": until_callback,
            "project_hop": hop,
            "project_parse_decode": codec,
            "rejected": rejections.count,
            "cpu_s": cpu,
            "links": links,
        }
    )


# -- sender process --------------------------------------------------------------------------


def run_sender(args: argparse.Namespace) -> None:
    import zenoh

    streams = Streams(args.session)
    sizes = payload_sizes()
    clock = time.monotonic
    rng = random.Random(args.seed)
    send_cost: dict[str, dict[str, list[float]]] = {p: {k: [] for k in KINDS} for p in PATHS}
    send_encode: dict[str, list[float]] = {k: [] for k in KINDS}
    with ZenohTransport(_network(args, listen=False)) as transport:
        session = transport.session
        outboxes = {k: Outbox(transport, sender_of(k), clock) for k in KINDS}
        block = zenoh.CongestionControl.BLOCK
        publishers = {
            (path, k): session.declare_publisher(key, congestion_control=block)
            for path, keys in (("bare", streams.bare_key), ("bare_inbox", streams.inbox_key))
            for k, key in keys.items()
        }
        buffers = {k: bytearray(sizes[k]) for k in KINDS}
        # the project's publishers are declared on their first put, in the warm-up rounds
        deadline = clock() + 10.0
        while clock() < deadline and not all(
            p.matching_status.matching for p in publishers.values()
        ):
            time.sleep(0.01)

        encode_cost: list[float] = []

        def timed_encode(*a: Any) -> bytes:  # Outbox.send's encode, timed (breakdown only)
            t0 = clock()
            payload = encode(*a)
            encode_cost.append(clock() - t0)
            return payload

        channel.encode = timed_encode  # the name Outbox.send calls, in this process only

        def send(path: str, kind: str, i: int, warm: bool) -> None:
            msg = message(kind, i) if path == "project" else None
            t0 = clock()
            if msg is not None:
                outboxes[kind].send(streams.project_key[kind], msg)
                if not warm:
                    send_encode[kind].append(encode_cost[-1])
            else:
                buf = buffers[kind]
                BARE_HEADER.pack_into(buf, 0, warm, clock())
                publishers[path, kind].put(bytes(buf))
            if not warm:
                send_cost[path][kind].append(clock() - t0)

        order = [(p, k) for p in PATHS for k in KINDS]
        gap = args.gap_us / 1e6
        cpu0 = process_cpu_s()
        for i in range(1, args.warmup + args.count + 1):
            rng.shuffle(order)
            for path, kind in order:
                send(path, kind, i, warm=i <= args.warmup)
                time.sleep(gap * rng.uniform(0.75, 1.25))
        cpu = process_cpu_s() - cpu0
        time.sleep(0.2)  # let the last samples land before the end marker
        for _ in range(3):
            session.put(streams.end_key, b"")
            time.sleep(0.05)
        for p in publishers.values():
            p.undeclare()
    report_child({"send_cost": send_cost, "encode_cost": send_encode, "sizes": sizes, "cpu_s": cpu})


# -- orchestration ---------------------------------------------------------------------------


def run_once(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    script = str(Path(__file__).resolve())
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = session_name("msg")
    common = [
        *("--session", session, "--endpoint", endpoint, "--layout", args.layout),
        *("--count", str(args.count), "--warmup", str(args.warmup)),
        *("--gap-us", str(args.gap_us), "--seed", str(args.seed)),
    ]
    with Children() as children:
        if args.layout in ("client", "router"):
            children.router(port)
        receiver = children.start([script, "--role", "receiver", *common])
        wait_ready(receiver)
        sender = children.start([script, "--role", "sender", *common])
        budget = 60 + (args.count + args.warmup) * len(PATHS) * len(KINDS) * args.gap_us / 1e6 * 3
        sent = read_result(sender, timeout=budget)
        received = read_result(receiver, timeout=30)
    return sent, received


def summarise(
    sent: dict[str, Any], received: dict[str, Any], count: int
) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for kind in KINDS:
        paths = {p: percentiles_us(received["latency"][p][kind]) for p in PATHS}
        ours, bare = paths["project"], paths["bare"]
        out[kind] = {
            "payload_bytes": sent["sizes"][kind],
            "sent": count,
            "project": ours,
            "bare": bare,
            "ratio_p50": ratio(ours["p50_us"], bare["p50_us"]),
            "ratio_p99": ratio(ours["p99_us"], bare["p99_us"]),
            "bare_inbox": paths["bare_inbox"],
            "project_until_callback": percentiles_us(received["project_until_callback"][kind]),
            "project_inbox_hop": percentiles_us(received["project_hop"][kind]),
            "project_parse_decode": percentiles_us(received["project_parse_decode"][kind]),
            "send_call": {p: percentiles_us(sent["send_cost"][p][kind]) for p in PATHS},
            "send_encode": percentiles_us(sent["encode_cost"][kind]),
            "lost": {p: count - paths[p]["n"] for p in PATHS},
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few seconds (smoke test)")
    parser.add_argument("--count", type=int, default=None, help="messages per path and kind")
    parser.add_argument("--warmup", type=int, default=None, help="warm-up rounds, not counted")
    parser.add_argument("--gap-us", type=float, default=1000.0, help="pause between messages")
    parser.add_argument("--layout", choices=("client", "router", "peer"), default="client")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON result file")
    parser.add_argument("--role", choices=("main", "sender", "receiver"), default="main")
    parser.add_argument("--session", default="")
    parser.add_argument("--endpoint", default="")
    args = parser.parse_args()
    if args.count is None:
        args.count = 200 if args.quick else 3000
    if args.warmup is None:
        args.warmup = 20 if args.quick else 200
    if args.role == "sender":
        run_sender(args)
        return
    if args.role == "receiver":
        run_receiver(args)
        return

    con = console()
    machine = machine_info()
    watch = LoadWatch()
    sent, received = run_once(args)
    load = watch.stop()
    kinds = summarise(sent, received, args.count)

    rows = []
    for kind, r in kinds.items():
        p, b = r["project"], r["bare"]
        rows.append(
            (
                kind,
                str(r["payload_bytes"]),
                fmt(p["p50_us"], 1),
                fmt(b["p50_us"], 1),
                fmt_ratio(r["ratio_p50"]),
                fmt(p["p99_us"], 1),
                fmt(b["p99_us"], 1),
                fmt_ratio(r["ratio_p99"]),
                " / ".join(str(r["lost"][x]) for x in PATHS),
            )
        )
    title = (
        f"One-way latency, project path vs bare zenoh, same payload size ({args.layout} layout,"
        f" {args.count} messages each, {args.gap_us:.0f} µs apart; load average"
        f" {load['load_average_before']:.2f} → {load['load_average_after']:.2f},"
        f" machine CPU busy {load['machine_cpu_busy_share']:.0%} of {machine['cpus']})"
    )
    columns = (
        *("message", "bytes", "ours p50 µs", "bare p50 µs", "p50 ratio"),
        *("ours p99 µs", "bare p99 µs", "p99 ratio", "lost bare/inbox/ours"),
    )
    con.print(table(title, columns, rows))
    rows = []
    for kind, r in kinds.items():
        sc = r["send_call"]
        rows.append(
            (
                kind,
                fmt(r["bare"]["p50_us"], 1),
                fmt(r["bare_inbox"]["p50_us"], 1),
                fmt(r["bare_inbox"]["p99_us"], 1),
                fmt(r["project_until_callback"]["p50_us"], 1),
                fmt(r["project_inbox_hop"]["p50_us"], 1),
                fmt(r["project_parse_decode"]["p50_us"], 1),
                fmt(r["project"]["p50_us"], 1),
                fmt(sc["bare"]["p50_us"], 1),
                fmt(sc["project"]["p50_us"], 1),
                fmt(r["send_encode"]["p50_us"], 1),
            )
        )
    columns = (
        *("message", "bare", "bare+inbox", "bare+inbox p99", "ours to callback"),
        *("ours inbox hop", "ours parse+decode", "ours decoded", "bare put call"),
        *("Outbox.send call", "of which encode"),
    )
    title = (
        "Where the time goes (p50 µs unless marked): bare+inbox = a bare payload through"
        " ZenohTransport.subscribe, the Inbox and the main thread, no codec"
    )
    con.print(table(title, columns, rows))
    worst = max(r["ratio_p50"] for r in kinds.values())
    ok = math.isfinite(worst) and worst <= TARGET_P50_RATIO
    con.print(
        f"worst p50 ratio {worst:.2f}x (target ≤ {TARGET_P50_RATIO}x)"
        f" {'[green]PASS' if ok else '[red]FAIL'}; receiver links {received['links']}"
    )
    report = {
        "benchmark": "messaging",
        "quick": args.quick,
        "machine": machine,
        "load": load,
        "method": {
            "layout": args.layout,
            "count": args.count,
            "warmup": args.warmup,
            "gap_us": args.gap_us,
            "clock": "time.monotonic (CLOCK_MONOTONIC) across processes, one-way",
            "project": "Outbox.send -> ZenohTransport.put ... ZenohTransport.subscribe -> "
            "Inbox -> main thread Rejections.parse + Rejections.decode",
            "bare": "zenoh publisher.put(bytes of the same size) -> subscriber callback",
            "bare_inbox": "bare put -> ZenohTransport.subscribe -> Inbox -> main thread",
        },
        "kinds": kinds,
        "worst_ratio_p50": worst,
        "target_ratio_p50": TARGET_P50_RATIO,
        "pass": ok,
        "receiver_links": received["links"],
        "rejected": received["rejected"],
        "cpu_s": {"sender": sent["cpu_s"], "receiver": received["cpu_s"]},
    }
    con.print(f"wrote {write_json(args.out, report)}")


if __name__ == "__main__":
    main()
