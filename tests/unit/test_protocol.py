"""The wire contract: keys, codec round trips, and strict rejection of bad payloads."""

from __future__ import annotations

import contextlib
import math
import time

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol.errors import ConfigError, ProtocolError
from protocol.keys import KeyKind, Keys, ParsedKey
from protocol.messages import (
    PROTOCOL_VERSION,
    ActionCommand,
    ActionDone,
    ActionTruth,
    Clock,
    CommMessage,
    DemoAck,
    DemoEdit,
    DemoList,
    Demonstration,
    EditAck,
    GroundTruth,
    Observation,
    Offer,
    OfferClosed,
    PooledDemo,
    Request,
    SharedUpdate,
    Status,
    TeacherReply,
    TeacherStatus,
    WorldSnapshot,
    decode,
    encode,
    message_types,
)
from protocol.session import CLIENT_CONNECT_WAIT, SessionConfig

EXAMPLES = [
    Clock(speed=10.0, episode=3, rejected=0),
    Observation(values={"R": 200.5, "G": 40.0, "B": 0.0}, episode=1),
    ActionCommand(action="SortLeft", decision_id=7, mode="autonomous", obs_seq=3),
    ActionDone("PassRamp", 7, "demonstrated", True, "", 12.5, True),
    ActionTruth(7, {"head": "red", "queue": ["red"]}),
    GroundTruth({"A": {"head": "red"}, "B": {"head": "none"}}),
    Status(
        "waiting",
        ("R", "G", "B"),
        (1.0, 2.0, 3.0),
        "Wait",
        "SortLeft",
        4,
        9,
        "low_confidence",
        0.4,
        0.7,
        0.1,
        0.5,
        2,
        10,
        1,
        12,
        0,
        False,
        {"act": 3, "request": 2},
        0,
        0.75,
    ),
    Request(3, True, "far_from_data", ("R",), (0.5,), ("SortLeft", "Wait"), "Wait", 0.2, 4.0),
    Demonstration("hub-x-1", "request", "SortLeft", 3, 0),
    DemoAck("hub-x-1", "request", True, "", "SortLeft", (0.5,), 11),
    WorldSnapshot("ballsort", 2, {"balls": [{"x": 1.0, "colour": "red"}]}),
    TeacherStatus("scripted", "A", ("A", "B"), 0.25, 4, 1, "learning"),
    Offer("A", 3, "low_confidence", ("R",), (0.5,), ("Go",), "Go", 0.4, 12.0, 72.0, 2),
    OfferClosed("A", 3, "refused", "request 3 of A is not offered to bob"),
    TeacherReply("answer", "A", 3, 0, "Go", 12.0),
    SharedUpdate("Empty", 1.0),
    CommMessage("SendEmpty", {"Empty": 0.0}, 1),
    PooledDemo("hub-x-2", "r03", "request", "Forward", ("d1", "a1"), (812.0, 0.1)),
    DemoEdit("hub-x-e1", "relabel", "hub-x-1", "Wait"),
    EditAck("hub-x-e1", "relabel", "hub-x-1", True, "", "Wait", 11),
    DemoList(
        ("R", "G"),
        (1, 2),
        ("hub-x-1", "hub-x-2"),
        ("request", "correction"),
        ("SortLeft", "Wait"),
        ("hub", "hub"),
        (3.5, 9.0),
        (200.0, 10.0, 0.0, 0.0),
        ("", "relabelled from SortLeft"),
        False,
    ),
]


def test_every_message_type_has_an_example():
    assert {type(m) for m in EXAMPLES} == set(message_types().values())


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: m.TYPE)
def test_round_trip(msg):
    env = decode(encode(msg, "A", 42, 1.5))
    assert (env.sender, env.seq, env.time) == ("A", 42, 1.5)
    assert env.body.to_wire() == msg.to_wire()
    assert type(env.body) is type(msg)


def _raw(msg, **changes):
    wire = msgpack.unpackb(encode(msg, "A", 1, 0.0))
    wire.update(changes)
    return wire


def _bad_body(msg, **changes):
    wire = msgpack.unpackb(encode(msg, "A", 1, 0.0))
    wire["body"].update(changes)
    return msgpack.packb(wire)


