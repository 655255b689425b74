"""The world process: steps the simulator at a fixed dt, paced by the speed factor, and
speaks the wire protocol (clock, observations, action commands, snapshots).

The world owns simulation time, and every other process takes it as monotonic (robots
and the hub keep the newest time they saw). A world that is killed and started again
therefore resumes its clock instead of starting over at 0: while it runs it keeps its
time and episode in ``DATA_DIR/world-clock.json`` (every ``CLOCK_SAVE_PERIOD`` simulated
seconds and at every new episode), and a new world process that finds the file starts
a fresh episode after the saved one, at a time no earlier than any it published. A world
that stops cleanly deletes the file, so the next run starts at 0 (docs/faults.md).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.channel import Outbox, Rejections
from protocol.errors import ConfigError, WorldError
from protocol.keys import KeyKind, Keys
from protocol.messages import (
    ActionCommand,
    ActionDone,
    ActionTruth,
    Clock,
    GroundTruth,
    Observation,
    WorldSnapshot,
    clip,
)
from protocol.scenario import Scenario
from protocol.session import SessionConfig
from protocol.transport import Inbox, Transport, ZenohTransport
from world_sim.world import create_world

log = logging.getLogger(__name__)

OBS_TRUTH_KEPT = 64  # observations per robot whose ground truth is remembered
CLOCK_SAVE_PERIOD = 1.0  # simulated seconds between saves of the clock (crash recovery)
CLOCK_FILE = "world-clock.json"
MAX_HOLD = 5.0  # wall seconds the clock waits for re-learns at a time (a robot gives up at 2)
HOLD_POLL = 0.002  # wall seconds between looks at whether the re-learns are done


class ClockFile:
    """The world's time and episode on disk, so a restarted world resumes its clock.

    Written atomically (temporary file, then rename); SIGKILL cannot leave half a file.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.saved_time = -float("inf")
        self.saved_episode = -1

    def load(self) -> tuple[float, int] | None:
        """(time, episode) left by a world that did not stop cleanly, or None."""
        try:
            data = json.loads(self.path.read_text())
            t, episode = float(data["time"]), int(data["episode"])
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("ignoring unreadable %s: %s", self.path, exc)
            return None
        return (t, episode) if t >= 0 and episode >= 0 else None

    def due(self, now: float, episode: int) -> bool:
        return episode != self.saved_episode or now >= self.saved_time + CLOCK_SAVE_PERIOD

    def save(self, now: float, episode: int) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps({"time": now, "episode": episode}))
            os.replace(tmp, self.path)
        except OSError as exc:  # never stop the world for this; a restart then starts at 0
            log.warning("cannot save the clock to %s: %s", self.path, exc)
        self.saved_time, self.saved_episode = now, episode

    def remove(self) -> None:
        with contextlib.suppress(OSError):
            self.path.unlink()


@dataclass(frozen=True)
class WorldConfig:
    scenario: Scenario
    network: SessionConfig
    speed: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.speed <= 1000:
            raise ConfigError("speed", f"must be in (0, 1000], got {self.speed}")


