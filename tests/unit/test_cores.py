"""Robot and hub cores on the in-memory transport: Confident Execution, demonstrations,
corrections, rejection of bad input, the hub's queue, and a whole Task 1 run."""

from __future__ import annotations

import dataclasses
import math
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest

from protocol.errors import ConfigError
from protocol.keys import Keys
from protocol.messages import (
    PROTOCOL_VERSION,
    ActionCommand,
    DemoAck,
    Demonstration,
    Request,
    decode,
    encode,
)
from protocol.scenario import load_scenario
from protocol.session import SessionConfig
from protocol.transport import MemoryBus, MemoryTransport
from teacher_hub.node import HubConfig, build_hub
from teacher_hub.selection import PendingRequest, fifo, get_selection, random_choice
from tests.fixtures.harness import memory_session, oracle_accuracy
from tests.fixtures.paths import BALLSORT
from tests.fixtures.processes import wait_until
from world_sim.node import WorldConfig, WorldNode, wait_for_relearns
from world_sim.tasks.ballsort.world import DEFAULT_RULES

TASK3_SHARED = BALLSORT + "task3-shared.toml"


@pytest.fixture
def lone(tmp_path):
    """Robots and world, no hub: the test plays the teacher. Requests are withdrawn at
    once, as in the paper (task1.toml waits 2 s; tests that need that set it)."""
    sc = load_scenario(Path(BALLSORT + "task1.toml"), data_dir=str(tmp_path))
    robots = tuple(dataclasses.replace(r, withdraw_after=0.0) for r in sc.robots)
    s = memory_session(tmp_path, dataclasses.replace(sc, robots=robots), with_hub=False)
    yield s
    s.close()


def sent(session, key_suffix: str, cls):
    """Every decoded message of type ``cls`` published on keys ending with ``key_suffix``."""
    out = []
    for key, payload in session.bus.log:
        if key.endswith(key_suffix):
            env = decode(payload)
            if isinstance(env.body, cls):
                out.append(env.body)
    return out


def teach(session, rid: str, action: str, demo_id: str, request_id: int | None = None) -> DemoAck:
    agent = session.robots[rid].agent
    rq = agent.request.request_id if request_id is None else request_id
    demo = Demonstration(demo_id, "request", action, rq, 0)
    MemoryTransport(session.bus).put(
        Keys(session.scenario.session).demo(rid), encode(demo, "hub", 1, session.world.world.time)
    )
    session.pump()
    return sent(session, f"/{rid}/ack", DemoAck)[-1]


def wait_request(session, rid="A"):
    assert session.run_until(lambda: session.robots[rid].agent.request is not None, 30)
    return session.robots[rid].agent.request


def test_robot_with_no_data_asks_and_keeps_sensing(lone):
    req = wait_request(lone)
    agent = lone.robots["A"].agent
    assert agent.mode == "waiting" and req.decision.reason == "no_data"
    opened = sent(lone, "/A/request", Request)
    assert opened[-1].open and opened[-1].features == ("R", "G", "B")
    seq = agent.state_seq
    lone.step(30)
    assert agent.state_seq > seq, "the robot keeps updating its state while it waits"
    assert agent.request is req and len(sent(lone, "/A/request", Request)) == 1


def test_demonstration_is_recorded_with_the_newest_state_then_executed(lone):
    req = wait_request(lone)
    agent = lone.robots["A"].agent
    assert lone.run_until(lambda: agent.state.sum() > 0, 10)  # the first ball arrives
    lone.step(12)  # a few new, noisy observations
    newest = tuple(agent.state.tolist())
    assert newest != tuple(sent(lone, "/A/request", Request)[0].state)
    ack = teach(lone, "A", "Wait", "d1")
    assert ack.stored and ack.state == newest
    [stored] = lone.robots["A"].store.all()
    assert stored.state == newest and stored.action == "Wait" and stored.kind == "request"
    closed = sent(lone, "/A/request", Request)[-1]
    assert (closed.request_id, closed.open, closed.reason) == (req.request_id, False, "answered")
    cmd = sent(lone, "/A/act", ActionCommand)[-1]
    assert (cmd.action, cmd.mode) == ("Wait", "demonstrated")


