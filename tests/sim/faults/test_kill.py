"""kill: an event; a killed agent stays dead."""

from tests.sim.faults.helpers import plan


def test_a_kill_takes_its_robots_from_its_tick_on():
    p = plan({"kind": "kill", "at_tick": 4, "robots": [1, 3]})
    assert [p.killed(1, t) for t in (0, 3, 4, 5, 10**6)] == [False, False, True, True, True]
    assert p.killed(3, 4) and not p.killed(0, 4)
    assert p.halts(1, 4) and not p.halts(1, 3)
    assert p.rejoin_tick(1, 4) is None  # no coming back