class WorldNode:
    """Transport layer around a simulator; knows the keys, not the physics."""

    def __init__(
        self, cfg: WorldConfig, transport: Transport, resume: tuple[float, int] | None = None
    ) -> None:
        """``resume``: (time, episode) of a world that died; this one goes on after it."""
        sc = cfg.scenario
        self.cfg = cfg
        self.world = create_world(sc.world.kind, sc.world.params, sc.robot_ids, sc.seed)
        # published time and episode = the simulator's own + these offsets (0 unless resumed)
        self.time_offset = resume[0] + CLOCK_SAVE_PERIOD if resume else 0.0
        self.episode_offset = resume[1] if resume else 0
        self.keys = Keys(sc.session)
        self.transport = transport
        self.inbox = Inbox()
        self.out = Outbox(transport, "world", lambda: self.time)
        self.rejections = Rejections("world")
        self.present: set[str] = set()
        self._commands: dict[str, tuple[ActionCommand, dict]] = {}
        self._obs_truth: dict[str, OrderedDict[int, dict]] = {
            rid: OrderedDict() for rid in sc.robot_ids
        }
        self._next = {"clock": 0.0, "obs": 0.0, "snapshot": 0.0}
        self.relearning: set[str] = set()  # robots holding the clock (robot/<rid>/relearning)
        self._handles = [
            transport.subscribe(self.keys.all_robots("act"), self.inbox.push),
            transport.watch_liveliness(self.keys.all_robot_tokens, self._on_liveliness),
        ]
        if sc.world.holds_for_relearn(cfg.speed):
            self._handles.append(
                transport.watch_liveliness(self.keys.all_relearning_tokens, self._on_relearning)
            )

    @property
    def time(self) -> float:
        """Simulation time as published (continues across a restart of the world)."""
        return self.world.time + self.time_offset

    @property
    def episode(self) -> int:
        """Episode number as published (continues across a restart of the world)."""
        return self.world.episode + self.episode_offset

    def _on_liveliness(self, key: str, alive: bool) -> None:
        rid = key.rsplit("/", 1)[-1]
        (self.present.add if alive else self.present.discard)(rid)

    def _on_relearning(self, key: str, alive: bool) -> None:
        rid = key.rsplit("/", 2)[-2]
        if rid in self.cfg.scenario.robot_ids:  # nobody else holds this world's clock
            (self.relearning.add if alive else self.relearning.discard)(rid)

    def all_robots_present(self) -> bool:
        return set(self.cfg.scenario.robot_ids) <= self.present

    # -- one tick ---------------------------------------------------------------------------
    def handle(self, key: str, payload: bytes) -> None:
        parsed = self.rejections.parse(self.keys, key)
        if parsed is None or parsed.kind is not KeyKind.ACT:
            return
        env = self.rejections.decode(key, payload, ActionCommand)
        if env is None:
            return
        cmd = env.body
        assert isinstance(cmd, ActionCommand)
        rid = parsed.owner
        if env.sender != rid:
            self.rejections.reject(key, f"sender {env.sender!r} may not act for robot {rid!r}")
            return
        try:
            truth = self.world.start_action(rid, cmd.action)
        except WorldError as exc:
            log.warning("robot %s: action %s refused: %s", rid, cmd.action, exc)
            self._send_done(rid, cmd, ok=False, error=str(exc), started=self.time, truth=None)
            return
        self._commands[rid] = (cmd, self._obs_truth[rid].get(cmd.obs_seq, truth))

    def _send_done(
        self, rid: str, cmd: ActionCommand, ok: bool, error: str, started: float, truth: dict | None
    ) -> None:
        """Report an action's end; ``truth`` None: refused at once (it never ran). The truth
        an autonomous action is judged by goes first, on its simulator-only key."""
        if truth is not None and cmd.mode == "autonomous":
            self.out.send(self.keys.act_truth(rid), ActionTruth(cmd.decision_id, truth))
        ran = truth is not None
        done = ActionDone(cmd.action, cmd.decision_id, cmd.mode, ok, clip(error), started, ran)
        self.out.send(self.keys.act_done(rid), done)

    def step(self, clock_file: ClockFile | None = None) -> None:
        """Advance the simulator by one dt and publish what is due (saving the clock to
        ``clock_file`` first when due, so nothing is published past the saved time).

        The clock goes out last: the scripted teacher answers on a clock tick with the
        newest snapshot's truth, and a robot records a demonstration with its newest
        observation, so both must be those of the same step. (Sent first, the clock made
        the teacher judge by the previous step's truth while the robot already held this
        step's observation: a ball arriving in between got a wrong label.)"""
        done_now = self.world.step()
        now = self.time
        if clock_file is not None and clock_file.due(now, self.episode):
            clock_file.save(now, self.episode)
        for done in done_now:
            entry = self._commands.pop(done.robot_id, None)
            if entry is None:
                continue
            cmd, truth = entry
            started = done.started_at + self.time_offset
            self._send_done(done.robot_id, cmd, not done.error, done.error, started, truth)
            self._send_obs(done.robot_id)
            self._send_truth((done.robot_id,))
        spec = self.cfg.scenario.world
        truth_sent = False
        if now >= self._next["obs"]:
            self._next["obs"] = now + spec.obs_period
            for rid in self.cfg.scenario.robot_ids:
                self._send_obs(rid)
            self._send_truth(self.cfg.scenario.robot_ids)
            truth_sent = True
        if now >= self._next["snapshot"]:
            self._next["snapshot"] = now + spec.snapshot_period
            self.send_snapshot(with_truth=not truth_sent)
        if now >= self._next["clock"]:
            self._next["clock"] = now + spec.clock_period
            self.send_clock(reliable=False)

    def send_clock(self, reliable: bool) -> None:
        self.out.send(
            self.keys.clock,
            Clock(self.cfg.speed, self.episode, self.rejections.count),
            reliable=reliable,
        )

    def _send_obs(self, rid: str) -> None:
        """Publish an observation and remember the ground truth it was taken in."""
        values = self.world.observe(rid)
        obs = Observation(values, self.episode)
        seq = self.out.send(self.keys.obs(rid), obs, reliable=False)
        recent = self._obs_truth[rid]
        recent[seq] = self.world.truth(rid)
        while len(recent) > OBS_TRUTH_KEPT:
            recent.popitem(last=False)

    def _send_truth(self, robot_ids: Sequence[str]) -> None:
        """The ground truth of robots just sent an observation, stamped with its time: a
        scripted teacher judges a request by the truth its observation was taken in."""
        truth: dict[str, Any] = {rid: self.world.truth(rid) for rid in robot_ids}
        self.out.send(self.keys.ground_truth, GroundTruth(truth), reliable=False)

    def send_snapshot(self, with_truth: bool = True) -> None:
        data = self.world.snapshot()
        if self.time_offset or self.episode_offset:  # the drawing shows the published clock
            data = {**data, "time": self.time, "episode": self.episode}
        if with_truth:
            self._send_truth(self.cfg.scenario.robot_ids)
        snap = WorldSnapshot(self.cfg.scenario.world.kind, self.episode, data)
        self.out.send(self.keys.snapshot, snap, reliable=False)

    def close(self) -> None:
        for h in self._handles:
            h.close()


