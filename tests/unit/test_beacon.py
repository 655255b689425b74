"""Tests of the beacon-homing world and its scripted teacher: honest camera, durative
motions, bodies that never pass through each other, episodes that end and restart."""

from __future__ import annotations

import itertools
import json
import math

import pytest
import rerun as rr
from hypothesis import given, settings
from hypothesis import strategies as st

from deploy.viewer import ViewerBridge
from protocol.errors import (
    ConfigError,
    RobotBusyError,
    UnknownActionError,
    UnknownRobotError,
    WorldError,
)
from protocol.keys import Keys
from protocol.messages import WorldSnapshot, encode
from protocol.scenario import load_scenario
from teacher_hub.oracles import acceptable_actions
from tests.fixtures.rerun import read_rrd
from world_sim.tasks.beacon.oracle import ANGLE_TOLERANCE, EARLY_TURN_SLACK, beacon_homing
from world_sim.tasks.beacon.world import (
    ACTIONS,
    BEACON_IDS,
    OUT_OF_VIEW_ANGLE,
    OUT_OF_VIEW_DISTANCE,
    SENSORS,
    BeaconParams,
    BeaconWorld,
)
from world_sim.world import CompletedAction, create_world

QUIET = {"distance_noise": 0.0, "angle_noise": 0.0}


def ids(n: int) -> list[str]:
    return [f"r{i}" for i in range(n)]


def make_world(n: int = 3, **params: object) -> BeaconWorld:
    return BeaconWorld(BeaconParams(**params), ids(n))


def place(world: BeaconWorld, rid: str, x: float, y: float, heading: float) -> None:
    """Put a robot somewhere by hand (tests only: the world places robots itself)."""
    body = world._by_id[rid].body
    body.position = (x, y)
    body.angle = heading
    world._where = None


def beacon_xy(world: BeaconWorld, bid: int) -> tuple[float, float]:
    (beacon,) = [b for b in world.snapshot()["beacons"] if b["id"] == bid]
    return beacon["x"], beacon["y"]


def finish(world: BeaconWorld, rid: str) -> list[CompletedAction]:
    """Step until the robot's action completes; return what completed meanwhile."""
    done: list[CompletedAction] = []
    while world.is_busy(rid):
        done.extend(world.step())
    return done


def pose(world: BeaconWorld, rid: str) -> tuple[float, float, float]:
    robot = world.snapshot()["robots"][rid]
    return robot["x"], robot["y"], robot["heading"]


def robot_state(world: BeaconWorld, rid: str) -> dict[str, float]:
    """What the robot itself knows: its camera, and n_i from its teammates' mybeacon."""
    state = world.observe(rid)
    mates = [world.truth(r)["mybeacon"] for r in world.robot_ids if r != rid]
    for b in BEACON_IDS:
        state[f"n{b}"] = float(mates.count(b))
    return state


def drive_with_oracle(world: BeaconWorld, episodes: int, max_time: float) -> list[dict]:
    """Let the scripted teacher's rule act for every idle robot until ``episodes`` end."""
    while len(world.outcomes) < episodes:
        assert world.time < max_time, f"only {world.outcomes} by t={world.time:.1f} s"
        for rid in world.robot_ids:
            if not world.is_busy(rid):
                answer = beacon_homing(rid, world.truth(rid), robot_state(world, rid))
                world.start_action(rid, acceptable_actions(answer)[0])
        world.step()
    return world.outcomes


def assert_plain(value: object) -> None:
    """Only msgpack- and JSON-friendly built-in types, all the way down."""
    if isinstance(value, dict):
        for key, item in value.items():
            assert type(key) is str
            assert_plain(item)
    elif isinstance(value, list):
        for item in value:
            assert_plain(item)
    else:
        assert type(value) in (str, int, float, bool), f"{value!r} is a {type(value)}"


