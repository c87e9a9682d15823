"""Batched rollouts: reproducibility, metric sampling and steps-to-success."""

import numpy as np

from sim import controllers
from sim.rollout import rollout
from sim.scenario import Scenario, draw_initial_positions


def run(seed: int, steps: int = 200):
    scenario = Scenario(20, 4)
    pos0 = draw_initial_positions(scenario, 3, seed=seed)
    return rollout(scenario, lambda p, v: controllers.expert(p, v, scenario), pos0, steps, every=7)


def test_same_seed_same_result():
    a, b = run(5), run(5)
    np.testing.assert_array_equal(a.final_pos, b.final_pos)
    for k in a.metrics:
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k])
    assert not np.array_equal(a.final_pos, run(6).final_pos)


def test_metrics_are_sampled_every_k_steps_and_at_the_end():
    r = run(0, steps=50)
    np.testing.assert_array_equal(r.steps, [0, 7, 14, 21, 28, 35, 42, 49, 50])
    assert r.metrics["components"].shape == (9, 3)
    assert r.frames.shape == (9, 20, 2)


def test_steps_to_success_is_the_first_step_success_holds_from():
    r = run(0, steps=10)
    r.steps = np.array([0, 10, 20, 30, 40])
    r.metrics["success"] = np.array(
        [[0, 0, 1, 1], [1, 0, 1, 0], [0, 1, 1, 0], [1, 1, 1, 1], [1, 1, 1, 0]], dtype=bool
    )
    np.testing.assert_array_equal(r.steps_to_success(), [30, 20, 0, -1])
