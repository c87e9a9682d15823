"""kill: an agent process crashes at at_tick (no clean shutdown, no stop command). Its robot's
commands go stale and the robot brakes to a standstill, as a real robot's firmware watchdog
makes it (the sim server models that); the others carry on with whoever they still hear.

Applied by the agent's own process, which checks every tick and exits hard (the fork server
sees the exit); its Zenoh session dies with it and the router withdraws its liveliness token.
"""

from __future__ import annotations

from collections.abc import Iterable

from sim.faults.base import Fault, Rule


def dead(f: Fault, tick: int) -> bool:
    """Whether the robots of a kill are dead at tick: from at_tick on, for good."""
    return f.at_tick <= tick


RULE = Rule(
    "kill",
    applied_by="agent",
    needs_robots=True,
    event=True,
    silences=dead,
    takes_down=True,
    summary="the agents' processes exit at `at_tick` (an event: no `until_tick`); the sim server"
    " brakes their robots",
)
EXIT_CODE = 9  # what a killed agent's process exits with


def killed(faults: Iterable[Fault], robot: int, tick: int) -> bool:
    """Has a kill fault hit this robot at or before tick (a killed agent stays dead)?"""
    return any(dead(f, tick) and f.hits(robot) for f in faults)
