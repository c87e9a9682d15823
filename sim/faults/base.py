"""What every fault kind shares: one validated fault, and the rule a kind's module declares (its
parameter and its validation, whether it needs robots, whether it is an event, which process
applies it, what it does). The kinds themselves are the modules of sim.faults."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Param:
    """The one parameter a kind takes beyond its window and robots."""

    name: str  # its key in a swarm file's [[faults]] table; `zenswarm fault --<name>`
    check: Callable[[float], bool]
    what: str  # its range, for the error line ("must be <what>") and the docs
    integer: bool = False  # a count (ticks): recorded as an int
    help: str = ""  # what it is, for `zenswarm fault --help`


@dataclass(frozen=True)
class Rule:
    kind: str  # its name in a swarm file and on the command line: its module's name
    applied_by: str  # the process that makes it happen
    needs_robots: bool = False
    param: Param | None = None
    event: bool = False  # happens once, at at_tick (until_tick only where the module says)
    # Whether a fault of this kind makes the robots it hits send nothing (no tx, no command) at
    # a tick: the lockstep rounds do not wait for them then (Plan.silenced).
    silences: Callable[[Fault, int], bool] | None = None
    takes_down: bool = False  # it ends the robot's agent process (its liveliness token goes)
    summary: str = ""  # what happens, one sentence: docs/swarm_file.md's table (a test checks)


@dataclass(frozen=True)
class Fault:
    kind: str  # a sim.faults.FaultKind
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
