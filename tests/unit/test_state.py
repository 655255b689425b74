"""State assembly from feature groups (docs/method.md §5) for each representation, and the
messages that carry shared and communicated features between teammates."""

from __future__ import annotations

import itertools

import pytest

from protocol.errors import ConfigError
from protocol.keys import Keys
from protocol.messages import ActionCommand, CommMessage, SharedUpdate, decode, encode
from protocol.scenario import load_scenario, scenario_from_dict
from protocol.transport import MemoryTransport
from robot_agent.state import StateAssembler
from tests.fixtures.harness import memory_session
from tests.fixtures.paths import BALLSORT

BALL = {"R": 200.0, "G": 40.0, "B": 45.0, "Empty": 0.0}
NONE = {"R": 0.0, "G": 0.0, "B": 0.0, "Empty": 1.0}


def robot(features: dict, actions: dict | None = None, **extra) -> dict:
    return {
        "id": "A",
        "features": features,
        "actions": actions or {"p": ["SortLeft", "PassRamp", "Wait"]},
        **extra,
    }


def scenario(a: dict, b: dict | None = None):
    b = b or {**a, "id": "B"}
    return scenario_from_dict(
        {
            "name": "t",
            "robots": [a, b],
            "teacher": {"oracle": "world_sim.tasks.ballsort.oracles:task1"},
        }
    )


TASK3_COMM = robot(
    {
        "o": ["R", "G", "B"],
        "c": ["PassCount", "Empty"],
        "e": ["PassCount", "Empty"],
        "t": ["PassCount", "Empty", "SortColor"],
    },
    {
        "p": ["SortLeft", "SortRight", "PassRamp", "Wait", "Leave"],
        "c": ["IncSortColor", "SendPassCount", "SendEmpty"],
    },
    comm=[
        {"action": "IncSortColor", "sends": ["SortColor"]},
        {"action": "SendPassCount", "sends": ["PassCount"]},
        {"action": "SendEmpty", "sends": ["Empty"]},
    ],
    derived=[{"name": "PassCount", "kind": "consecutive", "action": "PassRamp", "cap": 10}],
    common=[{"name": "SortColor", "action": "IncSortColor", "modulo": 3, "resets": ["PassCount"]}],
)


@pytest.mark.parametrize(
    ("path", "names"),
    [
        (BALLSORT + "task1.toml", ("R", "G", "B")),
        (
            BALLSORT + "task2-shared.toml",
            ("R", "G", "B", "Empty", "B.Empty"),
        ),
        (
            BALLSORT + "task2-comm.toml",
            ("R", "G", "B", "Empty", "Empty_sent", "B.Empty"),
        ),
    ],
)
def test_feature_order_of_each_shipped_representation(path, names):
    assert load_scenario(path).state_names("A") == names


def test_task3_active_communication_has_ten_features():
    sc = scenario(TASK3_COMM)
    assert sc.state_names("A") == (
        "R",
        "G",
        "B",
        "PassCount",
        "Empty",
        "PassCount_sent",
        "Empty_sent",
        "B.PassCount",
        "B.Empty",
        "B.SortColor",
    )
    assert len(sc.robot("A").actions.names) == 8


def test_values_fe_vs_fc_mismatch_and_ft_on_receipt():
    sc = load_scenario(BALLSORT + "task2-comm.toml")
    st = StateAssembler(sc.robot("A"), ("B",))
    st.set_sensors(NONE)
    assert st.vector().tolist() == [0, 0, 0, 1, 0, 0]  # Empty=1 never sent: F_c != F_e
    assert st.communicate("SendEmpty") == {"Empty": 1.0}
    assert st.vector().tolist() == [0, 0, 0, 1, 1, 0]  # now teammates are up to date
    st.set_sensors(BALL)
    assert st.vector().tolist()[3:] == [0, 1, 0]  # changed again: mismatch shows it
    assert st.accepts("B", "Empty") and not st.accepts("C", "Empty")
    assert not st.accepts("B", "PassCount")
    st.receive("B", {"Empty": 1.0})
    assert st.vector().tolist()[-1] == 1.0


def test_a_send_is_nothing_new_only_when_every_sent_value_is_unchanged():
    st = StateAssembler(scenario(TASK3_COMM).robot("A"), ("B",))
    st.set_sensors(BALL)
    assert st.nothing_new("SendEmpty") and st.nothing_new("SendPassCount")  # 0 as sent
    st.on_physical_action("PassRamp")
    assert not st.nothing_new("SendPassCount"), "PassCount 1, sent 0"
    st.communicate("SendPassCount")
    assert st.nothing_new("SendPassCount")
    st.set_sensors(NONE)
    assert not st.nothing_new("SendEmpty") and st.nothing_new("SendPassCount")
    assert not st.nothing_new("IncSortColor"), "changing a common value is always news"


