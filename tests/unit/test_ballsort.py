"""Tests of the ball-sorting world: physics that settles, honest sensors, durative actions."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import ConfigError, RobotBusyError, UnknownActionError, UnknownRobotError
from world_sim.tasks.ballsort.world import (
    ACTIONS,
    BALL_RADIUS,
    BASE_RGB,
    COLOURS,
    MAX_BALLS_PER_STATION,
    SENSORS,
    BallSortParams,
    BallSortWorld,
    CompletedAction,
)

ROBOTS = ("A", "B")
SETTLE_STEPS = 6 * 60  # 6 s at the default dt: ample for a queue of 12 to arrive and settle


def make_world(**params: object) -> BallSortWorld:
    return BallSortWorld(BallSortParams(**params), ROBOTS)


def run_until(world: BallSortWorld, done: Callable[[], bool], max_steps: int) -> int:
    """Step until ``done()``; return the steps taken, failing if it never happens."""
    for taken in range(max_steps + 1):
        if done():
            return taken
        world.step()
    pytest.fail(f"condition not reached within {max_steps} steps (t={world.time:.2f} s)")


def settled(world: BallSortWorld, n: int) -> Callable[[], bool]:
    """Both stations show a head ball and hold ``n`` balls on the ramp, all at rest."""

    def check() -> bool:
        snap = world.snapshot()
        on_ramp = [b for b in snap["balls"] if b["where"] == "ramp"]
        truths = [world.truth(r) for r in ROBOTS]
        return (
            all(not t["empty"] and len(t["queue"]) == n for t in truths) and len(on_ramp) == 2 * n
        )

    return check


def settle(world: BallSortWorld, n: int | None = None) -> None:
    """Run until the queues are complete, then a little longer so every ball is at rest."""
    run_until(world, settled(world, n or world.params.balls_per_station), SETTLE_STEPS)
    for _ in range(60):
        world.step()


def finish(world: BallSortWorld, robot: str) -> list[CompletedAction]:
    """Step until the robot's current action completes; return what completed meanwhile."""
    done: list[CompletedAction] = []
    for _ in range(600):
        if not world.is_busy(robot):
            return done
        done.extend(world.step())
    pytest.fail(f"{robot} still busy at t={world.time:.2f} s")


def bin_count(world: BallSortWorld, station: int, side: str, colour: str) -> int:
    return world.snapshot()["stations"][station]["bins"][side][colour]


def assert_plain(value: object) -> None:
    """Only msgpack-friendly built-in types, all the way down (no numpy scalars, no tuples)."""
    if isinstance(value, dict):
        for key, item in value.items():
            assert type(key) is str
            assert_plain(item)
    elif isinstance(value, list):
        for item in value:
            assert_plain(item)
    else:
        assert type(value) in (str, int, float, bool), f"{value!r} is a {type(value)}"


# -- determinism ------------------------------------------------------------------------------


def scripted_run(seed: int) -> tuple[list[dict], list[dict]]:
    """A fixed mix of actions, steps and observations; returns snapshots and readings."""
    world = make_world(seed=seed)
    script = ["SortLeft", "PassRamp", "Wait", "SortRight", "PassRamp", "Leave", "SortLeft"]
    snapshots, readings = [], []
    for i in range(900):
        for k, robot in enumerate(ROBOTS):
            if i > 120 and not world.is_busy(robot):
                world.start_action(robot, script[(i + k) % len(script)])
            readings.append(world.observe(robot))
        world.step()
        if i % 30 == 0:
            snapshots.append(world.snapshot())
    return snapshots, readings


def test_same_seed_and_calls_give_identical_snapshots_and_readings() -> None:
    first, second = scripted_run(7), scripted_run(7)
    assert first[0] == second[0]
    assert first[1] == second[1]
    assert any(b["where"] == "bin" for snap in first[0] for b in snap["balls"])


def test_different_seeds_give_different_colours() -> None:
    colours = [[b["colour"] for b in make_world(seed=s).snapshot()["balls"]] for s in (0, 1)]
    assert len(colours[0]) == len(colours[1]) == 10
    assert colours[0] != colours[1]


