"""Ball-sorting world (docs/method.md §9): stations whose coloured balls really roll down ramps.

A pure, deterministic simulation (no networking, no rendering) in a 2D side view with
gravity, in SI units. Each station has a sloped ramp ending at a stopper, where balls
queue; the ball resting against the stopper is the head ball a robot sees and handles.
Robots act through durative actions; everything random comes from generators seeded by
``BallSortParams.seed``, so two runs with the same calls are bit-identical.
"""

from __future__ import annotations

import bisect
import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from numbers import Real
from types import MappingProxyType
from typing import ClassVar

import numpy as np
import pymunk
from pymunk import Vec2d

from protocol.errors import ConfigError, RobotBusyError, UnknownActionError, UnknownRobotError
from world_sim.world import CompletedAction, check_int, check_real

COLOURS = ("red", "yellow", "blue")  # the default set of ball colours (Tasks 1-3)
ACTIONS = ("SortLeft", "SortRight", "PassRamp", "Wait", "Leave")
SENSORS = ("R", "G", "B", "Empty")

#: Mean RGB of each ball's pixels under nominal lighting (0..255).
BASE_RGB: Mapping[str, tuple[float, float, float]] = MappingProxyType(
    {
        "red": (200.0, 45.0, 40.0),
        "yellow": (215.0, 195.0, 50.0),
        "blue": (40.0, 70.0, 205.0),
        "green": (45.0, 160.0, 60.0),
        "purple": (135.0, 50.0, 165.0),
    }
)
PALETTE = tuple(BASE_RGB)  # the colours a scenario may choose from
SORTING_ACTIONS = ("SortLeft", "SortRight", "PassRamp")  # what a rule does with a ball
#: Each station's rule when a scenario gives none (two stations, the default colours): the
#: first sorts red left and yellow right and passes blue; the second sorts blue left and
#: yellow right and passes red.
DEFAULT_RULES = (
    {"red": "SortLeft", "yellow": "SortRight", "blue": "PassRamp"},
    {"blue": "SortLeft", "yellow": "SortRight", "red": "PassRamp"},
)
#: What a robot reads when no ball sits at the head of its queue (exactly 0,0,0).
EMPTY_READING: Mapping[str, float] = MappingProxyType({"R": 0.0, "G": 0.0, "B": 0.0, "Empty": 1.0})

BALL_RADIUS = 0.03  # m
BALL_MASS = 0.02  # kg
RAMP_LENGTH = 1.0  # m along the slope; holds about 15 balls, so a full queue of 12 fits
RAMP_SLOPE = math.radians(12.0)
RAMP_LOW_Y = 0.8  # m, height of the ramp's low end (a table)
STATION_SPACING = 2.0  # m between stations in x, so drawings never overlap
MAX_BALLS_PER_STATION = 12
MAX_STATIONS = 8

_GRAVITY = 9.81
_DAMPING = 0.6  # share of velocity kept per second: stands in for rolling resistance
_COLLISION_SLOP = 0.0005  # pymunk's default (0.1) is larger than a ball here
_MAX_SUBSTEP = 1 / 240  # keeps a ball's travel per physics step well below its radius
_WALL_RADIUS = 0.005  # half thickness of ramp, stopper and end wall
_WALL_HEIGHT = 2.5 * BALL_RADIUS
_DROP_MARGIN = 0.002  # gap between a dropped ball and the ramp's upper end wall
_BALL_FRICTION = 0.5  # pymunk multiplies friction: ball-ball 0.25, so balls do not climb
_RAMP_FRICTION = 1.0  # ball-ramp 0.5: balls roll rather than slide
_BALL_ELASTICITY = 0.3
_STOPPER_ELASTICITY = 0.5  # ball-stopper 0.15: a ball settles after a small bounce
_HEAD_TOLERANCE = 0.5 * BALL_RADIUS
_BIN_OFFSETS = {"left": -0.3, "right": 0.25}  # m in x from the ramp's low end
_BIN_Y = 0.35
_BIN_COLUMNS = 3
_HAND_LIFT = 0.15  # m, apex of a carried ball's arc (for the viewer only)
_CARRY_ACTIONS = frozenset({"SortLeft", "SortRight", "PassRamp"})
_BIN_OF = {"SortLeft": "left", "SortRight": "right"}

_DEFAULT_DURATIONS = {"SortLeft": 1.0, "SortRight": 1.0, "PassRamp": 1.0, "Wait": 0.5, "Leave": 1.0}


