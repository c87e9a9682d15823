"""radio_loss: the worst rate of the base setting and the active faults, per link; a seeded
draw drops about that share of the links."""

import numpy as np

from sim.faults import radio_loss
from tests.sim.faults.helpers import plan


def test_the_rate_is_the_worst_of_base_and_faults():
    p = plan({"kind": "radio_loss", "at_tick": 10, "until_tick": 20, "rate": 0.5})
    assert np.all(p.link_loss(5, 4, 0.1) == 0.1)
    assert np.all(p.link_loss(15, 4, 0.1) == 0.5)
    assert np.all(p.link_loss(15, 4, 0.7) == 0.7)
    assert np.all(p.link_loss(20, 4, 0.0) == 0.0)


def test_a_loss_on_some_robots_hits_their_links_only():
    rates = plan({"kind": "radio_loss", "at_tick": 0, "rate": 0.4, "robots": [1]}).link_loss(
        0, 3, 0
    )
    assert rates[1].tolist() == [0.4] * 3 and rates[:, 1].tolist() == [0.4] * 3
    assert rates[0, 2] == 0 and rates[2, 0] == 0


def test_drop_loses_the_share_asked_and_repeats_with_its_seed():
    heard = np.ones((200, 200), dtype=bool)
    rates = np.full((200, 200), 0.3)
    kept = radio_loss.drop(heard, rates, np.random.default_rng(5))
    assert abs(1 - kept.mean() - 0.3) < 0.01
    assert np.array_equal(kept, radio_loss.drop(heard, rates, np.random.default_rng(5)))
    assert not (radio_loss.drop(~heard, rates, np.random.default_rng(5))).any()  # never adds
