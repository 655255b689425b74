"""Review and repair: forget and relabel a stored demonstration, durably, with history,
applied once per edit id, and followed by a refit; the listing over the network."""

from __future__ import annotations

import json
import sqlite3
import threading

import numpy as np
import pytest

from protocol.errors import StoreError
from protocol.keys import Keys
from protocol.messages import DemoEdit, EditAck, decode, encode
from protocol.transport import MemoryTransport
from robot_agent.store import DemoStore, read_history
from teacher_hub.repair import RepairError, fetch_demos, new_edit
from tests.fixtures.harness import memory_session

FEATURES = ("R", "G", "B", "Empty")


def _store(tmp_path) -> DemoStore:
    store = DemoStore(tmp_path / "robot.sqlite", FEATURES)
    for i, action in enumerate(("SortLeft", "SortRight", "Wait")):
        store.add(f"d{i}", "request", action, (float(i), 0.0, 0.0, 0.0), 1.0 + i, i, "hub")
    return store


def test_forget_keeps_the_row_as_history_and_is_applied_once(tmp_path):
    store = _store(tmp_path)
    result = store.edit("e1", "forget", "d1", "", 5.0, "hub")
    assert (result.applied, result.new) == (True, True)
    assert [d.demo_id for d in store.all()] == ["d0", "d2"]
    history = store.history()
    assert [(d.seq, d.demo_id, d.edited) for d in history] == [
        (1, "d0", ""),
        (2, "d1", "forgotten"),
        (3, "d2", ""),
    ]
    assert store.counts()["request"] == 2
    again = store.edit("e1", "forget", "d1", "", 6.0, "hub")
    assert (again.applied, again.new) == (True, False)
    assert not store.edit("e2", "forget", "d1", "", 6.0, "hub").applied  # already forgotten
    assert "d1" in store  # a resent demonstration never comes back
    assert not store.add("d1", "request", "SortRight", (1.0, 0.0, 0.0, 0.0), 7.0, 1)
    assert len(store.all()) == 2


def test_relabel_changes_the_action_and_records_the_old_one(tmp_path):
    store = _store(tmp_path)
    result = store.edit("e1", "relabel", "d0", "Wait", 5.0, "cli")
    assert (result.applied, result.action) == (True, "Wait")
    d0 = store.history()[0]
    assert (d0.action, d0.edited, d0.teacher) == ("Wait", "relabelled from SortLeft", "hub")
    assert not store.edit("e2", "relabel", "d0", "Wait", 5.0, "cli").applied  # no change
    assert not store.edit("e3", "relabel", "nope", "Wait", 5.0, "cli").applied
    refused = store.edit("e1", "forget", "d2", "", 5.0, "cli")  # an edit id names one edit
    assert not refused.applied and "was relabel d0" in refused.error
    db = sqlite3.connect(store.path)
    rows = db.execute("SELECT op, demo_id, old_action, new_action, sender FROM edits").fetchall()
    assert rows == [("relabel", "d0", "SortLeft", "Wait", "cli")]


def test_an_edit_commits_whole_or_not_at_all(tmp_path):
    """The edit's row and the change to the demonstration are one transaction: if the
    second statement fails, the first is rolled back."""
    store = _store(tmp_path)
    store._db.execute(
        "CREATE TRIGGER no_forget BEFORE UPDATE OF forgotten_by ON demos"
        " BEGIN SELECT RAISE(ABORT, 'disk on fire'); END"
    )
    with pytest.raises(StoreError, match="disk on fire"):
        store.edit("e1", "forget", "d1", "", 5.0, "hub")
    assert [d.edited for d in store.history()] == ["", "", ""]
    assert sqlite3.connect(store.path).execute("SELECT COUNT(*) FROM edits").fetchone() == (0,)
    store._db.execute("DROP TRIGGER no_forget")
    assert store.edit("e1", "forget", "d1", "", 5.0, "hub").new  # the same edit, retried