def test_a_restarted_robot_numbers_above_its_last_run(tmp_path):
    """Decision and request ids continue above the last run's (the store counts runs),
    so an answer meant for the old process's request never matches the new one's."""
    sc = load_scenario(Path(BALLSORT + "task1.toml"), data_dir=str(tmp_path))
    first = memory_session(tmp_path, sc, with_hub=False)
    try:
        old = wait_request(first)
        assert teach(first, "A", "Wait", "d1").stored
        first.step(60)
        last_old_decision = max(first.robots["A"].agent.history)
    finally:
        first.close()
    again = memory_session(tmp_path, sc, with_hub=False)
    try:
        new = wait_request(again)
        assert new.request_id > old.request_id
        late = teach(again, "A", "Wait", "d-late", request_id=old.request_id)
        assert not late.stored and "not open" in late.error
        assert teach(again, "A", "Wait", "d2").stored
        again.step(60)
        assert min(again.robots["A"].agent.history) > last_old_decision
    finally:
        again.close()


def test_stale_duplicate_and_unknown_demonstrations(lone):
    req = wait_request(lone)
    stale = teach(lone, "A", "Wait", "d0", request_id=req.request_id + 5)
    assert not stale.stored and "not open" in stale.error
    unknown = teach(lone, "A", "Fly", "d9")
    assert not unknown.stored and "unknown action" in unknown.error
    assert teach(lone, "A", "Wait", "d1").stored
    again = teach(lone, "A", "Wait", "d1", request_id=req.request_id)
    assert again.stored, "a resend is acknowledged again"
    assert len(lone.robots["A"].store.all()) == 1, "...but stored once"


def test_request_is_withdrawn_when_the_robot_becomes_confident(lone):
    wait_request(lone)
    agent = lone.robots["A"].agent
    x = agent.state
    rng = np.random.default_rng(0)
    X = np.vstack([x + rng.normal(0, 2, (8, 3)), x + 120 + rng.normal(0, 2, (8, 3))])
    y = ["Wait"] * 8 + ["SortLeft"] * 8
    agent.learner.fit_now(X, y)  # as if the policy had changed meanwhile
    agent.X, agent.y = list(X), y
    lone.step(7)
    closed = sent(lone, "/A/request", Request)[-1]
    assert not closed.open and closed.reason == "withdrawn"
    cmd = sent(lone, "/A/act", ActionCommand)[-1]
    assert (cmd.action, cmd.mode) == ("Wait", "autonomous")


def test_withdraw_after_keeps_the_request_open_until_confident_long_enough(lone):
    agent = lone.robots["A"].agent
    object.__setattr__(agent.spec, "withdraw_after", 1.0)  # as if set in the scenario
    wait_request(lone)
    x = agent.state
    rng = np.random.default_rng(0)
    X = np.vstack([x + rng.normal(0, 2, (8, 3)), x + 120 + rng.normal(0, 2, (8, 3))])
    agent.learner.fit_now(X, ["Wait"] * 8 + ["SortLeft"] * 8)
    start = lone.world.world.time
    assert lone.run_until(lambda: agent.request is None, 10)
    waited = lone.world.world.time - start
    assert 1.0 <= waited < 1.3, waited  # confident from the next reading, withdrawn 1 s later
    assert sent(lone, "/A/request", Request)[-1].reason == "withdrawn"


def test_ask_after_stops_the_robot_at_once_but_asks_only_when_still_unsure(lone):
    agent = lone.robots["A"].agent
    object.__setattr__(agent.spec, "ask_after", 1.0)  # as if set in the scenario
    assert lone.run_until(lambda: agent.state is not None and agent.learner.current is None, 5)
    start = lone.world.world.time
    wait_request(lone)
    waited = lone.world.world.time - start
    assert 1.0 <= waited < 1.3, waited  # unsure from the first reading, asked 1 s later
    assert not sent(lone, "/A/act", ActionCommand)  # stopped meanwhile


