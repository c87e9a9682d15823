"""mocap_dropout: its robots (all, if none are named) get no pose inside its window."""

from tests.sim.faults.helpers import plan


def test_a_dropout_without_robots_hits_all_to_the_end():
    p = plan({"kind": "mocap_dropout", "at_tick": 2})
    assert p.mocap_dropped(0, 100) and p.mocap_dropped(5, 2) and not p.mocap_dropped(5, 1)


def test_a_dropout_of_one_robot_leaves_the_others():
    p = plan({"kind": "mocap_dropout", "at_tick": 2, "until_tick": 4, "robots": [3]})
    assert [p.mocap_dropped(3, t) for t in (1, 2, 3, 4)] == [False, True, True, False]
    assert not p.mocap_dropped(2, 3)
