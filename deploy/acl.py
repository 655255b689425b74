"""Zenoh TLS and access-control configs for a scenario's fleet (docs/deploy.md).

From a scenario's robot ids (and the hub ids) this writes one zenoh JSON5 file per
router and one per client identity, to be passed to each process with
``--zenoh-config``:

- routers (``router.json5``, or one per ``--router NAME`` of a mesh): TLS only, with the
  router's certificate, and ``access_control`` with ``default_permission: "deny"``;
- clients (``robot-<rid>.json5``, ``hub-<hid>.json5``, ``world.json5``,
  ``viewer.json5``): TLS with the CA, and the client's identity: its own certificate
  (``--identity cert``: mutual TLS, the router reads the certificate's common name) or a
  user name and password (``--identity user``: the router checks them against
  ``users.txt``).

The rules, per identity (``S`` is ``flexmlfd/<session>``):

- every known client may subscribe (and watch liveliness) under ``S/**`` and receive
  what the others publish there;
- ``robot-<rid>`` may publish only its own keys: ``S/robot/<rid>/{act,status,request,
  ack,edit/ack,shared/*,comm/*}``, its liveliness tokens ``S/robot/<rid>`` and
  ``S/robot/<rid>/relearning`` (the world's clock waits for it), and answer
  queries on ``S/robot/<rid>/request`` and ``S/robot/<rid>/demos`` — never ``demo`` or
  ``edit`` (a robot cannot teach itself or another, nor change what it was taught),
  ``obs`` or ``act/done`` (the world's), nor anything of another robot;
- ``hub-<hid>`` may publish demonstrations and corrections (``S/robot/<rid>/demo`` for
  the scenario's robots), forget and relabel them (``S/robot/<rid>/edit``), its teacher
  telemetry ``S/hub/<hid>/teacher``, its offers to attached teachers
  ``S/hub/<hid>/offer/*`` and token ``S/hub/<hid>``, and query
  ``S/robot/*/request`` and ``S/robot/*/demos`` (``flexmlfd demos`` uses this identity);
- ``world`` may publish ``S/robot/<rid>/obs``, ``S/robot/<rid>/act/done``,
  ``S/world/clock``, ``S/world/snapshot``, the simulator-only ``S/sim/truth`` and
  ``S/sim/robot/<id>/act_truth``, and its token ``S/world/alive``;
- ``teacher-<name>`` (a teacher attached over the network, ``--teacher NAME``) may
  publish only its replies ``S/teacher/<name>/reply`` and hold its token
  ``S/teacher/<name>``: it teaches through the hub, never a robot directly;
- ``viewer`` publishes nothing; it may query ``S/robot/*/request`` and hold a token
  ``S/viewer/<id>`` (its presence, for ``flexmlfd list``);
- the other routers of a mesh (``--router``) are trusted: they forward their own
  clients' traffic, which their own ACL has checked;
- anyone else — a client with a certificate of the CA but an unknown name, or an unknown
  user — matches no subject and gets the default: deny, for everything.

Run it as ``python -m deploy.acl SCENARIO --certs DIR --out DIR`` (see ``--help``).
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.errors import ConfigError, FlexmlfdError
from protocol.keys import Keys, check_id

IDENTITIES = ("cert", "user")

#: What a router or client may receive from the router: everything, on the session's keys.
_ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
_SUBSCRIBE = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]


def robot_identity(rid: str) -> str:
    return f"robot-{check_id(rid, 'robot id')}"


def hub_identity(hid: str) -> str:
    return f"hub-{check_id(hid, 'hub id')}"


def teacher_identity(name: str) -> str:
    return f"teacher-{check_id(name, 'teacher name')}"


WORLD = "world"
VIEWER = "viewer"


@dataclass(frozen=True)
class Fleet:
    """Who is in a session: its name, robot ids, hub ids, the names of teachers attached
    over the network, and router names."""

    session: str
    robot_ids: tuple[str, ...]
    hub_ids: tuple[str, ...] = ("hub",)
    routers: tuple[str, ...] = ("router",)
    teachers: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        try:
            Keys(self.session)
            for rid in self.robot_ids:
                check_id(rid, "robot id")
            for hid in self.hub_ids:
                check_id(hid, "hub id")
            for name in self.routers:
                check_id(name, "router name")
            for name in self.teachers:
                check_id(name, "teacher name")
        except FlexmlfdError as exc:
            raise ConfigError("fleet", str(exc)) from None
        if not self.robot_ids:
            raise ConfigError("robot_ids", "a fleet needs at least one robot")
        if not self.hub_ids:
            raise ConfigError("hub_ids", "a fleet needs at least one hub id")
        if not self.routers:
            raise ConfigError("routers", "a fleet needs at least one router")
        names = [*self.clients, *self.routers]
        if len(set(names)) != len(names):
            raise ConfigError("routers", f"identity names must be unique, got {names}")

    @property
    def clients(self) -> tuple[str, ...]:
        """Every client identity, in a fixed order."""
        return (
            *(robot_identity(r) for r in self.robot_ids),
            *(hub_identity(h) for h in self.hub_ids),
            *(teacher_identity(t) for t in self.teachers),
            WORLD,
            VIEWER,
        )


def _rule(rid: str, flow: str, messages: list[str], key_exprs: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": [flow],
        "messages": list(messages),
        "key_exprs": list(key_exprs),
    }


def access_control(
    fleet: Fleet, identity: str = "cert", *, announce_to_unknown: bool = False
) -> dict[str, Any]:
    """The router's ``access_control`` section for ``fleet`` (see the module docstring).

    ``announce_to_unknown`` (tests only) lets unknown clients learn which subscribers
    exist, so their publishers match and really send: the test then shows the router
    dropping what they send, rather than the client never sending it.
    """
    if identity not in IDENTITIES:
        raise ConfigError("identity", f"must be one of {', '.join(IDENTITIES)}, got {identity!r}")
    k = Keys(fleet.session)
    everything = k.everything
    rules = [
        _rule("receive everything under the session", "egress", _ALL_MESSAGES, [everything]),
        _rule("subscribe under the session", "ingress", _SUBSCRIBE, [everything]),
        _rule("query pending requests", "ingress", ["query"], [k.all_robots("request")]),
        _rule("query stored demonstrations", "ingress", ["query"], [k.all_robots("demos")]),
    ]
    policies: list[dict[str, Any]] = [
        {
            "id": "known clients receive and subscribe",
            "rules": [rules[0]["id"], rules[1]["id"]],
            "subjects": list(fleet.clients),
        },
        {
            "id": "hubs and viewers query requests",
            "rules": [rules[2]["id"]],
            "subjects": [*(hub_identity(h) for h in fleet.hub_ids), VIEWER],
        },
        {
            "id": "hubs query demonstrations",
            "rules": [rules[3]["id"]],
            "subjects": [hub_identity(h) for h in fleet.hub_ids],
        },
    ]

    def grant(who: str, rule_list: list[dict[str, Any]]) -> None:
        rules.extend(rule_list)
        policies.append({"id": who, "rules": [r["id"] for r in rule_list], "subjects": [who]})

    for rid in fleet.robot_ids:
        who = robot_identity(rid)
        own = [k.act(rid), k.status(rid), k.request(rid), k.ack(rid), k.edit_ack(rid)]
        own += [k.all_shared(rid), k.all_comm(rid)]
        grant(
            who,
            [
                _rule(f"{who} publishes its own keys", "ingress", ["put"], own),
                _rule(
                    f"{who} token",
                    "ingress",
                    ["liveliness_token"],
                    [k.robot_token(rid), k.relearning_token(rid)],
                ),
                _rule(
                    f"{who} answers request and demonstration queries",
                    "ingress",
                    ["declare_queryable", "reply"],
                    [k.request(rid), k.demos(rid)],
                ),
            ],
        )
    for hid in fleet.hub_ids:
        who = hub_identity(hid)
        demos = [key for rid in fleet.robot_ids for key in (k.demo(rid), k.edit(rid))]
        grant(
            who,
            [
                _rule(
                    f"{who} publishes demonstrations, corrections and edits",
                    "ingress",
                    ["put"],
                    [*demos, k.teacher(hid), f"{k.hub_token(hid)}/offer/*"],
                ),
                _rule(f"{who} token", "ingress", ["liveliness_token"], [k.hub_token(hid)]),
            ],
        )
    for name in fleet.teachers:
        who = teacher_identity(name)
        grant(
            who,
            [
                _rule(f"{who} replies to offers", "ingress", ["put"], [k.teacher_reply(name)]),
                _rule(f"{who} token", "ingress", ["liveliness_token"], [k.teacher_token(name)]),
            ],
        )
    world_keys = [key for rid in fleet.robot_ids for key in (k.obs(rid), k.act_done(rid))]
    world_keys += [k.ground_truth, *(k.act_truth(rid) for rid in fleet.robot_ids)]
    grant(
        WORLD,
        [
            _rule(
                "world publishes observations, action results, clock, snapshots and ground truth",
                "ingress",
                ["put"],
                [*world_keys, k.clock, k.snapshot],
            ),
            _rule("world token", "ingress", ["liveliness_token"], [k.world_token]),
        ],
    )
    grant(
        VIEWER,
        [_rule("viewer token", "ingress", ["liveliness_token"], [k.all_viewer_tokens])],
    )
    # A router of a mesh is known by its user name on the links it opened (user identity),
    # and by its certificate's common name on every TLS link: the router that accepts a
    # link sees the opener's user name (or client certificate), the router that opened it
    # sees the acceptor's server certificate (signed by the CA: it cannot be forged).
    router_subjects = [f"{name} (certificate)" for name in fleet.routers]
    if identity == "user":
        router_subjects += list(fleet.routers)
    if len(fleet.routers) > 1:
        mesh = [
            _rule("mesh routers forward in", "ingress", _ALL_MESSAGES, [everything]),
            _rule("mesh routers forward out", "egress", _ALL_MESSAGES, [everything]),
        ]
        rules.extend(mesh)
        policies.append(
            {
                "id": "meshed routers",
                "rules": [r["id"] for r in mesh],
                "subjects": router_subjects,
            }
        )
    key = "cert_common_names" if identity == "cert" else "usernames"
    # only over TLS: a user name presented on a plain TCP link matches nothing
    subjects = [{"id": name, key: [name], "link_protocols": ["tls"]} for name in fleet.clients]
    subjects += [
        {"id": f"{name} (certificate)", "cert_common_names": [name], "link_protocols": ["tls"]}
        for name in fleet.routers
    ]
    if identity == "user":
        subjects += [
            {"id": name, "usernames": [name], "link_protocols": ["tls"]} for name in fleet.routers
        ]
    if announce_to_unknown:
        rule = _rule(
            "tell anyone which subscribers exist",
            "egress",
            ["declare_subscriber", "declare_queryable"],
            [everything],
        )
        rules.append(rule)
        subjects.append({"id": "anyone"})
        policies.append({"id": "anyone", "rules": [rule["id"]], "subjects": ["anyone"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


@dataclass(frozen=True)
class Bundle:
    """Everything to write: the fleet, where the certificates are, how clients identify."""

    fleet: Fleet
    certs: str = "certs"  # directory of ca.pem and NAME.pem/NAME.key (as the processes see it)
    identity: str = "cert"
    passwords: dict[str, str] = field(default_factory=dict)  # user identity: name -> password
    announce_to_unknown: bool = False

    def __post_init__(self) -> None:
        if self.identity not in IDENTITIES:
            raise ConfigError(
                "identity", f"must be one of {', '.join(IDENTITIES)}, got {self.identity!r}"
            )
        if self.identity == "user":
            missing = [
                n for n in (*self.fleet.clients, *self.fleet.routers) if n not in self.passwords
            ]
            if missing:
                raise ConfigError("passwords", f"no password for {', '.join(missing)}")

    def _path(self, name: str) -> str:
        return f"{self.certs.rstrip('/')}/{name}"

    def router(self, name: str, users_file: str = "") -> dict[str, Any]:
        """A router's config: TLS only, its certificate for listening and (mesh) connecting."""
        mtls = self.identity == "cert"
        tls = {
            "root_ca_certificate": self._path("ca.pem"),
            "listen_certificate": self._path(f"{name}.pem"),
            "listen_private_key": self._path(f"{name}.key"),
            "connect_certificate": self._path(f"{name}.pem"),
            "connect_private_key": self._path(f"{name}.key"),
            "enable_mtls": mtls,
        }
        conf: dict[str, Any] = {
            "mode": "router",
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"protocols": ["tls"], "tls": tls}},
            "access_control": access_control(
                self.fleet, self.identity, announce_to_unknown=self.announce_to_unknown
            ),
        }
        if self.identity == "user":
            conf["transport"]["auth"] = {
                "usrpwd": {
                    "user": name,
                    "password": self.passwords[name],
                    "dictionary_file": users_file,
                }
            }
        return conf

    def client(self, name: str) -> dict[str, Any]:
        """A client's config: TLS with the CA, and its identity."""
        tls: dict[str, Any] = {"root_ca_certificate": self._path("ca.pem")}
        conf: dict[str, Any] = {
            "mode": "client",
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"protocols": ["tls"], "tls": tls}},
        }
        if self.identity == "cert":
            tls["connect_certificate"] = self._path(f"{name}.pem")
            tls["connect_private_key"] = self._path(f"{name}.key")
            tls["enable_mtls"] = True
        else:
            conf["transport"]["auth"] = {"usrpwd": {"user": name, "password": self.passwords[name]}}
        return conf

    def users(self) -> str:
        """The routers' user/password dictionary (``--identity user``)."""
        names = (*self.fleet.clients, *self.fleet.routers)
        return "".join(f"{n}:{self.passwords[n]}\n" for n in names)