def test_observing_changes_neither_the_next_balls_nor_the_teammates_noise() -> None:
    quiet, watched = (make_world(seed=3, balls_per_station=1, episode_pause=0.0) for _ in "ab")
    for world in (quiet, watched):
        settle(world, 1)
    for _ in range(50):
        watched.observe("A")
    assert quiet.observe("B") == watched.observe("B")
    for world in (quiet, watched):
        for robot in ROBOTS:
            world.start_action(robot, "SortLeft")
        finish(world, "A")
        assert world.episode == 2
    assert quiet.snapshot() == watched.snapshot()


# -- physics ----------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 5, MAX_BALLS_PER_STATION])
def test_balls_roll_down_and_queue_against_the_stopper(n: int) -> None:
    world = make_world(balls_per_station=n)
    assert all(world.truth(r)["empty"] for r in ROBOTS)  # the first ball starts at the top
    run_until(world, settled(world, n), SETTLE_STEPS)
    snap = world.snapshot()
    for station in snap["stations"]:
        (x0, y0), (x1, y1) = station["ramp"]
        assert y0 > y1
        mine = [b for b in snap["balls"] if x0 <= b["x"] <= x1 and b["where"] == "ramp"]
        assert len(mine) == n
        hx, hy = station["head_slot"]
        nearest = min(math.dist((b["x"], b["y"]), (hx, hy)) for b in mine)
        assert nearest <= 0.5 * BALL_RADIUS


def test_queue_advances_after_the_head_ball_is_taken() -> None:
    world = make_world()
    settle(world)
    queue = world.truth("A")["queue"]
    world.start_action("A", "SortLeft")
    assert world.truth("A")["queue"] == queue[1:]
    steps = run_until(world, lambda: not world.truth("A")["empty"], 60)
    assert steps > 0  # the next ball needs time to roll into the head slot
    assert world.truth("A")["head"] == queue[1]


def test_episode_balls_are_dropped_one_every_spawn_interval() -> None:
    interval = 0.5
    world = make_world(spawn_interval=interval)
    dropped_at: dict[int, float] = {}
    for _ in range(4 * 60):
        for ball in world.snapshot()["balls"]:
            if ball["where"] == "ramp":
                dropped_at.setdefault(ball["id"], world.time)
        world.step()
    per_station = world.params.balls_per_station
    for first in (0, per_station):
        times = [dropped_at[i] for i in range(first, first + per_station)]
        assert times == pytest.approx([k * interval for k in range(per_station)], abs=1e-9)


def test_balls_dropped_together_wait_until_the_drop_point_is_clear() -> None:
    world = make_world(balls_per_station=MAX_BALLS_PER_STATION, spawn_interval=0.0)
    for _ in range(SETTLE_STEPS):
        world.step()
        on_ramp = [(b["x"], b["y"]) for b in world.snapshot()["balls"] if b["where"] == "ramp"]
        gaps = [math.dist(p, q) for i, p in enumerate(on_ramp) for q in on_ramp[i + 1 :]]
        assert min(gaps, default=math.inf) > 1.8 * BALL_RADIUS
    assert settled(world, MAX_BALLS_PER_STATION)()


# -- sensors ----------------------------------------------------------------------------------


def test_empty_queue_reads_exactly_zero() -> None:
    world = make_world()
    reading = world.observe("A")  # t=0: the first ball is still rolling down
    assert reading == {"R": 0.0, "G": 0.0, "B": 0.0, "Empty": 0.0}
    assert tuple(reading) == SENSORS
    settle_one = BallSortWorld(BallSortParams(balls_per_station=1), ROBOTS)
    settle(settle_one)
    settle_one.start_action("A", "SortLeft")  # take the only ball away: nothing is left
    finish(settle_one, "A")
    assert settle_one.observe("A") == {"R": 0.0, "G": 0.0, "B": 0.0, "Empty": 1.0}


