"""Well-formed but hostile input, in memory: each attack is rejected or refused and
counted by name, nothing raises, nothing out of range is stored, and time cannot be
forged. The same attacks over real processes: tests/integration/test_hostile.py."""

from __future__ import annotations

import math
import typing

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.channel import MAX_REASONS
from protocol.clock import MAX_SIM_TIME, SimClock
from protocol.keys import Keys
from protocol.messages import (
    MAX_STR,
    ActionDone,
    Clock,
    Demonstration,
    GroundTruth,
    Observation,
    Request,
    SharedUpdate,
    Status,
    encode,
    message_types,
)
from protocol.scenario import load_scenario
from teacher_hub.oracles import consult
from tests.fixtures.harness import memory_session
from tests.fixtures.paths import BALLSORT

READING = {"R": 200.0, "G": 40.0, "B": 30.0, "Empty": 0.0}


@pytest.fixture
def session(tmp_path):
    s = memory_session(tmp_path)
    s.step(30)  # both robots have a state and have asked
    yield s
    s.close()


def _status(features: tuple[str, ...], state: tuple[float, ...]) -> Status:
    return Status(
        "autonomous", features, state, "Wait", "Wait", 1, 1, "confident",
        0.9, 0.5, 0.1, 1.0, 1, 1, 0, 1, 0, False, {}, 0,
    )  # fmt: skip


def test_a_demonstration_with_a_256_character_action_is_refused_not_fatal(session):
    """Case 1: the refusal quotes the action; the process's own text stays in its limit."""
    agent = session.robots["A"].agent
    keys = Keys(session.scenario.session)
    demo = Demonstration("hub-x-1", "request", "X" * MAX_STR, agent.request.request_id, 0)
    before = agent.refusals.count
    agent.handle(keys.demo("A"), encode(demo, "hub", 1, agent.now))
    assert agent.refusals.count == before + 1
    assert not session.robots["A"].store.all()
    session.step(2)  # and it goes on: the ack went out, the next reading is handled


def test_a_status_whose_lists_do_not_match_is_rejected_by_the_hub(session):
    """Case 2: 3 feature names and 1 value, or another robot's features."""
    hub, keys = session.hub, Keys(session.scenario.session)
    before = hub.rejections.count
    hub.handle(keys.status("A"), encode(_status(("R", "G", "B"), (1.0,)), "A", 1, 1.0))
    hub.handle(keys.status("A"), encode(_status(("x", "y"), (1.0, 2.0)), "A", 2, 1.0))
    assert hub.rejections.count == before + 2
    assert hub.robots["A"].status is None or len(hub.robots["A"].status.state) == 3


def test_a_request_doubting_an_action_the_robot_lacks_is_rejected_by_the_hub(session):
    """A doubted-label request names the label it doubts: one of the robot's actions."""
    hub, keys = session.hub, Keys(session.scenario.session)
    names = session.scenario.state_names("A")
    actions = session.scenario.robot("A").actions.names
    before = hub.rejections.count
    for k, doubted in enumerate(("Fly", actions[0])):
        req = Request(
            90 + k, True, "doubted_label", names, (1.0,) * len(names), actions,
            actions[0], 0.9, 1.0, doubted_demo="hub-x-1", doubted_action=doubted,
        )  # fmt: skip
        hub.handle(keys.request("A"), encode(req, "A", 100 + k, 1.0))
    assert hub.rejections.count == before + 1
    assert hub.robots["A"].request is not None and hub.robots["A"].request.request_id == 91


@pytest.mark.parametrize("value", [1e300, -1e300, 1e7, 256.0, -0.5])
def test_a_reading_outside_its_range_never_reaches_the_state_or_the_store(tmp_path, value):
    """Cases 3 and 4: huge finite readings, before any demonstration; the ball-sorting
    scenarios declare R, G, B in [0, 255]."""
    s = memory_session(tmp_path)
    try:
        agent = s.robots["A"].agent
        keys = Keys(s.scenario.session)
        s.step(5)
        state = None if agent.state is None else agent.state.copy()
        before = agent.rejections.count
        wild = {**READING, "R": value}
        agent.handle(keys.obs("A"), encode(Observation(wild, 1), "world", 10**6, agent.now))
        assert agent.rejections.count == before + 1
        assert (agent.state is None and state is None) or (agent.state == state).all()
        s.run_until(lambda: bool(s.robots["A"].store.all()), 60)
        assert all(abs(x) <= 255 for d in s.robots["A"].store.all() for x in d.state)
    finally:
        s.close()