# -- parameters -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"dt": 0.0}, "dt"),
        ({"dt": 0.5}, "dt"),
        ({"arena_size": -3000.0}, "arena_size"),
        ({"arena_size": float("inf")}, "arena_size"),
        ({"robot_radius": 0.0}, "robot_radius"),
        ({"robot_radius": 1000.0}, "robot_radius"),
        ({"speed": 0.0}, "speed"),
        ({"speed": 9000.0}, "speed"),  # more than half a radius per physics step
        ({"turn_rate": -1.0}, "turn_rate"),
        ({"search_rate": True}, "search_rate"),
        ({"action_time": 0.0}, "action_time"),
        ({"fov": 7.0}, "fov"),
        ({"view_range": float("nan")}, "view_range"),
        ({"distance_noise": -0.1}, "distance_noise"),
        ({"angle_noise": "0.1"}, "angle_noise"),
        ({"at_distance": 100.0}, "at_distance"),  # a robot's centre never gets that close
        ({"episode_timeout": 0.0}, "episode_timeout"),
    ],
)
def test_bad_params_are_rejected_by_name(changes: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        BeaconParams(**changes)
    assert err.value.field == field


def test_defaults_are_the_papers_setting() -> None:
    p = BeaconParams()
    assert (p.arena_size, p.robot_radius, p.speed, p.turn_rate, p.action_time) == (
        3000.0,
        100.0,
        400.0,
        1.5,
        0.5,
    )
    assert (p.fov, p.view_range, p.at_distance, p.episode_timeout) == (1.6, 3500.0, 450.0, 180.0)
    assert p.turn_rate * p.action_time / 2 < ANGLE_TOLERANCE  # one turn never overshoots it


@pytest.mark.parametrize("robots", [[], ["a", "a"], ["a", ""], "ab", ids(200)])
def test_bad_robot_lists_are_rejected(robots: list[str]) -> None:
    with pytest.raises(ConfigError) as err:
        BeaconWorld(BeaconParams(), robots)
    assert err.value.field == "robots"


def test_the_registry_builds_it_and_names_bad_fields() -> None:
    world = create_world("beacon", {"speed": 300.0}, ids(2), seed=4)
    assert isinstance(world, BeaconWorld) and world.params.seed == 4
    with pytest.raises(ConfigError) as err:
        create_world("beacon", {"fov": 0.0}, ids(2), seed=4)
    assert err.value.field == "world.params.fov"


# -- determinism and plain data ---------------------------------------------------------------


def scripted_run(seed: int) -> tuple[list[dict], list[dict]]:
    world = make_world(7, seed=seed)
    snapshots, readings = [], []
    for i in range(240):
        for k, rid in enumerate(world.robot_ids):
            if not world.is_busy(rid):
                world.start_action(rid, ACTIONS[(i + k) % len(ACTIONS)])
            readings.append(world.observe(rid))
        world.step()
        if i % 20 == 0:
            snapshots.append(world.snapshot())
    return snapshots, readings


def test_same_seed_and_calls_give_identical_snapshots_and_readings() -> None:
    first, second = scripted_run(5), scripted_run(5)
    assert first == second
    assert scripted_run(6)[0][0] != first[0][0]


def test_observing_changes_neither_the_starts_nor_the_others_noise() -> None:
    quiet, watched = make_world(3, seed=2), make_world(3, seed=2)
    for _ in range(25):
        watched.observe("r0")
    assert quiet.observe("r1") == watched.observe("r1")
    assert quiet.snapshot() == watched.snapshot()


def test_robots_start_in_the_middle_without_overlap() -> None:
    world = make_world(60, seed=1)
    robots = world.snapshot()["robots"]
    assert len(robots) == 60
    points = [(r["x"], r["y"]) for r in robots.values()]
    assert min(math.dist(a, b) for a, b in itertools.combinations(points, 2)) > 200.0
    assert max(math.hypot(*p) for p in points) < 1200.0
    assert all(r["mybeacon"] == -1 for r in robots.values())
    headings = [r["heading"] for r in robots.values()]
    assert len(set(headings)) == 60 and all(-math.pi < h <= math.pi for h in headings)


def test_observe_truth_and_snapshot_are_plain_data() -> None:
    world = make_world(4)
    world.start_action("r0", "Forward")
    world.step()
    reading = world.observe("r0")
    assert list(reading) == list(SENSORS) and all(type(v) is float for v in reading.values())
    truth, snap = world.truth("r0"), world.snapshot()
    assert_plain(truth)
    assert_plain(snap)
    assert json.loads(json.dumps(snap)) == snap
    assert truth["m"] == 2 and truth["n_robots"] == 4 and truth["action"] == "Forward"
    assert set(truth["beacons"]) == set(truth["occupancy"]) == {"1", "2", "3"}
    assert {b["colour"] for b in snap["beacons"]} == {"red", "green", "blue"}
    assert set(snap["robots"]["r0"]) == {"x", "y", "heading", "action", "mybeacon"}


# -- the camera -------------------------------------------------------------------------------


def test_a_beacon_straight_ahead_is_seen_at_its_distance() -> None:
    world = make_world(1, **QUIET)
    bx, by = beacon_xy(world, 1)
    place(world, "r0", bx, by - 1200.0, math.pi / 2)
    reading = world.observe("r0")
    assert reading["d1"] == pytest.approx(1200.0) and reading["a1"] == pytest.approx(0.0)
    noisy = make_world(1, seed=3)
    place(noisy, "r0", bx, by - 1200.0, math.pi / 2)
    readings = [noisy.observe("r0") for _ in range(200)]
    assert sum(r["d1"] for r in readings) / 200 == pytest.approx(1200.0, rel=0.01)
    assert sum(r["a1"] for r in readings) / 200 == pytest.approx(0.0, abs=0.01)
    assert len({r["d1"] for r in readings}) == 200


def test_bearing_is_positive_to_the_left() -> None:
    world = make_world(1, **QUIET)
    bx, by = beacon_xy(world, 1)
    place(world, "r0", bx, by - 1000.0, math.pi / 2 - 0.5)  # turned right: beacon on the left
    assert world.observe("r0")["a1"] == pytest.approx(0.5)
    assert world.truth("r0")["beacons"]["1"]["angle"] == pytest.approx(0.5)


def test_beacons_out_of_view_read_exactly_4000_and_1_8() -> None:
    world = make_world(1)
    # beacons lie at 90, 210 and 330 degrees from the centre: facing 30 degrees sees none
    place(world, "r0", 0.0, 0.0, math.radians(30))
    reading = world.observe("r0")
    for b in BEACON_IDS:
        assert reading[f"d{b}"] == OUT_OF_VIEW_DISTANCE == 4000.0
        assert reading[f"a{b}"] == OUT_OF_VIEW_ANGLE == 1.8
        assert world.truth("r0")["beacons"][str(b)]["visible"] is False
    short = make_world(1, view_range=1000.0)
    bx, by = beacon_xy(short, 1)
    place(short, "r0", bx, by - 1200.0, math.pi / 2)  # ahead, but too far
    assert (short.observe("r0")["d1"], short.observe("r0")["a1"]) == (4000.0, 1.8)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-1390.0, 1390.0),
    y=st.floats(-1390.0, 1390.0),
    heading=st.floats(-10.0, 10.0),
)
def test_every_reading_is_in_view_and_plausible_or_exactly_out_of_view(
    x: float, y: float, heading: float
) -> None:
    world = make_world(1)
    place(world, "r0", x, y, heading)
    reading, truth = world.observe("r0"), world.truth("r0")
    for b in BEACON_IDS:
        d, a, true = reading[f"d{b}"], reading[f"a{b}"], truth["beacons"][str(b)]
        if true["visible"]:
            assert d == pytest.approx(true["distance"], rel=0.15) and d < 4000.0
            assert -math.pi < a <= math.pi and abs(a - true["angle"]) < 0.15
        else:
            assert (d, a) == (4000.0, 1.8)
    assert -math.pi < truth["heading"] <= math.pi


