"""Beacon-homing world (docs/method.md §10): robots leave the middle of a floor and park at beacons.

A pure, deterministic simulation (no networking, no rendering), seen from above, in
millimetres and seconds. A square arena has three coloured beacons on its walls; N round
robots collide with each other and the walls, see the beacons through a noisy camera and
act through durative actions. A body keeps no velocity of its own from one physics step
to the next (the top-down stand-in for floor friction), so a robot only moves when its
action drives it or another robot shoves it.
Everything random comes from generators seeded by ``BeaconParams.seed``, so two runs
with the same calls are bit-identical.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import pymunk
from pymunk import Vec2d

from protocol.errors import ConfigError, RobotBusyError, UnknownActionError, UnknownRobotError
from world_sim.world import CompletedAction, check_int, check_real

ACTIONS = ("Forward", "Left", "Right", "Search", "Stop")
BEACON_IDS = (1, 2, 3)
BEACON_COLOURS = ("red", "green", "blue")
SENSORS = (
    *(f"d{b}" for b in BEACON_IDS),
    *(f"a{b}" for b in BEACON_IDS),
    "mybeacon",
)
#: What a robot reads for a beacon outside its camera's view (exactly these).
OUT_OF_VIEW_DISTANCE = 4000.0
OUT_OF_VIEW_ANGLE = 1.8
NOT_AT_BEACON = -1
OUTCOMES = ("success", "timeout")

#: Beacons sit where rays from the centre at these angles meet the walls: 120° apart.
_BEACON_DIRECTIONS = (math.pi / 2, math.pi * 7 / 6, math.pi * 11 / 6)
_ROBOT_MASS = 2.0  # kg; only mass ratios matter, and all robots weigh the same
_WALL_RADIUS = 10.0  # mm, half thickness of a wall; its inner face is the arena's edge
_START_GAP = 0.4  # free space between neighbours in the start packing, in robot radii
_START_JITTER = 0.1  # start offset in x and y, in robot radii: keeps the packing overlap-free
_MAX_SUBSTEP = 1 / 60  # s; a crowd of robots pushing each other overlaps by < 7% of a radius
_RECENT_OUTCOMES = 20  # episode records a snapshot carries (the world keeps them all)
_MAX_READ_DISTANCE = OUT_OF_VIEW_DISTANCE - 1.0  # noise never makes a seen beacon look unseen


@dataclass(frozen=True)
class BeaconParams:
    """Everything that varies between beacon-homing runs; validated so a bad scenario fails
    early. Lengths in mm, angles in rad, times in simulated seconds."""

    seed: int = 0
    dt: float = 1 / 30  # simulation step
    arena_size: float = 3000.0  # side of the square arena
    robot_radius: float = 100.0
    speed: float = 400.0  # Forward
    turn_rate: float = 1.5  # Left (counter-clockwise) and Right, in place
    search_rate: float = 2.5  # Search: counter-clockwise in place, faster, to scan
    action_time: float = 0.5  # how long every action lasts
    fov: float = 1.6  # the camera's full field of view
    view_range: float = 3500.0  # farthest a beacon is seen
    distance_noise: float = 0.02  # Gaussian sd of a distance reading, relative to the distance
    angle_noise: float = 0.02  # Gaussian sd of an angle reading
    at_distance: float = 450.0  # a robot whose centre is this close to a beacon is at it
    episode_timeout: float = 180.0  # an episode not solved by then ends anyway
    # offset start: a robot waits outside the arena until its first action, and only
    # robots that have joined count for the end of an episode
    join_on_first_action: bool = False

    def __post_init__(self) -> None:
        check_int("seed", self.seed, low=0)
        check_real("dt", self.dt, low=0.0, high=0.1, open_low=True)
        check_real("arena_size", self.arena_size, low=0.0, open_low=True)
        check_real(
            "robot_radius", self.robot_radius, low=0.0, high=self.arena_size / 4, open_low=True
        )
        check_real("speed", self.speed, low=0.0, open_low=True)
        physics_dt = min(self.dt, _MAX_SUBSTEP)
        if self.speed * physics_dt > self.robot_radius / 2:  # else robots could pass walls
            raise ConfigError(
                "speed",
                f"{self.speed} mm/s covers more than half a robot radius per physics step",
            )
        check_real("turn_rate", self.turn_rate, low=0.0, open_low=True)
        check_real("search_rate", self.search_rate, low=0.0, open_low=True)
        check_real("action_time", self.action_time, low=0.0, high=3600.0, open_low=True)
        check_real("fov", self.fov, low=0.0, high=2 * math.pi, open_low=True)
        check_real("view_range", self.view_range, low=0.0, open_low=True)
        check_real("distance_noise", self.distance_noise, low=0.0, high=1.0)
        check_real("angle_noise", self.angle_noise, low=0.0, high=math.pi)
        # a beacon is on a wall, so a robot's centre never gets closer than its radius
        check_real(
            "at_distance",
            self.at_distance,
            low=self.robot_radius,
            high=self.arena_size,
            open_low=True,
        )
        check_real("episode_timeout", self.episode_timeout, low=0.0, open_low=True)
        if not isinstance(self.join_on_first_action, bool):
            raise ConfigError("join_on_first_action", "must be true or false")


@dataclass(frozen=True)
class _Beacon:
    id: int
    colour: str
    position: Vec2d


@dataclass(eq=False)
class _Robot:
    index: int
    id: str
    body: pymunk.Body
    control: pymunk.Body  # kinematic: moves as the action commands; the body follows it
    drive: pymunk.PivotJoint  # pulls the body to the control's velocity when driving
    action: str = ""
    started: int = 0  # step at which the current action started
    ends: int = 0  # step at which it finishes
    truth_at_start: dict = field(default_factory=dict)
    last_done: str = ""  # the last action completed in this episode
    joined: bool = True  # in the arena (see BeaconParams.join_on_first_action)


def _wrap(angle: float) -> float:
    """The same angle in (-pi, pi]."""
    wrapped = math.remainder(angle, math.tau)
    return math.pi if wrapped <= -math.pi else wrapped


def _beacons(half: float) -> tuple[_Beacon, ...]:
    """Each beacon where its direction from the centre meets the arena's edge."""
    beacons = []
    for bid, colour, theta in zip(BEACON_IDS, BEACON_COLOURS, _BEACON_DIRECTIONS, strict=True):
        reach = half / max(abs(math.cos(theta)), abs(math.sin(theta)))
        beacons.append(
            _Beacon(bid, colour, Vec2d(reach * math.cos(theta), reach * math.sin(theta)))
        )
    return tuple(beacons)


