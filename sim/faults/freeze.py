"""freeze: an agent stays alive (its liveliness token stands, so lockstep waits for it until
the round's deadline) but says nothing: no tx, no command, no watchdog brake. A hung control
loop on a robot whose network stack still answers. Its robot brakes (stale command); its peers
drop it by message age.

Applied by the agent, in the lockstep and the realtime loop alike.
"""

from __future__ import annotations

from collections.abc import Iterable

from sim.faults.base import Fault, Rule, hitting

RULE = Rule(
    "freeze",
    applied_by="agent",
    needs_robots=True,
    silences=lambda f, tick: f.active(tick),
    summary="the agents stay alive but send nothing in the window",
)


def silent(faults: Iterable[Fault], robot: int, tick: int) -> bool:
    return bool(hitting(faults, robot, tick))
