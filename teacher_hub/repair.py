"""Review and repair of a robot's demonstrations over the network.

Listing asks the robot's ``demos`` queryable page by page (DemoList); an edit is a
DemoEdit sent until the robot's EditAck for its ``edit_id`` arrives (the robot applies an
``edit_id`` once, so a resend after a lost acknowledgement changes nothing). The hub's
terminal UI and ``flexmlfd demos`` use the same pieces.
"""

from __future__ import annotations

import queue
import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass

from protocol.channel import Outbox
from protocol.errors import FlexmlfdError
from protocol.keys import Keys
from protocol.messages import DemoEdit, DemoList, EditAck, decode
from protocol.transport import Transport

__all__ = [
    "DemoRecord",
    "EditTracker",
    "RepairError",
    "apply_edit",
    "fetch_demos",
    "new_edit",
    "records",
]

EDIT_OPS = ("forget", "relabel")
RESEND_EVERY = 0.5  # wall seconds between resends of an unacknowledged edit
MAX_PAGES = 1000  # a robot that keeps saying "more" is not believed for ever


class RepairError(FlexmlfdError):
    """A listing or an edit could not be done: the robot did not answer, or refused."""


@dataclass(frozen=True)
class DemoRecord:
    """One stored demonstration as the robot reports it."""

    seq: int
    demo_id: str
    kind: str
    action: str
    teacher: str
    sim_time: float
    state: Mapping[str, float]
    edited: str  # "", "forgotten", "relabelled from <action>"

    @property
    def active(self) -> bool:
        """Whether the robot learns from it (it is not forgotten)."""
        return self.edited != "forgotten"

    def state_text(self) -> str:
        return " ".join(f"{k}={v:.4g}" for k, v in self.state.items())


def records(page: DemoList) -> list[DemoRecord]:
    """The rows of one DemoList page; RepairError if its columns do not line up."""
    n, d = len(page.seq), len(page.features)
    columns = (page.demo_id, page.kind, page.action, page.teacher, page.sim_time, page.edited)
    if any(len(c) != n for c in columns) or len(page.state) != n * d:
        raise RepairError(f"a demonstration list of {n} rows has columns of other lengths")
    return [
        DemoRecord(
            page.seq[i],
            page.demo_id[i],
            page.kind[i],
            page.action[i],
            page.teacher[i],
            page.sim_time[i],
            dict(zip(page.features, page.state[i * d : (i + 1) * d], strict=True)),
            page.edited[i],
        )
        for i in range(n)
    ]


def fetch_demos(transport: Transport, keys: Keys, rid: str, timeout: float) -> list[DemoRecord]:
    """Every stored demonstration of a live robot, forgotten ones too, in store order."""
    out: list[DemoRecord] = []
    after = 0
    for _ in range(MAX_PAGES):
        replies = transport.get(f"{keys.demos(rid)}?after={after}", timeout=timeout)
        if not replies:
            raise RepairError(f"robot {rid} did not answer within {timeout:g} s")
        env = decode(replies[0][1], DemoList)
        if env.sender != rid:
            raise RepairError(f"a reply for robot {rid} came from {env.sender!r}")
        page = env.body
        assert isinstance(page, DemoList)
        rows = records(page)
        out += rows
        if not page.more or not rows:
            return out
        after = rows[-1].seq
    raise RepairError(f"robot {rid} listed more than {MAX_PAGES} pages")


def new_edit(op: str, demo_id: str, action: str = "", prefix: str = "edit") -> DemoEdit:
    """A DemoEdit with a fresh id; ValueError names a bad ``op`` or a missing action."""
    if op not in EDIT_OPS:
        raise ValueError(f"edit must be one of {', '.join(EDIT_OPS)}, got {op!r}")
    if (op == "relabel") != bool(action):
        raise ValueError("a relabel names the new action; a forget names none")
    return DemoEdit(f"{prefix}-{uuid.uuid4().hex[:12]}", op, demo_id, action)


def apply_edit(
    transport: Transport, out: Outbox, keys: Keys, rid: str, edit: DemoEdit, timeout: float
) -> EditAck:
    """Send ``edit`` to a live robot until it acknowledges (resending every
    RESEND_EVERY s); RepairError if no acknowledgement comes within ``timeout``."""
    acks: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    sub = transport.subscribe(keys.edit_ack(rid), lambda _key, payload: acks.put(payload))
    try:
        deadline = time.monotonic() + timeout
        next_send = 0.0
        while (now := time.monotonic()) < deadline:
            if now >= next_send:
                out.send(keys.edit(rid), edit)
                next_send = now + RESEND_EVERY
            try:
                payload = acks.get(timeout=min(next_send, deadline) - now)
            except queue.Empty:
                continue
            ack = _matching_ack(payload, rid, edit)
            if ack is not None:
                return ack
    finally:
        sub.close()
    raise RepairError(f"robot {rid} did not acknowledge {edit.op} of {edit.demo_id}")


def _matching_ack(payload: bytes, rid: str, edit: DemoEdit) -> EditAck | None:
    try:
        env = decode(payload, EditAck)
    except FlexmlfdError:
        return None
    ack = env.body
    assert isinstance(ack, EditAck)
    return ack if env.sender == rid and ack.edit_id == edit.edit_id else None


class EditTracker:
    """The hub's edits in flight: resent until acknowledged, then kept as a result."""

    def __init__(self, out: Outbox, keys: Keys, results_kept: int = 100) -> None:
        self.out = out
        self.keys = keys
        self.unacked: dict[str, tuple[str, DemoEdit]] = {}  # edit id -> (robot, edit)
        self.results: dict[str, EditAck] = {}
        self._results_kept = results_kept
        self._next_resend = 0.0

    def send(self, rid: str, edit: DemoEdit) -> None:
        self.unacked[edit.edit_id] = (rid, edit)
        self.out.send(self.keys.edit(rid), edit)

    def acknowledged(self, rid: str, ack: EditAck) -> bool:
        """Record an acknowledgement; False if it is for no edit of ours to that robot."""
        sent = self.unacked.get(ack.edit_id)
        if sent is None or sent[0] != rid:
            return False
        del self.unacked[ack.edit_id]
        self.results[ack.edit_id] = ack
        while len(self.results) > self._results_kept:
            self.results.pop(next(iter(self.results)))
        return True

    def resend_due(self) -> None:
        now = time.monotonic()
        if now < self._next_resend:
            return
        self._next_resend = now + RESEND_EVERY
        for rid, edit in list(self.unacked.values()):
            self.out.send(self.keys.edit(rid), edit)