def test_ask_after_a_passing_doubt_is_never_asked_about(lone):
    agent = lone.robots["A"].agent
    object.__setattr__(agent.spec, "ask_after", 1.0)
    assert lone.run_until(lambda: agent.state is not None, 5)
    lone.step(3)  # unsure (no policy), not yet asking
    assert agent.request is None and not agent.last_decision.autonomous
    x = agent.state
    rng = np.random.default_rng(0)
    X = np.vstack([x + rng.normal(0, 2, (8, 3)), x + 120 + rng.normal(0, 2, (8, 3))])
    agent.learner.fit_now(X, ["Wait"] * 8 + ["SortLeft"] * 8)
    assert lone.run_until(lambda: bool(sent(lone, "/A/act", ActionCommand)), 5)
    assert sent(lone, "/A/act", ActionCommand)[0].mode == "autonomous"
    assert not sent(lone, "/A/request", Request) and agent.n_requests == 0


def test_a_demonstration_is_recorded_with_the_state_as_of_when_it_was_sent(lone):
    """The teacher answered what it saw when it sent the answer; a reading that arrived
    since (a ball reaching the head) must not get that label."""
    agent = lone.robots["A"].agent
    wait_request(lone)
    seen = []  # (time, state) as the robot had it after each world step
    while len({state for _, state in seen}) < 3:
        lone.step()
        seen.append((agent.now, tuple(agent.state.tolist())))
    sent_at, answered = next((t, st) for t, st in seen if st != seen[-1][1])
    assert answered != tuple(agent.state.tolist())  # the robot has moved on since
    demo = Demonstration("d-then", "request", "Wait", agent.request.request_id, 0)
    MemoryTransport(lone.bus).put(
        Keys(lone.scenario.session).demo("A"), encode(demo, "hub", 1, sent_at)
    )
    lone.pump()
    ack = sent(lone, "/A/ack", DemoAck)[-1]
    assert ack.stored and ack.state == answered
    assert lone.robots["A"].store.all()[-1].state == answered


def test_correction_is_stored_with_the_state_of_the_wrong_decision(lone):
    agent = lone.robots["A"].agent
    wait_request(lone)
    teach(lone, "A", "SortRight", "d1")  # one class only: the robot now acts on its own
    assert lone.run_until(lambda: any(r.mode == "autonomous" for r in agent.history.values()), 60)
    wrong = next(r for r in agent.history.values() if r.mode == "autonomous")
    lone.step(20)
    demo = Demonstration("c1", "correction", "Wait", 0, wrong.decision_id)
    MemoryTransport(lone.bus).put(Keys(lone.scenario.session).demo("A"), encode(demo, "hub", 2, 0))
    lone.pump()
    ack = sent(lone, "/A/ack", DemoAck)[-1]
    assert ack.stored and ack.state == wrong.state
    stored = lone.robots["A"].store.all()[-1]
    assert (stored.kind, stored.state, stored.action) == ("correction", wrong.state, "Wait")
    assert agent.n_corrections == 1
    bogus = Demonstration("c2", "correction", "Wait", 0, 10_000)
    MemoryTransport(lone.bus).put(Keys(lone.scenario.session).demo("A"), encode(bogus, "hub", 3, 0))
    lone.pump()
    assert not sent(lone, "/A/ack", DemoAck)[-1].stored


@pytest.mark.parametrize("suffix", ["obs", "demo", "act/done"])
@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xff\xfe",
        msgpack.packb({"v": 99, "t": "obs"}),
        msgpack.packb({"v": PROTOCOL_VERSION, "t": "demo"}),
        encode(Request(1, True, "x", (), (), (), "", 0.0, 0.0), "A", 1, 0.0),
    ],
    ids=["empty", "garbage", "wrong-version", "no-body", "wrong-type"],
)
def test_malformed_input_is_rejected_counted_and_harmless(lone, suffix, payload):
    agent = lone.robots["A"].agent
    lone.step(3)
    before = agent.rejections.count
    MemoryTransport(lone.bus).put(
        f"{Keys(lone.scenario.session).robot_token('A')}/{suffix}", payload
    )
    lone.pump()
    assert agent.rejections.count == before + 1
    wait_request(lone)  # and the robot still works
    assert teach(lone, "A", "Wait", "ok").stored


