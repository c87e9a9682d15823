"""Zenoh sessions for zenswarm processes: explicit endpoints, multicast scouting off.

Tests and the local launcher link the processes of a run over `tcp/127.0.0.1:<free port>`
endpoints only (deploy.launch: the sim server, coordinator and radio listen as hubs and each agent
links to them, or every process is a client of one router). On a robot network the same code
takes a Zenoh config file or explicit --connect / --listen endpoints. Open a session only after a
fork, never before: a child does not inherit Zenoh's runtime threads.
"""

from __future__ import annotations

import json
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from agent.errors import ConfigError

MODES = ("client", "peer", "router")


def round_qos() -> dict:
    """The publishers' QoS of the messages a tick's round waits for (pose, tx, bundle, command,
    truth): never dropped. Zenoh's default, DROP, loses messages in a burst even on loopback,
    and a lost one holds a lockstep round to its deadline. They are not sent as express
    messages: Zenoh then never batches them, and a swarm's bursts cost more."""
    return {"congestion_control": zenoh.CongestionControl.BLOCK}


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on host a moment ago (for a fresh router per run)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_udp_ports(n: int, host: str = "127.0.0.1", tries: int = 200) -> int:
    """A port P with P .. P + n − 1 all free for UDP on host a moment ago (a simulated swarm's
    autopilots, one port a vehicle)."""
    import random

    for _ in range(tries):
        base = random.randrange(20000, 60000 - n)
        socks = []
        try:
            for port in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((host, port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError(f"no {n} consecutive free UDP ports on {host} in {tries} tries")


@dataclass(frozen=True)
class ZenohSettings:
    mode: str = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    extra: dict = field(default_factory=dict)  # further JSON5 settings: key path -> value
    mode_given: bool = True  # False: a config file's own mode stands

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"zenoh mode: {self.mode!r} (choose from {', '.join(MODES)})")
        for endpoint in (*self.connect, *self.listen):
            if not isinstance(endpoint, str) or "/" not in endpoint:
                raise ConfigError(f"zenoh endpoint: {endpoint!r} is not like tcp/127.0.0.1:7447")
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise ConfigError(f"zenoh config: no such file {str(self.config_file)!r}")

    @classmethod
    def loopback_router(cls, port: int) -> ZenohSettings:
        return cls(mode="router", listen=(f"tcp/127.0.0.1:{port}",))

    @classmethod
    def loopback_client(cls, port: int) -> ZenohSettings:
        return cls(mode="client", connect=(f"tcp/127.0.0.1:{port}",))

    def config(self) -> zenoh.Config:
        if self.config_file:
            try:
                conf = zenoh.Config.from_file(str(self.config_file))
            except zenoh.ZError as exc:
                why = _zenoh_why(exc)
                raise ConfigError(f"zenoh config: {str(self.config_file)!r}: {why}") from None
        else:
            conf = zenoh.Config()
        # A config file keeps its own mode and endpoints unless flags name them.
        if not self.config_file or self.mode_given:
            conf.insert_json5("mode", json.dumps(self.mode))
        if not self.config_file or self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if not self.config_file or self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        # Never discover by multicast: only the endpoints named here are ever contacted.
        conf.insert_json5("scouting/multicast/enabled", "false")
        if self.mode != "client":
            conf.insert_json5("scouting/gossip/enabled", "false")
        for key, value in self.extra.items():
            conf.insert_json5(key, json.dumps(value))
        return conf


_RUST_SOURCE = re.compile(r"\s+at \S+\.rs:\d+\.?\s*$")


def _zenoh_why(exc: Exception) -> str:
    """Zenoh's error text without the Rust source line it ends with (of no use to a user)."""
    return _RUST_SOURCE.sub("", str(exc)).rstrip()


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session; use it as a context manager so that it is always closed."""
    try:
        return zenoh.open(settings.config())
    except zenoh.ZError as exc:
        raise ConfigError(
            f"zenoh: cannot open a {settings.mode} session ({_zenoh_why(exc)})"
        ) from None
