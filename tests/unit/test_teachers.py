"""Several teachers, one fleet: teachers attached to the hub over the bus (in memory).

The hub offers each request to one attached teacher at a time; answers from anyone else
are refused with a reason; a teacher that leaves gives its request back to the queue.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

import msgspec

from protocol.channel import Outbox
from protocol.keys import Keys
from protocol.messages import Offer, OfferClosed, TeacherReply, TeacherStatus, decode, encode
from protocol.scenario import load_scenario
from protocol.transport import MemoryTransport
from teacher_hub.client import TeacherClient
from teacher_hub.seats import LOCAL
from teacher_hub.selection import PendingRequest
from tests.fixtures.harness import MemorySession, attach_teacher, memory_session
from tests.fixtures.paths import BALLSORT

TASK1 = BALLSORT + "task1.toml"
TASK2_SHARED = BALLSORT + "task2-shared.toml"


def _stored_requests(session: MemorySession) -> dict[str, int]:
    out = {}
    for rid, robot in session.robots.items():
        with sqlite3.connect(robot.store.path) as con:
            (n,) = con.execute("SELECT COUNT(*) FROM demos WHERE kind = 'request'").fetchone()
        out[rid] = n
    return out


def _listen(session: MemorySession, key: str) -> list:
    """Every message published on ``key`` from now on, decoded."""
    heard: list = []
    MemoryTransport(session.bus).subscribe(key, lambda k, p: heard.append(decode(p).body))
    return heard


def _ann_holding(tmp_path) -> tuple[MemorySession, TeacherClient, PendingRequest]:
    """A Task 1 session whose hub has no frontend of its own, and teacher ann attached
    and holding the first request offered to her."""
    session = memory_session(tmp_path, teacher="none")
    ann = attach_teacher(session, "ann")
    assert session.run_until(lambda: bool(ann.desk.pending), max_sim_time=60)
    return session, ann, next(iter(ann.desk.pending.values()))


def test_two_attached_teachers_teach_a_fleet_and_each_request_is_answered_once(tmp_path):
    session = memory_session(tmp_path, teacher="none")
    ann = attach_teacher(session, "ann", seed=1)
    bob = attach_teacher(session, "bob", seed=2)
    keys = Keys(session.scenario.session)
    to_ann = _listen(session, keys.offer("hub", "ann"))
    to_bob = _listen(session, keys.offer("hub", "bob"))
    hub = session.hub
    assert hub is not None
    try:
        assert session.run_until(lambda: hub.all_learned_at is not None, max_sim_time=900)
        offers = [m for m in to_ann + to_bob if isinstance(m, Offer)]
        # no request was ever offered to both teachers, and each was offered once
        ids = [(m.robot_id, m.request_id) for m in offers]
        assert len(ids) == len(set(ids))
        answered = ann.desk.answers + bob.desk.answers
        assert ann.desk.answers > 0 and bob.desk.answers > 0
        stored = _stored_requests(session)
        assert sum(stored.values()) == answered == len(hub.waits) + hub.late_answered
        summary = hub.summary()
        teachers = summary["teachers"]
        assert set(teachers) == {"ann", "bob"}  # the hub's own frontend is "none"
        assert teachers["ann"]["answers"] == ann.desk.answers
        assert teachers["bob"]["answers"] == bob.desk.answers
        assert teachers["ann"]["refused"] == teachers["bob"]["refused"] == 0
        assert 0 < teachers["ann"]["busy_share"] < 1
        assert teachers["ann"]["reaction_mean"] > 0
        closed = [m.outcome for m in to_ann + to_bob if isinstance(m, OfferClosed)]
        assert closed.count("answered") == answered
    finally:
        session.close()


def test_an_answer_from_a_teacher_the_request_was_not_offered_to_is_refused(tmp_path):
    session, _ann, held = _ann_holding(tmp_path)
    keys = Keys(session.scenario.session)
    hub = session.hub
    assert hub is not None
    try:
        attach_teacher(session, "bob")
        to_bob = _listen(session, keys.offer("hub", "bob"))
        rogue = MemoryTransport(session.bus)
        Outbox(rogue, "bob", lambda: hub.now).send(
            keys.teacher_reply("bob"),
            TeacherReply("answer", held.robot_id, held.request_id, 0, "Wait"),
        )
        session.pump()
        refusals = [m for m in to_bob if isinstance(m, OfferClosed) and m.outcome == "refused"]
        assert len(refusals) == 1
        assert (
            refusals[0].reason
            == f"request {held.request_id} of {held.robot_id} is not offered to bob"
        )
        assert hub.summary()["teachers"]["bob"]["refused"] == 1
        assert sum(_stored_requests(session).values()) == 0  # nothing was stored
        assert hub.offered[held.robot_id] == "ann"  # still ann's
    finally:
        session.close()


def test_a_request_held_by_a_teacher_that_leaves_is_offered_to_another(tmp_path):
    session, ann, held = _ann_holding(tmp_path)
    hub = session.hub
    assert hub is not None
    try:
        ann.close()  # its liveliness token goes: the process ended or its network went
        session.pump()
        assert held.robot_id not in hub.offered  # back in the queue
        assert hub.summary()["teachers"]["ann"]["returned"] == 1
        bob = attach_teacher(session, "bob")
        session.pump()
        assert hub.offered[held.robot_id] == "bob"
        assert (held.robot_id, held.request_id) in {
            (p.robot_id, p.request_id) for p in bob.desk.pending.values()
        }
        assert session.run_until(lambda: bob.desk.answers >= 1, max_sim_time=120)
        assert sum(_stored_requests(session).values()) == bob.desk.answers
    finally:
        session.close()


def test_a_pass_goes_to_the_next_free_teacher_and_the_hub_frontend_keeps_off_held_ones(
    tmp_path,
):
    session, ann, held = _ann_holding(tmp_path)
    keys = Keys(session.scenario.session)
    hub = session.hub
    assert hub is not None
    try:
        assert hub.local_queue == [r for r in hub.queue if r.robot_id != held.robot_id]
        assert not hub.demonstrate(held.robot_id, held.request_id, "Wait")  # ann holds it
        assert hub.offered[held.robot_id] == "ann"
        assert ann.desk.pass_back(held.robot_id)  # ann gives it back (the TUI's x)
        assert not ann.desk.pending and ann.desk.robots[held.robot_id].request is None
        assert not ann.desk.pass_back(held.robot_id)  # nothing more to pass
        session.pump()
        assert hub.offered.get(held.robot_id) is None  # nobody else is attached
        assert ann.desk.outcomes == {"passed": 1}
        statuses = _listen(session, keys.teacher("hub"))
        bob = attach_teacher(session, "bob")
        session.pump()
        assert hub.offered.get(held.robot_id) == "bob"
        hub.publish_teacher_status()
        session.pump()
        status = statuses[-1]  # what frontends and flexmlfd list are told
        assert set(status.teachers) == {"ann", "bob"}
        assert status.held[held.robot_id] == "bob"
        figures = hub.summary()["teachers"]
        assert figures["ann"]["passes"] == 1
        assert LOCAL not in figures
        assert bob.desk.pending
    finally:
        session.close()


def test_a_newer_request_of_the_same_robot_ends_the_offer_of_the_old_one(tmp_path):
    """A robot's request that replaces its open one (the close not heard, as across a hub
    restart) frees the teacher that held the old one, and is offered afresh."""
    session, _ann, held = _ann_holding(tmp_path)
    keys = Keys(session.scenario.session)
    hub = session.hub
    assert hub is not None
    try:
        to_ann = _listen(session, keys.offer("hub", "ann"))
        asked = hub.robots[held.robot_id].request
        assert asked is not None
        newer = msgspec.structs.replace(asked, request_id=asked.request_id + 100)
        Outbox(MemoryTransport(session.bus), held.robot_id, lambda: hub.now).send(
            keys.request(held.robot_id), newer
        )
        session.pump()
        closed = [m for m in to_ann if isinstance(m, OfferClosed)]
        assert [(m.request_id, m.outcome) for m in closed][:1] == [(held.request_id, "withdrawn")]
        offers = [m for m in to_ann if isinstance(m, Offer)]
        assert offers and offers[0].request_id == asked.request_id + 100  # ann is offered it
    finally:
        session.close()


def test_flexmlfd_list_counts_an_attached_teacher_as_a_member():
    from deploy.traffic import _on_status, _on_token

    keys = Keys("s1")
    members: dict = {}
    _on_token(keys, members, keys.teacher_token("ann"), True)
    assert [(m.kind, m.name, m.online) for m in members.values()] == [("teacher", "ann", True)]
    _on_token(keys, members, keys.teacher_token("ann"), False)
    assert not members[("teacher", "ann")].online
    status = TeacherStatus(
        "none", "", ("A", "B"), 0.0, 3, 0, "learning", ("ann", "bob"), {"A": "ann"}
    )
    _on_status(keys, members, keys.teacher("hub"), encode(status, "hub", 1, 2.0))
    assert members[("hub", "hub")].detail.endswith("; attached ann (A), bob (free)")


def test_attached_teachers_correct_wrong_autonomous_actions_once_each(tmp_path):
    """Each attached scripted teacher judges the robots' autonomous actions itself and
    corrects a wrong one it notices while free; the hub takes one correction per
    decision and refuses the other teacher's with the reason. Task 2 (shared state)
    with its distance gate uncapped: its robots then act on flag combinations they were
    never shown, and take a few wrong actions while they learn."""
    shipped = Path(TASK2_SHARED).read_text()
    capped = "max_distance_threshold = 0.3, "
    assert shipped.count(capped) == 2
    uncapped = tmp_path / "task2-shared-uncapped.toml"
    uncapped.write_text(shipped.replace(capped, ""))
    sc = load_scenario(uncapped, data_dir=str(tmp_path))
    session = memory_session(tmp_path, scenario=sc, teacher="none")
    ann = attach_teacher(session, "ann", seed=1)
    bob = attach_teacher(session, "bob", seed=2)
    hub = session.hub
    assert hub is not None
    try:
        assert session.run_until(lambda: hub.all_learned_at is not None, max_sim_time=900)
        sent = ann.desk.corrections + bob.desk.corrections
        figures = hub.summary()["teachers"]
        taken = figures["ann"]["corrections"] + figures["bob"]["corrections"]
        assert taken > 0
        stored = {}
        for rid, robot in session.robots.items():
            with sqlite3.connect(robot.store.path) as con:
                rows = con.execute(
                    "SELECT decision_id FROM demos WHERE kind = 'correction'"
                ).fetchall()
            stored[rid] = [d for (d,) in rows]
            assert len(stored[rid]) == len(set(stored[rid]))  # one per decision
        assert sum(len(v) for v in stored.values()) == taken
        refused = figures["ann"]["refused"] + figures["bob"]["refused"]
        assert sent == taken + refused
    finally:
        session.close()


def test_an_attached_teacher_relabels_its_own_slips_through_the_hub(tmp_path):
    """An attached human-like teacher that sees a robot carry out one of its wrong labels
    relabels it (kind "relabel"); the hub sends the robot the edit, and the robot's store
    keeps the old label as history. Another teacher's answer it may not relabel."""
    sc = load_scenario(TASK1, data_dir=str(tmp_path), teacher_model="human", mistake_rate=0.5)
    session = memory_session(tmp_path, scenario=sc, teacher="none")
    ann = attach_teacher(session, "ann", seed=3)
    keys = Keys(session.scenario.session)
    to_ann = _listen(session, keys.offer("hub", "ann"))
    hub = session.hub
    assert hub is not None
    try:
        assert session.run_until(lambda: hub.seats["ann"].relabels >= 1, max_sim_time=900)
        session.pump()
        relabelled = {}
        for rid, robot in session.robots.items():
            with sqlite3.connect(robot.store.path) as con:
                relabelled[rid] = con.execute(
                    "SELECT demo_id, old_action, new_action, sender FROM edits WHERE op = 'relabel'"
                ).fetchall()
        edits = [e for rows in relabelled.values() for e in rows]
        assert len(edits) == hub.seats["ann"].relabels == ann.desk.relabels
        assert all(old != new and sender == "hub" for _d, old, new, sender in edits)
        assert ann.teacher.repairs == ann.desk.relabels
        assert hub.summary()["teachers"]["ann"]["relabels"] == ann.desk.relabels

        # bob relabels ann's answer: refused with the reason, nothing edited
        rid, request_id = next(iter(hub.seats["ann"].answered_demos))
        bob = attach_teacher(session, "bob")
        to_bob = _listen(session, keys.offer("hub", "bob"))
        session.pump()
        bob.desk.relabel(rid, str(request_id), "Wait")
        session.pump()
        refusals = [m for m in to_bob if isinstance(m, OfferClosed) and m.outcome == "refused"]
        assert [m.reason for m in refusals] == [
            f"request {request_id} of {rid} is not one bob answered lately"
        ]
        assert hub.seats["ann"].relabels == len(edits)
        assert not [m for m in to_ann if isinstance(m, OfferClosed) and m.outcome == "refused"]
    finally:
        session.close()


