"""Every key expression of the system, built and parsed in one place.

All keys live under ``flexmlfd/<session>/`` so several sessions can share one zenoh
network. Ids are single key chunks of ``[A-Za-z0-9_-]`` so that wildcards (``*``, ``**``)
can never be smuggled in through an id and no chunk starts with ``@``.
See docs/protocol.md for the table of keys.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from enum import StrEnum

from protocol.errors import ProtocolError

ROOT = "flexmlfd"
_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_id(value: str, what: str = "id") -> str:
    """Return ``value`` if it is a valid single-chunk id, else raise ProtocolError."""
    if not isinstance(value, str) or not _ID.match(value):
        raise ProtocolError(f"{what} {value!r} is not 1-64 characters of [A-Za-z0-9_-]")
    return value


class KeyKind(StrEnum):
    """What a key is for; the value is the key's suffix after the id (for parsing)."""

    ROBOT_TOKEN = "robot"
    OBS = "obs"
    ACT = "act"
    ACT_DONE = "act/done"
    STATUS = "status"
    REQUEST = "request"
    DEMO = "demo"
    ACK = "ack"
    EDIT = "edit"
    EDIT_ACK = "edit/ack"
    DEMOS = "demos"
    SHARED = "shared"
    COMM = "comm"
    HUB_TOKEN = "hub"
    VIEWER_TOKEN = "viewer"
    TEACHER = "teacher"
    OFFER = "hub/offer"
    TEACHER_TOKEN = "teacher/token"
    TEACHER_REPLY = "teacher/reply"
    WORLD_TOKEN = "world/alive"
    CLOCK = "world/clock"
    SNAPSHOT = "world/snapshot"
    GROUP_DEMOS = "group/demos"
    GROUP_POOL = "group/pool"
    GROUND_TRUTH = "sim/truth"
    ACT_TRUTH = "sim/act_truth"


@dataclass(frozen=True)
class ParsedKey:
    """A key expression taken apart: its kind, the robot/hub/group id, and an extra chunk."""

    kind: KeyKind
    owner: str = ""
    name: str = ""


_ROBOT_SUFFIXES = {
    (): KeyKind.ROBOT_TOKEN,
    ("obs",): KeyKind.OBS,
    ("act",): KeyKind.ACT,
    ("act", "done"): KeyKind.ACT_DONE,
    ("status",): KeyKind.STATUS,
    ("request",): KeyKind.REQUEST,
    ("demo",): KeyKind.DEMO,
    ("ack",): KeyKind.ACK,
    ("edit",): KeyKind.EDIT,
    ("edit", "ack"): KeyKind.EDIT_ACK,
    ("demos",): KeyKind.DEMOS,
}