def test_mybeacon_is_the_beacon_within_at_distance() -> None:
    world = make_world(2)
    bx, by = beacon_xy(world, 2)
    place(world, "r0", bx + 300.0, by, 0.0)
    assert world.observe("r0")["mybeacon"] == 2.0 and world.truth("r0")["mybeacon"] == 2
    assert world.truth("r1")["occupancy"] == {"1": 0, "2": 1, "3": 0}
    place(world, "r0", bx + 500.0, by, 0.0)
    assert world.observe("r0")["mybeacon"] == -1.0


# -- actions ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("action", "turn"), [("Left", 0.75), ("Right", -0.75), ("Search", 1.25), ("Stop", 0.0)]
)
def test_turns_in_place_counter_clockwise_for_left(action: str, turn: float) -> None:
    world = make_world(1)
    place(world, "r0", 0.0, 0.0, 0.3)
    world.start_action("r0", action)
    finish(world, "r0")
    x, y, heading = pose(world, "r0")
    assert heading == pytest.approx(0.3 + turn, abs=1e-9)
    assert math.hypot(x, y) == pytest.approx(0.0, abs=1e-6)


def test_forward_drives_along_the_heading_for_action_time() -> None:
    world = make_world(1)
    place(world, "r0", 0.0, 0.0, 2.0)
    started = world.time
    world.start_action("r0", "Forward")
    (done,) = finish(world, "r0")
    assert done.action == "Forward" and done.robot_id == "r0"
    assert done.finished_at - started == pytest.approx(0.5)
    assert done.truth_at_start["position"] == [0.0, 0.0]
    x, y, heading = pose(world, "r0")
    assert (x, y) == pytest.approx((200 * math.cos(2.0), 200 * math.sin(2.0)), abs=1e-6)
    for _ in range(30):
        world.step()
    assert pose(world, "r0") == (x, y, heading)  # idle robots stand still