def test_an_offer_names_the_teachers_own_answer_behind_the_label_a_robot_doubts(tmp_path):
    """A robot doubts a label ann's answer stored: the offer to ann names that answer by
    its request id (what ann relabels by), and ann's desk tells its teacher so; a label
    no seat's recent answer stored is named to nobody."""
    session, ann, _held = _ann_holding(tmp_path)
    keys = Keys(session.scenario.session)
    hub = session.hub
    assert hub is not None
    try:
        seat = hub.seats["ann"]
        assert session.run_until(lambda: bool(seat.answered_demos), max_sim_time=60)
        (rid, answered), demo_id = next(iter(seat.answered_demos.items()))
        assert seat.answer_that_stored(rid, demo_id) == answered
        assert seat.answer_that_stored(rid, "another-demo") == -1
        # ann holds that robot's next request: replaced below, so she is free to be offered
        assert session.run_until(lambda: rid in ann.desk.pending, max_sim_time=300)
        asked = hub.robots[rid].request
        assert asked is not None
        to_ann = _listen(session, keys.offer("hub", "ann"))
        for bump, doubted in ((100, demo_id), (200, "another-demo")):
            newer = msgspec.structs.replace(
                asked,
                request_id=asked.request_id + bump,
                reason="doubted_label",
                doubted_demo=doubted,
                doubted_action="Wait",
            )
            Outbox(MemoryTransport(session.bus), rid, lambda: hub.now).send(
                keys.request(rid), newer
            )
            session.pump()
            offer = next(
                m for m in to_ann if isinstance(m, Offer) and m.request_id == newer.request_id
            )
            expected = answered if doubted == demo_id else -1
            assert (offer.doubted_demo, offer.doubted_answer) == (doubted, expected)
            assert ann.desk.doubted_answer(rid, newer.request_id) == (
                str(answered) if expected >= 0 else ""
            )
    finally:
        session.close()
