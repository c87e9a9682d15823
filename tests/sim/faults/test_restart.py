"""restart: down for [at_tick, until_tick), back at until_tick (default: the next tick)."""

from tests.sim.faults.helpers import plan


def test_a_restart_names_the_tick_to_rejoin_at():
    p = plan({"kind": "restart", "at_tick": 10, "until_tick": 15, "robots": [2]})
    assert p.rejoin_tick(2, 9) is None
    assert p.rejoin_tick(2, 10) == 15 and p.rejoin_tick(2, 14) == 15  # learnt late: still 15
    assert p.rejoin_tick(2, 15) is None  # the new process is not taken down again
    assert p.rejoin_tick(1, 10) is None and not p.killed(2, 12)
    assert p.halts(2, 10) and not p.halts(2, 15)


def test_without_until_tick_it_rejoins_at_the_next_tick():
    p = plan({"kind": "restart", "at_tick": 10, "robots": [2]})
    assert p.rejoin_tick(2, 10) == 11 and p.rejoin_tick(2, 11) is None


def test_two_restarts_of_one_robot_are_two_outages():
    p = plan(
        {"kind": "restart", "at_tick": 10, "until_tick": 12, "robots": [2]},
        {"kind": "restart", "at_tick": 30, "until_tick": 40, "robots": [2]},
    )
    assert [p.rejoin_tick(2, t) for t in (10, 12, 29, 30, 40)] == [12, None, None, 40, None]