def test_a_teammates_value_outside_its_range_is_rejected(tmp_path):
    sc = load_scenario(BALLSORT + "task2-shared.toml", data_dir=str(tmp_path))
    s = memory_session(tmp_path, scenario=sc)
    try:
        s.step(5)
        agent, keys = s.robots["A"].agent, Keys(sc.session)
        before = agent.rejections.count
        wild = SharedUpdate("Empty", 1e300)
        agent.handle(keys.shared("B", "Empty"), encode(wild, "B", 99, agent.now))
        assert agent.rejections.count == before + 1
    finally:
        s.close()


def test_a_forged_envelope_time_neither_moves_nor_skews_the_robots_clock():
    """Case 5: the clock admits only what the speed allows since the last time."""
    wall = [0.0]
    clock = SimClock(speed=20.0, wall=lambda: wall[0])
    assert clock.accept(10.0) and clock.now == 10.0
    assert not clock.accept(1e300) and not clock.accept(math.inf) and not clock.accept(-1.0)
    assert not clock.accept(10.0 + 6.0)  # no wall time passed: 5 s of slack only
    wall[0] += 10.0  # 10 wall seconds at speed 20: up to 400 s ahead (twice over) is fine
    assert clock.accept(300.0) and clock.now == 300.0
    assert clock.accept(200.0) and clock.now == 300.0  # late messages: fine, no move back
    assert SimClock(math.inf).limit() == MAX_SIM_TIME


def test_messages_queued_through_a_partition_do_not_make_the_world_look_forged():
    """After a partition the messages sent before it arrive first; each is the newest
    accepted, but the world has run on meanwhile, and its current time stays admitted."""
    wall = [0.0]
    clock = SimClock(speed=20.0, wall=lambda: wall[0])
    assert clock.accept(8.4)
    wall[0] += 5.0  # cut off for 5 wall seconds: the world is at about 108 now
    assert clock.accept(8.5)  # queued before the cut, delivered after it
    assert clock.accept(108.0) and clock.now == 108.0
    assert not clock.accept(108.0 + 2 * 20.0 * 5.0 + 5.0 + 1.0)  # still bounded


def test_a_forged_time_on_an_observation_is_rejected_by_the_robot(session):
    agent, keys = session.robots["A"].agent, Keys(session.scenario.session)
    now, before = agent.now, agent.rejections.count
    obs = Observation(READING, 1)
    agent.handle(keys.obs("A"), encode(obs, "world", 10**6, 1e300))
    agent.handle(keys.obs("A"), encode(obs, "world", 10**6 + 1, MAX_SIM_TIME * 2))
    assert agent.rejections.count == before + 2 and agent.now == now


def test_a_forged_clock_is_rejected_by_the_hub(session):
    """Case 6: a clock from anyone but the world, or beyond what the clock admits."""
    hub, keys = session.hub, Keys(session.scenario.session)
    now, before = hub.now, hub.rejections.count
    hub.handle(keys.clock, encode(Clock(1.0, 1, 0), "A", 1, 1e9))
    hub.handle(keys.clock, encode(Clock(1.0, 1, 0), "world", 10**6, 2 * MAX_SIM_TIME))
    assert hub.rejections.count == before + 2 and hub.now == now