def wait_for_relearns(node: WorldNode, stop: threading.Event) -> float:
    """Handle commands, without stepping, while a robot re-learns from a new
    demonstration (at most MAX_HOLD wall seconds at a time); the wall seconds waited."""
    if not node.relearning:
        return 0.0
    start = time.monotonic()
    while node.relearning and not stop.is_set():
        waited = time.monotonic() - start
        if waited > MAX_HOLD:
            log.warning(
                "robots %s held the clock for %.0f s: going on",
                ", ".join(sorted(node.relearning.copy())),
                waited,
            )
            node.relearning.clear()
            break
        item = node.inbox.get(timeout=HOLD_POLL)
        if item is not None:
            node.handle(*item)
    return time.monotonic() - start


def run(cfg: WorldConfig, stop: threading.Event | None = None) -> None:
    """Run the world until ``stop`` or the scenario's max_sim_time."""
    stop = stop or threading.Event()
    sc = cfg.scenario
    clock_file = ClockFile(sc.data_path / CLOCK_FILE)
    resume = clock_file.load()
    with ZenohTransport(cfg.network) as transport:
        node = WorldNode(cfg, transport, resume)
        if resume:
            log.warning(
                "the previous world stopped at t=%.1f in episode %d without a clean stop: "
                "resuming the clock at t=%.1f with episode %d",
                resume[0],
                resume[1],
                node.time,
                node.episode,
            )
        token = transport.declare_token(node.keys.world_token)
        if sc.world.wait_for_robots:
            log.info("waiting for robots %s", ", ".join(sc.robot_ids))
            while not stop.is_set() and not node.all_robots_present():
                stop.wait(0.05)
        log.info("world %s running at speed %.1f", sc.world.kind, cfg.speed)
        dt = node.world.params.dt
        t0_real, t0_sim = time.monotonic(), node.world.time
        while not stop.is_set() and node.time < sc.stop.max_sim_time:
            held = wait_for_relearns(node, stop)
            t0_real += held  # the clock stood still: the pace resumes from here
            target = t0_real + (node.world.time + dt - t0_sim) / cfg.speed
            while True:  # handle commands as they arrive, until this step is due
                remaining = target - time.monotonic()
                item = node.inbox.get(timeout=max(remaining, 0.0)) if remaining > 0 else None
                if item is None:
                    for key, payload in node.inbox.drain():
                        node.handle(key, payload)
                    break
                node.handle(*item)
            node.step(clock_file)
        if node.time >= sc.stop.max_sim_time:
            # the last tick may fall between clock periods: without this one a hub on
            # another host never sees the limit reached and waits for a world that is gone
            node.send_clock(reliable=True)
        token.close()
        node.close()
    clock_file.remove()  # a clean stop: the next world starts a new clock
    log.info("world stopped at t=%.1f (episode %d)", node.time, node.episode)