def test_derived_and_common_features():
    st = StateAssembler(scenario(TASK3_COMM).robot("A"), ("B",))
    st.set_sensors(BALL)
    for _ in range(12):
        st.on_physical_action("PassRamp")
    assert st.local("PassCount") == 10, "capped"
    st.on_physical_action("SortLeft")
    assert st.local("PassCount") == 0, "reset by any other physical action"
    st.on_physical_action("PassRamp")
    assert st.communicate("IncSortColor") == {"SortColor": 1.0}
    assert st.local("PassCount") == 0, "IncSortColor resets PassCount"
    st.receive("B", {"SortColor": 2.0})
    assert st.local("SortColor") == 2.0, "a received common value is adopted at once"
    assert st.vector().tolist()[-1] == 2.0
    st.communicate("IncSortColor")
    assert st.local("SortColor") == 0.0, "modulo 3"
    st.reset_episode()
    assert (st.local("SortColor"), st.local("PassCount")) == (0.0, 0.0)


def test_a_new_episode_forgets_what_was_told_but_not_what_was_shared():
    """F_e and told F_t values reset together at the episode boundary, so F_e still
    mirrors the teammate's copy; a shared copy stays (its sharer publishes changes)."""
    a = {  # Task 3 combined: Empty shared, PassCount told
        **TASK3_COMM,
        "features": {
            **TASK3_COMM["features"],
            "s": ["Empty"],
            "c": ["PassCount"],
            "e": ["PassCount"],
        },
        "actions": {**TASK3_COMM["actions"], "c": ["IncSortColor", "SendPassCount"]},
        "comm": TASK3_COMM["comm"][:2],
    }
    st = StateAssembler(scenario(a).robot("A"), ("B",))
    st.set_sensors(BALL)
    for _ in range(10):
        st.on_physical_action("PassRamp")
    st.communicate("SendPassCount")
    st.receive("B", {"PassCount": 10.0}, told_in=1)
    st.receive("B", {"Empty": 1.0})  # shared, not told

    def values() -> dict[str, float]:
        return dict(zip(st.names, st.vector().tolist(), strict=True))

    before = values()
    assert (before["PassCount_sent"], before["B.PassCount"], before["B.Empty"]) == (10, 10, 1)
    st.reset_episode(2)
    after = values()
    assert (after["PassCount"], after["PassCount_sent"], after["B.PassCount"]) == (0, 0, 0)
    assert after["B.Empty"] == 1.0, "a shared value is kept"
    assert st.nothing_new("SendPassCount"), "0 as (not) sent this episode"
    st.receive("B", {"PassCount": 4.0}, told_in=2)
    st.receive("B", {"PassCount": 5.0})  # shared after being told: kept from now on
    st.reset_episode(3)
    assert values()["B.PassCount"] == 5.0


def test_a_value_told_in_the_next_episode_survives_the_receivers_reset():
    """The teller may see an episode begin, and speak, before the receiver sees it: what
    it told belongs to the new episode and is kept, common values included."""
    st = StateAssembler(scenario(TASK3_COMM).robot("A"), ("B",))
    st.set_sensors(BALL)
    st.receive("B", {"PassCount": 7.0}, told_in=1)
    st.receive("B", {"PassCount": 10.0}, told_in=2)  # B is in episode 2 already
    st.receive("B", {"SortColor": 1.0}, told_in=2)
    st.reset_episode(2)
    assert st.vector().tolist()[-3] == 10.0, "B.PassCount told in episode 2"
    assert st.local("SortColor") == 1.0, "SortColor incremented in episode 2"
    st.reset_episode(3)
    assert st.vector().tolist()[-3] == 0.0 and st.local("SortColor") == 0.0


def test_shared_update_is_sent_once_per_change_and_never_otherwise(tmp_path):
    sc = load_scenario(BALLSORT + "task2-shared.toml", data_dir=str(tmp_path))
    s = memory_session(tmp_path, scenario=sc, with_hub=False)
    try:
        s.step(600)  # 10 s: balls arrive, robots ask, nobody answers
        keys = Keys(sc.session)
        updates = [decode(p).body for k, p in s.bus.log if k == keys.shared("A", "Empty")]
        assert updates and all(isinstance(u, SharedUpdate) for u in updates)
        values = [u.value for u in updates]
        assert all(a != b for a, b in itertools.pairwise(values)), values
        observed = []
        for k, p in s.bus.log:
            if k == keys.obs("A"):
                e = decode(p).body.values["Empty"]
                if not observed or observed[-1] != e:
                    observed.append(e)
        assert values == observed, "one update per change of the observed flag"
        b = s.robots["B"].agent
        assert b.state[-1] == values[-1], "it landed in B's F_t"
        assert s.robots["A"].agent.out.sent["shared"] == len(values)
    finally:
        s.close()


