"""radio_partition: cuts every link across the two sides while it lasts, none within a side."""

from tests.sim.faults.helpers import plan


def test_a_partition_cuts_across_and_heals():
    p = plan({"kind": "radio_partition", "at_tick": 10, "until_tick": 20, "robots": [0, 1, 2]})
    cut = p.cut_links(15, 6)
    assert cut[0, 3] and cut[3, 0] and not cut[0, 1] and not cut[3, 4]
    assert cut.sum() == 2 * 3 * 3
    assert p.cut_links(9, 6) is None and p.cut_links(20, 6) is None  # before, and healed


def test_two_partitions_cut_the_union_of_their_links():
    p = plan(
        {"kind": "radio_partition", "at_tick": 0, "robots": [0]},
        {"kind": "radio_partition", "at_tick": 0, "robots": [5]},
    )
    cut = p.cut_links(0, 6)
    assert cut[0, 1] and cut[5, 1] and cut[0, 5] and not cut[1, 2]