EPISODE_ENDS = ("binned", "binned_and_left")


@dataclass(frozen=True)
class BallSortParams:
    """Everything that varies between ball-sorting runs; validated so a bad scenario fails early."""

    seed: int = 0
    dt: float = 1 / 60  # simulation step, seconds
    balls_per_station: int = 5  # balls spawned on each ramp at each episode start
    noise_sd: float = 6.0  # per-channel Gaussian sensor noise (0..255 scale)
    brightness_jitter: float = 0.12  # per-observation brightness factor drawn from U(1-j, 1+j)
    action_durations: Mapping[str, float] = field(
        default_factory=lambda: MappingProxyType(dict(_DEFAULT_DURATIONS)), hash=False
    )
    spawn_interval: float = 0.4  # seconds between two balls dropped onto the same ramp
    episode_pause: float = 1.0  # seconds between the end of an episode and the next spawn
    # each station's ball count is drawn from [balls_min, balls_per_station] when >= 0
    # (-1: always balls_per_station); uneven queues make Task 2's empty-queue rule matter
    balls_min: int = -1
    # "binned": an episode ends when every ball is in a bin; "binned_and_left": and
    # every robot has left (Task 3 ends with both robots leaving)
    episode_end: str = "binned"
    colours: tuple[str, ...] = COLOURS  # the balls' colours, from PALETTE
    # robot id -> colour -> SortLeft | SortRight | PassRamp: each station's sorting rule,
    # given to the teacher's oracle with the truth; empty: DEFAULT_RULES (two stations)
    rules: Mapping[str, Mapping[str, str]] = field(
        default_factory=lambda: MappingProxyType({}), hash=False
    )

    def __post_init__(self) -> None:
        check_int("seed", self.seed, low=0)
        colours = tuple(self.colours) if isinstance(self.colours, list | tuple) else ()
        if len(colours) < 2 or len(set(colours)) != len(colours):
            raise ConfigError("colours", f"must be 2 or more distinct colours: {self.colours!r}")
        stray = [c for c in colours if c not in PALETTE]
        if stray:
            raise ConfigError("colours", f"{stray} are not in the palette {PALETTE}")
        object.__setattr__(self, "colours", colours)
        if not isinstance(self.rules, Mapping):
            raise ConfigError("rules", f"must be a table of robot id -> rule, got {self.rules!r}")
        for rid, rule in self.rules.items():
            if not isinstance(rule, Mapping) or set(rule) != set(colours):
                got = sorted(rule) if isinstance(rule, Mapping) else rule
                raise ConfigError(f"rules.{rid}", f"must map exactly {colours}, got {got!r}")
            bad = {c: a for c, a in rule.items() if a not in SORTING_ACTIONS}
            if bad:
                raise ConfigError(f"rules.{rid}", f"{bad}: actions must be in {SORTING_ACTIONS}")
        frozen = {rid: MappingProxyType(dict(rule)) for rid, rule in self.rules.items()}
        object.__setattr__(self, "rules", MappingProxyType(frozen))
        check_real("dt", self.dt, low=0.0, high=0.1, open_low=True)
        check_int("balls_per_station", self.balls_per_station, low=1, high=MAX_BALLS_PER_STATION)
        check_real("noise_sd", self.noise_sd, low=0.0)
        check_real("brightness_jitter", self.brightness_jitter, low=0.0, high=0.99)
        check_real("spawn_interval", self.spawn_interval, low=0.0)
        check_real("episode_pause", self.episode_pause, low=0.0)
        check_int("balls_min", self.balls_min, low=-1, high=self.balls_per_station)
        if self.episode_end not in EPISODE_ENDS:
            raise ConfigError(
                "episode_end", f"must be one of {EPISODE_ENDS}, got {self.episode_end!r}"
            )
        durations = self.action_durations
        if not isinstance(durations, Mapping) or set(durations) != set(ACTIONS):
            keys = sorted(durations) if isinstance(durations, Mapping) else durations
            raise ConfigError("action_durations", f"must cover exactly {ACTIONS}, got {keys!r}")
        for action in ACTIONS:
            value = durations[action]
            if isinstance(value, bool) or not isinstance(value, Real) or not 0 < value < math.inf:
                raise ConfigError("action_durations", f"{action} must be > 0, got {value!r}")
        frozen = MappingProxyType({action: float(durations[action]) for action in ACTIONS})
        object.__setattr__(self, "action_durations", frozen)