def test_a_schema_2_store_is_migrated_in_place(tmp_path):
    path = tmp_path / "old.sqlite"
    db = sqlite3.connect(path)
    db.executescript(
        """
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        CREATE TABLE demos (seq INTEGER PRIMARY KEY AUTOINCREMENT,
            demo_id TEXT NOT NULL UNIQUE, kind TEXT NOT NULL, action TEXT NOT NULL,
            state TEXT NOT NULL, sim_time REAL NOT NULL, wall_time REAL NOT NULL,
            decision_id INTEGER NOT NULL);
        """
    )
    db.executemany(
        "INSERT INTO meta VALUES (?, ?)", [("schema", "2"), ("features", json.dumps(FEATURES))]
    )
    db.execute(
        "INSERT INTO demos (demo_id, kind, action, state, sim_time, wall_time, decision_id)"
        " VALUES ('old', 'request', 'Wait', '[0, 0, 0, 1]', 3.0, 0.0, 4)"
    )
    db.commit()
    db.close()
    store = DemoStore(path, FEATURES)
    (old,) = store.all()
    assert (old.demo_id, old.action, old.teacher, old.edited) == ("old", "Wait", "", "")
    assert store.edit("e1", "forget", "old", "", 5.0, "hub").applied
    assert read_history(path)[0].edited == "forgotten"


def _taught(tmp_path):
    """Task 1 in memory, taught by the scripted teacher until A has 3 demonstrations (it
    learns from one per colour and one for the empty queue)."""
    s = memory_session(tmp_path)
    agent = s.robots["A"].agent
    assert s.run_until(lambda: agent.n_demos >= 3, 400), s.hub.summary()
    return s, agent


def _policy_size(agent) -> int:
    return agent.learner.current.n_samples


def test_the_hub_forgets_a_demonstration_and_the_robot_refits_without_it(tmp_path):
    s, agent = _taught(tmp_path)
    try:
        keys = Keys(s.scenario.session)
        listed = fetch_demos(MemoryTransport(s.bus), keys, "A", timeout=1.0)
        assert [d.demo_id for d in listed] == [d.demo_id for d in s.robots["A"].store.all()]
        assert listed[0].teacher == "hub" and set(listed[0].state) == set(agent.features)
        target = listed[2]
        before = len(agent.y)
        edit_id = s.hub.forget("A", target.demo_id)
        s.pump()
        ack = s.hub.edits.results[edit_id]
        assert ack.applied and ack.n_demos == before - 1
        assert target.demo_id not in [d.demo_id for d in s.robots["A"].store.all()]
        assert len(agent.y) == _policy_size(agent) == before - 1
        again = fetch_demos(MemoryTransport(s.bus), keys, "A", timeout=1.0)
        assert [d.edited for d in again if d.demo_id == target.demo_id] == ["forgotten"]
        # a resend of the same edit (its acknowledgement lost) changes nothing
        edit = DemoEdit(edit_id, "forget", target.demo_id, "")
        agent.handle(keys.edit("A"), encode(edit, "hub", 10**6, agent.now))
        assert len(agent.y) == before - 1 and agent.refusals.count == 0
    finally:
        s.close()


def test_the_hub_relabels_a_demonstration_and_the_policy_learns_the_new_label(tmp_path):
    s, agent = _taught(tmp_path)
    try:
        demo = s.robots["A"].store.all()[0]
        other = next(a for a in agent.actions if a != demo.action)
        edit_id = s.hub.relabel("A", demo.demo_id, other)
        s.pump()
        assert s.hub.edits.results[edit_id].action == other
        assert s.robots["A"].store.all()[0].action == other
        i = [tuple(x) for x in agent.X].index(demo.state)
        assert agent.y[i] == other
        assert other in agent.learner.current.classes
    finally:
        s.close()