def test_world_rejects_actions_from_impostors(lone):
    keys = Keys(lone.scenario.session)
    MemoryTransport(lone.bus).put(
        keys.act("B"), encode(ActionCommand("SortLeft", 1, "autonomous", 0), "A", 1, 0)
    )
    lone.pump()
    assert lone.world.rejections.count == 1
    assert not lone.world.world.is_busy("B")


def test_hub_learns_pending_requests_from_robots(tmp_path):
    s = memory_session(tmp_path, with_hub=False)
    try:
        wait_request(s, "A")
        wait_request(s, "B")
        hub = build_hub(HubConfig(s.scenario, s.world.cfg.network), MemoryTransport(s.bus))
        assert hub.recover_requests() == 2
        assert {r.robot_id for r in hub.queue} == {"A", "B"}
    finally:
        s.close()


def test_selection_functions():
    q = [
        PendingRequest("B", 1, 5.0, 5.0, 0.1),
        PendingRequest("A", 1, 2.0, 6.0, 0.3),
        PendingRequest("C", 4, 9.0, 9.0, 0.2),
    ]
    rng = np.random.default_rng(1)
    assert fifo(q, rng).robot_id == "A"
    picks = {random_choice(q, rng).robot_id for _ in range(60)}
    assert picks == {"A", "B", "C"}
    assert get_selection("least_confident")(q, rng).robot_id == "B"
    taught = [dataclasses.replace(r, taught=t) for r, t in zip(q, (4, 9, 2), strict=True)]
    assert get_selection("fewest_taught")(taught, rng).robot_id == "C"
    autonomy = [dataclasses.replace(r, autonomy=a) for r, a in zip(q, (0.5, 0.2, 0.9), strict=True)]
    assert get_selection("most_autonomous")(autonomy, rng).robot_id == "C"
    tied = [dataclasses.replace(r, autonomy=0.5) for r in q]
    assert get_selection("most_autonomous")(tied, rng).robot_id == "A"  # the oldest
    round_robin = get_selection("round_robin")
    assert [round_robin(q, rng).robot_id for _ in range(4)] == ["A", "B", "C", "A"]
    assert round_robin(q[:2], rng).robot_id == "B"  # A was served last: B's turn
    assert get_selection("round_robin")(q, rng).robot_id == "A"  # each hub starts afresh
    with pytest.raises(ConfigError, match="psychic"):
        get_selection("psychic")


def test_task1_learned_in_memory_with_the_scripted_teacher(tmp_path):
    s = memory_session(tmp_path)
    try:
        assert s.run_until(lambda: s.hub.phase == "done", max_sim_time=1500), s.hub.summary()
        summary = s.hub.summary()
        for rid, r in summary["robots"].items():
            assert r["learned"], rid
            assert r["demonstrations"] == s.robots[rid].agent.n_demos > 0
            assert r["demonstrations"] + r["corrections"] == len(s.robots[rid].store.all())
            # every request is counted under its reason; an answer as proposed is one
            assert sum(r["requests_by_reason"].values()) == r["requests"] > 0
            assert set(r["requests_by_reason"]) <= {"no_data", "far_from_data", "low_confidence"}
            assert r["requests_by_reason"].get("no_data", 0) >= 1  # the first one
            proposed = sum(r["answered_as_proposed"].values())
            assert 0 <= proposed <= r["demonstrations"] and r["wrong_labels_stored"] == 0
        acc = oracle_accuracy(s)
        assert all(a >= 0.95 for a in acc.values()), acc
        assert not math.isnan(summary["teacher"]["wait_mean"])
        assert 0 < summary["teacher"]["busy_share"] < 1
    finally:
        s.close()


