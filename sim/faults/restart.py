"""restart: an agent process crashes at at_tick and a new one starts for the same robot; it
rejoins at until_tick (default at_tick + 1) with empty aggregation blocks, as a rebooted onboard
computer would: it reads its pose, relays from scratch and carries on.

Applied by the agent (it exits at the tick, telling its fork server when to rejoin) and the
fork server (it forks the new process).
"""

from __future__ import annotations

from collections.abc import Iterable

from sim.faults.base import Fault, Rule

EXIT_CODE = 75  # a process that ended for a restart; a new one follows


def rejoin_at(f: Fault) -> int:
    """The tick a restart's new process rejoins at: until_tick, defaulting to at_tick + 1."""
    return f.until_tick if f.until_tick is not None else f.at_tick + 1


def down(f: Fault, tick: int) -> bool:
    """Whether the robots of a restart are down at tick: its window [at_tick, rejoin_at)."""
    return f.at_tick <= tick < rejoin_at(f)


RULE = Rule(
    "restart",
    applied_by="agent",
    needs_robots=True,
    silences=down,
    takes_down=True,
    summary="the agents' processes exit at `at_tick`; new ones rejoin at `until_tick` (default the"
    " next tick) with their blocks rebuilt from empty, as a rebooted onboard computer would",
)


def rejoin_tick(faults: Iterable[Fault], robot: int, tick: int) -> int | None:
    """The tick a restarted agent rejoins at, if a restart of this robot is due at tick: its
    window [at_tick, rejoin_at) holds tick."""
    due = [rejoin_at(f) for f in faults if f.hits(robot) and down(f, tick)]
    return max(due) if due else None
