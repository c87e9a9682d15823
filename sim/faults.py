"""Faults of a run: one small taxonomy, a plan parsed from the swarm file or run spec, and the
questions each process asks of it at a tick (DESIGN.md "Faults").

    [[faults]]  kind = "kill",            at_tick = 300, robots = [3, 7]
    [[faults]]  kind = "restart",         at_tick = 200, until_tick = 260, robots = [4]
    [[faults]]  kind = "freeze",          at_tick = 200, until_tick = 300, robots = [5]
    [[faults]]  kind = "radio_loss",      at_tick = 0, rate = 0.3
    [[faults]]  kind = "radio_delay",     at_tick = 0, ticks = 2
    [[faults]]  kind = "radio_partition", at_tick = 100, until_tick = 300, robots = [0, 1, 2]
    [[faults]]  kind = "mocap_dropout",   at_tick = 100, until_tick = 150, robots = [2]
    [[faults]]  kind = "mocap_noise",     at_tick = 0, noise_m = 0.01
    [[faults]]  kind = "clock_stall",     at_tick = 150, stall_s = 1.0

Who applies what: the agents' fork server kills, restarts (a new process for the robot, which
rebuilds its blocks from empty) and freezes (alive but silent) agents; the radio drops, delays
and partitions deliveries; the coordinator drops and perturbs poses; the sim server stalls its
clock. A window is [at_tick, until_tick); without until_tick a fault lasts to the end (kill and
clock_stall are events). Robots left out of a radio or mocap fault mean all robots.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import StrEnum

import numpy as np

from agent.errors import ConfigError


class FaultKind(StrEnum):
    KILL = "kill"
    RESTART = "restart"
    FREEZE = "freeze"
    RADIO_LOSS = "radio_loss"
    RADIO_DELAY = "radio_delay"
    RADIO_PARTITION = "radio_partition"
    MOCAP_DROPOUT = "mocap_dropout"
    MOCAP_NOISE = "mocap_noise"
    CLOCK_STALL = "clock_stall"


# The parameter each kind takes beyond the window and robots, with its check.
PARAMS = {
    FaultKind.RADIO_LOSS: ("rate", lambda v: 0.0 <= v < 1.0, "a rate in [0, 1)"),
    FaultKind.RADIO_DELAY: ("ticks", lambda v: isinstance(v, int) and 0 <= v <= 16, "0..16"),
    FaultKind.MOCAP_NOISE: ("noise_m", lambda v: 0.0 <= v <= 10.0, "in [0, 10] m"),
    FaultKind.CLOCK_STALL: ("stall_s", lambda v: 0.0 < v <= 60.0, "in (0, 60] s"),
}
NEEDS_ROBOTS = {FaultKind.KILL, FaultKind.RESTART, FaultKind.FREEZE, FaultKind.RADIO_PARTITION}


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    at_tick: int
    until_tick: int | None = None
    robots: tuple[int, ...] = ()
    value: float = 0.0  # the kind's parameter (PARAMS), 0 where it has none

    def active(self, tick: int) -> bool:
        return self.at_tick <= tick and (self.until_tick is None or tick < self.until_tick)

    def hits(self, robot: int) -> bool:
        return not self.robots or robot in self.robots

    def record(self) -> dict:
        doc = asdict(self)
        doc["kind"] = self.kind.value
        doc["robots"] = list(self.robots)
        if self.kind in PARAMS:
            doc[PARAMS[self.kind][0]] = doc.pop("value")
        else:
            doc.pop("value")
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
        allowed = {"kind", "at_tick", "until_tick", "robots"} | (
            {PARAMS[kind][0]} if kind in PARAMS else set()
        )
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
        if kind in NEEDS_ROBOTS and not robots:
            raise ConfigError(f"{where}: {kind.value} needs robots")
        value = 0.0
        if kind in PARAMS:
            name, ok, what = PARAMS[kind]
            v = item.get(name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not ok(v):
                raise ConfigError(f"{where}: {name} {v!r} must be {what}")
            value = float(v)
        out.append(Fault(kind, at, until, tuple(robots), value))
    return tuple(out)


def _tick(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


@dataclass
class Plan:
    """The faults of a run and what each process asks of them."""

    faults: tuple[Fault, ...] = ()
    _rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def of(self, *kinds: FaultKind) -> list[Fault]:
        return [f for f in self.faults if f.kind in kinds]

    # Agents (the fork server)
    def kill_tick(self, robot: int) -> int | None:
        ticks = [f.at_tick for f in self.of(FaultKind.KILL) if f.hits(robot)]
        return min(ticks) if ticks else None

    def restarts(self, robot: int) -> list[Fault]:
        return sorted(
            (f for f in self.of(FaultKind.RESTART) if f.hits(robot)), key=lambda f: f.at_tick
        )

    def silent(self, robot: int, tick: int) -> bool:
        """A frozen agent: alive (its token stays) but it sends nothing."""
        return any(f.active(tick) and f.hits(robot) for f in self.of(FaultKind.FREEZE))

    # Radio
    def loss_rate(self, tick: int, base: float) -> float:
        rates = [f.value for f in self.of(FaultKind.RADIO_LOSS) if f.active(tick)]
        return max([base, *rates])

    def delay_ticks(self, tick: int, base: int) -> int:
        delays = [int(f.value) for f in self.of(FaultKind.RADIO_DELAY) if f.active(tick)]
        return max([base, *delays])

    def cut_links(self, tick: int, n: int) -> np.ndarray | None:
        """(n, n) True where a partition cuts the link i <-> j at this tick, or None."""
        cut = None
        for f in self.of(FaultKind.RADIO_PARTITION):
            if f.active(tick):
                side = np.zeros(n, dtype=bool)
                side[list(f.robots)] = True
                links = side[:, None] != side[None, :]
                cut = links if cut is None else cut | links
        return cut

    # Coordinator
    def mocap_dropped(self, robot: int, tick: int) -> bool:
        return any(f.active(tick) and f.hits(robot) for f in self.of(FaultKind.MOCAP_DROPOUT))

    def mocap_noise_m(self, robot: int, tick: int, base: float) -> float:
        extra = [
            f.value for f in self.of(FaultKind.MOCAP_NOISE) if f.active(tick) and f.hits(robot)
        ]
        return max([base, *extra])

    # Sim server
    def stall_s(self, tick: int) -> float:
        return sum(f.value for f in self.of(FaultKind.CLOCK_STALL) if f.at_tick == tick)

    def records(self) -> list[dict]:
        return [f.record() for f in self.faults]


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
        if item.get("kind") in (FaultKind.RESTART, FaultKind.KILL):
            raise ConfigError(f"fault: {item['kind']} is plan-only for now (the fork server)")
        (fault,) = parse([item], self.n_robots)
        self.set_live([*self.live, fault.record()])
        return fault.record()

    def set_live(self, records: list[dict]) -> None:
        items = [{k: v for k, v in r.items() if v is not None} for r in records]
        self.live = records
        self.faults = self.base + parse(items, self.n_robots)

    def follow(self, session, keys, signer=None) -> object:
        """Subscribe to the live list (a callback that only replaces the plan's tuple). With a
        swarm key only the sim server's signed lists count."""
        import contextlib
        import json

        from agent.messages import open_sealed

        def on_sample(sample) -> None:
            body = open_sealed(bytes(sample.payload.to_bytes()), signer)
            with contextlib.suppress(ValueError, ConfigError, TypeError, AttributeError):
                if body is not None:
                    self.set_live(json.loads(body))

        return session.declare_subscriber(keys.fault_active, on_sample)