def test_hub_judges_an_action_on_its_own_decision_state_even_if_done_arrives_first(tmp_path):
    """World and robot are two publishers: the world's act/done for decision 2 may reach the
    hub before the robot's status for it. The action is judged on decision 2's state."""
    from protocol.messages import ActionDone, ActionTruth, Status

    s = memory_session(tmp_path, with_hub=False)
    try:
        hub = build_hub(HubConfig(s.scenario, s.world.cfg.network), MemoryTransport(s.bus))
        rows: list[dict] = []
        hub.telemetry = rows.append
        keys, features = Keys(s.scenario.session), s.scenario.state_names("A")

        def status(decision_id: int, state: tuple[float, ...], action: str) -> bytes:
            body = Status(
                "autonomous", features, state, action, action, decision_id, 5, "confident",
                0.9, 0.5, 0.1, 1.0, 1, 5, 0, 1, 0, False, {}, 0,
            )  # fmt: skip
            return encode(body, "A", decision_id, 1.0)

        def done(decision_id: int, action: str, ok: bool = True) -> bytes:
            body = ActionDone(action, decision_id, "autonomous", ok, "", 1.0, True)
            return encode(body, "world", decision_id, 2.0)

        def truth(decision_id: int, head: str) -> bytes:
            seen = {"head": head, "station": 0, "rule": DEFAULT_RULES[0]}
            return encode(ActionTruth(decision_id, seen), "world", 100 + decision_id, 2.0)

        red, blue = (255.0, 0.0, 0.0), (0.0, 0.0, 255.0)
        hub.handle(keys.status("A"), status(1, blue, "SortRight"))
        hub.handle(keys.act_done("A"), done(2, "SortLeft"))  # before decision 2's status
        assert not [r for r in rows if r["kind"] == "judged"], "not judged on decision 1's state"
        hub.handle(keys.status("A"), status(2, red, "SortLeft"))
        assert not [r for r in rows if r["kind"] == "judged"], "not judged without its truth"
        hub.handle(keys.act_truth("A"), truth(2, "red"))  # the truth comes last here
        (judged,) = [r for r in rows if r["kind"] == "judged"]
        assert judged["decision_id"] == 2
        assert judged["state"] == dict(zip(features, red, strict=True))
        # an action that ran and achieved nothing is still a decision, and is judged
        hub.handle(keys.status("A"), status(3, (0.0, 0.0, 0.0), "SortLeft"))
        hub.handle(keys.act_truth("A"), truth(3, "none"))
        hub.handle(keys.act_done("A"), done(3, "SortLeft", ok=False))
        # ground truth from anyone but the world is refused and counted
        forged = encode(ActionTruth(4, {"head": "red"}), "A", 9, 5.0)
        before = hub.rejections.count
        hub.handle(keys.act_truth("A"), forged)
        assert hub.rejections.count == before + 1
        last = [r for r in rows if r["kind"] == "judged"][-1]
        assert (last["decision_id"], last["action"], last["expected"]) == (3, "SortLeft", "Wait")
    finally:
        s.close()


def test_a_derived_count_moves_only_when_the_action_happened(tmp_path):
    """PassCount counts at act/done, and only if the world did the action: a sort of no
    ball (done not ok) kept a Task 3 colour from ever being done when it reset the count."""
    from protocol.messages import ActionDone

    sc = load_scenario(TASK3_SHARED, data_dir=str(tmp_path))
    s = memory_session(tmp_path, sc, with_hub=False)
    try:
        agent = s.robots["A"].agent
        keys = Keys(sc.session)
        assert s.run_until(lambda: agent.state is not None, 5)
        count = agent.features.index("PassCount")

        def act_and_finish(action: str, ok: bool) -> None:
            agent._execute(action, "demonstrated")
            assert agent.state[count] == before  # not while the action runs
            done = ActionDone(action, agent.acting.decision_id, "demonstrated", ok, "", 0, True)
            agent.handle(keys.act_done("A"), encode(done, "world", 1, agent.now))

        before = 0.0
        act_and_finish("PassRamp", ok=True)
        assert agent.state[count] == 1.0
        before = 1.0
        act_and_finish("SortLeft", ok=False)  # nothing at the head: no sort, no reset
        assert agent.state[count] == 1.0
        act_and_finish("SortLeft", ok=True)
        assert agent.state[count] == 0.0
    finally:
        s.close()