def test_impossible_actions_raise_world_errors() -> None:
    world = make_world(2)
    with pytest.raises(UnknownActionError):
        world.start_action("r0", "Fly")
    with pytest.raises(UnknownRobotError):
        world.start_action("nobody", "Stop")
    world.start_action("r0", "Stop")
    with pytest.raises(RobotBusyError) as err:
        world.start_action("r0", "Forward")
    assert isinstance(err.value, WorldError)
    assert world.is_busy("r0") and not world.is_busy("r1")


# -- bodies -----------------------------------------------------------------------------------


def test_robots_driving_into_each_other_never_overlap_and_walls_hold() -> None:
    """A crowd pushes towards its middle, then everyone drives straight into a wall."""
    world = make_world(19, seed=8)
    for rid, robot in world.snapshot()["robots"].items():
        place(world, rid, robot["x"], robot["y"], math.atan2(-robot["y"], -robot["x"]))
    # a pile of robots presses the outermost a few mm into a wall, never through it
    limit = world.params.arena_size / 2 - world.params.robot_radius + 10.0
    closest = math.inf
    for step in range(600):
        if step == 300:
            for rid in world.robot_ids:
                place(world, rid, *pose(world, rid)[:2], 0.0)
        for rid in world.robot_ids:
            if not world.is_busy(rid):
                world.start_action(rid, "Forward")
        world.step()
        points = [(r["x"], r["y"]) for r in world.snapshot()["robots"].values()]
        closest = min(closest, *(math.dist(a, b) for a, b in itertools.combinations(points, 2)))
        assert all(abs(x) <= limit and abs(y) <= limit for x, y in points), step
    assert 2 * world.params.robot_radius - 15.0 <= closest < 2 * world.params.robot_radius + 1.0


# -- episodes ---------------------------------------------------------------------------------


def park(world: BeaconWorld, where: dict[str, int]) -> None:
    """Put each robot beside a beacon, facing away from its wall."""
    for k, (rid, bid) in enumerate(where.items()):
        bx, by = beacon_xy(world, bid)
        inward = math.atan2(-by, -bx)
        aside = 220.0 * (k % 2)
        x = bx + 250.0 * math.cos(inward) + aside * math.cos(inward + math.pi / 2)
        y = by + 250.0 * math.sin(inward) + aside * math.sin(inward + math.pi / 2)
        place(world, rid, x, y, inward)


def park_and_stop(world: BeaconWorld, where: dict[str, int]) -> None:
    park(world, where)
    for rid in where:
        world.start_action(rid, "Stop")