def test_empty_flag_means_nothing_waits_behind_the_head() -> None:
    world = make_world(balls_per_station=2)
    settle(world)
    assert world.observe("A")["Empty"] == 0.0  # one ball waits behind the head
    world.start_action("A", "SortLeft")
    finish(world, "A")
    run_until(world, lambda: world.truth("A")["head"] != "none", 600)
    assert world.observe("A")["Empty"] == 1.0, "holding its last ball: the queue is empty"


@pytest.mark.parametrize("jitter", [0.0, 0.12])
def test_present_ball_reads_near_its_base_colour(jitter: float) -> None:
    noise_sd = 6.0
    world = make_world(noise_sd=noise_sd, brightness_jitter=jitter)
    settle(world)
    base = np.asarray(BASE_RGB[world.truth("A")["head"]])
    readings = [world.observe("A") for _ in range(4000)]
    assert all(r["Empty"] == 0.0 for r in readings)
    rgb = np.array([[r["R"], r["G"], r["B"]] for r in readings])
    assert np.all(np.abs(rgb.mean(axis=0) - base) < 3.0)
    # one brightness factor per reading, U(1-j, 1+j) has variance j^2/3, plus the noise
    expected_sd = np.sqrt(base**2 * jitter**2 / 3 + noise_sd**2)
    assert np.allclose(rgb.std(axis=0), expected_sd, rtol=0.1)
    assert np.all((rgb >= 0) & (rgb <= 255))


def test_noiseless_sensor_reads_the_base_colour_exactly() -> None:
    world = make_world(noise_sd=0.0, brightness_jitter=0.0)
    settle(world)
    reading = world.observe("B")
    colour = world.truth("B")["head"]
    assert (reading["R"], reading["G"], reading["B"]) == BASE_RGB[colour]


def test_colours_are_far_apart_compared_with_the_noise() -> None:
    rgb = [np.asarray(BASE_RGB[c]) for c in COLOURS]
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(rgb) for b in rgb[i + 1 :]]
    assert min(gaps) > 100


# -- actions ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("action", "side"), [("SortLeft", "left"), ("SortRight", "right")])
def test_sort_lands_in_the_bin_after_the_duration_not_before(action: str, side: str) -> None:
    world = make_world()
    settle(world)
    colour = world.truth("B")["head"]
    started = world.time
    truth = world.start_action("B", action)
    assert truth["head"] == colour
    duration_steps = round(world.params.action_durations[action] / world.params.dt)
    for _ in range(duration_steps - 1):
        assert world.is_busy("B")
        assert world.truth("B")["in_hand"] == colour
        assert world.step() == []
        assert bin_count(world, 1, side, colour) == 0
    (done,) = world.step()
    assert bin_count(world, 1, side, colour) == 1
    assert sum(bin_count(world, 1, s, c) for s in ("left", "right") for c in COLOURS) == 1
    assert not world.is_busy("B")
    assert (done.robot_id, done.action, done.truth_at_start) == ("B", action, truth)
    assert done.error == ""
    assert done.started_at == pytest.approx(started)
    assert done.finished_at == pytest.approx(started + world.params.action_durations[action])


def test_action_with_no_head_ball_takes_its_time_and_moves_nothing() -> None:
    world = make_world()
    world.start_action("A", "SortLeft")
    assert world.truth("A")["in_hand"] == "none"
    (done,) = finish(world, "A")
    assert done.finished_at == pytest.approx(1.0)
    assert done.error == "no ball at the head to SortLeft"  # it did not happen
    assert not any(b["where"] == "bin" for b in world.snapshot()["balls"])


def test_busy_robot_refuses_a_second_action_but_its_teammate_may_act() -> None:
    world = make_world()
    world.start_action("A", "Wait")
    assert world.is_busy("A")
    assert world.truth("A")["busy"]
    assert world.truth("A")["action"] == "Wait"
    with pytest.raises(RobotBusyError):
        world.start_action("A", "SortLeft")
    world.start_action("B", "Wait")
    finish(world, "A")
    assert not world.is_busy("A")
    assert world.truth("A")["action"] == ""