def test_robot_decides_at_act_done_on_a_newer_observation_only(lone):
    """World and robot messages race: the observation taken as an action ended may arrive
    before that action's act/done. The robot then decides as act/done arrives, not one
    observation later; but never twice on the observation it chose the last action on."""
    from protocol.messages import ActionDone, Observation

    wait_request(lone)
    agent = lone.robots["A"].agent
    x = agent.state.copy()
    rng = np.random.default_rng(0)
    X = np.vstack([x + rng.normal(0, 2, (8, 3)), x + 120 + rng.normal(0, 2, (8, 3))])
    agent.learner.fit_now(X, ["Wait"] * 8 + ["SortLeft"] * 8)
    agent.X, agent.y = list(X), ["Wait"] * 8 + ["SortLeft"] * 8
    keys, t = Keys(lone.scenario.session), agent.now
    values = dict(zip(("R", "G", "B"), map(float, x), strict=True))

    def observe(seq: int, at: float) -> None:
        agent.handle(keys.obs("A"), encode(Observation(values, agent.episode), "world", seq, at))

    def done(at: float) -> None:
        cmd = agent.acting
        body = ActionDone(cmd.action, cmd.decision_id, cmd.mode, True, "", at - 0.5, True)
        agent.handle(keys.act_done("A"), encode(body, "world", 10_000, at))

    seq = agent.state_seq + 1
    observe(seq, t + 1.0)  # confident now: the request is withdrawn, Wait is executed
    first = agent.acting
    assert first is not None and first.mode == "autonomous" and first.obs_seq == seq
    done(t + 1.0)  # ended at once (as a refusal would): no second decision on that reading
    assert agent.acting is None
    observe(seq + 1, t + 1.5)
    second = agent.acting
    assert second is not None and second.obs_seq == seq + 1
    observe(seq + 2, t + 2.0)  # the reading at the action's end overtakes its act/done
    assert agent.acting is second, "still acting: no decision yet"
    done(t + 2.0)
    third = agent.acting
    assert third is not None and third.decision_id > second.decision_id
    assert third.obs_seq == seq + 2, "decided on the reading that came first, at once"


def test_a_confident_send_of_nothing_new_asks_instead(tmp_path):
    """A communication action takes no time and leaves the state as it was: a policy
    confident in a send of what the teammate already has would send again at every
    reading. The robot asks instead (the teacher's answer teaches that state)."""
    from protocol.messages import CommMessage
    from protocol.scenario import load_scenario

    sc = load_scenario(BALLSORT + "task2-comm.toml", data_dir=str(tmp_path))
    s = memory_session(tmp_path, scenario=sc, with_hub=False)
    try:
        wait_request(s)
        assert teach(s, "A", "Wait", "d1").stored  # the robot has a policy and no request
        agent = s.robots["A"].agent
        names = sc.state_names("A")
        x = agent.state.copy()
        assert x[names.index("Empty")] == x[names.index("Empty_sent")], "nothing new"
        rng = np.random.default_rng(0)
        # SendEmpty with these flags whatever the head shows (none, red, blue, yellow):
        # a ball rolls in while the robot waits, and Task 2's distance ceiling (half a
        # declared width) would call the new reading far from a cluster at no ball only
        heads = np.repeat([[0.0, 0, 0], [200, 50, 45], [40, 70, 205], [210, 190, 50]], 4, axis=0)
        send = np.hstack([heads + rng.normal(0, 2, (16, 3)), np.tile(x[3:], (16, 1))])
        X = np.vstack([send, x + 120 + rng.normal(0, 2, (16, 6))])
        y = ["SendEmpty"] * 16 + ["Wait"] * 16
        agent.learner.fit_now(X, y)  # confident in SendEmpty here
        agent.X, agent.y = list(X), y
        assert agent.learner.current.decide(agent.state).autonomous
        assert agent.request is None
        assert s.run_until(lambda: agent.request is not None, 10)  # after the Wait
        assert sent(s, "/A/comm/SendEmpty", CommMessage) == [], "nothing was sent"
        req = agent.request
        assert (req.decision.reason, req.decision.action) == ("nothing_new", "SendEmpty")
        last = sent(s, "/A/request", Request)[-1]
        assert (last.open, last.reason, last.proposed) == (True, "nothing_new", "SendEmpty")
    finally:
        s.close()


