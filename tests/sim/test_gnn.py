"""The batched observer (fused relay, reused buffers) against the reference functions."""

import numpy as np
import pytest

from agent import features as feat
from sim.gnn import BatchObserver
from sim.scenario import Scenario, draw_initial_positions


@pytest.mark.parametrize("exchange", ["sum", "mean"])
@pytest.mark.parametrize("group_relay", [False, True])
def test_observer_equals_the_reference_blocks_step_after_step(exchange, group_relay):
    sc = Scenario(15, 3, radius_m=5.0)  # a sparse, changing graph
    rng = np.random.default_rng(3)
    pos = draw_initial_positions(sc, 4, seed=5)
    goal = rng.uniform(-1, 1, size=(4, 2))
    observe = BatchObserver(sc, 3, exchange, group_relay, goal)
    blocks = np.zeros((4, 15, 4, feat.n_features(2)))
    gblocks = np.zeros((4, 15, 4, 3, 3))
    groups = np.broadcast_to(sc.groups, (4, 15))
    for _ in range(6):
        vel = rng.normal(size=pos.shape)
        got = observe(pos, vel).copy()
        x, adj = feat.batch_features(pos, vel, sc.d_matrix, sc.radius_m, goal)
        blocks = feat.batch_blocks(x, adj, blocks, exchange)
        want = blocks.reshape(4, 15, -1)
        if group_relay:
            gblocks = feat.batch_group_blocks(pos, sc.groups, 3, adj, gblocks)
            want = np.concatenate([want, feat.group_inputs(gblocks, pos, groups)], axis=-1)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        pos = pos + 0.3 * rng.normal(size=pos.shape)


def test_a_new_batch_shape_starts_from_empty_blocks():
    sc = Scenario(10, 2)
    observe = BatchObserver(sc, 3, "mean", True)
    for _ in range(3):
        observe(draw_initial_positions(sc, 2, seed=1), np.zeros((2, 10, 2)))
    assert np.abs(observe.blocks[:, :, 1:]).max() > 0
    observe(draw_initial_positions(sc, 3, seed=1), np.zeros((3, 10, 2)))
    assert observe.blocks.shape == (3, 10, 4, feat.n_features(2))
    assert not observe.blocks[:, :, 1:].any() and not observe.group_blocks[:, :, 1:].any()


def test_float32_gives_the_float64_commands_to_single_precision():
    from agent import policy as policy_mod
    from sim.gnn import GNNController

    pol = policy_mod.load(policy_mod.shipped_path(2), dim=2)
    sc = Scenario(40, 4)
    pos = draw_initial_positions(sc, 3, seed=2)
    vel = np.random.default_rng(0).normal(scale=0.2, size=pos.shape)
    ref, fast = GNNController(pol, sc), GNNController(pol, sc, precision="float32")
    for _ in range(4):  # the relayed blocks too, over a few steps
        want, got = ref(pos, vel), fast(pos, vel)
        assert got.dtype == np.float64 and got.shape == want.shape
        np.testing.assert_allclose(got, want, atol=5e-3)
        assert np.abs(got - want).max() > 0  # it really ran in single precision
        pos = pos + 0.05 * vel


def test_an_unknown_precision_is_refused_by_name():
    with pytest.raises(ValueError, match="precision must be one of float64, float32, got 'half'"):
        BatchObserver(Scenario(10, 2), 3, "mean", True, precision="half")
