"""What every fault kind shares: the taxonomy, one validated fault, and the rule a kind's module
declares (its parameter, whether it needs robots, whether it is an event, who applies it)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np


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


@dataclass(frozen=True)
class Param:
    """The one parameter a kind takes beyond its window and robots."""

    name: str
    check: Callable[[float], bool]
    what: str  # for the error line: "must be <what>"
    integer: bool = False  # a count (ticks): recorded as an int


@dataclass(frozen=True)
class Rule:
    kind: FaultKind
    applied_by: str  # the process that makes it happen
    needs_robots: bool = False
    param: Param | None = None
    event: bool = False  # happens once, at at_tick (until_tick only where the module says)
    # Whether a fault of this kind makes the robots it hits send nothing (no tx, no command) at
    # a tick: the lockstep rounds do not wait for them then (Plan.silenced).
    silences: Callable[[Fault, int], bool] | None = None
    takes_down: bool = False  # it ends the robot's agent process (its liveliness token goes)


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    at_tick: int
    until_tick: int | None = None
    robots: tuple[int, ...] = ()
    value: float = 0.0  # the kind's parameter, 0 where it has none

    def active(self, tick: int) -> bool:
        return self.at_tick <= tick and (self.until_tick is None or tick < self.until_tick)

    def hits(self, robot: int) -> bool:
        return not self.robots or robot in self.robots


def hitting(faults: Iterable[Fault], robot: int, tick: int) -> list[Fault]:
    """The faults active at tick that hit robot."""
    return [f for f in faults if f.active(tick) and f.hits(robot)]


def tick_rng(seed: int, tick: int) -> np.random.Generator:
    """The random draws of one tick (radio losses, mocap noise), from the run's seed and the
    tick alone: a process that skips a tick (truths that came in a burst while no robot was
    due) draws the same for the ticks after it, so a seeded run repeats."""
    return np.random.default_rng((seed, tick))
