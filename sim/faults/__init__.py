"""Faults of a run: one small taxonomy, a plan parsed from the swarm file or run spec, and the
questions each process asks of it at a tick (docs/faults.md).

    [[faults]]  kind = "kill",            at_tick = 300, robots = [3, 7]
    [[faults]]  kind = "restart",         at_tick = 200, until_tick = 260, robots = [4]
    [[faults]]  kind = "freeze",          at_tick = 200, until_tick = 300, robots = [5]
    [[faults]]  kind = "radio_loss",      at_tick = 0, rate = 0.3
    [[faults]]  kind = "radio_delay",     at_tick = 0, ticks = 2
    [[faults]]  kind = "radio_partition", at_tick = 100, until_tick = 300, robots = [0, 1, 2]
    [[faults]]  kind = "mocap_dropout",   at_tick = 100, until_tick = 150, robots = [2]
    [[faults]]  kind = "mocap_noise",     at_tick = 0, noise_m = 0.01
    [[faults]]  kind = "clock_stall",     at_tick = 150, stall_s = 1.0

Each kind has its own module here (its rule, its effect, the process that applies it): an
agent kills, restarts (its fork server forks a new process, which rebuilds its blocks from
empty) and freezes itself; the radio drops, delays and partitions deliveries; the coordinator
drops and perturbs poses; the sim server stalls its clock. A window is [at_tick, until_tick);
without until_tick a fault lasts to the end (kill and clock_stall are events). Robots left out
of a radio loss or mocap fault mean all robots.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import StrEnum

import numpy as np

from agent.errors import ConfigError
from sim.faults import (
    clock_stall,
    freeze,
    kill,
    mocap_dropout,
    mocap_noise,
    radio_delay,
    radio_loss,
    radio_partition,
    restart,
)
from sim.faults.base import Fault, Rule

# The taxonomy: one module per kind (its rule, its effect). A new kind is a module and an entry
# here; the enum, the swarm file's checks, `zenswarm fault`'s flags and the docs' table follow.
MODULES = (
    kill,
    restart,
    freeze,
    radio_loss,
    radio_delay,
    radio_partition,
    mocap_dropout,
    mocap_noise,
    clock_stall,
)
FaultKind = StrEnum("FaultKind", [(m.RULE.kind.upper(), m.RULE.kind) for m in MODULES])
RULES: dict[FaultKind, Rule] = {FaultKind(m.RULE.kind): m.RULE for m in MODULES}

__all__ = [
    "RULES",
    "ConfigError",
    "Fault",
    "FaultKind",
    "LivePlan",
    "Plan",
    "parse",
    "record",
    "table",
]


def table() -> str:
    """The fault kinds as docs/swarm_file.md shows them (a test keeps the two the same)."""
    rows = ["| kind | its parameter | needs `robots` | what happens |", "|---|---|---|---|"]
    for kind, rule in RULES.items():
        param = f"`{rule.param.name}`, {rule.param.what}" if rule.param else "—"
        needs = "yes" if rule.needs_robots else "no"
        rows.append(f"| `{kind.value}` | {param} | {needs} | {rule.summary} |")
    return "\n".join(rows)


def record(fault: Fault) -> dict:
    """The JSON form of a fault, its parameter under its own name (as in the swarm file)."""
    doc = asdict(fault)
    doc["kind"] = fault.kind.value
    doc["robots"] = list(fault.robots)
    value = doc.pop("value")
    param = RULES[fault.kind].param
    if param is not None:
        doc[param.name] = int(value) if param.integer else value
    return doc


def parse(raw: list | tuple, n_robots: int) -> tuple[Fault, ...]:
    """The plan from its JSON/TOML form; one clear line naming the entry and field if wrong."""
    out = []
    for i, item in enumerate(raw):
        where = f"faults[{i}]"
        if not isinstance(item, dict):
            raise ConfigError(f"{where}: {item!r} is not a table")
        try:
            kind = FaultKind(item.get("kind"))
        except ValueError:
            kinds = ", ".join(k.value for k in FaultKind)
            raise ConfigError(f"{where}: kind must be one of {kinds}, got {item!r}") from None
        rule = RULES[kind]
        allowed = {"kind", "at_tick", "robots"} | ({rule.param.name} if rule.param else set())
        if not rule.event:
            allowed.add("until_tick")
        unknown = set(item) - allowed
        if unknown:
            raise ConfigError(f"{where}: {kind.value} takes no {', '.join(sorted(unknown))}")
        at, until = item.get("at_tick"), item.get("until_tick")
        if not _tick(at):
            raise ConfigError(f"{where}: at_tick {at!r} must be a tick number")
        if until is not None and (not _tick(until) or until <= at):
            raise ConfigError(f"{where}: until_tick {until!r} must be a tick after at_tick")
        robots = item.get("robots", [])
        if not isinstance(robots, list) or not all(
            isinstance(r, int) and not isinstance(r, bool) and 0 <= r < n_robots for r in robots
        ):
            raise ConfigError(f"{where}: robots {robots!r} must be ids in 0..{n_robots - 1}")
        if rule.needs_robots and not robots:
            raise ConfigError(f"{where}: {kind.value} needs robots")
        value = 0.0
        if rule.param is not None:
            v = item.get(rule.param.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not rule.param.check(v):
                raise ConfigError(f"{where}: {rule.param.name} {v!r} must be {rule.param.what}")
            value = float(v)
        out.append(Fault(kind, at, until, tuple(robots), value))
    return tuple(out)


def _tick(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


@dataclass
class Plan:
    """The faults of a run and what each process asks of them (each answer is its kind's
    module's)."""

    faults: tuple[Fault, ...] = ()
    # (faults, robots): the robots some fault an agent applies hits (None: every robot), for
    # agent_faulted, kept until the faults change (a LivePlan replaces its tuple then).
    _agent_hit: tuple = field(default=(None, None), init=False, repr=False, compare=False)

    def of(self, kind: FaultKind) -> list[Fault]:
        return [f for f in self.faults if f.kind == kind]

    # Agents
    def agent_faulted(self, robot: int) -> bool:
        """Whether any fault an agent applies itself (kill, restart, freeze) ever hits this
        robot. An agent asks `halts` and `silent` every tick; for a robot no such fault names,
        they answer with this lookup instead of a dozen Python calls in a cold process."""
        faults, robots = self._agent_hit
        now = self.faults  # once: a LivePlan may replace it meanwhile, on Zenoh's thread
        if faults is not now:
            mine = [f for f in now if RULES[f.kind].applied_by == "agent"]
            every = any(not f.robots for f in mine)
            robots = None if every else frozenset(r for f in mine for r in f.robots)
            self._agent_hit = (now, robots)
        return robots is None or robot in robots

    def killed(self, robot: int, tick: int) -> bool:
        return kill.killed(self.of(FaultKind.KILL), robot, tick)

    def rejoin_tick(self, robot: int, tick: int) -> int | None:
        return restart.rejoin_tick(self.of(FaultKind.RESTART), robot, tick)

    def halts(self, robot: int, tick: int) -> bool:
        """Does this robot's agent process end at tick (killed, or restarted)?"""
        if not self.agent_faulted(robot):
            return False
        return self.killed(robot, tick) or self.rejoin_tick(robot, tick) is not None

    def silent(self, robot: int, tick: int) -> bool:
        """A frozen agent: alive (its token stays) but it sends nothing."""
        if not self.agent_faulted(robot):
            return False
        return freeze.silent(self.of(FaultKind.FREEZE), robot, tick)

    def silenced(self, tick: int, n: int) -> frozenset[int]:
        """The robots 0..n−1 whose agents the plan has send nothing at tick (killed, between
        restarts, frozen, without a pose): a lockstep round does not wait for them. Decided by
        the plan and the tick alone, so a planned fault never leaves it to the wall clock
        whether a round waited for a robot."""
        out: set[int] = set()
        for f in self.faults:
            silences = RULES[f.kind].silences
            if silences is not None and silences(f, tick):
                out.update(f.robots or range(n))
        return frozenset(out)

    def taken_down(self) -> frozenset[int]:
        """The robots whose agent processes a planned fault ends (kill, restart): their
        liveliness tokens go by plan, not by a crash."""
        return frozenset(r for f in self.faults if RULES[f.kind].takes_down for r in f.robots)

    def restarts_by(self, robot: int, tick: int) -> int:
        """How many restarts of this robot have rejoined by tick (at or before it)."""
        return sum(
            f.hits(robot) and restart.rejoin_at(f) <= tick for f in self.of(FaultKind.RESTART)
        )

    def rejoining(self, tick: int) -> list[int]:
        """The robots whose restarted agents rejoin at tick."""
        return sorted(
            {
                r
                for f in self.of(FaultKind.RESTART)
                if restart.rejoin_at(f) == tick
                for r in f.robots
            }
        )

    # Radio
    def link_loss(self, tick: int, n: int, base: float) -> np.ndarray:
        return radio_loss.link_rates(self.of(FaultKind.RADIO_LOSS), tick, n, base)

    def delay_ticks(self, tick: int, base: int) -> int:
        return radio_delay.delay_ticks(self.of(FaultKind.RADIO_DELAY), tick, base)

    def cut_links(self, tick: int, n: int) -> np.ndarray | None:
        return radio_partition.cut_links(self.of(FaultKind.RADIO_PARTITION), tick, n)

    # Coordinator
    def mocap_at(self, tick: int, n: int, base: float) -> tuple[np.ndarray, np.ndarray]:
        """For robots 0..n−1 at tick: the position noise (N,) [m], at least base, and which
        poses are dropped (N,) bool."""
        noisy, lost = self.of(FaultKind.MOCAP_NOISE), self.of(FaultKind.MOCAP_DROPOUT)
        sigmas = np.array([mocap_noise.sigma_m(noisy, i, tick, base) for i in range(n)])
        dropped = np.array([mocap_dropout.dropped(lost, i, tick) for i in range(n)], dtype=bool)
        return sigmas.reshape(n), dropped.reshape(n)

    # Sim server
    def stall_s(self, tick: int) -> float:
        return clock_stall.stall_s(self.of(FaultKind.CLOCK_STALL), tick)

    def records(self) -> list[dict]:
        return [record(f) for f in self.faults]


class LivePlan(Plan):
    """A plan that grows while a swarm runs: `zenswarm fault` asks the sim server, which
    validates the fault, places it at the next tick and republishes the live list on
    `fault/active`; every process follows that key (`follow`)."""

    def __init__(self, faults: tuple[Fault, ...], n_robots: int) -> None:
        super().__init__(faults)
        self.base, self.n_robots = faults, n_robots
        self.live: list[dict] = []

    def add(self, request: dict, next_tick: int) -> dict:
        """Validate a request ({kind, robots?, for_ticks?, rate|ticks|noise_m|stall_s?}) and
        place it at next_tick; returns its record. Raises ConfigError naming the field."""
        if not isinstance(request, dict):
            raise ConfigError(f"fault: {request!r} is not a JSON object")
        item = {k: v for k, v in request.items() if k != "for_ticks"}
        item["at_tick"] = next_tick
        span = request.get("for_ticks")
        if span is not None:
            if not _tick(span) or span < 1:
                raise ConfigError(f"fault: for_ticks {span!r} must be a positive tick count")
            item["until_tick"] = next_tick + span
        (fault,) = parse([item], self.n_robots)
        self.set_live([*self.live, record(fault)])
        return record(fault)

    def set_live(self, records: list[dict]) -> None:
        items = [{k: v for k, v in r.items() if v is not None} for r in records]
        self.faults = self.base + parse(items, self.n_robots)
        self.live = records

    def follow(self, session, keys, signer=None) -> object:
        """Subscribe to the live list, then ask the sim server for the list as it is (a process
        that starts late must not miss a fault announced before it subscribed). The callbacks
        only replace the plan's tuple; the list only grows, so an older answer never replaces
        a newer one. With a swarm key only the sim server's signed lists count."""
        import contextlib
        import json

        from agent.messages import open_sealed

        def take(payload) -> None:
            body = open_sealed(bytes(payload.to_bytes()), signer)
            with contextlib.suppress(ValueError, ConfigError, TypeError, AttributeError):
                records = json.loads(body) if body is not None else None
                if isinstance(records, list) and len(records) >= len(self.live):
                    self.set_live(records)

        subscriber = session.declare_subscriber(keys.fault_active, lambda s: take(s.payload))
        session.get(
            keys.fault_active,
            lambda reply: reply.ok is not None and take(reply.ok.payload),
            timeout=10.0,
        )
        return subscriber
