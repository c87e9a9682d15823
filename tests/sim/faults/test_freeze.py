"""freeze: silent inside its window only, for its robots only."""

from tests.sim.faults.helpers import plan


def test_a_freeze_silences_its_robots_inside_its_window():
    p = plan({"kind": "freeze", "at_tick": 5, "until_tick": 9, "robots": [3]})
    assert [p.silent(3, t) for t in (4, 5, 8, 9)] == [False, True, True, False]
    assert not p.silent(2, 6)
    assert not p.halts(3, 6)  # frozen is not dead: the process stays