@dataclass(eq=False)
class _Ball:
    id: int
    colour: str
    body: pymunk.Body
    shape: pymunk.Circle
    where: str = "pending"  # "pending" | "ramp" | "hand" | "bin"


@dataclass(eq=False)
class _Station:
    index: int
    robot_id: str
    top: Vec2d  # ramp surface, high end
    bottom: Vec2d  # ramp surface, low end (the stopper's face)
    downhill: Vec2d  # unit vector along the ramp, pointing down
    head_slot: Vec2d  # centre of a ball resting against the stopper
    drop_point: Vec2d  # centre of a ball placed at the top of the ramp
    bin_positions: dict[str, Vec2d]
    on_ramp: list[_Ball] = field(default_factory=list)
    pending: list[tuple[int, int, _Ball]] = field(default_factory=list)  # (due step, seq, ball)
    bins: dict[str, list[_Ball]] = field(default_factory=lambda: {"left": [], "right": []})
    action: str = ""
    started: int = 0  # step at which the current action started
    ends: int = 0  # step at which it finishes
    truth_at_start: dict = field(default_factory=dict)
    in_hand: _Ball | None = None
    left: bool = False


def _build_station(space: pymunk.Space, index: int, robot_id: str) -> _Station:
    """Add one station's ramp, stopper and end wall to the space and return its geometry."""
    x0 = index * STATION_SPACING
    downhill = Vec2d(math.cos(RAMP_SLOPE), -math.sin(RAMP_SLOPE))
    normal = downhill.perpendicular()  # points up, away from the ramp surface
    top = Vec2d(x0, RAMP_LOW_Y + RAMP_LENGTH * math.sin(RAMP_SLOPE))
    bottom = top + downhill * RAMP_LENGTH
    sunk = normal * -_WALL_RADIUS  # so the reported segment is the surface balls touch
    stopper = bottom + downhill * _WALL_RADIUS
    end_wall = top - downhill * _WALL_RADIUS
    walls = [
        (top + sunk, bottom + sunk, 0.0),
        (stopper, stopper + normal * _WALL_HEIGHT, _STOPPER_ELASTICITY),
        (end_wall, end_wall + normal * _WALL_HEIGHT, _STOPPER_ELASTICITY),
    ]
    for a, b, elasticity in walls:
        shape = pymunk.Segment(space.static_body, a, b, _WALL_RADIUS)
        shape.friction = _RAMP_FRICTION
        shape.elasticity = elasticity
        space.add(shape)
    return _Station(
        index=index,
        robot_id=robot_id,
        top=top,
        bottom=bottom,
        downhill=downhill,
        head_slot=bottom + (normal - downhill) * BALL_RADIUS,
        drop_point=top + downhill * (BALL_RADIUS + _DROP_MARGIN) + normal * BALL_RADIUS,
        bin_positions={side: Vec2d(bottom.x + dx, _BIN_Y) for side, dx in _BIN_OFFSETS.items()},
    )


def _xy(v: Vec2d) -> list[float]:
    return [float(v.x), float(v.y)]