@dataclass(frozen=True)
class Keys:
    """Key expressions of one session (``flexmlfd/<session>/...``)."""

    session: str

    def __post_init__(self) -> None:
        check_id(self.session, "session name")

    @property
    def root(self) -> str:
        return f"{ROOT}/{self.session}"

    # -- robots -------------------------------------------------------------------------
    def robot_token(self, rid: str) -> str:
        """Liveliness token of a robot process (presence)."""
        return f"{self.root}/robot/{check_id(rid, 'robot id')}"

    def relearning_token(self, rid: str) -> str:
        """Liveliness token a robot holds while the re-learn that includes its newest
        demonstration runs; the world's clock waits for it (world.hold_for_relearn)."""
        return self._robot(rid, "relearning")

    def _robot(self, rid: str, suffix: str) -> str:
        return f"{self.robot_token(rid)}/{suffix}"

    def obs(self, rid: str) -> str:
        return self._robot(rid, "obs")

    def act(self, rid: str) -> str:
        return self._robot(rid, "act")

    def act_done(self, rid: str) -> str:
        return self._robot(rid, "act/done")

    def status(self, rid: str) -> str:
        return self._robot(rid, "status")

    def request(self, rid: str) -> str:
        return self._robot(rid, "request")

    def demo(self, rid: str) -> str:
        return self._robot(rid, "demo")

    def ack(self, rid: str) -> str:
        return self._robot(rid, "ack")

    def edit(self, rid: str) -> str:
        """Forget or relabel one of the robot's stored demonstrations (hub → robot)."""
        return self._robot(rid, "edit")

    def edit_ack(self, rid: str) -> str:
        return self._robot(rid, "edit/ack")

    def demos(self, rid: str) -> str:
        """Queryable of the robot's stored demonstrations (``?after=SEQ`` pages on)."""
        return self._robot(rid, "demos")

    def shared(self, rid: str, feature: str) -> str:
        return self._robot(rid, f"shared/{check_id(feature, 'feature name')}")

    def comm(self, rid: str, action: str) -> str:
        return self._robot(rid, f"comm/{check_id(action, 'action name')}")

    def all_shared(self, rid: str) -> str:
        """Every shared feature of one robot: ``robot/<rid>/shared/*``."""
        return self._robot(rid, "shared/*")

    def all_comm(self, rid: str) -> str:
        return self._robot(rid, "comm/*")

    # -- hub, world, groups ----------------------------------------------------------------
    def hub_token(self, hid: str) -> str:
        return f"{self.root}/hub/{check_id(hid, 'hub id')}"

    def teacher(self, hid: str) -> str:
        """Teacher telemetry of a hub: queue, who is served, load."""
        return f"{self.hub_token(hid)}/teacher"

    def offer(self, hid: str, name: str) -> str:
        """Requests a hub offers to one attached teacher, and how each offer ended."""
        return f"{self.hub_token(hid)}/offer/{check_id(name, 'teacher name')}"

    def all_offers(self, name: str) -> str:
        """Offers to one teacher from any hub of the session."""
        return f"{self.root}/hub/*/offer/{check_id(name, 'teacher name')}"

    def teacher_token(self, name: str) -> str:
        """Liveliness token of a teacher attached to the hub over the network."""
        return f"{self.root}/teacher/{check_id(name, 'teacher name')}"

    def teacher_reply(self, name: str) -> str:
        """A teacher's answers, passes and corrections (teacher → hub)."""
        return f"{self.teacher_token(name)}/reply"

    @property
    def all_teacher_tokens(self) -> str:
        return f"{self.root}/teacher/*"

    @property
    def all_teacher_replies(self) -> str:
        return f"{self.root}/teacher/*/reply"

    def viewer_token(self, vid: str) -> str:
        """Liveliness token of a viewer bridge (presence; ``flexmlfd list`` shows it)."""
        return f"{self.root}/viewer/{check_id(vid, 'viewer id')}"

    @property
    def world_token(self) -> str:
        """Liveliness token of the world process."""
        return f"{self.root}/world/alive"

    @property
    def clock(self) -> str:
        return f"{self.root}/world/clock"

    @property
    def snapshot(self) -> str:
        return f"{self.root}/world/snapshot"

    # -- simulator only: a deployment with real robots has no publisher here -------------
    @property
    def ground_truth(self) -> str:
        """Every robot's ground truth, for the scripted teacher (GroundTruth)."""
        return f"{self.root}/sim/truth"

    def act_truth(self, rid: str) -> str:
        """The truth a robot's physical action is judged by (ActionTruth)."""
        return f"{self.root}/sim/robot/{check_id(rid, 'robot id')}/act_truth"

    @property
    def all_act_truths(self) -> str:
        return f"{self.root}/sim/robot/*/act_truth"

    @property
    def all_sim(self) -> str:
        """Everything the simulator publishes for teachers: ``sim/**``."""
        return f"{self.root}/sim/**"

    def group_demos(self, gid: str) -> str:
        """Demonstrations pooled by the members of a learning group, as they are stored."""
        return f"{self.root}/group/{check_id(gid, 'group id')}/demos"

    def group_pool(self, gid: str, rid: str = "*") -> str:
        """Queryable of one member's pool (``*``: every member's), for late joiners."""
        rid = rid if rid == "*" else check_id(rid, "robot id")
        return f"{self.root}/group/{check_id(gid, 'group id')}/pool/{rid}"

    # -- wildcards -------------------------------------------------------------------------
    @property
    def all_robot_tokens(self) -> str:
        return f"{self.root}/robot/*"

    @property
    def all_relearning_tokens(self) -> str:
        return f"{self.root}/robot/*/relearning"

    @property
    def all_hub_tokens(self) -> str:
        return f"{self.root}/hub/*"

    @property
    def all_viewer_tokens(self) -> str:
        return f"{self.root}/viewer/*"

    def all_robots(self, suffix: str) -> str:
        """``robot/*/<suffix>``, e.g. ``all_robots("request")``."""
        return f"{self.root}/robot/*/{suffix}"

    @property
    def everything(self) -> str:
        return f"{self.root}/**"

    # -- parsing ---------------------------------------------------------------------------
    def parse(self, key: str) -> ParsedKey:
        """Take a concrete key of this session apart; ProtocolError if it is not one of ours.

        Keys repeat (every message of a stream has the same one), so parsed keys are kept in
        a bounded cache; a key that is refused is not cached and is refused every time."""
        return _parse(self.session, key)