def test_the_hub_keeps_state_only_for_robots_of_the_scenario(session):
    """Case 7: truth for thousands of made-up robots, statuses from made-up ids."""
    hub, keys = session.hub, Keys(session.scenario.session)
    truth = {f"r{i}": {"head": "red"} for i in range(4000)}
    hub.handle(keys.ground_truth, encode(GroundTruth(truth), "world", 10**6, hub.now))
    assert set(hub.truth) <= set(session.scenario.robot_ids)
    # a robot's truth that is no map is dropped; an oracle that cannot judge says so
    hub.handle(keys.ground_truth, encode(GroundTruth({"A": 5.0}), "world", 10**6 + 1, hub.now))
    assert isinstance(hub.truth.get("A", {}), dict)
    assert consult(hub.oracle, "A", {}, {}) is None
    before = hub.rejections.count
    for i in range(500):
        hub.handle(keys.status(f"x{i}"), encode(_status((), ()), f"x{i}", 1, hub.now))
    assert hub.rejections.count == before + 500
    assert set(hub.robots) == set(session.scenario.robot_ids)
    assert len(hub.rejections.by_reason) <= MAX_REASONS


def test_sender_rules_are_enforced_by_the_robot(session):
    """act_done and observations from the world only, demonstrations from a hub only."""
    agent, keys = session.robots["A"].agent, Keys(session.scenario.session)
    before = agent.rejections.count
    done = ActionDone("Wait", 1, "autonomous", True, "", agent.now, True)
    agent.handle(keys.act_done("A"), encode(done, "B", 1, agent.now))
    agent.handle(keys.obs("A"), encode(Observation(READING, 1), "hub", 1, agent.now))
    demo = Demonstration("w-1", "request", "Wait", 1, 0)
    agent.handle(keys.demo("A"), encode(demo, "world", 1, agent.now))
    agent.handle(keys.demo("A"), encode(demo, "B", 1, agent.now))
    assert agent.rejections.count == before + 4
    assert not session.robots["A"].store.all()


def test_demos_check_lists_stored_rows_outside_the_declared_ranges(tmp_path, capsys):
    """A store poisoned before ranges were declared is found offline (exit 1)."""
    from deploy.cli import main
    from robot_agent.store import DemoStore

    scenario = BALLSORT + "task1.toml"
    sc = load_scenario(scenario, data_dir=str(tmp_path))
    store = DemoStore(tmp_path / "robot-A.sqlite", sc.state_names("A"))
    store.add("d1", "request", "Wait", (0.0, 0.0, 0.0), 1.0, 1)
    store.add("d2", "request", "SortLeft", (1e300, 40.0, 30.0), 2.0, 2)
    store.close()
    DemoStore(tmp_path / "robot-B.sqlite", sc.state_names("B")).close()
    assert main(["demos", "check", scenario, "--data-dir", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "A #2 request SortLeft" in out and "OUT OF RANGE: R=1e+300" in out
    assert "A #1" not in out and "1 stored demonstration(s) outside" in out
    argv = ["demos", "list", scenario, "--data-dir", str(tmp_path), "--robot", "A", "--offline"]
    assert main(argv) == 0
    assert "A #1 request Wait" in capsys.readouterr().out


# -- property: valid but extreme values of every message type, on every key ----------------

_EXTREME_FLOATS = st.one_of(
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 255.0, 256.0, -1.0]),
    st.floats(allow_nan=False, allow_infinity=False),
)
_EXTREME_INTS = st.one_of(
    st.sampled_from([0, -1, 1, 2**31, 2**63 - 1, -(2**63)]), st.integers(-(2**63), 2**63 - 1)
)
_STRS = st.one_of(
    st.sampled_from(["", "A", "B", "world", "hub", "x" * MAX_STR]), st.text(max_size=MAX_STR)
)
_PLAIN = st.recursive(
    st.one_of(_EXTREME_FLOATS, _EXTREME_INTS, st.booleans(), st.none(), st.text(max_size=20)),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


def _strategy(tp) -> st.SearchStrategy:
    """Values of a declared field type, at and around its limits (but encodable)."""
    if typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    if tp is float:
        return _EXTREME_FLOATS
    if tp is bool:
        return st.booleans()
    if tp is int:
        return _EXTREME_INTS
    if tp is str:
        return _STRS
    origin = typing.get_origin(tp)
    if origin is tuple:
        return st.lists(_strategy(typing.get_args(tp)[0]), max_size=6).map(tuple)
    if origin is dict:
        key_tp, val_tp = typing.get_args(tp)
        if val_tp is typing.Any:
            return st.dictionaries(st.text(max_size=8), _PLAIN, max_size=5)
        return st.dictionaries(_strategy(key_tp), _strategy(val_tp), max_size=6)
    raise TypeError(tp)


def _messages() -> st.SearchStrategy:
    def of(cls):
        hints = typing.get_type_hints(cls, include_extras=True)
        fields = {name: _strategy(hints[name]) for name in cls.__struct_fields__}
        return st.fixed_dictionaries(fields).map(lambda kw: cls(**kw))

    return st.one_of([of(cls) for cls in message_types().values()])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    msg=_messages(),
    sender=_STRS.filter(bool).map(lambda s: s[:64]),
    time=st.sampled_from([0.0, 1.0, 1e9, 1e308, -1.0]),
    seq=_EXTREME_INTS.filter(lambda n: n >= 0),
)
def test_valid_but_extreme_messages_never_raise_in_a_robot_or_the_hub(
    hostile_session, msg, sender, time, seq
):
    s = hostile_session
    keys = Keys(s.scenario.session)
    payload = encode(msg, sender, seq, time)
    robot_keys = [keys.obs("A"), keys.act_done("A"), keys.demo("A")]
    hub_keys = [keys.clock, keys.snapshot, keys.ground_truth, keys.act_truth("A")]
    hub_keys += [keys.status("A"), keys.request("A"), keys.ack("A"), keys.act_done("B")]
    for key in robot_keys:
        s.robots["A"].agent.handle(key, payload)
    for key in hub_keys:
        s.hub.handle(key, payload)
    s.world.handle(keys.act("A"), payload)
    s.robots["A"].agent.publish_status()  # and it can still tell the world about itself
    s.hub.publish_teacher_status()
    assert all(abs(x) <= 255 for d in s.robots["A"].store.all() for x in d.state)