@pytest.mark.parametrize(
    ("scenario_file", "key_of", "message", "kept"),
    [
        (
            "task2-comm",
            lambda k: k.comm("B", "SendEmpty"),
            CommMessage("SendEmpty", {"Empty": 1.0}, 1),
            0.0,
        ),
        ("task2-shared", lambda k: k.shared("B", "Empty"), SharedUpdate("Empty", 1.0), 1.0),
    ],
    ids=["told", "shared"],
)
def test_a_teammate_value_lasts_the_episode_if_told_and_longer_if_shared(
    tmp_path, scenario_file, key_of, message, kept
):
    sc = load_scenario(BALLSORT + f"{scenario_file}.toml", data_dir=str(tmp_path))
    s = memory_session(tmp_path, scenario=sc, with_hub=False)
    try:
        s.step(5)
        a = s.robots["A"].agent
        MemoryTransport(s.bus).put(key_of(Keys(sc.session)), encode(message, "B", 1, 0.0))
        s.pump()
        assert a.episode == 1 and a.assembler.vector()[-1] == 1.0, "it landed in F_t"
        a.assembler.reset_episode(2)
        assert a.assembler.vector()[-1] == kept
    finally:
        s.close()


def test_a_value_told_in_an_episode_the_robot_has_left_is_ignored(tmp_path):
    sc = load_scenario(BALLSORT + "task2-comm.toml", data_dir=str(tmp_path))
    s = memory_session(tmp_path, scenario=sc, with_hub=False)
    try:
        s.step(5)
        a = s.robots["A"].agent
        key = Keys(sc.session).comm("B", "SendEmpty")
        late = CommMessage("SendEmpty", {"Empty": 1.0}, a.episode - 1)
        MemoryTransport(s.bus).put(key, encode(late, "B", 1, 0.0))
        s.pump()
        assert a.assembler.vector()[-1] == 0.0 and a.rejections.count == 0
        MemoryTransport(s.bus).put(
            key, encode(CommMessage("SendEmpty", {"Empty": 1.0}, a.episode), "B", 2, 0.0)
        )
        s.pump()
        assert a.assembler.vector()[-1] == 1.0
    finally:
        s.close()


@pytest.mark.parametrize(
    ("key_of", "message", "sender"),
    [
        (lambda k: k.shared("B", "Bogus"), SharedUpdate("Bogus", 1.0), "B"),  # unknown feature
        (lambda k: k.shared("B", "Empty"), SharedUpdate("R", 1.0), "B"),  # key/body mismatch
        (lambda k: k.shared("B", "Empty"), SharedUpdate("Empty", 1.0), "C"),  # impostor
        (
            lambda k: k.comm("B", "SendEmpty"),
            CommMessage("SendEmpty", {"Empty": 1.0, "X": 2.0}, 1),
            "B",
        ),
        (lambda k: k.shared("B", "Empty"), ActionCommand("Wait", 1, "autonomous", 0), "B"),  # type
    ],
    ids=["unknown-feature", "key-mismatch", "impostor", "half-unknown-comm", "wrong-type"],
)
def test_bad_teammate_messages_are_rejected_and_do_not_touch_the_state(
    tmp_path, key_of, message, sender
):
    sc = load_scenario(BALLSORT + "task2-comm.toml", data_dir=str(tmp_path))
    s = memory_session(tmp_path, scenario=sc, with_hub=False)
    try:
        s.step(5)
        a = s.robots["A"].agent
        before, rejected = a.state.copy(), a.rejections.count
        MemoryTransport(s.bus).put(key_of(Keys(sc.session)), encode(message, sender, 1, 0.0))
        s.pump()
        assert a.rejections.count == rejected + 1
        assert a.state.tolist() == before.tolist()
        assert a.assembler.teammate_values == {}
    finally:
        s.close()


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda a: a.update(features={**a["features"], "t": ["Nope"]}), "robots[0].features.t"),
        (lambda a: a.update(comm=[]), "robots[0].comm"),
        (lambda a: a["features"].update(e=["R"]), "robots[0].features.e"),
        (
            lambda a: a.update(
                derived=[{"name": "PassCount", "kind": "sum", "action": "PassRamp"}]
            ),
            "robots[0].derived[0].kind",
        ),
    ],
)
def test_inconsistent_feature_specs_name_the_field(change, field):
    a = {**TASK3_COMM, "features": dict(TASK3_COMM["features"])}
    change(a)
    with pytest.raises(ConfigError) as err:
        scenario(a, {**TASK3_COMM, "id": "B"})
    assert str(err.value).startswith(field), str(err.value)
