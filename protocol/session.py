"""Zenoh session configuration shared by every process (``--mode``, ``--connect``, ...)."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

from protocol.errors import ConfigError
from protocol.keys import check_id

MODES = ("peer", "client", "router")
#: Wall seconds a client waits for its router before it gives up (``--wait``): long enough
#: for a router started a moment later, short enough that a wrong endpoint is seen at once.
CLIENT_CONNECT_WAIT = 5.0


@dataclass(frozen=True)
class SessionConfig:
    """How a process joins the zenoh network, and which flexmlfd session (namespace) it is in.

    ``zenoh_config_file`` is a zenoh JSON5 file (TLS, authentication, ...) applied first;
    the explicit fields override it.
    """

    session: str = "default"
    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast: bool = True
    zenoh_config_file: str = ""
    extra: tuple[tuple[str, str], ...] = field(default=())
    #: client mode: wall seconds to wait for the router (None: CLIENT_CONNECT_WAIT, or the
    #: zenoh config file's own setting when there is a file)
    connect_wait: float | None = None

    def __post_init__(self) -> None:
        try:
            check_id(self.session, "session")
        except Exception as exc:
            raise ConfigError("session", str(exc)) from None
        if self.mode not in MODES:
            raise ConfigError("mode", f"must be one of {', '.join(MODES)}, got {self.mode!r}")
        for name in ("connect", "listen"):
            for endpoint in getattr(self, name):
                if "/" not in endpoint:
                    raise ConfigError(name, f"endpoint {endpoint!r} is not like tcp/127.0.0.1:7447")
        if self.mode == "client" and not self.connect:
            raise ConfigError("connect", "client mode needs at least one --connect endpoint")
        if self.zenoh_config_file and not Path(self.zenoh_config_file).is_file():
            raise ConfigError("zenoh_config_file", f"no such file {self.zenoh_config_file!r}")
        if self.connect_wait is not None and not 0 < self.connect_wait <= 86_400:
            raise ConfigError("wait", f"must be in (0, 86400] seconds, got {self.connect_wait}")

    @property
    def client_wait(self) -> float | None:
        """Wall seconds a client waits for its router; None when a config file decides."""
        if self.mode != "client":
            return None
        if self.connect_wait is not None:
            return self.connect_wait
        return None if self.zenoh_config_file else CLIENT_CONNECT_WAIT

    def to_zenoh(self):  # -> zenoh.Config (imported lazily: configs are built before any session)
        import zenoh

        conf = (
            zenoh.Config.from_file(self.zenoh_config_file)
            if self.zenoh_config_file
            else zenoh.Config()
        )
        conf.insert_json5("mode", json.dumps(self.mode))
        if (wait := self.client_wait) is not None:
            # zenoh's clients fail at once when the router is not up yet; wait a little, so
            # processes may start in any order (a file's own setting is left alone)
            conf.insert_json5("connect/timeout_ms", json.dumps(round(wait * 1000)))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        for key, value in self.extra:
            conf.insert_json5(key, value)
        return conf


def add_session_arguments(parser: argparse.ArgumentParser, with_session: bool = True) -> None:
    """Add the shared network flags to a subcommand's parser."""
    g = parser.add_argument_group("network")
    if with_session:
        g.add_argument("--session", default=None, help="flexmlfd session name (key namespace)")
    g.add_argument(
        "--mode",
        default=None,
        choices=MODES,
        help="zenoh mode (default: the scenario's, client with a router; peer with --listen)",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on (repeatable)",
    )
    g.add_argument("--no-multicast", action="store_true", help="disable multicast scouting")
    g.add_argument(
        "--zenoh-config",
        default="",
        metavar="FILE",
        help="zenoh JSON5 config file (TLS, auth) applied before the flags",
    )
    g.add_argument(
        "--wait",
        type=float,
        default=None,
        metavar="SECONDS",
        help=f"as a client, how long to wait for the router before giving up "
        f"(default {CLIENT_CONNECT_WAIT:g})",
    )


def session_from_args(args: argparse.Namespace, base: SessionConfig | None = None) -> SessionConfig:
    """Merge command-line flags over a base config (e.g. the scenario's network section)."""
    base = base or SessionConfig()
    mode = args.mode or base.mode
    if args.listen and not args.mode and mode == "client":
        mode = "peer"  # a process told to listen is reached directly: clients cannot listen
    return SessionConfig(
        session=getattr(args, "session", None) or base.session,
        mode=mode,
        connect=tuple(args.connect) or base.connect,
        listen=tuple(args.listen) or base.listen,
        multicast=base.multicast and not args.no_multicast,
        zenoh_config_file=args.zenoh_config or base.zenoh_config_file,
        extra=base.extra,
        connect_wait=args.wait if args.wait is not None else base.connect_wait,
    )