BAD = [
    (b"\xc1", "not valid msgpack"),
    (msgpack.packb([1, 2]), "envelope is not a map"),
    (msgpack.packb(_raw(EXAMPLES[1], v=PROTOCOL_VERSION + 1)), "protocol version"),
    (msgpack.packb(_raw(EXAMPLES[1], t="nope")), "unknown message type"),
    (msgpack.packb(_raw(EXAMPLES[1], seq=-1)), "seq is negative"),
    (msgpack.packb(_raw(EXAMPLES[1], extra=1)), "unknown field"),
    (_bad_body(EXAMPLES[1], values={"R": "red"}), "expected float"),
    (_bad_body(EXAMPLES[1], values={"R": math.nan}), "not finite"),
    (_bad_body(EXAMPLES[1], episode=True), "expected int"),
    (_bad_body(EXAMPLES[2], action="x" * 1000), "string longer"),
    (_bad_body(EXAMPLES[6], surprise=1), "unknown field"),
    (msgpack.packb({**_raw(EXAMPLES[6]), "body": {"demo_id": "x"}}), "missing field"),
    (b"\x00" * (2 << 20), "exceeds"),
]


@pytest.mark.parametrize(("payload", "needle"), BAD, ids=[n for _, n in BAD])
def test_malformed_payload_is_a_clear_protocol_error(payload, needle):
    with pytest.raises(ProtocolError, match=needle):
        decode(payload)


def test_expect_restricts_types():
    with pytest.raises(ProtocolError, match="not accepted here"):
        decode(encode(EXAMPLES[0], "world", 1, 0.0), Observation)


def test_encode_refuses_invalid_body():
    with pytest.raises(ProtocolError, match="not finite"):
        encode(Observation({"R": math.inf}, 1), "world", 1, 0.0)


@given(st.binary(max_size=300))
def test_arbitrary_bytes_never_raise_anything_but_protocol_error(data):
    with contextlib.suppress(ProtocolError):
        decode(data)


KEYS = Keys("s1")


@pytest.mark.parametrize(
    ("key", "kind", "owner", "name"),
    [
        (KEYS.robot_token("A"), KeyKind.ROBOT_TOKEN, "A", ""),
        (KEYS.obs("A"), KeyKind.OBS, "A", ""),
        (KEYS.act("r-2"), KeyKind.ACT, "r-2", ""),
        (KEYS.act_done("A"), KeyKind.ACT_DONE, "A", ""),
        (KEYS.status("A"), KeyKind.STATUS, "A", ""),
        (KEYS.request("A"), KeyKind.REQUEST, "A", ""),
        (KEYS.demo("A"), KeyKind.DEMO, "A", ""),
        (KEYS.ack("A"), KeyKind.ACK, "A", ""),
        (KEYS.shared("A", "Empty"), KeyKind.SHARED, "A", "Empty"),
        (KEYS.comm("A", "SendEmpty"), KeyKind.COMM, "A", "SendEmpty"),
        (KEYS.hub_token("h"), KeyKind.HUB_TOKEN, "h", ""),
        (KEYS.teacher("h"), KeyKind.TEACHER, "h", ""),
        (KEYS.offer("h", "ann"), KeyKind.OFFER, "h", "ann"),
        (KEYS.teacher_token("ann"), KeyKind.TEACHER_TOKEN, "ann", ""),
        (KEYS.teacher_reply("ann"), KeyKind.TEACHER_REPLY, "ann", ""),
        (KEYS.clock, KeyKind.CLOCK, "", ""),
        (KEYS.snapshot, KeyKind.SNAPSHOT, "", ""),
        (KEYS.world_token, KeyKind.WORLD_TOKEN, "", ""),
        (KEYS.group_demos("g1"), KeyKind.GROUP_DEMOS, "g1", ""),
        (KEYS.group_pool("g1", "r07"), KeyKind.GROUP_POOL, "g1", "r07"),
    ],
)
def test_keys_build_and_parse(key, kind, owner, name):
    assert key.startswith("flexmlfd/s1/")
    assert KEYS.parse(key) == ParsedKey(kind, owner, name)


@pytest.mark.parametrize(
    "key",
    [
        "flexmlfd/other/robot/A/obs",
        "flexmlfd/s1/robot/A/nope",
        "flexmlfd/s1/robot/*/obs",
        "flexmlfd/s1/world/x",
        "elsewhere",
        "flexmlfd/s1/robot/A/shared/a/b",
    ],
)
def test_parse_rejects_foreign_keys(key):
    with pytest.raises(ProtocolError):
        KEYS.parse(key)


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "@x", "a b", "x" * 65, "$*"])
def test_ids_cannot_smuggle_wildcards(bad):
    with pytest.raises(ProtocolError):
        KEYS.obs(bad)


def test_protocol_doc_matches_code():
    from pathlib import Path

    from protocol.docgen import BEGIN, END, message_tables

    doc = Path("docs/protocol.md").read_text()
    regenerate = "regenerate: python -m protocol.docgen --write"
    assert f"{BEGIN}\n{message_tables()}{END}" in doc, regenerate
    for tag in message_types():
        assert f"`{tag}`" in doc


