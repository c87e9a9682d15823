"""mocap_dropout: no pose for the robots listed (all, if none are) while it lasts: an occluded
marker set, or the mocap system down. The agent's watchdog brakes within its stale age (3
control periods by default) and the robot resumes when poses return.

Applied by the coordinator.
"""

from __future__ import annotations

from collections.abc import Iterable

from sim.faults.base import Fault, Rule, hitting

# Without its pose an agent sends nothing for the tick.
RULE = Rule(
    "mocap_dropout",
    applied_by="coordinator",
    silences=lambda f, tick: f.active(tick),
    summary="the coordinator publishes no pose of these robots: their watchdog brakes them to a"
    " standstill",
)


def dropped(faults: Iterable[Fault], robot: int, tick: int) -> bool:
    return bool(hitting(faults, robot, tick))