def test_requests_about_a_state_already_taught_alike_are_counted_as_hovering(tmp_path):
    """Task 1 without noise: each colour is one exact state. With the learner as
    published and narrow Gaussians (errors its folds never saw count, and they are sure,
    so it asks again at states it was shown), a request about a state where the robot's
    3 nearest stored demonstrations (there, all of them) carry one action is flagged
    hovering by the robot and counted by the hub; every other request is not."""
    shipped = (Path(BALLSORT) / "task1-noiseless.toml").read_text()
    tuned = (
        'learner = { classifier = "gmm", count_unseen_errors = false,'
        " max_distance_threshold = 0.3 }"
    )
    assert shipped.count(tuned) == 2
    published = tmp_path / "task1-noiseless-published.toml"
    published.write_text(
        shipped.replace(tuned, 'learner = { classifier = "gmm", reg_covar = 0.01 }')
    )
    sc = load_scenario(published, data_dir=str(tmp_path))
    s = memory_session(tmp_path, scenario=sc)
    opened: list[tuple[str, bool, list[str]]] = []
    for rid, robot in s.robots.items():
        original = robot.agent.requests.open

        def spy(decision, state, now, *, hovering=False, rid=rid, original=original, **kw):
            stored = [(tuple(d.state), d.action) for d in s.robots[rid].store.all()]
            at_state = [a for st, a in stored if st == tuple(state.tolist())]
            opened.append((rid, hovering, at_state))
            return original(decision, state, now, hovering=hovering, **kw)

        robot.agent.requests.open = spy
    try:
        assert s.run_until(lambda: s.hub.phase == "done", max_sim_time=1500), s.hub.summary()
        summary = s.hub.summary()
        for rid, r in summary["robots"].items():
            flagged = [at for who, hovering, at in opened if who == rid and hovering]
            assert r["hovering_requests"] == len(flagged), rid
            # noiseless: the nearest 3 are exact repeats of the state, all one action
            for at in flagged:
                assert len(at) >= 3 and len(set(at)) == 1, (rid, at)
            for who, hovering, at in opened:
                if who == rid and not hovering:
                    assert len(at) < 3 or len(set(at)) > 1, (rid, at)
        assert sum(r["hovering_requests"] for r in summary["robots"].values()) > 0
    finally:
        s.close()


def test_only_the_scenarios_robots_hold_the_world_and_only_faster_than_real_time(tmp_path):
    sc = load_scenario(Path(BALLSORT + "task1.toml"), data_dir=str(tmp_path))
    net = SessionConfig(session=sc.session)
    keys = Keys(sc.session)
    bus = MemoryBus()
    world = WorldNode(WorldConfig(sc, net, speed=20.0), MemoryTransport(bus))
    still = WorldNode(WorldConfig(sc, net, speed=1.0), MemoryTransport(bus))
    robot = MemoryTransport(bus)
    try:
        stray = robot.declare_token(keys.relearning_token("Z"))  # not a robot of task1
        assert world.relearning == set()
        token = robot.declare_token(keys.relearning_token("A"))
        assert world.relearning == {"A"} and still.relearning == set()
        waited: list[float] = []
        waiter = threading.Thread(
            target=lambda: waited.append(wait_for_relearns(world, threading.Event()))
        )
        waiter.start()
        assert not wait_until(lambda: waited, 0.2)  # held: no step while A re-learns
        token.close()
        waiter.join(5)
        assert waited and waited[0] >= 0.2
        stop = threading.Event()
        stop.set()  # a held world still stops when asked
        token = robot.declare_token(keys.relearning_token("A"))
        assert wait_for_relearns(world, stop) < 1.0
        token.close()
        stray.close()
        assert world.relearning == set()
        assert wait_for_relearns(world, threading.Event()) == 0.0
    finally:
        world.close()
        still.close()