@pytest.fixture(scope="module")
def hostile_session(tmp_path_factory):
    s = memory_session(tmp_path_factory.mktemp("hostile"))
    s.step(30)
    yield s
    s.close()


def test_an_inbox_is_bounded_in_samples_and_bytes_and_counts_what_it_drops():
    from protocol.transport import Inbox

    inbox = Inbox(max_samples=3, max_bytes=100)
    for i in range(5):
        inbox.push(f"k{i}", b"x")
    assert inbox.dropped == 2 and [k for k, _ in inbox.drain()] == ["k0", "k1", "k2"]
    inbox.push("big", b"x" * 101)
    inbox.push("fits", b"x" * 100)
    assert inbox.dropped == 3 and inbox.get(0.0) == ("fits", b"x" * 100)
    inbox.push("again", b"x" * 100)  # what was taken frees its bytes
    assert inbox.dropped == 3 and inbox.get(0.0)[0] == "again"


def test_a_burst_of_oversized_samples_is_rejected_without_filling_the_inbox():
    # 80 one-megabyte samples would fill the 64 MB inbox and push real messages out: a
    # transport queues each as its size alone, and decode rejects it as too big.
    from protocol.channel import Rejections
    from protocol.errors import ProtocolError
    from protocol.messages import MAX_PAYLOAD_BYTES, decode, wire_size
    from protocol.transport import Inbox, MemoryTransport

    transport, inbox = MemoryTransport(), Inbox(max_bytes=64 << 20)
    transport.subscribe("s/**", inbox.push)
    huge = b"\x00" * (MAX_PAYLOAD_BYTES + 1)
    for _ in range(80):
        transport.put("s/huge", huge)
    transport.put("s/clock", encode(Clock(speed=1.0, episode=0, rejected=0), "world", 1, 1.0))
    samples = inbox.drain()
    assert inbox.dropped == 0 and len(samples) == 81
    assert [wire_size(p) for _k, p in samples[:80]] == [len(huge)] * 80
    with pytest.raises(ProtocolError, match=f"payload of {len(huge)} bytes exceeds"):
        decode(samples[0][1], Clock)
    rejections = Rejections("test")
    assert all(rejections.decode(k, p, Clock) is None for k, p in samples[:80])
    assert rejections.count == 80
    assert rejections.decode(*samples[80], Clock).time == 1.0
