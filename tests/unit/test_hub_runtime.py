"""The hub process's runtime on an in-memory transport: what it counts before it stops."""

from __future__ import annotations

import json

from protocol.keys import Keys
from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from protocol.transport import MemoryBus, MemoryTransport
from teacher_hub.node import HubConfig, HubRuntime
from tests.fixtures.harness import TASK1


def test_messages_queued_when_the_hub_stops_are_counted_in_its_summary(tmp_path):
    """The loop has ended (the evaluation is done) with samples still in the inbox: close
    handles them before it writes the summary, so a rejected message is not lost."""
    sc = load_scenario(TASK1, data_dir=str(tmp_path))
    bus = MemoryBus()
    cfg = HubConfig(sc, SessionConfig(session=sc.session))
    runtime = HubRuntime(cfg, MemoryTransport(bus))
    sender = MemoryTransport(bus)
    keys = Keys(sc.session)
    try:
        for _ in range(3):
            sender.put(keys.status("A"), b"\xc1 not msgpack")
        assert runtime.hub.rejections.count == 0  # queued, not yet handled
        summary = runtime.close()
    finally:
        sender.close()
    assert summary["hub_rejected"] == 3
    assert json.loads(cfg.summary_file.read_text())["hub_rejected"] == 3