def test_episode_succeeds_when_all_stopped_at_beacons_then_restarts() -> None:
    world = make_world(3)
    start = world.snapshot()["robots"]
    park_and_stop(world, {"r0": 1, "r1": 2, "r2": 3})
    finish(world, "r0")
    assert world.episode == 2
    (record,) = world.outcomes
    assert record["outcome"] == "success" and record["episode"] == 1
    assert record["duration"] == pytest.approx(0.5)
    robots = world.snapshot()["robots"]
    assert all(math.hypot(r["x"], r["y"]) < 400.0 for r in robots.values())
    assert [r["heading"] for r in robots.values()] != [r["heading"] for r in start.values()]
    assert world.truth("r0")["episodes_succeeded"] == 1
    assert world.snapshot()["outcomes"] == {"succeeded": 1, "timed_out": 0, "recent": [record]}


@pytest.mark.parametrize(
    ("where", "last", "then"),
    [
        ({"r0": 1, "r1": 1, "r2": 2}, "Stop", []),  # m = 1, and B1 holds two
        ({"r0": 1, "r1": 2, "r2": 3}, "Left", ["success"]),  # r2 turned: not stopped yet
    ],
)
def test_no_success_with_a_full_beacon_or_a_robot_not_stopped(
    where: dict[str, int], last: str, then: list[str]
) -> None:
    world = make_world(3)
    park(world, where)
    for rid in where:
        world.start_action(rid, last if rid == "r2" else "Stop")
    finish(world, "r0")
    assert world.episode == 1 and not world.outcomes
    for rid in where:
        world.start_action(rid, "Stop")
    finish(world, "r0")
    assert [o["outcome"] for o in world.outcomes] == then


def test_timeout_ends_the_episode_and_in_flight_actions_still_complete() -> None:
    world = make_world(2, episode_timeout=2.0)
    for _ in range(world._timeout_steps - 5):
        world.step()
    world.start_action("r0", "Forward")
    done = finish(world, "r0")
    assert world.episode == 2
    (record,) = world.outcomes
    assert record["outcome"] == "timeout" and record["duration"] == pytest.approx(2.0)
    assert [d.truth_at_start["episode"] for d in done] == [1]
    assert world.truth("r0")["last_action"] == "Forward"  # it completed in episode 2
    assert world.truth("r0")["episodes_timed_out"] == 1


# -- the scripted teacher ---------------------------------------------------------------------


def seen(**changes: float) -> dict[str, float]:
    """A state with no beacon in view, nobody anywhere, plus ``changes``."""
    state = {f"d{b}": 4000.0 for b in BEACON_IDS} | {f"a{b}": 1.8 for b in BEACON_IDS}
    state |= {f"n{b}": 0.0 for b in BEACON_IDS} | {"mybeacon": -1.0}
    return state | changes


@pytest.mark.parametrize(
    ("state", "action"),
    [
        (seen(), "Search"),
        (seen(mybeacon=2.0, n2=1.0), "Stop"),
        (seen(mybeacon=2.0, n2=2.0), "Search"),  # over-full: leave, look for another
        (seen(d1=900.0, a1=0.1), "Forward"),
        (seen(d1=900.0, a1=0.9), "Left"),
        (seen(d1=900.0, a1=-0.9), "Right"),
        (seen(d1=900.0, a1=0.9, d3=1500.0, a3=-0.1), "Left"),  # the nearest first
        (seen(d1=900.0, a1=0.9, n1=2.0, d3=1500.0, a3=-0.1), "Forward"),  # B1 is full
        (seen(d1=900.0, a1=0.9, n1=2.0), "Search"),
        (seen(mybeacon=1.0, n1=2.0, d3=1500.0, a3=-0.9), "Right"),
        # just beyond the turn limit driving on is fine too; the turn is demonstrated
        (seen(d1=900.0, a1=0.5), ("Left", "Forward")),
        (seen(d1=900.0, a1=-0.7), ("Right", "Forward")),
        (seen(d1=900.0, a1=-0.4), ("Forward", "Right")),  # an early turn, just inside
        (seen(d1=900.0, a1=0.3), "Forward"),  # an earlier turn is wrong (see the next test)
    ],
)
def test_oracle_rules(state: dict[str, float], action: str | tuple[str, ...]) -> None:
    assert beacon_homing("r0", {"m": 2}, state) == action


