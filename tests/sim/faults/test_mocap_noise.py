"""mocap_noise: the larger of base and fault noise; the perturbation has that spread and
leaves noiseless robots exact."""

import numpy as np

from sim.faults import mocap_noise
from tests.sim.faults.helpers import plan


def test_noise_is_a_window_on_its_robots():
    p = plan({"kind": "mocap_noise", "at_tick": 3, "until_tick": 5, "noise_m": 0.2, "robots": [1]})
    assert p.mocap_at(4, 3, 0.01)[0].tolist() == [0.01, 0.2, 0.01]
    assert p.mocap_at(5, 3, 0.0)[0].tolist() == [0.0, 0.0, 0.0]
    assert not p.mocap_at(4, 3, 0.01)[1].any()  # noise drops no pose


def test_perturb_has_the_spread_asked_and_spares_the_others():
    pos = np.zeros((2, 2))
    rng = np.random.default_rng(1)
    draws = np.stack([mocap_noise.perturb(pos, np.array([0.0, 0.3]), rng) for _ in range(4000)])
    assert np.all(draws[:, 0] == 0.0)
    assert abs(draws[:, 1].std() - 0.3) < 0.02