_JSONISH = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(),
        st.floats(),  # nan and inf included: they must be refused
        st.text(max_size=5),
        st.just("x" * 5000),  # longer than a Json string may be
        st.binary(max_size=3),  # not a plain value
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.tuples(inner, inner),
        st.dictionaries(st.one_of(st.text(max_size=3), st.integers()), inner, max_size=4),
    ),
    max_leaves=40,
)


def _outcome(check, value):
    try:
        return ("ok", check(value))
    except ProtocolError as exc:
        return ("error", str(exc))


@given(st.dictionaries(st.text(max_size=3), _JSONISH, max_size=4))
def test_json_fast_check_agrees_with_the_general_rules(value):
    """The compiled Json check (every snapshot's ground truth) accepts, refuses and
    reports exactly as the general recursive one."""
    from protocol.messages import Json, _check, _checker

    fast = _outcome(lambda v: _checker(Json)(v, "truth"), value)
    general = _outcome(lambda v: _check(Json, v, "truth"), value)
    assert fast == general


def test_json_fast_check_refuses_too_deep_nesting():
    from protocol.messages import MAX_DEPTH, Json, _checker

    deep: dict = {"leaf": 1}
    for _ in range(MAX_DEPTH + 1):
        deep = {"d": deep}
    with pytest.raises(ProtocolError, match="nested deeper"):
        _checker(Json)(deep, "truth")


# -- the msgspec fast path against the general rules -------------------------------------------


def test_fast_path_takes_valid_messages_and_packs_the_same_bytes(monkeypatch):
    """Valid messages never fall back to the general path, and both encode identically."""
    from protocol import messages

    for msg in EXAMPLES:
        assert encode(msg, "A", 42, 1.5) == messages._encode_checked(msg, "A", 42, 1.5)

    def refuse(*_a, **_k):
        raise AssertionError("the general path was used for a valid message")

    monkeypatch.setattr(messages, "_decode_checked", refuse)
    monkeypatch.setattr(messages, "_encode_checked", refuse)
    for msg in EXAMPLES:
        payload = encode(msg, "A", 42, 1.5)
        for expect in (None, type(msg), (Clock, type(msg))):
            env = decode(payload, expect)
            assert env.body == msg and type(env.body) is type(msg)


def test_status_autonomy_is_required_on_the_wire():
    """Status.autonomy has a default in Python, not on the wire."""
    status = next(m for m in EXAMPLES if isinstance(m, Status))
    with pytest.raises(ProtocolError, match="missing field"):
        decode(_bad_body_without(status, "autonomy"), Status)


def _bad_body_without(msg, name):
    wire = msgpack.unpackb(encode(msg, "A", 1, 0.0))
    del wire["body"][name]
    return msgpack.packb(wire)


_ANY_WIRE = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**63), 2**64 - 1),
        st.floats(),
        st.text(max_size=4),
        st.sampled_from(["x" * 256, "x" * 257, "é" * 256, "é" * 257, "x" * 4097]),
        st.binary(max_size=3),
        st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=2)),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3),
        st.dictionaries(st.one_of(st.text(max_size=3), st.integers(0, 3)), inner, max_size=3),
    ),
    max_leaves=8,
)


def _valid_wire(type_name):
    simple = {
        "int": st.one_of(st.integers(-(2**63), 2**64 - 1), st.just(0)),
        "float": st.one_of(
            st.floats(allow_nan=False, allow_infinity=False), st.integers(-(2**63), 2**64 - 1)
        ),
        "bool": st.booleans(),
        "str": st.one_of(st.text(max_size=6), st.sampled_from(["x" * 256, "é" * 256])),
        "map<str, any>": st.dictionaries(st.text(max_size=3), _ANY_WIRE, max_size=3),
    }
    if type_name in simple:
        return simple[type_name]
    if type_name.startswith("array<"):
        return st.lists(_valid_wire(type_name[6:-1]), max_size=3)
    return st.dictionaries(_valid_wire("str"), _valid_wire(type_name[9:-1]), max_size=3)


@st.composite
def _payload_and_expect(draw):
    from protocol.messages import schema_table

    types_ = sorted(message_types().values(), key=lambda c: c.TYPE)
    cls = draw(st.sampled_from(types_))
    body = {n: draw(_valid_wire(t)) for n, t in schema_table(cls)}
    env = {
        "v": PROTOCOL_VERSION,
        "t": cls.TYPE,
        "src": draw(_valid_wire("str")),
        "seq": draw(st.integers(0, 2**64 - 1)),
        "time": draw(_valid_wire("float")),
        "body": body,
    }
    for _ in range(draw(st.integers(0, 2))):  # spoil a field of the body or the envelope
        target = draw(st.sampled_from([body, env]))
        name = draw(st.sampled_from([*sorted(target), "x_extra"]))
        if draw(st.booleans()) and name in target:
            del target[name]
        else:
            target[name] = draw(st.one_of(_ANY_WIRE, st.sampled_from([1, True, 1.0, "obs"])))
    payload = msgpack.packb(env, use_bin_type=True)
    if draw(st.integers(0, 9)) == 0:
        payload = payload[: draw(st.integers(0, len(payload)))]
    other = draw(st.sampled_from(types_))
    expect = draw(st.sampled_from([None, cls, other, (cls, other), (other,)]))
    return payload, expect