def test_unknown_robot_and_action_are_rejected() -> None:
    world = make_world()
    with pytest.raises(UnknownRobotError):
        world.start_action("C", "Wait")
    for call in (world.observe, world.truth, world.is_busy):
        with pytest.raises(UnknownRobotError):
            call("C")
    with pytest.raises(UnknownActionError):
        world.start_action("A", "Dance")
    assert not world.is_busy("A")


def test_pass_ramp_sends_the_head_ball_to_the_tail_of_the_teammates_queue() -> None:
    world = make_world(seed=5)
    settle(world)
    colour = world.truth("A")["head"]
    mine, theirs = world.truth("A")["queue"], world.truth("B")["queue"]
    world.start_action("A", "PassRamp")
    assert world.truth("A")["queue"] == mine[1:]
    finish(world, "A")
    assert world.truth("B")["queue"] == [*theirs, colour]
    assert not _queue_is_packed(world, "B")  # dropped at the top of the ramp...
    run_until(world, lambda: _queue_is_packed(world, "B"), 3 * 60)  # ...it rolls down
    assert world.truth("B")["queue"] == [*theirs, colour]
    assert world.truth("B")["head"] == theirs[0]


def _queue_is_packed(world: BallSortWorld, robot: str) -> bool:
    """Every ball on the robot's ramp touches the next one (within a few millimetres)."""
    station = ROBOTS.index(robot)
    snap = world.snapshot()
    (x0, _), (x1, _) = snap["stations"][station]["ramp"]
    pts = sorted(
        ((b["x"], b["y"]) for b in snap["balls"] if b["where"] == "ramp" and x0 <= b["x"] <= x1),
        reverse=True,
    )
    return all(math.dist(p, q) < 2 * BALL_RADIUS + 0.003 for p, q in itertools.pairwise(pts))


def test_leave_marks_the_robot_away_until_its_next_action() -> None:
    world = make_world()
    world.start_action("A", "Leave")
    assert world.truth("A")["left"]
    finish(world, "A")
    assert world.truth("A")["left"]
    assert world.snapshot()["stations"][0]["left"]
    assert not world.truth("B")["left"]
    world.start_action("A", "Wait")
    assert not world.truth("A")["left"]


# -- episodes ---------------------------------------------------------------------------------


def test_sorting_every_ball_ends_the_episode_and_the_next_spawns_after_the_pause() -> None:
    n, pause = 3, 1.0
    world = make_world(balls_per_station=n, episode_pause=pause)
    assert world.episode == 1
    all_binned_at: float | None = None
    while world.episode == 1:
        assert world.time < 30, "episode 1 never ended"
        for robot in ROBOTS:
            if not world.is_busy(robot) and not world.truth(robot)["empty"]:
                world.start_action(robot, "SortRight")
        world.step()
        binned = all(b["where"] == "bin" for b in world.snapshot()["balls"])
        if binned and all_binned_at is None:
            all_binned_at = world.time
            snap = world.snapshot()
            assert sum(sum(s["bins"]["right"].values()) for s in snap["stations"]) == 2 * n
    assert all_binned_at is not None
    assert world.time == pytest.approx(all_binned_at + pause, abs=world.params.dt / 2)
    snap = world.snapshot()
    assert len(snap["balls"]) == 2 * n
    assert all(b["where"] in ("ramp", "pending") for b in snap["balls"])
    assert all(sum(s["bins"]["right"].values()) == 0 for s in snap["stations"])
    assert world.truth("A")["episode"] == snap["episode"] == 2
    settle(world, n)


