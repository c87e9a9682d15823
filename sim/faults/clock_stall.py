"""clock_stall: the sim server pauses `stall_s` seconds before tick at_tick, as a loaded
simulator or a paused mocap feed does. Lockstep agents wait (their watchdog counts wall time,
so a stall longer than the stale age brakes them); in realtime the schedule slips.

Applied by the sim server.
"""

from __future__ import annotations

from collections.abc import Iterable

from sim.faults.base import Fault, Param, Rule

RULE = Rule(
    "clock_stall",
    applied_by="sim-server",
    param=Param("stall_s", lambda v: 0.0 < v <= 60.0, "in (0, 60] s", help="how long [s]"),
    event=True,
    summary="the sim server pauses this long before tick `at_tick` (an event), as a loaded"
    " simulator or a paused mocap feed does",
)


def stall_s(faults: Iterable[Fault], tick: int) -> float:
    return sum(f.value for f in faults if f.at_tick == tick)