_HEADER = """\
// {what}
// Written by: {command}
// (regenerate rather than edit by hand).
// Pass it with --zenoh-config; the flexmlfd flags (--mode, --listen, --connect,
// --no-multicast) override the same settings here. docs/deploy.md explains it all.
"""


def _dumps(obj: Any, indent: int = 0) -> str:
    """JSON, with lists of scalars and small maps kept on one line when they fit."""
    flat = json.dumps(obj)
    if not isinstance(obj, (dict, list)):
        return flat  # a scalar stays on one line however long
    if len(flat) + indent <= 88 and all(not isinstance(v, (dict, list)) for v in obj):
        return flat
    pad, inner = " " * indent, " " * (indent + 2)
    if isinstance(obj, list):
        items = [inner + _dumps(v, indent + 2) for v in obj]
        return "[\n" + ",\n".join(items) + "\n" + pad + "]"
    items = [f"{inner}{json.dumps(k)}: {_dumps(v, indent + 2)}" for k, v in obj.items()]
    return "{\n" + ",\n".join(items) + "\n" + pad + "}"


def _json5(obj: Any, what: str, command: str) -> str:
    return _HEADER.format(what=what, command=command) + _dumps(obj) + "\n"


def write_bundle(bundle: Bundle, out: str | Path, command: str = "") -> dict[str, Path]:
    """Write every router and client config (and users.txt) into ``out``; returns the paths
    by identity name (``users.txt`` under the key ``users``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fleet = bundle.fleet
    command = command or "python -m deploy.acl"
    written: dict[str, Path] = {}
    users_file = ""
    if bundle.identity == "user":
        path = out / "users.txt"
        path.write_text(bundle.users())
        path.chmod(0o600)
        written["users"] = path
        users_file = str(path)
    who = "certificate common names" if bundle.identity == "cert" else "user names"
    for name in fleet.routers:
        path = out / f"{name}.json5"
        peers = [r for r in fleet.routers if r != name]
        what = (
            f"zenoh router {name!r} of session {fleet.session!r}: TLS, access control by "
            f"{who}" + (f"; meshed with {', '.join(peers)}" if peers else "")
        )
        path.write_text(_json5(bundle.router(name, users_file), what, command))
        written[name] = path
    for name in fleet.clients:
        path = out / f"{name}.json5"
        what = (
            f"zenoh client {name!r} of session {fleet.session!r}: TLS, identified by its {who[:-1]}"
        )
        path.write_text(_json5(bundle.client(name), what, command))
        if bundle.identity == "user":
            path.chmod(0o600)
        written[name] = path
    return written


def fleet_from_scenario(
    scenario: str | Path,
    *,
    session: str | None = None,
    hub_ids: Sequence[str] = ("hub",),
    routers: Sequence[str] = ("router",),
    teachers: Sequence[str] = (),
) -> Fleet:
    from protocol.scenario import load_scenario

    sc = load_scenario(scenario, session=session)
    return Fleet(sc.session, sc.robot_ids, tuple(hub_ids), tuple(routers), tuple(teachers))


# -- command line ------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario file: its session name and robot ids")
    p.add_argument("--out", default=None, help="directory to write the configs into")
    p.add_argument(
        "--certs",
        default="certs",
        help="certificate directory as the processes will see it (ca.pem, NAME.pem, NAME.key)",
    )
    p.add_argument("--identity", choices=IDENTITIES, default="cert", help="how clients identify")
    p.add_argument("--session", default=None, help="session name (default: the scenario's)")
    p.add_argument(
        "--hub", action="append", default=[], metavar="ID", help="hub id (repeatable; default hub)"
    )
    p.add_argument(
        "--teacher",
        action="append",
        default=[],
        metavar="NAME",
        help="name of a teacher attached over the network (repeatable; flexmlfd teacher)",
    )
    p.add_argument(
        "--router",
        action="append",
        default=[],
        metavar="NAME",
        help="router name (repeatable, for a mesh; default router)",
    )
    p.add_argument(
        "--names", action="store_true", help="only print the identity names (for make-certs.sh)"
    )


def run_cli(args: argparse.Namespace) -> int:
    fleet = fleet_from_scenario(
        args.scenario,
        session=args.session,
        hub_ids=args.hub or ("hub",),
        routers=args.router or ("router",),
        teachers=args.teacher,
    )
    if args.names:
        print(" ".join(fleet.clients))
        return 0
    if not args.out:
        raise ConfigError("out", "--out DIR is needed (or --names)")
    passwords = {}
    if args.identity == "user":
        passwords = {n: secrets.token_urlsafe(18) for n in (*fleet.clients, *fleet.routers)}
    bundle = Bundle(fleet, args.certs, args.identity, passwords)
    command = _canonical_command(args)
    for name, path in write_bundle(bundle, args.out, command=command).items():
        print(f"{name:>12}: {path}")
    return 0


def _canonical_command(args: argparse.Namespace) -> str:
    """The command that writes these files (without --out): recorded in their header."""
    parts = ["python -m deploy.acl", str(args.scenario), "--certs", args.certs]
    parts += ["--identity", args.identity]
    if args.session:
        parts += ["--session", args.session]
    for hid in args.hub:
        parts += ["--hub", hid]
    for name in args.router:
        parts += ["--router", name]
    return " ".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m deploy.acl", description=__doc__.split("\n\n")[0].strip()
    )
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run_cli(args)
    except FlexmlfdError as exc:
        print(f"deploy.acl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