def test_no_sequence_of_accepted_turns_circles_forever() -> None:
    """A robot that takes any action the teacher accepts still gets to face its beacon:
    turning in place by one action's turn from any bearing, with every accepted turn
    taken, ends in a bearing where the teacher accepts only Forward (no limit cycle,
    such as Left, Right, Left, ... across the tolerance)."""
    step = BeaconParams().turn_rate * BeaconParams().action_time
    for bearing in (i / 100 for i in range(-160, 161)):
        b, seen_bearings = float(bearing), []
        while True:
            answer = beacon_homing("r0", {"m": 1}, seen(d1=900.0, a1=b))
            accepted = answer if isinstance(answer, tuple) else (answer,)
            turns = [a for a in accepted if a in ("Left", "Right")]
            if not turns:
                break
            assert all(abs(b - s) > 1e-9 for s in seen_bearings), f"circles from {bearing}"
            seen_bearings.append(b)
            b += -step if turns[0] == "Left" else step  # turning Left brings it to the right
        assert abs(b) <= ANGLE_TOLERANCE + 1e-9 and len(seen_bearings) <= 3
    assert (2 * ANGLE_TOLERANCE - step) / 2 > EARLY_TURN_SLACK, "the bound in its comment"


@pytest.mark.parametrize(("n", "limit"), [(1, 20.0), (3, 25.0), (7, 40.0)])
def test_the_oracle_homes_every_robot_with_at_most_m_per_beacon(n: int, limit: float) -> None:
    world = make_world(n, seed=11)
    outcomes = drive_with_oracle(world, episodes=2, max_time=2 * limit)
    assert [o["outcome"] for o in outcomes] == ["success", "success"]
    assert all(o["duration"] <= limit for o in outcomes), outcomes


# -- the viewer -------------------------------------------------------------------------------


def test_the_viewer_draws_the_beacon_world(session_name: str, tmp_path) -> None:
    rec = rr.RecordingStream("flexmlfd-test", recording_id="beacon")
    memory = rec.memory_recording()
    beacon3 = "world_sim/tasks/beacon/scenarios/beacon3.toml"
    bridge = ViewerBridge(load_scenario(beacon3, session=session_name), rec)
    world = make_world(5)
    park_and_stop(world, {"r0": 3})
    world.step()
    snap = WorldSnapshot("beacon", world.episode, world.snapshot())
    bridge.handle(Keys(session_name).snapshot, encode(snap, "world", 1, 1.0))
    bridge.finish()
    rec.flush()
    path = tmp_path / "beacon.rrd"
    path.write_bytes(memory.drain_as_bytes())
    rows, _ = read_rrd(path)
    assert bridge.internal_errors == 0
    robots = rows["/world/robots"][-1][1]
    assert robots["Points2D:labels"] == ids(5) and len(robots["Points2D:positions"]) == 5
    assert len(set(robots["Points2D:colors"])) == 2  # r0 in beacon 3's colour, the rest grey
    assert len(rows["/world/robots/headings"][-1][1]["LineStrips2D:strips"]) == 5
    assert rows["/world/beacons"][-1][1]["Points2D:labels"] == ["B1", "B2", "B3"]
    assert len(rows["/world/beacons/zones"][-1][1]["LineStrips2D:strips"]) == 3
    assert len(rows["/world/arena"][-1][1]["LineStrips2D:strips"]) == 1
    assert "B3 1" in rows["/world/info"][-1][1]["TextDocument:text"][0]


def test_offset_start_robots_join_the_arena_at_their_first_action():
    """Robots that have not acted yet wait outside and do not hold up an episode."""
    world = BeaconWorld(BeaconParams(seed=3, join_on_first_action=True), ["r1", "r2"])
    assert set(world.snapshot()["robots"]) == set()
    assert not world.truth("r1")["joined"]
    world.start_action("r1", "Stop")
    assert world.truth("r1")["joined"] and not world.truth("r2")["joined"]
    assert set(world.snapshot()["robots"]) == {"r1"}
    half = world.params.arena_size / 2
    x, y = world.truth("r1")["position"]
    assert abs(x) < half and abs(y) < half
