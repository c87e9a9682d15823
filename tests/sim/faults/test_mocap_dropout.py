"""mocap_dropout: its robots (all, if none are named) get no pose inside its window."""

from tests.sim.faults.helpers import plan


def dropped(p, tick: int, n: int = 6) -> list[int]:
    return [i for i, lost in enumerate(p.mocap_at(tick, n, 0.0)[1]) if lost]


def test_a_dropout_without_robots_hits_all_to_the_end():
    p = plan({"kind": "mocap_dropout", "at_tick": 2})
    assert dropped(p, 100) == dropped(p, 2) == list(range(6)) and dropped(p, 1) == []


def test_a_dropout_of_one_robot_leaves_the_others():
    p = plan({"kind": "mocap_dropout", "at_tick": 2, "until_tick": 4, "robots": [3]})
    assert [dropped(p, t) for t in (1, 2, 3, 4)] == [[], [3], [3], []]