def test_corrections_stay_on_for_the_rest_of_the_episode_in_which_the_robots_learned():
    """Evaluation covers whole episodes after the one in which the last robot learned. A
    robot confidently wrong in the rest of that one (waiting at a ball it should sort)
    would never end it if nobody could correct it, and the evaluation would never begin."""
    from protocol.messages import Status
    from teacher_hub.evaluation import Evaluation
    from teacher_hub.views import Phase, RobotView

    scenario = load_scenario(Path(BALLSORT + "task1.toml"))
    views = {rid: RobotView(rid) for rid in scenario.robot_ids}
    evaluation = Evaluation(scenario, None, views, lambda *a, **k: None, lambda *a: None)
    features = scenario.state_names("A")

    def learned(decision_id: int) -> Status:
        return Status(
            "autonomous", features, (0.0,) * len(features), "Wait", "Wait", decision_id, 5,
            "confident", 0.9, 0.5, 0.1, 1.0, 4, 5, 0, 1, 3, True, {}, 0,
        )  # fmt: skip

    evaluation.on_clock(100.0, 4)
    for k, view in enumerate(views.values()):
        assert evaluation.teaching
        evaluation.on_status(view, learned(k + 1), True, None)
    assert evaluation.phase == Phase.EVALUATING
    assert evaluation.teaching, "the episode in which they learned is still taught"
    evaluation.on_clock(110.0, 4)
    assert evaluation.teaching
    evaluation.on_clock(120.0, 5)  # the first evaluation episode
    assert (evaluation.phase, evaluation.teaching) == (Phase.EVALUATING, False)


def test_a_doubted_label_request_names_the_stored_demonstration_it_doubts(lone):
    """A robot that doubts one of its stored labels asks about a state near it and names
    that demonstration and its label (the teacher may relabel a slip); once that
    demonstration is no longer stored, the request names none."""
    from robot_agent.learner import CBALearner
    from tests.fixtures.harness import SyncLearner

    agent = lone.robots["A"].agent
    wait_request(lone)
    agent.withdraw_request()
    d = len(agent.state)
    grid = np.array([(a, b) for a in range(11) for b in range(11)], dtype=float)
    rng = np.random.default_rng(1)
    X = np.zeros((60, d))
    X[:, :2] = grid[rng.choice(len(grid), 60, replace=False)]
    y = ["Wait" if a < 5 else "SortRight" for a in X[:, 0]]
    i = int(np.argmin(X[:, 0]))
    y[i] = "SortRight"  # the slip, deep on the Wait side
    agent.learner = SyncLearner(
        lambda: CBALearner(
            "svm", C=1000.0, min_label_probability=0.1, label_noise_share=None, random_state=0
        )
    )
    agent.X, agent.y = list(X), list(y)
    agent.demo_ids = [f"d{k}" for k in range(60)]
    agent.learner.fit_now(X, y)
    agent.state = X[i].copy()
    decision = agent.learner.current.decide(agent.state)
    assert decision.reason == "doubted_label"
    agent._open_request(decision)
    asked = sent(lone, "/A/request", Request)[-1]
    assert (asked.reason, asked.doubted_demo, asked.doubted_action) == (
        "doubted_label",
        f"d{i}",
        "SortRight",
    )
    agent.withdraw_request()
    del agent.X[i], agent.y[i], agent.demo_ids[i]  # forgotten; the policy not yet refitted
    agent._open_request(decision)
    assert sent(lone, "/A/request", Request)[-1].doubted_demo == ""
