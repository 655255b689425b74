"""``flexmlfd demos``: review and repair a robot's stored demonstrations.

- ``list`` prints them (``#N``, kind, action, sim time, who gave it, the state by feature
  name, and what edited it), ``show N`` one of them in full;
- ``forget N`` and ``relabel N --to ACTION`` change one: against a live robot over the
  network (a DemoEdit, acknowledged after the robot's commit, then the robot refits), or
  with ``--offline`` on a stopped robot's store (the robot learns the change when it
  restarts). Forgotten rows stay in the store as history;
- ``check`` lists the rows whose state violates the scenario's declared feature ranges
  (exit 1 if there are any), so a store poisoned before the ranges were declared can be
  found and repaired.

Without ``--offline`` the command is a network client like the hub, and under access
control it needs the hub's identity (``--zenoh-config deploy/zenoh/<fleet>/hub-hub.json5``).
``check`` always reads the store.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from protocol.channel import Outbox
from protocol.errors import ConfigError
from protocol.keys import Keys
from protocol.scenario import Scenario
from protocol.session import SessionConfig
from protocol.transport import ZenohTransport
from robot_agent.store import DemoStore, StoredDemo
from teacher_hub.repair import DemoRecord, RepairError, apply_edit, fetch_demos, new_edit

__all__ = ["ACTIONS", "out_of_range", "run"]

ACTIONS = ("list", "show", "forget", "relabel", "check")
CLI_SENDER = "cli"  # the envelope's sender of edits from this command (stored with them)


def out_of_range(scenario: Scenario, rid: str, demo: StoredDemo) -> list[str]:
    """The features of a stored state outside the robot's declared ranges."""
    spec = scenario.robot(rid).features
    names = scenario.state_names(rid)
    return [f"{n}={v:g}" for n, v in zip(names, demo.state, strict=True) if not spec.admits(n, v)]


def _store(scenario: Scenario, rid: str) -> DemoStore:
    path = scenario.data_path / f"robot-{rid}.sqlite"
    if not Path(path).exists():
        raise ConfigError("robot", f"no store for robot {rid!r} at {path}")
    return DemoStore(path, scenario.state_names(rid))


def _record(scenario: Scenario, rid: str, d: StoredDemo) -> DemoRecord:
    names = scenario.state_names(rid)
    return DemoRecord(
        d.seq,
        d.demo_id,
        d.kind,
        d.action,
        d.teacher,
        d.sim_time,
        dict(zip(names, d.state, strict=True)),
        d.edited,
    )


def _line(rid: str, d: DemoRecord) -> str:
    by = f" by {d.teacher}" if d.teacher else ""
    note = f"  [{d.edited}]" if d.edited else ""
    return f"{rid} #{d.seq} {d.kind} {d.action} t={d.sim_time:.1f}{by}  {d.state_text()}{note}"


def _as_json(rid: str, d: DemoRecord) -> str:
    return json.dumps({"robot": rid, **dataclasses.asdict(d), "state": dict(d.state)})


def _find(rows: list[DemoRecord], rid: str, which: str) -> DemoRecord:
    """A demonstration by its number (#N, as listed) or its demo id."""
    for d in rows:
        if which in (str(d.seq), f"#{d.seq}", d.demo_id):
            return d
    raise ConfigError("demo", f"robot {rid} has no demonstration {which!r} (see demos list)")


def _check(scenario: Scenario, robots: tuple[str, ...]) -> int:
    bad = 0
    for rid in robots:
        store = _store(scenario, rid)
        try:
            for demo in store.all():
                wrong = out_of_range(scenario, rid, demo)
                if wrong:
                    bad += 1
                    line = _line(rid, _record(scenario, rid, demo))
                    print(f"{line}  OUT OF RANGE: {', '.join(wrong)}")
        finally:
            store.close()
    print(f"{bad} stored demonstration(s) outside the declared ranges")
    return 1 if bad else 0