def test_a_ball_in_a_hand_or_on_a_ramp_keeps_the_episode_open() -> None:
    world = make_world(balls_per_station=1, episode_pause=0.0)
    settle(world, 1)
    world.start_action("A", "SortLeft")
    finish(world, "A")
    world.start_action("B", "PassRamp")
    while world.is_busy("B"):
        world.step()
        assert world.episode == 1
    run_until(world, lambda: not world.truth("A")["empty"], 3 * 60)
    assert world.episode == 1
    world.start_action("A", "SortLeft")
    finish(world, "A")
    assert world.episode == 2  # no pause: the next balls are scheduled at once


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32),
    n=st.integers(1, 4),
    choices=st.lists(st.sampled_from(ACTIONS), min_size=1, max_size=30),
)
def test_random_play_never_loses_or_duplicates_a_ball(seed: int, n: int, choices: list) -> None:
    world = make_world(
        seed=seed,
        balls_per_station=n,
        action_durations={a: 0.25 for a in ACTIONS},
        episode_pause=0.2,
    )
    for i in range(600):
        for k, robot in enumerate(ROBOTS):
            if not world.is_busy(robot):
                world.start_action(robot, choices[(i + k) % len(choices)])
        world.step()
        snap = world.snapshot()
        balls = snap["balls"]
        assert len(balls) == 2 * n
        in_bins = sum(sum(side.values()) for s in snap["stations"] for side in s["bins"].values())
        assert in_bins == sum(b["where"] == "bin" for b in balls)
        on_ramps = sum(len(world.truth(r)["queue"]) for r in ROBOTS)
        assert on_ramps == sum(b["where"] == "ramp" for b in balls)
        assert all(0.0 <= b["y"] < 2.0 for b in balls)


# -- data shapes ------------------------------------------------------------------------------


def test_truth_and_snapshot_are_plain_msgpack_data() -> None:
    world = make_world()
    settle(world)
    world.start_action("A", "PassRamp")
    world.step()
    for data in (world.truth("A"), world.truth("B"), world.snapshot()):
        assert_plain(data)
        assert msgpack.unpackb(msgpack.packb(data)) == data
    truth = world.truth("A")
    assert set(truth) == {
        "rule",
        "station",
        "head",
        "queue",
        "empty",
        "teammate_head",
        "teammate_empty",
        "left",
        "busy",
        "action",
        "episode",
        "in_hand",
        "unsorted",
    }
    assert truth["in_hand"] in COLOURS
    out_of_bins = [b for b in world.snapshot()["balls"] if b["where"] != "bin"]
    assert sum(truth["unsorted"].values()) == len(out_of_bins)
    hand = [b for b in world.snapshot()["balls"] if b["where"] == "hand"]
    assert [b["colour"] for b in hand] == [truth["in_hand"]]


def test_stations_are_drawn_apart() -> None:
    stations = make_world().snapshot()["stations"]
    xs = [
        sorted([x for x, _ in s["ramp"]] + [p[0] for p in s["bin_positions"].values()])
        for s in stations
    ]
    assert xs[0][-1] + 0.2 < xs[1][0]
    assert [s["robot_id"] for s in stations] == list(ROBOTS)


# -- configuration ----------------------------------------------------------------------------

BAD_PARAMS = [
    ("seed", -1),
    ("seed", 1.5),
    ("dt", 0.0),
    ("dt", -0.01),
    ("dt", 0.5),
    ("dt", math.nan),
    ("balls_per_station", 0),
    ("balls_per_station", MAX_BALLS_PER_STATION + 1),
    ("balls_per_station", 2.0),
    ("balls_per_station", True),
    ("noise_sd", -1),
    ("noise_sd", math.inf),
    ("noise_sd", "6"),
    ("brightness_jitter", -0.1),
    ("brightness_jitter", 1.0),
    ("spawn_interval", -0.4),
    ("episode_pause", -1.0),
    ("action_durations", {a: 1.0 for a in ACTIONS if a != "Wait"}),
    ("action_durations", {**{a: 1.0 for a in ACTIONS}, "Dance": 1.0}),
    ("action_durations", {**{a: 1.0 for a in ACTIONS}, "Wait": 0.0}),
    ("action_durations", {**{a: 1.0 for a in ACTIONS}, "Leave": -2.0}),
    ("action_durations", {**{a: 1.0 for a in ACTIONS}, "SortLeft": math.nan}),
    ("action_durations", [1.0] * len(ACTIONS)),
]


