"""clock_stall: an event at its tick; stalls at one tick add up."""

from tests.sim.faults.helpers import plan


def test_a_stall_happens_at_its_tick_only():
    p = plan(
        {"kind": "clock_stall", "at_tick": 7, "stall_s": 0.5},
        {"kind": "clock_stall", "at_tick": 7, "stall_s": 0.25},
    )
    assert p.stall_s(7) == 0.75 and p.stall_s(8) == 0.0 and p.stall_s(6) == 0.0