def _offline(scenario: Scenario, args: argparse.Namespace, robots: tuple[str, ...]) -> int:
    for rid in robots:
        store = _store(scenario, rid)
        try:
            rows = [_record(scenario, rid, d) for d in store.history()]
            if args.action in ("list", "show"):
                _print(rid, rows if args.action == "list" else [_find(rows, rid, args.demo)], args)
                continue
            target = _find(rows, rid, args.demo)
            edit = new_edit(args.action, target.demo_id, args.to or "", prefix=CLI_SENDER)
            if args.action == "relabel" and args.to not in scenario.robot(rid).actions.names:
                raise ConfigError("to", f"robot {rid} has no action {args.to!r}")
            result = store.edit(edit.edit_id, edit.op, edit.demo_id, edit.action, -1.0, CLI_SENDER)
            if not result.applied:
                raise RepairError(f"robot {rid}'s store refused: {result.error}")
            print(f"{rid} #{target.seq}: {_done(args)} in {store.path}; the robot refits on start")
        finally:
            store.close()
    return 0


def _done(args: argparse.Namespace) -> str:
    return "forgotten" if args.action == "forget" else f"relabelled {args.to}"


def _print(rid: str, rows: list[DemoRecord], args: argparse.Namespace) -> None:
    for d in rows:
        print(_as_json(rid, d) if args.json else _line(rid, d))


def _live(
    scenario: Scenario, network: SessionConfig, args: argparse.Namespace, robots: tuple[str, ...]
) -> int:
    keys = Keys(scenario.session)
    with ZenohTransport(network) as transport:
        out = Outbox(transport, CLI_SENDER, lambda: -1.0)
        for rid in robots:
            by_number = args.demo.removeprefix("#").isdigit()
            if args.action in ("list", "show") or by_number:
                try:
                    rows = fetch_demos(transport, keys, rid, args.timeout)
                except RepairError as exc:
                    raise RepairError(
                        f"{exc}; is it running? --offline reads a stopped robot's store"
                    ) from None
            if args.action in ("list", "show"):
                _print(rid, rows if args.action == "list" else [_find(rows, rid, args.demo)], args)
                continue
            # by number: the listing says which demonstration; by id: the robot checks it
            if by_number:
                row = _find(rows, rid, args.demo)
                target, label = row.demo_id, f"#{row.seq}"
            else:
                target, label = args.demo, args.demo
            edit = new_edit(args.action, target, args.to or "", prefix=CLI_SENDER)
            ack = apply_edit(transport, out, keys, rid, edit, args.timeout)
            if not ack.applied:
                raise RepairError(f"robot {rid} refused: {ack.error}")
            print(f"{rid} {label}: {_done(args)}; robot {rid} learns from {ack.n_demos}")
    return 0


def run(scenario: Scenario, network: SessionConfig, args: argparse.Namespace) -> int:
    robots = scenario.robot_ids if args.robot == "all" else (args.robot,)
    scenario.robot(robots[0])  # a ConfigError names an unknown robot
    if args.action == "check":
        return _check(scenario, robots)
    if args.action != "list" and (args.robot == "all" or not args.demo):
        raise ConfigError("demo", f"demos {args.action} needs --robot ID and a demonstration #N")
    if args.action == "relabel" and not args.to:
        raise ConfigError("to", "demos relabel needs --to ACTION")
    try:
        if args.offline:
            return _offline(scenario, args, robots)
        return _live(scenario, network, args, robots)
    except ValueError as exc:
        raise ConfigError("demos", str(exc)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("demo", nargs="?", default="", help="#N as listed, or a demo id")
    p.add_argument("--robot", default="all", help="robot id, or all (default; list and check)")
    p.add_argument("--to", default="", metavar="ACTION", help="relabel: the new action")
    p.add_argument(
        "--offline",
        action="store_true",
        help="work on a stopped robot's store instead of the live robot",
    )
    p.add_argument("--json", action="store_true", help="list/show: one JSON object a line")
    p.add_argument("--timeout", type=float, default=5.0, help="wall seconds to wait (5)")