def test_refused_edits_say_why_and_change_nothing(tmp_path):
    s, agent = _taught(tmp_path)
    keys = Keys(s.scenario.session)
    acks = []
    MemoryTransport(s.bus).subscribe(
        keys.edit_ack("A"), lambda _k, p: acks.append(decode(p, EditAck).body)
    )
    try:
        before = len(agent.y)
        demo_id = s.robots["A"].store.all()[0].demo_id
        for i, edit in enumerate(
            (
                DemoEdit("x1", "forget", "no-such-demo", ""),
                DemoEdit("x2", "relabel", demo_id, "Dance"),
                DemoEdit("x3", "shred", demo_id, ""),
            )
        ):
            agent.handle(keys.edit("A"), encode(edit, "hub", 10**6 + i, agent.now))
        assert [a.applied for a in acks] == [False, False, False]
        assert "no demonstration" in acks[0].error and "unknown action" in acks[1].error
        assert "unknown edit" in acks[2].error
        rejected = agent.rejections.count
        world = DemoEdit("x4", "forget", demo_id, "")  # only a hub may edit
        agent.handle(keys.edit("A"), encode(world, "world", 10**6 + 9, agent.now))
        assert agent.rejections.count == rejected + 1 and len(acks) == 3
        assert len(agent.y) == before and agent.refusals.count == 3
    finally:
        s.close()


def test_forgetting_every_demonstration_leaves_no_policy(tmp_path):
    s, agent = _taught(tmp_path)
    try:
        for demo in s.robots["A"].store.all():
            s.hub.forget("A", demo.demo_id)
        s.pump()
        assert agent.y == [] and agent.learner.current is None
        assert not s.hub.edits.unacked
    finally:
        s.close()


def test_new_edit_checks_its_arguments():
    assert new_edit("relabel", "d1", "Wait").action == "Wait"
    with pytest.raises(ValueError, match="names the new action"):
        new_edit("relabel", "d1")
    with pytest.raises(ValueError, match="one of forget, relabel"):
        new_edit("delete", "d1")


def test_a_listing_of_a_robot_that_does_not_answer_is_an_error(tmp_path):
    s = memory_session(tmp_path, with_hub=False)
    try:
        with pytest.raises(RepairError, match="robot Z did not answer"):
            fetch_demos(MemoryTransport(s.bus), Keys(s.scenario.session), "Z", timeout=0.1)
    finally:
        s.close()


def test_a_long_listing_comes_in_pages(tmp_path, monkeypatch):
    s = memory_session(tmp_path, with_hub=False)
    try:
        store, names = s.robots["A"].store, s.robots["A"].agent.features
        n = 3 * (4096 // len(names)) + 5  # three full pages and a bit
        for i in range(n):
            store.add(f"d{i}", "request", "Wait", (float(i),) * len(names), 1.0, i)
        listed = fetch_demos(MemoryTransport(s.bus), Keys(s.scenario.session), "A", timeout=1.0)
        assert [d.seq for d in listed] == list(range(1, n + 1))
        assert np.allclose([d.state[names[-1]] for d in listed], np.arange(n))
    finally:
        s.close()


def test_a_store_file_appears_with_its_tables(tmp_path):
    """A reader that finds the file (``demos list`` of a robot that is just starting)
    finds its tables: the store is created beside its path and moved in."""
    seen = []
    stop = threading.Event()
    paths = [tmp_path / f"robot-{i}.sqlite" for i in range(20)]

    def read() -> None:
        while not stop.is_set():
            for path in paths:
                if path.exists():
                    with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as conn:
                        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master")}
                    seen.append({"demos", "edits"} <= tables)

    reader = threading.Thread(target=read)
    reader.start()
    try:
        (tmp_path / "robot-0.sqlite.new").write_text("a draft left by a crash")
        for path in paths:
            DemoStore(path, ("R", "G", "B")).close()
    finally:
        stop.set()
        reader.join()
    assert seen and all(seen)
    assert not list(tmp_path.glob("*.new"))