def _start_slots(n: int, radius: float, half: float) -> list[Vec2d]:
    """The n hexagonal-lattice points nearest the centre, so robots start packed in the
    middle with a gap that jitter cannot close; fails if they do not fit in the arena."""
    spacing = (2 + _START_GAP) * radius
    k = math.isqrt(n) + 2  # a (2k+1)^2 patch of the lattice holds more than n points near 0
    points = [
        Vec2d(spacing * (i + j / 2), spacing * j * math.sqrt(3) / 2)
        for i in range(-k, k + 1)
        for j in range(-k, k + 1)
    ]
    points.sort(key=lambda p: (round(p.length, 6), round(_wrap(p.angle), 6)))
    slots = points[:n]
    reach = max(max(abs(p.x), abs(p.y)) for p in slots) + radius * (1 + _START_JITTER)
    if reach > half:
        raise ConfigError(
            "robots", f"{n} robots of radius {radius} mm do not fit in an arena of {2 * half} mm"
        )
    return slots


class BeaconWorld:
    """N robots in a square arena with three beacons, stepped at a fixed dt.

    An episode starts with every robot in the middle and ends in ``success`` when every
    robot is at a beacon, no beacon holds more than m = ceil(N / 3) robots, and every
    robot's last completed action was Stop (and it is doing nothing else), or in
    ``timeout`` after ``episode_timeout``; then the robots are put back in the middle.
    """

    #: How world_sim.world.create_world builds this world's parameters from a scenario file.
    Params: ClassVar[type[BeaconParams]] = BeaconParams

    def __init__(self, params: BeaconParams, robot_ids: Sequence[str]) -> None:
        if isinstance(robot_ids, str) or not robot_ids:
            raise ConfigError("robots", f"need at least 1 robot id, got {robot_ids!r}")
        if not all(isinstance(r, str) and r for r in robot_ids) or len(set(robot_ids)) != len(
            robot_ids
        ):
            raise ConfigError("robots", f"need distinct non-empty string ids, got {robot_ids!r}")
        self.params = params
        self.robot_ids: tuple[str, ...] = tuple(robot_ids)
        n = len(self.robot_ids)
        self.m = math.ceil(n / len(BEACON_IDS))
        self._half = params.arena_size / 2
        self._slots = _start_slots(n, params.robot_radius, self._half)
        self._beacons = _beacons(self._half)
        start_seed, *sensor_seeds = np.random.SeedSequence(params.seed).spawn(1 + n)
        # Separate streams: how often one robot looks changes neither the starts nor the
        # other robots' noise.
        self._start_rng = np.random.default_rng(start_seed)
        self._sensor_rngs = [np.random.default_rng(s) for s in sensor_seeds]
        self._dt = float(params.dt)
        self._action_steps = self._steps(params.action_time)
        self._timeout_steps = self._steps(params.episode_timeout)
        self._spin = {"Left": params.turn_rate, "Right": -params.turn_rate}
        self._spin["Search"] = params.search_rate
        self._substeps = math.ceil(self._dt / _MAX_SUBSTEP - 1e-9)
        # just the force that takes a robot from rest to full speed in one physics step
        self._drive_force = _ROBOT_MASS * params.speed * self._substeps / self._dt
        self._space = pymunk.Space()
        self._space.damping = 0.0  # floor friction: a body keeps no velocity of its own
        self._add_walls()
        self._robots = [self._new_robot(i, rid) for i, rid in enumerate(self.robot_ids)]
        self._by_id = {r.id: r for r in self._robots}
        for robot in self._robots:
            robot.joined = not params.join_on_first_action
        self._step = 0
        self._episode = 0
        self._episode_started = 0
        self._outcomes: list[dict] = []
        self._counts = dict.fromkeys(OUTCOMES, 0)
        self._where: tuple[list[int], dict[str, int]] | None = None  # per step, see _occupancy
        self._start_episode()

    @property
    def time(self) -> float:
        """Simulation seconds since start (a step count times dt, so it never drifts)."""
        return self._step * self._dt

    @property
    def episode(self) -> int:
        """Current episode number; episode 1 starts at time 0."""
        return self._episode

    @property
    def outcomes(self) -> list[dict]:
        """Every finished episode: number, outcome, start, end and duration in seconds."""
        return copy.deepcopy(self._outcomes)

    def step(self) -> list[CompletedAction]:
        """Advance exactly dt; return the actions that finished during this step."""
        for _ in range(self._substeps):
            self._space.step(self._dt / self._substeps)
        self._step += 1
        self._where = None
        done = [self._finish(r) for r in self._robots if r.action and r.ends <= self._step]
        self._advance_episode()
        return done

    def start_action(self, robot_id: str, action: str) -> dict:
        """Start a durative action and return the ground truth it was chosen in."""
        robot = self._robot(robot_id)
        if action not in ACTIONS:
            raise UnknownActionError(f"unknown action {action!r}; known: {ACTIONS}")
        if robot.action:
            raise RobotBusyError(f"robot {robot_id!r} is still executing {robot.action}")
        if not robot.joined:
            robot.joined = True
            heading = float(self._start_rng.uniform(-math.pi, math.pi))
            self._place(robot, self._slots[robot.index], heading)
            self._where = None
        truth = self.truth(robot_id)
        self._switch(robot, action)
        robot.started = self._step
        robot.ends = self._step + self._action_steps
        robot.truth_at_start = truth
        return copy.deepcopy(truth)

    def is_busy(self, robot_id: str) -> bool:
        """Whether the robot is still executing an action (and so cannot start another)."""
        return bool(self._robot(robot_id).action)

    def observe(self, robot_id: str) -> dict[str, float]:
        """The robot's camera reading of each beacon (noisy distance d_i and bearing a_i,
        positive to the left; exactly 4000 and 1.8 when out of view) and ``mybeacon``,
        the beacon it is at (-1 if none), from true positions: the robot knows where it
        parked."""
        robot = self._robot(robot_id)
        p = self.params
        position, heading = robot.body.position, robot.body.angle
        # drawn whatever is visible, so the stream does not depend on where the robot looks
        noise = self._sensor_rngs[robot.index].normal(0.0, 1.0, size=(len(self._beacons), 2))
        reading: dict[str, float] = {}
        for beacon, (dn, an) in zip(self._beacons, noise, strict=True):
            distance, bearing = self._relative(position, heading, beacon)
            if distance <= p.view_range and abs(bearing) <= p.fov / 2:
                seen = distance * (1.0 + p.distance_noise * float(dn))
                reading[f"d{beacon.id}"] = min(max(seen, 0.0), _MAX_READ_DISTANCE)
                reading[f"a{beacon.id}"] = _wrap(bearing + p.angle_noise * float(an))
            else:
                reading[f"d{beacon.id}"] = OUT_OF_VIEW_DISTANCE
                reading[f"a{beacon.id}"] = OUT_OF_VIEW_ANGLE
        reading["mybeacon"] = float(self._occupancy()[0][robot.index])
        return {name: reading[name] for name in SENSORS}

    def truth(self, robot_id: str) -> dict:
        """Ground truth for an oracle and for metrics, as plain msgpack-friendly data."""
        robot = self._robot(robot_id)
        p = self.params
        at, occupancy = self._occupancy()
        position, heading = robot.body.position, robot.body.angle
        beacons = {}
        for beacon in self._beacons:
            distance, bearing = self._relative(position, heading, beacon)
            beacons[str(beacon.id)] = {
                "distance": distance,
                "angle": bearing,
                "visible": distance <= p.view_range and abs(bearing) <= p.fov / 2,
            }
        return {
            "position": [float(position.x), float(position.y)],
            "heading": _wrap(heading),
            "mybeacon": at[robot.index],
            "beacons": beacons,
            "n_robots": len(self._robots),
            "occupancy": dict(occupancy),
            "m": self.m,
            "busy": bool(robot.action),
            "action": robot.action,
            "last_action": robot.last_done,
            "episode": self._episode,
            "episodes_succeeded": self._counts["success"],
            "episodes_timed_out": self._counts["timeout"],
            "joined": robot.joined,
        }

    def snapshot(self) -> dict:
        """Everything a viewer needs to draw the world, as plain data."""
        at, occupancy = self._occupancy()
        half = self._half
        return {
            "time": self.time,
            "episode": self._episode,
            "arena": {"size": self.params.arena_size, "min": [-half, -half], "max": [half, half]},
            "robot_radius": self.params.robot_radius,
            "m": self.m,
            "beacons": [
                {
                    "id": b.id,
                    "x": float(b.position.x),
                    "y": float(b.position.y),
                    "colour": b.colour,
                    "at_distance": self.params.at_distance,
                }
                for b in self._beacons
            ],
            "occupancy": dict(occupancy),
            "robots": {
                r.id: {
                    "x": float(r.body.position.x),
                    "y": float(r.body.position.y),
                    "heading": _wrap(r.body.angle),
                    "action": r.action,
                    "mybeacon": at[r.index],
                }
                for r in self._robots
                if r.joined
            },
            "outcomes": {
                "succeeded": self._counts["success"],
                "timed_out": self._counts["timeout"],
                "recent": copy.deepcopy(self._outcomes[-_RECENT_OUTCOMES:]),
            },
        }

    # -- internals -------------------------------------------------------------------------

    def _robot(self, robot_id: str) -> _Robot:
        try:
            return self._by_id[robot_id]
        except KeyError:
            raise UnknownRobotError(f"no robot {robot_id!r}; known: {self.robot_ids}") from None

    def _steps(self, seconds: float) -> int:
        """Whole steps covering ``seconds``; the epsilon stops 0.5 s at dt=1/60 becoming 31."""
        return math.ceil(seconds / self._dt - 1e-9)

    def _add_walls(self) -> None:
        """Four static segments whose inner faces are the arena's edges."""
        outer = self._half + _WALL_RADIUS
        corners = [Vec2d(-outer, -outer), Vec2d(outer, -outer), Vec2d(outer, outer)]
        corners.append(Vec2d(-outer, outer))
        for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
            wall = pymunk.Segment(self._space.static_body, a, b, _WALL_RADIUS)
            wall.friction = 0.0
            wall.elasticity = 0.0
            self._space.add(wall)

    def _new_robot(self, index: int, robot_id: str) -> _Robot:
        """A round body tied to a kinematic control body that moves as the action commands.

        The top-down friction of GOTCHAS.md, all in pymunk's C solver (no Python runs per
        robot and physics step): with no damping left, a body keeps no velocity from
        one physics step to the next; a pivot whose force just suffices to give it the
        commanded speed in one step drives it, and a gear turns it. So a robot moves only
        when it drives or is pushed, a free one exactly as commanded, and one driving
        into a standing one shoves it at half speed (as if each step's velocities were
        set and then the contacts solved), never into it or through a wall.
        """
        radius = self.params.robot_radius
        body = pymunk.Body(_ROBOT_MASS, pymunk.moment_for_circle(_ROBOT_MASS, 0.0, radius))
        shape = pymunk.Circle(body, radius)
        shape.friction = 0.0  # contacts never turn a robot: only its own commands do
        shape.elasticity = 0.0
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        drive = pymunk.PivotJoint(control, body, (0.0, 0.0), (0.0, 0.0))
        drive.max_bias = 0.0  # match velocities only; where the control body is is moot
        steer = pymunk.GearJoint(control, body, 0.0, 1.0)
        steer.max_bias = 0.0
        self._space.add(body, shape, control, drive, steer)
        robot = _Robot(index=index, id=robot_id, body=body, control=control, drive=drive)
        self._steer(robot)
        return robot

    def _steer(self, robot: _Robot) -> None:
        """Move the control body as the robot's action commands (idle: stand still)."""
        control = robot.control
        if robot.action == "Forward":
            heading, speed = robot.body.angle, self.params.speed
            control.velocity = (speed * math.cos(heading), speed * math.sin(heading))
            robot.drive.max_force = self._drive_force
        else:
            control.velocity = (0.0, 0.0)
            robot.drive.max_force = 0.0  # standing still needs no force: nothing is kept
        control.angular_velocity = self._spin.get(robot.action, 0.0)

    def _switch(self, robot: _Robot, action: str) -> None:
        """Change the robot's action, and its velocity by the change of command at once:
        the joints alone would pass it on only after a physics step, and an action
        lasts exactly action_time. What contacts added to the velocity stays."""
        control, body = robot.control, robot.body
        velocity, spin = control.velocity, control.angular_velocity
        robot.action = action
        self._steer(robot)
        body.velocity += control.velocity - velocity
        body.angular_velocity += control.angular_velocity - spin

    def _relative(self, position: Vec2d, heading: float, beacon: _Beacon) -> tuple[float, float]:
        """True distance from the robot's centre and bearing from its heading (left > 0)."""
        dx, dy = beacon.position.x - position.x, beacon.position.y - position.y
        return math.hypot(dx, dy), _wrap(math.atan2(dy, dx) - heading)

    def _at_beacon(self, position: Vec2d) -> int:
        """The nearest beacon within at_distance, or -1."""
        best, best_sq = NOT_AT_BEACON, self.params.at_distance**2
        for beacon in self._beacons:
            sq = position.get_distance_squared(beacon.position)
            if sq <= best_sq:
                best, best_sq = beacon.id, sq
        return best

    def _occupancy(self) -> tuple[list[int], dict[str, int]]:
        """Each robot's beacon and each beacon's robot count, computed once per step (the
        world process asks for every robot's truth at every snapshot)."""
        if self._where is None:
            at = [
                self._at_beacon(r.body.position) if r.joined else NOT_AT_BEACON
                for r in self._robots
            ]
            occupancy = {str(b): 0 for b in BEACON_IDS}
            for bid in at:
                if bid != NOT_AT_BEACON:
                    occupancy[str(bid)] += 1
            self._where = (at, occupancy)
        return self._where

    def _finish(self, robot: _Robot) -> CompletedAction:
        done = CompletedAction(
            robot_id=robot.id,
            action=robot.action,
            started_at=robot.started * self._dt,
            finished_at=self._step * self._dt,
            truth_at_start=robot.truth_at_start,
        )
        robot.last_done = robot.action
        self._switch(robot, "")
        robot.truth_at_start = {}
        return done

    def _settled(self) -> bool:
        """Every robot stopped at a beacon, and no beacon over-full: the task is solved."""
        joined = [r for r in self._robots if r.joined]
        if not joined or not all(
            r.last_done == "Stop" and r.action in ("", "Stop") for r in joined
        ):
            return False
        at, occupancy = self._occupancy()
        return (
            all(at[r.index] != NOT_AT_BEACON for r in joined) and max(occupancy.values()) <= self.m
        )

    def _advance_episode(self) -> None:
        if self._settled():
            self._end_episode("success")
        elif self._step - self._episode_started >= self._timeout_steps:
            self._end_episode("timeout")

    def _end_episode(self, outcome: str) -> None:
        started, ended = self._episode_started * self._dt, self._step * self._dt
        self._outcomes.append(
            {
                "episode": self._episode,
                "outcome": outcome,
                "started_at": started,
                "ended_at": ended,
                "duration": ended - started,
            }
        )
        self._counts[outcome] += 1
        self._start_episode()

    def _start_episode(self) -> None:
        """Put every robot back in the middle with a fresh heading. As in the ball-sorting
        world, an action in flight is not cancelled: it runs on from the new place and
        completes on time (its robot awaits that), but it no longer counts as the
        robot's last action of the new episode."""
        self._episode += 1
        self._episode_started = self._step
        n = len(self._robots)
        jitter = self._start_rng.uniform(-_START_JITTER, _START_JITTER, size=(n, 2))
        headings = self._start_rng.uniform(-math.pi, math.pi, size=n)
        radius = self.params.robot_radius
        for robot, slot, (jx, jy), heading in zip(
            self._robots, self._slots, jitter, headings, strict=True
        ):
            if robot.joined:
                self._place(robot, slot + Vec2d(float(jx), float(jy)) * radius, float(heading))
            else:  # parked outside the walls, apart from each other, until it first acts
                self._place(robot, Vec2d(2 * self._half + 3 * radius * robot.index, 0.0), 0.0)
            robot.last_done = ""
        self._where = None

    def _place(self, robot: _Robot, position: Vec2d, heading: float) -> None:
        """Put a robot somewhere afresh: moving as commanded, nothing touching it."""
        body = robot.body
        body.position = position
        body.angle = heading
        self._steer(robot)
        body.velocity = robot.control.velocity
        body.angular_velocity = robot.control.angular_velocity


#: The task package's world (world_sim.world.World).
World = BeaconWorld