def _decoded(decoder, payload, expect):
    try:
        env = decoder(payload, expect)
    except ProtocolError as exc:
        return ("error", str(exc))
    return ("ok", env.sender, env.seq, env.time, type(env.body), env.body.to_wire())


@given(_payload_and_expect())
def test_fast_decode_agrees_with_the_general_rules(case):
    """msgspec's typed decode accepts, refuses and reports exactly as the general path."""
    from protocol.messages import _decode_checked

    payload, expect = case
    assert _decoded(decode, payload, expect) == _decoded(_decode_checked, payload, expect)


@given(st.sampled_from(EXAMPLES), st.data())
def test_fast_encode_agrees_with_the_general_rules(msg, data):
    """A body with a bad field is refused by encode exactly as by the general path."""
    import types as pytypes

    import msgspec

    from protocol.messages import _encode_checked

    name = data.draw(st.sampled_from(msg.__struct_fields__))
    value = data.draw(
        st.one_of(
            _ANY_WIRE,
            st.tuples(st.floats(), st.text(max_size=3)),
            st.dictionaries(st.text(max_size=3), st.floats()).map(pytypes.MappingProxyType),
        )
    )
    bad = msgspec.structs.replace(msg, **{name: value})

    def outcome(f):
        try:
            return ("ok", f(bad, "A", 1, 0.5))
        except ProtocolError as exc:
            return ("error", str(exc))
        except (TypeError, ValueError, OverflowError) as exc:  # as plain msgpack raises
            return ("packing", type(exc).__name__)

    assert outcome(encode) == outcome(_encode_checked)


def test_parsed_keys_are_cached_and_refused_keys_refused_every_time():
    from protocol.keys import _parse

    key = KEYS.request("cache-A")
    assert KEYS.parse(key) is KEYS.parse(key) == ParsedKey(KeyKind.REQUEST, "cache-A")
    assert _parse.cache_info().maxsize is not None  # bounded
    for _ in range(2):
        with pytest.raises(ProtocolError, match="not a flexmlfd key"):
            KEYS.parse("flexmlfd/s1/robot/A/nope")
    assert Keys("s2").parse("flexmlfd/s2/robot/A/obs").owner == "A"
    with pytest.raises(ProtocolError, match="not under"):
        Keys("s2").parse(key)


def test_zenoh_errors_on_opening_a_session_are_one_readable_line():
    """Zenoh's own text names Rust source paths; the user gets what failed, where, and
    what to try (real zenoh: a port already taken, a router that is not there)."""
    import socket

    from protocol.errors import TransportError
    from protocol.transport import ZenohTransport

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        with pytest.raises(TransportError) as info:
            ZenohTransport(SessionConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast=False))
    finally:
        taken.close()
    text = str(info.value)
    assert text == (
        f"cannot listen on tcp/127.0.0.1:{port}: the address is in use (another router or "
        "process listens there); choose another port with --listen"
    )
    absent = SessionConfig(
        mode="client", connect=("tcp/127.0.0.1:1",), multicast=False, connect_wait=0.5
    )
    started = time.monotonic()
    with pytest.raises(TransportError) as info:
        ZenohTransport(absent)
    assert time.monotonic() - started < 3, "the client gave up after its --wait"
    text = str(info.value)
    assert text.startswith("cannot reach a zenoh router at tcp/127.0.0.1:1 (gave up after 0.5 s)")
    assert "--wait SECONDS" in text
    assert ".rs:" not in text and "\n" not in text


def test_a_client_waits_for_its_router_by_default_and_a_config_file_decides_its_own(tmp_path):
    client = SessionConfig(mode="client", connect=("tcp/127.0.0.1:1",))
    assert client.client_wait == CLIENT_CONNECT_WAIT
    assert SessionConfig(mode="peer").client_wait is None
    conf = tmp_path / "client.json5"
    conf.write_text("{}")
    from_file = SessionConfig(mode="client", connect=("tcp/h:1",), zenoh_config_file=str(conf))
    assert from_file.client_wait is None
    told = SessionConfig(
        mode="client", connect=("tcp/h:1",), zenoh_config_file=str(conf), connect_wait=60
    )
    assert told.client_wait == 60
    with pytest.raises(ConfigError, match=r"^wait: "):
        SessionConfig(mode="client", connect=("tcp/h:1",), connect_wait=0)