@pytest.mark.parametrize(("name", "value"), BAD_PARAMS)
def test_bad_param_raises_config_error_naming_the_field(name: str, value: object) -> None:
    with pytest.raises(ConfigError) as caught:
        BallSortParams(**{name: value})
    assert caught.value.field == name
    assert str(caught.value).startswith(f"{name}:")


@pytest.mark.parametrize("robots", [["A"], list("ABCDEFGHI"), ["A", "A"], ["A", ""], "AB"])
def test_world_needs_two_to_eight_distinct_robots(robots: object) -> None:
    with pytest.raises(ConfigError) as caught:
        BallSortWorld(BallSortParams(), robots)  # type: ignore[arg-type]
    assert caught.value.field == "robots"


RING3 = {
    "A": {"red": "SortLeft", "yellow": "SortRight", "blue": "PassRamp", "green": "PassRamp"},
    "B": {"blue": "SortLeft", "green": "SortRight", "red": "PassRamp", "yellow": "PassRamp"},
    "C": {"yellow": "SortLeft", "blue": "SortRight", "red": "PassRamp", "green": "PassRamp"},
}
FOUR = ("red", "yellow", "blue", "green")


@pytest.mark.parametrize(
    ("params", "robots", "field"),
    [
        ({}, "ABC", "world.params.rules"),  # the default rules are for two stations
        ({"colours": FOUR}, "AB", "world.params.rules"),  # ... and the default colours
        ({"colours": FOUR, "rules": {k: RING3[k] for k in "AB"}}, "ABC", "world.params.rules"),
        (
            {"colours": FOUR, "rules": {**RING3, "B": {**RING3["B"], "green": "PassRamp"}}},
            "ABC",
            "world.params.rules",
        ),
        ({"colours": ("red",)}, "AB", "colours"),
        ({"colours": ("red", "teal")}, "AB", "colours"),
        ({"colours": FOUR, "rules": {**RING3, "A": {"red": "SortLeft"}}}, "ABC", "rules.A"),
        ({"colours": FOUR, "rules": {**RING3, "A": {c: "Wait" for c in FOUR}}}, "ABC", "rules.A"),
    ],
)
def test_ring_rules_and_colours_are_checked(params, robots, field) -> None:
    with pytest.raises(ConfigError) as caught:
        BallSortWorld(BallSortParams(**params), list(robots))
    assert caught.value.field == field


def test_a_ring_of_three_passes_to_the_next_station_and_sorts_by_each_rule() -> None:
    world = BallSortWorld(BallSortParams(colours=FOUR, rules=RING3, seed=2), list("ABC"))
    assert [world.truth(r)["rule"] for r in "ABC"] == [RING3[r] for r in "ABC"]
    run_until(world, lambda: world.truth("C")["head"] != "none", 600)
    colour = world.truth("C")["head"]
    before = len(world.truth("A")["queue"])
    world.start_action("C", "PassRamp")  # C passes to A, the first station: a ring
    run_until(world, lambda: len(world.truth("A")["queue"]) > before, 600)
    assert colour in world.truth("A")["queue"]
    assert {b["colour"] for b in world.snapshot()["balls"]} <= set(FOUR)


def test_world_names_its_params_class_for_the_registry() -> None:
    params = BallSortWorld.Params(seed=4, noise_sd=0, action_durations={a: 1 for a in ACTIONS})
    assert isinstance(params, BallSortParams)
    assert BallSortWorld(params, ROBOTS).params is params


def test_action_durations_are_read_only_and_detached_from_the_callers_dict() -> None:
    durations = {a: 2.0 for a in ACTIONS}
    params = BallSortParams(action_durations=durations)
    durations["Wait"] = 9.0
    assert params.action_durations["Wait"] == 2.0
    with pytest.raises(TypeError):
        params.action_durations["Wait"] = 3.0  # type: ignore[index]
    assert params == BallSortParams(action_durations={a: 2.0 for a in ACTIONS})
    assert hash(params) == hash(BallSortParams(action_durations={a: 2.0 for a in ACTIONS}))
