"""Zenoh key expressions of a swarm, built here and nowhere else (ARCHITECTURE.md, "Messages").

All keys live under `zenswarm/<swarm>/`: `truth`, `mocap/<id>`, `tx/<id>`, `rx/<id>`, `cmd/<id>`,
`status/<id>`, `fault/**` and the liveliness token `alive/<id>`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from agent.errors import ConfigError

ROOT = "zenswarm"
_SWARM_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
ROBOT_TOPICS = ("mocap", "tx", "rx", "cmd", "status", "alive")


@dataclass(frozen=True)
class Keys:
    """The key expressions of one swarm."""

    swarm: str = "default"

    def __post_init__(self) -> None:
        if not _SWARM_NAME.fullmatch(self.swarm):
            raise ConfigError(f"swarm: {self.swarm!r} must be 1-64 letters, digits, '_' or '-'")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.swarm}"

    @property
    def truth(self) -> str:
        return f"{self.prefix}/truth"

    def robot(self, topic: str, robot_id: int) -> str:
        """`zenswarm/<swarm>/<topic>/<id>` for topic in ROBOT_TOPICS."""
        if topic not in ROBOT_TOPICS:
            raise ValueError(f"unknown robot topic {topic!r}")
        if not isinstance(robot_id, int) or robot_id < 0:
            raise ValueError(f"robot id must be a non-negative int, got {robot_id!r}")
        return f"{self.prefix}/{topic}/{robot_id}"

    def all_robots(self, topic: str) -> str:
        """`zenswarm/<swarm>/<topic>/*`: a subscription to one topic of every robot."""
        if topic not in ROBOT_TOPICS:
            raise ValueError(f"unknown robot topic {topic!r}")
        return f"{self.prefix}/{topic}/*"

    def service_alive(self, name: str) -> str:
        """Liveliness token of a non-robot process (sim server, radio, coordinator)."""
        if not _SWARM_NAME.fullmatch(name) or name.isdigit():
            raise ValueError(f"bad service name {name!r}")
        return f"{self.prefix}/alive/{name}"

    @property
    def fault_inject(self) -> str:
        """The sim server's queryable: `zenswarm fault` asks it to inject a fault."""
        return f"{self.prefix}/fault/inject"

    @property
    def fault_active(self) -> str:
        """The live faults (JSON list): the sim server republishes them on every change and
        answers queries for them (a process that starts late asks)."""
        return f"{self.prefix}/fault/active"

    def robot_id(self, key: str, topic: str) -> int | None:
        """The id in a key of `topic`, or None if the key is not one (never raises)."""
        head = f"{self.prefix}/{topic}/"
        if not isinstance(key, str) or not key.startswith(head):
            return None
        tail = key[len(head) :]
        return int(tail) if tail.isdigit() and len(tail) <= 9 else None
