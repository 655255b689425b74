"""Wire messages: frozen msgspec structs with a strictly validated msgpack codec.

A payload is a msgpack map (the *envelope*)::

    {"v": PROTOCOL_VERSION, "t": <type tag>, "src": <sender id>, "seq": <uint>,
     "time": <sim seconds>, "body": {<fields of the message type>}}

Decoding checks the version, the type tag, that the body has exactly the declared fields
with the declared types, string/list/map sizes and float finiteness. Anything else raises
:class:`ProtocolError` with a message that says what is wrong. The field tables in
docs/protocol.md are generated from the same declarations (``schema_table``).

Two paths implement the same rules. The fast path is msgspec's C decoder: the envelope and
the body are decoded straight into typed structs, the limits and float finiteness are
``msgspec.Meta`` constraints of the field types below (``Str``, ``Floats``, ...), and only
free-form ``Json`` maps are checked in Python. Whenever the fast path refuses a payload,
the general path (plain msgpack and protocol.validation, the checker the scenario loader
uses too) decodes it again and names what is wrong, so error messages do not depend on
msgspec; it also decides the rare
payloads that msgspec refuses and the rules accept (a duplicated map key whose first value
is bad). The fast path must never accept what the general path refuses: tests compare them.
"""

from __future__ import annotations

import functools
import math
import sys
import types
import typing
from collections.abc import Callable
from typing import Annotated, Any, ClassVar, Generic, TypeVar

import msgpack
import msgspec
from msgspec import Meta, Raw

from protocol.errors import ProtocolError
from protocol.validation import JSON, Invalid, Limits, check

# 4: answers name the state judged (seen_at); forget and relabel. 5: a request says
# whether the robot's stored labels around its state agree (hovering). 6: teachers attach
# to the hub over the network (Offer, OfferClosed, TeacherReply). 7: an attached teacher
# relabels its own answer (TeacherReply kind "relabel"). 8: a doubted-label request names
# the stored demonstration it doubts (Request and Offer ``doubted_demo``, ``doubted_action``).
# 9: an offer names the teacher's own answer that stored the doubted label (``doubted_answer``)
PROTOCOL_VERSION = 9
MAX_PAYLOAD_BYTES = 1 << 20
MAX_STR = 256
MAX_ITEMS = 4096
MAX_DEPTH = 6


class OversizedPayload(bytes):
    """A received payload over ``MAX_PAYLOAD_BYTES``, kept as its size alone (empty bytes).

    Transports hand this on in place of such a payload, so that a burst of huge samples
    copies nothing and fills no bounded queue (it would push real messages out); ``decode``
    rejects it as it would the payload itself.
    """

    size: int

    def __new__(cls, size: int) -> OversizedPayload:
        self = super().__new__(cls)
        self.size = size
        return self


def wire_size(payload: bytes) -> int:
    """How many bytes a received payload had on the wire (an oversized one included)."""
    return payload.size if type(payload) is OversizedPayload else len(payload)


Json = JSON
"""Marker for free-form maps (ground truth, world snapshots): checked for plain types only."""

# Field types of the messages, with their limits as msgspec constraints (typing.get_type_hints
# strips them: the general checks and the docs see plain str, float, tuple[str, ...], ...).
Float = Annotated[float, Meta(ge=-sys.float_info.max, le=sys.float_info.max)]
"""A finite float (the bounds refuse nan and ±inf); an int on the wire is converted."""
Str = Annotated[str, Meta(max_length=MAX_STR)]
Strs = Annotated[tuple[Str, ...], Meta(max_length=MAX_ITEMS)]
Floats = Annotated[tuple[Float, ...], Meta(max_length=MAX_ITEMS)]
Ints = Annotated[tuple[int, ...], Meta(max_length=MAX_ITEMS)]
FloatMap = Annotated[dict[Str, Float], Meta(max_length=MAX_ITEMS)]
IntMap = Annotated[dict[Str, int], Meta(max_length=MAX_ITEMS)]
StrMap = Annotated[dict[Str, Str], Meta(max_length=MAX_ITEMS)]

