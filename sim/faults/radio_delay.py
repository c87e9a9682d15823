"""radio_delay: every delivery arrives `ticks` ticks late: the bundle of tick t carries the tx
of tick t − ticks (range still judged at t, when it arrives). A radio with a long queue.

Applied by the radio, in both clocks: in realtime, `ticks` periods (each tx is held that long
before a bundle carries it, as with the run's delay_ms).
"""

from __future__ import annotations

from collections.abc import Iterable

from sim.faults.base import Fault, Param, Rule

MAX_TICKS = 16  # the radio keeps this many ticks of tx
RULE = Rule(
    "radio_delay",
    applied_by="radio",
    param=Param(
        "ticks",
        lambda v: isinstance(v, int) and 0 <= v <= MAX_TICKS,
        f"0..{MAX_TICKS}",
        integer=True,
        help="the delay [ticks]",
    ),
    summary="the radio holds each tx this many ticks more (past `radio.max_peer_age_ticks` the"
    " agents drop it as too old)",
)


def delay_ticks(faults: Iterable[Fault], tick: int, base: int) -> int:
    return max([base, *(int(f.value) for f in faults if f.active(tick))])