class BallSortWorld:
    """Stations on a ring, one per robot in scenario order, stepped at a fixed dt; a passed
    ball goes to the next station's ramp (the last station passes to the first)."""

    #: How world_sim.world.create_world builds this world's parameters from a scenario file.
    Params: ClassVar[type[BallSortParams]] = BallSortParams

    def __init__(self, params: BallSortParams, robot_ids: Sequence[str]) -> None:
        if isinstance(robot_ids, str) or not 2 <= len(robot_ids) <= MAX_STATIONS:
            raise ConfigError("robots", f"need 2 to {MAX_STATIONS} robots, got {robot_ids!r}")
        if not all(isinstance(r, str) and r for r in robot_ids) or len(set(robot_ids)) != len(
            robot_ids
        ):
            raise ConfigError("robots", f"need distinct non-empty string ids, got {robot_ids!r}")
        self.params = params
        self.robot_ids: tuple[str, ...] = tuple(robot_ids)
        self.rules = _station_rules(params, self.robot_ids)
        spawn_seed, *sensor_seeds = np.random.SeedSequence(params.seed).spawn(1 + len(robot_ids))
        # Separate streams: how often a robot looks must change neither the balls nor the
        # teammate's noise.
        self._spawn_rng = np.random.default_rng(spawn_seed)
        self._sensor_rngs = [np.random.default_rng(s) for s in sensor_seeds]
        self._dt = float(params.dt)
        self._substeps = math.ceil(self._dt / _MAX_SUBSTEP - 1e-9)
        self._space = pymunk.Space()
        self._space.gravity = (0.0, -_GRAVITY)
        self._space.damping = _DAMPING
        self._space.collision_slop = _COLLISION_SLOP
        self._stations = [_build_station(self._space, i, r) for i, r in enumerate(self.robot_ids)]
        self._by_robot = {st.robot_id: st for st in self._stations}
        self._step = 0
        self._episode = 0
        self._episode_end: int | None = None  # step at which every ball reached a bin
        self._balls: list[_Ball] = []  # the current episode's balls, in id order
        self._next_id = 0
        self._seq = 0  # tie-breaker that keeps drop order first-come first-served
        self._start_episode()
        for st in self._stations:
            self._drop_due(st)

    @property
    def time(self) -> float:
        """Simulation seconds since start (a step count times dt, so it never drifts)."""
        return self._step * self._dt

    @property
    def episode(self) -> int:
        """Current episode number; episode 1 starts at time 0."""
        return self._episode

    def step(self) -> list[CompletedAction]:
        """Advance exactly dt; return the actions that finished during this step."""
        for _ in range(self._substeps):
            self._space.step(self._dt / self._substeps)
        self._step += 1
        done = [self._finish(st) for st in self._stations if st.action and st.ends <= self._step]
        self._advance_episode()
        for st in self._stations:
            self._drop_due(st)
        return done

    def start_action(self, robot_id: str, action: str) -> dict:
        """Start a durative action and return the ground truth it was chosen in."""
        st = self._station(robot_id)
        if action not in ACTIONS:
            raise UnknownActionError(f"unknown action {action!r}; known: {ACTIONS}")
        if st.action:
            raise RobotBusyError(f"robot {robot_id!r} is still executing {st.action}")
        truth = self.truth(robot_id)
        st.left = action == "Leave"
        head = self._head(st) if action in _CARRY_ACTIONS else None
        if head is not None:
            self._space.remove(head.body, head.shape)
            st.on_ramp.remove(head)
            head.where = "hand"
            st.in_hand = head
        st.action = action
        st.started = self._step
        st.ends = self._step + self._steps(self.params.action_durations[action])
        st.truth_at_start = truth
        return copy.deepcopy(truth)

    def is_busy(self, robot_id: str) -> bool:
        """Whether the robot is still executing an action (and so cannot start another)."""
        return bool(self._station(robot_id).action)

    def observe(self, robot_id: str) -> dict[str, float]:
        """The robot's camera reading of its head ball: noisy mean RGB, or exactly 0,0,0 if
        none; and ``Empty``: 1.0 when no ball waits on the ramp behind the one it holds
        at the head (the method's "own queue empty": a robot holding its last ball has an
        empty queue, which is what Task 2's passing rule needs)."""
        st = self._station(robot_id)
        head = self._head(st)
        if head is None:
            return dict(EMPTY_READING) if not st.on_ramp else {**EMPTY_READING, "Empty": 0.0}
        rng = self._sensor_rngs[st.index]
        jitter = self.params.brightness_jitter
        brightness = rng.uniform(1.0 - jitter, 1.0 + jitter)
        noise = rng.normal(0.0, self.params.noise_sd, size=3)
        rgb = np.clip(np.asarray(BASE_RGB[head.colour]) * brightness + noise, 0.0, 255.0)
        waiting = len(st.on_ramp) > 1
        return {
            "R": float(rgb[0]),
            "G": float(rgb[1]),
            "B": float(rgb[2]),
            "Empty": 0.0 if waiting else 1.0,
        }

    def truth(self, robot_id: str) -> dict:
        """Ground truth for an oracle, as plain msgpack-friendly data."""
        st = self._station(robot_id)
        mate = self._next(st)
        queue = self._queue(st)
        head = self._head(st)
        mate_head = self._head(mate)
        return {
            "station": st.index,
            "head": head.colour if head else "none",
            "queue": [ball.colour for ball in queue],
            "empty": head is None,
            "teammate_head": mate_head.colour if mate_head else "none",
            "teammate_empty": mate_head is None,
            "left": st.left,
            "busy": bool(st.action),
            "action": st.action,
            "episode": self._episode,
            "in_hand": st.in_hand.colour if st.in_hand else "none",
            "unsorted": {
                c: sum(b.colour == c and b.where != "bin" for b in self._balls)
                for c in self.params.colours
            },
            "rule": dict(self.rules[st.index]),
        }

    def snapshot(self) -> dict:
        """Everything a viewer needs to draw the world, as plain data."""
        positions = {b.id: b.body.position for st in self._stations for b in st.on_ramp}
        for st in self._stations:
            for k, (_, _, ball) in enumerate(st.pending):
                positions[ball.id] = st.drop_point + Vec2d(0.0, 2 * BALL_RADIUS * k)
            for side, balls in st.bins.items():
                for k, ball in enumerate(balls):
                    positions[ball.id] = self._bin_slot(st, side, k)
            if st.in_hand is not None:
                positions[st.in_hand.id] = self._hand_position(st)
        return {
            "time": self.time,
            "episode": self._episode,
            "stations": [
                {
                    "index": st.index,
                    "robot_id": st.robot_id,
                    "ramp": [_xy(st.top), _xy(st.bottom)],
                    "head_slot": _xy(st.head_slot),
                    "bins": {
                        side: {c: sum(b.colour == c for b in balls) for c in self.params.colours}
                        for side, balls in st.bins.items()
                    },
                    "bin_positions": {side: _xy(p) for side, p in st.bin_positions.items()},
                    "action": st.action,
                    "busy": bool(st.action),
                    "left": st.left,
                    "in_hand": st.in_hand.colour if st.in_hand else "none",
                }
                for st in self._stations
            ],
            "balls": [
                {
                    "id": b.id,
                    "colour": b.colour,
                    "x": float(positions[b.id].x),
                    "y": float(positions[b.id].y),
                    "where": b.where,
                }
                for b in self._balls
            ],
            "ball_radius": BALL_RADIUS,
        }

    # -- internals -------------------------------------------------------------------------

    def _next(self, st: _Station) -> _Station:
        """The station this one passes to (its teammate in the truth)."""
        return self._stations[(st.index + 1) % len(self._stations)]

    def _station(self, robot_id: str) -> _Station:
        try:
            return self._by_robot[robot_id]
        except KeyError:
            raise UnknownRobotError(f"no robot {robot_id!r}; known: {self.robot_ids}") from None

    def _steps(self, seconds: float) -> int:
        """Whole steps covering ``seconds``; the epsilon stops 0.5 s at dt=1/60 becoming 31."""
        return math.ceil(seconds / self._dt - 1e-9)

    def _queue(self, st: _Station) -> list[_Ball]:
        """Balls on the ramp, head to tail, by their distance up the slope from the stopper."""
        return sorted(
            st.on_ramp, key=lambda b: ((st.head_slot - b.body.position).dot(st.downhill), b.id)
        )

    def _head(self, st: _Station) -> _Ball | None:
        for ball in st.on_ramp:
            if ball.body.position.get_distance(st.head_slot) <= _HEAD_TOLERANCE:
                return ball
        return None

    def _finish(self, st: _Station) -> CompletedAction:
        """End the station's action: the held ball lands in a bin or goes to the mate's ramp."""
        ball = st.in_hand
        if ball is not None:
            if st.action == "PassRamp":
                ball.where = "pending"
                self._schedule_drop(self._next(st), ball, self._step)
            else:
                ball.where = "bin"
                st.bins[_BIN_OF[st.action]].append(ball)
        done = CompletedAction(
            robot_id=st.robot_id,
            action=st.action,
            started_at=st.started * self._dt,
            finished_at=self._step * self._dt,
            truth_at_start=st.truth_at_start,
            error=f"no ball at the head to {st.action}"
            if ball is None and st.action in _CARRY_ACTIONS
            else "",
        )
        st.action = ""
        st.in_hand = None
        st.truth_at_start = {}
        return done

    def _advance_episode(self) -> None:
        """End the episode once every ball is in a bin; start the next after the pause."""
        done = all(ball.where == "bin" for ball in self._balls)
        if self.params.episode_end == "binned_and_left":
            done = done and all(st.left for st in self._stations)
        if self._episode_end is None and done:
            self._episode_end = self._step
        pause = self._steps(self.params.episode_pause)
        if self._episode_end is not None and self._step - self._episode_end >= pause:
            self._start_episode()

    def _start_episode(self) -> None:
        """Empty the bins and schedule a fresh set of randomly coloured balls on each ramp."""
        self._episode += 1
        self._episode_end = None
        self._balls = []
        n = self.params.balls_per_station
        palette = self.params.colours
        stations = len(self._stations)
        colours = self._spawn_rng.integers(len(palette), size=(stations, n))
        counts = [n] * stations
        if self.params.balls_min >= 0:
            drawn = self._spawn_rng.integers(self.params.balls_min, n + 1, stations)
            counts = [int(c) for c in drawn]
            if not sum(counts):
                counts[int(self._spawn_rng.integers(stations))] = 1  # an episode has a ball
        for st in self._stations:
            st.bins = {"left": [], "right": []}
            for k in range(counts[st.index]):
                ball = self._new_ball(palette[colours[st.index, k]])
                self._schedule_drop(
                    st, ball, self._step + self._steps(k * self.params.spawn_interval)
                )

    def _new_ball(self, colour: str) -> _Ball:
        body = pymunk.Body(BALL_MASS, pymunk.moment_for_circle(BALL_MASS, 0.0, BALL_RADIUS))
        shape = pymunk.Circle(body, BALL_RADIUS)
        shape.friction = _BALL_FRICTION
        shape.elasticity = _BALL_ELASTICITY
        ball = _Ball(id=self._next_id, colour=colour, body=body, shape=shape)
        self._next_id += 1
        self._balls.append(ball)
        return ball

    def _schedule_drop(self, st: _Station, ball: _Ball, due: int) -> None:
        bisect.insort(st.pending, (due, self._seq, ball))
        self._seq += 1

    def _drop_due(self, st: _Station) -> None:
        """Place the next due ball at rest atop the ramp once no ball is within a diameter."""
        if not st.pending or st.pending[0][0] > self._step:
            return
        if any(b.body.position.get_distance(st.drop_point) < 2 * BALL_RADIUS for b in st.on_ramp):
            return
        _, _, ball = st.pending.pop(0)
        ball.body.position = st.drop_point
        ball.body.velocity = (0.0, 0.0)
        ball.body.angular_velocity = 0.0
        self._space.add(ball.body, ball.shape)
        ball.where = "ramp"
        st.on_ramp.append(ball)

    def _bin_slot(self, st: _Station, side: str, k: int) -> Vec2d:
        """Where the k-th ball in a bin is drawn: a small pile rising from the bin's floor."""
        column = k % _BIN_COLUMNS - (_BIN_COLUMNS - 1) / 2
        return st.bin_positions[side] + Vec2d(
            2 * BALL_RADIUS * column,
            BALL_RADIUS * (1 + 2 * (k // _BIN_COLUMNS)),
        )

    def _hand_position(self, st: _Station) -> Vec2d:
        """A carried ball moves on an arc from the head slot to its destination over the action."""
        if st.action == "PassRamp":
            target = self._next(st).drop_point
        else:
            target = self._bin_slot(st, _BIN_OF[st.action], len(st.bins[_BIN_OF[st.action]]))
        progress = (self._step - st.started) / (st.ends - st.started)
        lift = _HAND_LIFT * math.sin(math.pi * progress)
        return st.head_slot.interpolate_to(target, progress) + Vec2d(0.0, lift)


def _station_rules(params: BallSortParams, robot_ids: tuple[str, ...]) -> tuple[dict, ...]:
    """Each station's rule, in station order; every colour must be sorted somewhere, or
    its balls would go round the ring for ever."""
    if not params.rules:
        if len(robot_ids) != 2 or params.colours != COLOURS:
            raise ConfigError(
                "world.params.rules",
                f"needed for {len(robot_ids)} stations with colours {params.colours}"
                " (the default rules are for 2 stations and the default colours)",
            )
        return tuple(dict(rule) for rule in DEFAULT_RULES)
    missing = [rid for rid in robot_ids if rid not in params.rules]
    stray = [rid for rid in params.rules if rid not in robot_ids]
    if missing or stray:
        raise ConfigError(
            "world.params.rules", f"need a rule for each robot: missing {missing}, unknown {stray}"
        )
    rules = tuple(dict(params.rules[rid]) for rid in robot_ids)
    unsorted = [c for c in params.colours if all(rule[c] == "PassRamp" for rule in rules)]
    if unsorted:
        raise ConfigError("world.params.rules", f"no station sorts {unsorted}")
    return rules


#: The task package's world (world_sim.world.World).
World = BallSortWorld