@functools.lru_cache(maxsize=4096)
def _parse(session: str, key: str) -> ParsedKey:
    prefix = f"{ROOT}/{session}/"
    if not key.startswith(prefix):
        raise ProtocolError(f"key {key!r} is not under {prefix!r}")
    chunks = tuple(key[len(prefix) :].split("/"))
    head, rest = chunks[0], chunks[1:]
    if head == "robot" and rest:
        rid, tail = check_id(rest[0], "robot id"), rest[1:]
        if tail in _ROBOT_SUFFIXES:
            return ParsedKey(_ROBOT_SUFFIXES[tail], rid)
        if len(tail) == 2 and tail[0] in ("shared", "comm"):
            return ParsedKey(KeyKind(tail[0]), rid, check_id(tail[1], "name"))
    elif head == "hub" and rest:
        hid = check_id(rest[0], "hub id")
        if len(rest) == 1:
            return ParsedKey(KeyKind.HUB_TOKEN, hid)
        if rest[1:] == ("teacher",):
            return ParsedKey(KeyKind.TEACHER, hid)
        if len(rest) == 3 and rest[1] == "offer":
            return ParsedKey(KeyKind.OFFER, hid, check_id(rest[2], "teacher name"))
    elif head == "teacher" and rest:
        name = check_id(rest[0], "teacher name")
        if len(rest) == 1:
            return ParsedKey(KeyKind.TEACHER_TOKEN, name)
        if rest[1:] == ("reply",):
            return ParsedKey(KeyKind.TEACHER_REPLY, name)
    elif head == "viewer" and len(rest) == 1:
        return ParsedKey(KeyKind.VIEWER_TOKEN, check_id(rest[0], "viewer id"))
    elif head == "world" and rest in (("clock",), ("snapshot",), ("alive",)):
        return ParsedKey(KeyKind(f"world/{rest[0]}"))
    elif head == "sim" and rest == ("truth",):
        return ParsedKey(KeyKind.GROUND_TRUTH)
    elif head == "sim" and len(rest) == 3 and rest[0] == "robot" and rest[2] == "act_truth":
        return ParsedKey(KeyKind.ACT_TRUTH, check_id(rest[1], "robot id"))
    elif head == "group" and len(rest) == 2 and rest[1] == "demos":
        return ParsedKey(KeyKind.GROUP_DEMOS, check_id(rest[0], "group id"))
    elif head == "group" and len(rest) == 3 and rest[1] == "pool":
        gid = check_id(rest[0], "group id")
        return ParsedKey(KeyKind.GROUP_POOL, gid, check_id(rest[2], "robot id"))
    raise ProtocolError(f"key {key!r} is not a flexmlfd key")