_REGISTRY: dict[str, type[Message]] = {}
M = TypeVar("M", bound="Message")


class Message(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Base of all message bodies. Subclasses are frozen structs with a ``TYPE`` tag."""

    TYPE: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.TYPE:
            if cls.TYPE in _REGISTRY:
                raise TypeError(f"message type {cls.TYPE!r} registered twice")
            _REGISTRY[cls.TYPE] = cls

    def to_wire(self) -> dict[str, Any]:
        return {n: _to_wire(getattr(self, n)) for n in self.__struct_fields__}


def _to_wire(value: Any) -> Any:
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, types.MappingProxyType):
        return dict(value)
    return value


# -- validation ------------------------------------------------------------------------------


_WIRE_LIMITS = Limits(
    max_str=MAX_STR, max_items=MAX_ITEMS, max_depth=MAX_DEPTH, max_json_str=MAX_STR * 16
)


def _check(tp: Any, value: Any, where: str) -> Any:
    """Validate ``value`` against a declared field type (protocol.validation, with the
    wire's limits) and return the normalised value; ProtocolError names the path."""
    try:
        return check(tp, value, where, _WIRE_LIMITS)
    except Invalid as exc:
        raise ProtocolError(str(exc)) from None


class Envelope(msgspec.Struct, frozen=True):
    """A decoded message with its header."""

    sender: str
    seq: int
    time: float
    body: Message


def _encode_checked(body: Message, sender: str, seq: int, time: float) -> bytes:
    """``encode`` by the general path: the body's checks in Python, then plain msgpack."""
    wire = body.to_wire()
    _validate_body(type(body), wire)  # the sender is held to the same contract as receivers
    return msgpack.packb(
        {
            "v": PROTOCOL_VERSION,
            "t": body.TYPE,
            "src": sender,
            "seq": seq,
            "time": time,
            "body": wire,
        },
        use_bin_type=True,
    )


def _validate_body(cls: type[Message], body: Any) -> dict[str, Any]:
    if not isinstance(body, dict):
        raise ProtocolError(f"{cls.TYPE}: body is not a map")
    hints = _hints(cls)
    if body.keys() != hints.keys():
        missing = [n for n in hints if n not in body]
        extra = [k for k in body if k not in hints]
        if missing:
            raise ProtocolError(f"{cls.TYPE}: missing field(s) {', '.join(map(str, missing))}")
        raise ProtocolError(f"{cls.TYPE}: unknown field(s) {', '.join(map(str, extra))}")
    return {name: check(body[name], where) for name, check, where in _field_checks(cls)}


# -- compiled checks: the same rules as ``_check``, with the type inspection done once per
# declared type and a fast path for values that are plainly valid. Anything else takes the
# general path above, so the results and the error messages are those of ``_check``.

_PLAIN: dict[Any, Callable[[Any], bool]] = {
    float: lambda v: type(v) is float and math.isfinite(v),
    int: lambda v: type(v) is int,
    str: lambda v: type(v) is str and len(v) <= MAX_STR,
    bool: lambda v: type(v) is bool,
}


@functools.cache
def _checker(tp: Any) -> Callable[[Any, str], Any]:
    """``check(value, where)`` for one declared field type, equivalent to ``_check``."""
    plain = _PLAIN.get(tp)
    if plain is not None:

        def check_scalar(value: Any, where: str) -> Any:
            return value if plain(value) else _check(tp, value, where)

        return check_scalar
    origin = typing.get_origin(tp)
    if origin is tuple:
        item_plain = _PLAIN.get(typing.get_args(tp)[0])
        if item_plain is not None:

            def check_tuple(value: Any, where: str) -> Any:
                if (
                    type(value) in (list, tuple)
                    and len(value) <= MAX_ITEMS
                    and all(map(item_plain, value))
                ):
                    return tuple(value)
                return _check(tp, value, where)

            return check_tuple
    elif origin is dict and not (tp is Json or tp == dict[str, Any]):
        key_tp, val_tp = typing.get_args(tp)
        key_plain, val_plain = _PLAIN.get(key_tp), _PLAIN.get(val_tp)
        if key_plain is not None and val_plain is not None:

            def check_map(value: Any, where: str) -> Any:
                if (
                    type(value) is dict
                    and len(value) <= MAX_ITEMS
                    and all(map(key_plain, value))
                    and all(map(val_plain, value.values()))
                ):
                    return types.MappingProxyType(dict(value))
                return _check(tp, value, where)

            return check_map
    elif tp is Json or tp == dict[str, Any]:

        def check_json(value: Any, where: str) -> Any:
            if type(value) is dict and _plain_json(value, 0):
                return value
            return _check(tp, value, where)

        return check_json
    return functools.partial(_check, tp)


_JSON_LEAVES = frozenset((bool, int, type(None)))


def _plain_json(value: Any, depth: int) -> bool:
    """Whether the general check would accept a free-form ``value`` unchanged (plain
    lists, string keys, finite floats, short strings, within the limits): a loop of type
    tests without the error paths, so the world's ground truth in every message is cheap
    to check."""
    if depth >= MAX_DEPTH:  # conservative: the general path judges the deepest levels
        return False
    tv = type(value)
    if tv is dict:
        if len(value) > MAX_ITEMS or not all(type(k) is str for k in value):
            return False
        return _plain_values(value.values(), depth)
    if tv is list:
        return len(value) <= MAX_ITEMS and _plain_values(value, depth)
    return False  # tuples, subclasses, anything else: the general path decides


def _plain_values(values: Any, depth: int) -> bool:
    for v in values:
        tv = type(v)
        if tv in _JSON_LEAVES:
            continue
        if tv is float:
            if v - v != 0.0:  # inf or nan
                return False
        elif tv is str:
            if len(v) > MAX_STR * 16:
                return False
        elif not _plain_json(v, depth + 1):
            return False
    return True


_FIELD_CHECKS: dict[type, tuple[tuple[str, Callable[[Any, str], Any], str], ...]] = {}


def _field_checks(cls: type[Message]) -> tuple[tuple[str, Callable[[Any, str], Any], str], ...]:
    checks = _FIELD_CHECKS.get(cls)
    if checks is None:
        checks = tuple((n, _checker(tp), f"{cls.TYPE}.{n}") for n, tp in _hints(cls).items())
        _FIELD_CHECKS[cls] = checks
    return checks


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type[Message]) -> dict[str, Any]:
    if cls not in _HINTS:
        all_hints = typing.get_type_hints(cls)
        _HINTS[cls] = {name: all_hints[name] for name in cls.__struct_fields__}
    return _HINTS[cls]


def _decode_checked(
    payload: bytes, expect: type[M] | tuple[type[Message], ...] | None = None
) -> Envelope:
    """``decode`` by the general path: plain msgpack, then the checks of ``_check``."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise ProtocolError("payload is not bytes")
    if (size := wire_size(payload)) > MAX_PAYLOAD_BYTES:  # an OversizedPayload reaches here
        raise ProtocolError(f"payload of {size} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        raw = msgpack.unpackb(
            payload, raw=False, strict_map_key=True, max_str_len=MAX_PAYLOAD_BYTES, use_list=True
        )
    except Exception as exc:  # msgpack raises several unrelated types on bad input
        raise ProtocolError(f"not valid msgpack: {exc}") from exc
    if not isinstance(raw, dict):
        raise ProtocolError("envelope is not a map")
    version = raw.get("v")
    if type(version) is not int or version != PROTOCOL_VERSION:  # not True, not 1.0
        raise ProtocolError(f"protocol version {version!r} is not {PROTOCOL_VERSION}")
    extra = set(raw) - {"v", "t", "src", "seq", "time", "body"}
    if extra:
        raise ProtocolError(f"envelope has unknown field(s) {', '.join(sorted(map(str, extra)))}")
    tag = raw.get("t")
    cls = _REGISTRY.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise ProtocolError(f"unknown message type {tag!r}")
    if expect is not None:
        allowed = expect if isinstance(expect, tuple) else (expect,)
        if cls not in allowed:
            names = ", ".join(c.TYPE for c in allowed)
            raise ProtocolError(f"message type {tag!r} not accepted here (expected {names})")
    sender = _checker(str)(raw.get("src"), "envelope.src")
    seq = _checker(int)(raw.get("seq"), "envelope.seq")
    if seq < 0:
        raise ProtocolError("envelope.seq is negative")
    time = _checker(float)(raw.get("time"), "envelope.time")
    body = cls(**_validate_body(cls, raw.get("body")))
    return Envelope(sender=sender, seq=seq, time=time, body=body)


# -- the fast path: msgspec ------------------------------------------------------------------

B = TypeVar("B")


class _Wire(msgspec.Struct, Generic[B], forbid_unknown_fields=True):
    """The envelope as msgspec decodes and encodes it (keys in wire order)."""

    v: int
    t: str
    src: Str
    seq: Annotated[int, Meta(ge=0)]
    time: Float
    body: B


class _Fast:
    """msgspec decoders of one message type, built once from its declaration.

    ``envelope`` decodes a whole payload of this type in one call; ``body`` a body alone;
    ``sent`` checks a payload this process encodes (its Json fields are checked in Python,
    as given, before encoding; an envelope it refuses is left to the general path, which
    packs it unchecked as it always did). A type with defaults is decoded into a copy of
    itself whose fields are all required (a missing field is refused on the wire), then
    converted.
    """

    __slots__ = ("body", "convert", "envelope", "json", "sent")

    def __init__(self, cls: type[Message]) -> None:
        hints = typing.get_type_hints(cls, include_extras=True)
        names = cls.__struct_fields__
        self.json = tuple((n, f"{cls.TYPE}.{n}") for n in names if _is_json(hints[n]))
        wire: type = cls
        self.convert: Callable[[Any], Message] | None = None
        if cls.__struct_defaults__:
            wire = _required_copy(cls, [(n, hints[n]) for n in names])
            self.convert = lambda w: cls(*msgspec.structs.astuple(w))
        sent = _required_copy(cls, [(n, Raw if _is_json(hints[n]) else hints[n]) for n in names])
        self.envelope = msgspec.msgpack.Decoder(_Wire[wire])
        self.body = msgspec.msgpack.Decoder(wire)
        self.sent = msgspec.msgpack.Decoder(_Wire[sent])


def _is_json(tp: Any) -> bool:
    return tp is Json or tp == dict[str, Any]


def _required_copy(cls: type[Message], fields: list[tuple[str, Any]]) -> type:
    return msgspec.defstruct(f"_{cls.__name__}Wire", fields, forbid_unknown_fields=True)


def _enc_hook(value: Any) -> Any:
    """What plain msgpack packs and msgspec does not: read-only maps, float subclasses."""
    if isinstance(value, types.MappingProxyType):
        return dict(value)
    if isinstance(value, float):
        return float(value)
    raise TypeError(f"{type(value).__name__} is not a plain value")


_FAST: dict[type, _Fast] = {}  # every registered type, filled at the end of the module
_ENV_RAW = msgspec.msgpack.Decoder(_Wire[Raw])
_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_check_json_field = _checker(Json)


def clip(text: str, limit: int = MAX_STR) -> str:
    """``text`` cut to fit a Str field: a process's own error texts quote what it was
    sent, and must never exceed the limit themselves."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


def encode(body: Message, sender: str, seq: int, time: float) -> bytes:
    """Encode a message body in its envelope. Raises ProtocolError on an invalid body.

    The sender is held to the same contract as receivers: the payload is decoded again
    with the receivers' typed decoder (in C), and Json fields are checked as given.
    So the rules apply to the bytes sent: outside Json fields, a value that msgspec encodes
    as a valid wire value (a set as an array, a UUID or Decimal as a string) is accepted,
    where the general path refused it for its Python type.
    """
    fast = _FAST.get(type(body))
    if fast is not None:
        try:
            for name, where in fast.json:
                value = getattr(body, name)
                if type(value) is not dict:
                    value = _to_wire(value)
                _check_json_field(value, where)
            payload = _ENCODER.encode(_Wire(PROTOCOL_VERSION, body.TYPE, sender, seq, time, body))
            fast.sent.decode(payload)
            return payload
        except Exception:  # the general path names what is wrong (or packs what msgspec cannot)
            pass
    return _encode_checked(body, sender, seq, time)


def decode(payload: bytes, expect: type[M] | tuple[type[Message], ...] | None = None) -> Envelope:
    """Decode and validate a payload. ``expect`` restricts the accepted message types."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise ProtocolError("payload is not bytes")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        body: Any = None
        if type(expect) is not tuple and expect is not None:
            fast = _FAST.get(expect)  # type: ignore[arg-type]
            if fast is not None:
                wire = fast.envelope.decode(payload)
                if wire.t == expect.TYPE:
                    body = wire.body
        else:
            wire = _ENV_RAW.decode(payload)
            cls = _REGISTRY.get(wire.t)
            if cls is not None and (expect is None or cls in expect):
                fast = _FAST[cls]
                body = fast.body.decode(wire.body)
        if body is not None and wire.v == PROTOCOL_VERSION:
            if fast.convert is not None:
                body = fast.convert(body)
            for name, where in fast.json:
                _check_json_field(getattr(body, name), where)
            return Envelope(wire.src, wire.seq, wire.time, body)
    except Exception:  # refused: the general path decides and names what is wrong
        pass
    return _decode_checked(payload, expect)


def message_types() -> dict[str, type[Message]]:
    """Every registered message type by tag (for docs and tests)."""
    return dict(_REGISTRY)


def schema_table(cls: type[Message]) -> list[tuple[str, str]]:
    """(field, type) rows of a message type, in wire order, with language-neutral type names."""
    return [(n, _type_name(tp)) for n, tp in _hints(cls).items()]


def _type_name(tp: Any) -> str:
    if tp is Json or tp == dict[str, Any]:
        return "map<str, any>"
    origin = typing.get_origin(tp)
    if origin is tuple:
        return f"array<{_type_name(typing.get_args(tp)[0])}>"
    if origin is dict:
        k, v = typing.get_args(tp)
        return f"map<{_type_name(k)}, {_type_name(v)}>"
    return {bool: "bool", int: "int", float: "float", str: "str"}[tp]


# -- the messages ----------------------------------------------------------------------------


class Clock(Message):
    """World → all: simulation time (in the envelope), speed factor, episode, and how many
    malformed messages the world has rejected."""

    TYPE: ClassVar[str] = "clock"
    speed: Float
    episode: int
    rejected: int


class Observation(Message):
    """World → robot: one raw sensor reading, by sensor name."""

    TYPE: ClassVar[str] = "obs"
    values: FloatMap
    episode: int


class ActionCommand(Message):
    """Robot → world: start a physical action. ``mode`` is autonomous or demonstrated.

    ``obs_seq`` is the envelope seq of the observation the decision was made on, so the
    world can report the ground truth of what the robot saw.
    """

    TYPE: ClassVar[str] = "act"
    action: Str
    decision_id: int
    mode: Str
    obs_seq: int


class ActionDone(Message):
    """World → robot (and teacher): a physical action finished, or did not happen (ok
    False): refused at once (a busy robot, an unknown action; ``ran`` False), or it ran
    its time with nothing to act on (a sort with no ball at the head; ``ran`` True, so the
    teacher still judges the decision). The robot moves derived counts only on ok."""

    TYPE: ClassVar[str] = "act_done"
    action: Str
    decision_id: int
    mode: Str
    ok: bool
    error: Str
    started_at: Float
    ran: bool


class Status(Message):
    """Robot → all: decision telemetry, published on every decision and as a heartbeat.

    ``state``, ``proposed``, ``reason`` and the confidence/distance fields describe the
    last decision (made by a policy trained on ``policy_size`` demonstrations);
    ``action`` is the last action executed.
    """

    TYPE: ClassVar[str] = "status"
    mode: Str
    features: Strs
    state: Floats
    proposed: Str
    action: Str
    decision_id: int
    policy_size: int
    reason: Str
    confidence: Float
    confidence_threshold: Float
    distance: Float
    distance_threshold: Float
    episode: int
    n_demos: int
    n_corrections: int
    n_requests: int
    clean_episodes: int
    learned: bool
    sent: IntMap
    rejected: int
    autonomy: Float = 0.0  # share of the last decisions taken autonomously (offset start)
    refused: int = 0  # well-formed demonstrations the robot refused (unknown action, ...)


class Request(Message):
    """Robot → hub: a demonstration request opened (``open``) or closed (withdrawn/answered).

    ``hovering`` is true when the robot asks although its nearest stored demonstrations
    around ``state`` (3, all within its distance threshold) carry one and the same
    action: a request the method should not need, counted in the hub's summary.
    A ``doubted_label`` request names the stored demonstration it doubts, the nearest
    one the robot's classifier finds unlikely: ``doubted_demo`` (its id, "" if none) and
    ``doubted_action`` (its label), so that the teacher may relabel a slip.
    """

    TYPE: ClassVar[str] = "request"
    request_id: int
    open: bool
    reason: Str
    features: Strs
    state: Floats
    actions: Strs
    proposed: Str
    confidence: Float
    opened_at: Float
    hovering: bool = False
    doubted_demo: Str = ""
    doubted_action: Str = ""


class Demonstration(Message):
    """Hub → robot: the right action, for a request (kind "request") or a correction.

    For a correction, ``decision_id`` names the wrong autonomous decision (stored with
    that decision's state). For a request, ``seen_at`` is the simulation time of the
    robot's state the teacher judged (-1: the envelope's time, a teacher that answers
    from what it sees as it sends); the robot stores its state as of then.
    """

    TYPE: ClassVar[str] = "demo"
    demo_id: Str
    kind: Str
    action: Str
    request_id: int
    decision_id: int
    seen_at: Float = -1.0


class DemoAck(Message):
    """Robot → hub: the demonstration is stored durably (``stored``) or refused (why)."""

    TYPE: ClassVar[str] = "ack"
    demo_id: Str
    kind: Str
    stored: bool
    error: Str
    action: Str
    state: Floats
    n_demos: int


class DemoEdit(Message):
    """Hub → robot: forget one stored demonstration (``op`` "forget") or give it another
    action (``op`` "relabel", ``action`` the new one; "" for a forget).

    The robot applies it in one SQLite transaction, keeps the old row as history, refits,
    and acknowledges after the commit (EditAck). Sending the same ``edit_id`` again is
    answered with the same acknowledgement and changes nothing.
    """

    TYPE: ClassVar[str] = "edit"
    edit_id: Str
    op: Str
    demo_id: Str
    action: Str


class EditAck(Message):
    """Robot → hub: an edit is committed (``applied``) or refused (``error`` says why);
    ``action`` is the demonstration's action now, ``n_demos`` how many it learns from."""

    TYPE: ClassVar[str] = "edit_ack"
    edit_id: Str
    op: Str
    demo_id: Str
    applied: bool
    error: Str
    action: Str
    n_demos: int


class DemoList(Message):
    """Robot → querier of ``robot/<rid>/demos?after=SEQ``: one page of its stored
    demonstrations in store order, forgotten ones included (history), as columns.

    ``seq`` is the row number the CLI and the TUI show (#N); ``state`` holds
    ``len(features)`` values per demonstration, row after row; ``teacher`` is the sender
    that gave it (a hub, or the group member it was pooled from); ``edited`` is "" or
    what changed it ("forgotten", "relabelled from <action>"); ``more`` says that a page
    after ``seq[-1]`` follows.
    """

    TYPE: ClassVar[str] = "demo_list"
    features: Strs
    seq: Ints
    demo_id: Strs
    kind: Strs
    action: Strs
    teacher: Strs
    sim_time: Floats
    state: Floats
    edited: Strs
    more: bool


class PooledDemo(Message):
    """Robot → its learning group: a demonstration it stored, for every member to learn
    from (common policy). Also the reply, one per demonstration, to a pool query."""

    TYPE: ClassVar[str] = "pooled"
    demo_id: Str
    origin: Str
    kind: Str
    action: Str
    features: Strs
    state: Floats


class SharedUpdate(Message):
    """Robot → teammates: a shared-state feature (F_s) changed to ``value``."""

    TYPE: ClassVar[str] = "shared"
    feature: Str
    value: Float


class CommMessage(Message):
    """Robot → teammates: a communication action and the feature values it sends.

    ``episode`` is the teller's: a told value lasts that episode, so a receiver keeps a
    value sent in the next episode that reaches it before it has seen that episode begin,
    and ignores one from an episode it has left."""

    TYPE: ClassVar[str] = "comm"
    action: Str
    values: FloatMap
    episode: int


class WorldSnapshot(Message):
    """World → viewer/teacher: what the task's drawing needs (``data``, plain maps)."""

    TYPE: ClassVar[str] = "snapshot"
    world: Str
    episode: int
    data: Json


class GroundTruth(Message):
    """Simulator → teacher (simulator-only key): robots' ground truth now, by robot id,
    published with every observation (with the periodic ones, one message for every
    robot; after an action's end, the robot's alone), stamped with that observation's
    time, and with each snapshot. The scripted teacher judges a request by the truth of
    the observation it was asked on."""

    TYPE: ClassVar[str] = "truth"
    truth: Json


class ActionTruth(Message):
    """Simulator → teacher (simulator-only key): the ground truth of robot's situation when
    the observation its decision ``decision_id`` was made on was taken (at the start of
    the action if that is unknown); the oracle judges the action by it. Sent for every
    autonomous physical action that ran, before its ``act_done``."""

    TYPE: ClassVar[str] = "act_truth"
    decision_id: int
    truth: Json


class TeacherStatus(Message):
    """Hub → all: the teacher's queue and load, for frontends and the viewer.

    ``teachers``: the teachers attached over the network now; ``held``: which of them
    holds each robot's request (robot id → teacher name)."""

    TYPE: ClassVar[str] = "teacher"
    teacher: Str
    serving: Str
    queue: Strs
    busy_share: Float
    demos: int
    corrections: int
    phase: Str
    teachers: Strs = ()
    held: StrMap = {}


class Offer(Message):
    """Hub → one attached teacher: a robot's open request, offered to this teacher alone
    until it answers, passes, leaves or lets ``expires_at`` (sim time) pass.

    The request's own fields as the robot sent them (Request), ``queue``: how many
    other requests wait for a teacher now, and ``doubted_answer``: when the doubted label
    was this teacher's own answer (one of its newest, those a "relabel" may name), that
    answer's request id, else -1, so that the teacher can relabel its own slip."""

    TYPE: ClassVar[str] = "offer"
    robot_id: Str
    request_id: int
    reason: Str
    features: Strs
    state: Floats
    actions: Strs
    proposed: Str
    confidence: Float
    opened_at: Float
    expires_at: Float
    queue: int
    doubted_demo: Str = ""
    doubted_action: Str = ""
    doubted_answer: int = -1


class OfferClosed(Message):
    """Hub → the teacher an offer was made to: it ended. ``outcome`` is "answered" (the
    answer went to the robot; ``reason`` "late" for an answer after "withdrawn"),
    "passed", "withdrawn" (the robot closed it or left; the teacher may still answer it
    once, a late answer), "expired", or "refused" (a reply the hub did not take;
    ``reason`` says why)."""

    TYPE: ClassVar[str] = "offer_closed"
    robot_id: Str
    request_id: int
    outcome: Str
    reason: Str


class TeacherReply(Message):
    """Teacher → hub: ``kind`` "answer" (``action`` for request ``request_id`` of
    ``robot_id``, about the state at sim time ``seen_at``, -1: now), "pass" (give the
    request back), "correct" (``action`` is right for autonomous decision
    ``decision_id``) or "relabel" (``action`` replaces the label this teacher gave in its
    answer to request ``request_id``). The envelope's sender is the teacher's name."""

    TYPE: ClassVar[str] = "teacher_reply"
    kind: Str
    robot_id: Str
    request_id: int
    decision_id: int
    action: Str
    seen_at: Float = -1.0


_FAST.update((cls, _Fast(cls)) for cls in _REGISTRY.values())
