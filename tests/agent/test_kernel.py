"""The compiled agent step (agent.kernel) gives the numpy reference's blocks and commands."""

import dataclasses

import numpy as np
import pytest

from agent import policy as policy_mod
from agent.core import AgentCore
from agent.messages import TxBatch


def _pair(pol, n_groups, goal=None):
    args = (3, 1, n_groups, pol, 5.0, 10.0, 12.0, goal)
    return AgentCore(*args, compiled=True), AgentCore(*args, compiled=False)


def _peers(rng, m, dim, k, f, n_groups, relay=True, own_id=3):
    ids = rng.permutation(200)[:m]
    if m:
        ids[0] = own_id  # the robot's own tx, which must be ignored
    return TxBatch(
        ids,
        rng.integers(0, n_groups, m),
        rng.uniform(-14, 14, (m, dim)),  # some beyond R = 12, some within
        rng.normal(size=(m, dim)),
        rng.normal(size=(m, k, f)),
        rng.normal(size=(m, k, n_groups, dim + 1)) if relay else None,
    )


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("m", [0, 1, 7, 60])
def test_the_compiled_step_equals_the_numpy_step(dim, m):
    pol = policy_mod.load(policy_mod.shipped_path(dim), dim=dim)
    mf = pol.manifest
    rng = np.random.default_rng(dim * 100 + m)
    fast, ref = _pair(pol, 4)
    for _ in range(5):  # several ticks: the blocks of one feed the next
        peers = _peers(rng, m, dim, mf.exchanges, mf.n_features, 4)
        pos, vel = rng.uniform(-3, 3, dim), rng.normal(size=dim)
        assert np.allclose(fast.outgoing()[0], ref.outgoing()[0], atol=1e-12)
        u_fast, u_ref = fast.step(pos, vel, peers), ref.step(pos, vel, peers)
        np.testing.assert_allclose(u_fast, u_ref, atol=1e-12)
        np.testing.assert_allclose(fast.blocks, ref.blocks, atol=1e-12)
        np.testing.assert_allclose(fast.group_blocks, ref.group_blocks, atol=1e-12)
    if m > 1:  # beside its own tx there were peers: the relays really carried something
        assert np.abs(fast.blocks[1:]).sum() > 0


@pytest.mark.parametrize("exchange", ["sum", "mean"])
def test_goal_exchange_mode_and_no_group_relay_agree_too(exchange):
    pol = policy_mod.load(policy_mod.shipped_path(2), dim=2)
    mf = dataclasses.replace(pol.manifest, exchange=exchange, group_relay=False)
    n_in = (mf.exchanges + 1) * mf.n_features
    # A policy without the group relay: the first n_in inputs of the shipped one.
    plain = dataclasses.replace(
        pol,
        manifest=mf,
        in_scale=pol.in_scale[:n_in],
        w1=pol.w1[:, :n_in],
        w_lin=pol.w_lin[:, :n_in],
    )
    rng = np.random.default_rng(7)
    for goal in (np.array([2.0, -1.0]), np.array([40.0, 0.0])):  # seen, and beyond R
        fast, ref = _pair(plain, 4, goal=goal)
        for _ in range(3):
            peers = _peers(rng, 9, 2, mf.exchanges, mf.n_features, 4, relay=False)
            pos, vel = rng.uniform(-3, 3, 2), rng.normal(size=2)
            np.testing.assert_allclose(fast.step(pos, vel, peers), ref.step(pos, vel, peers))
            np.testing.assert_allclose(fast.blocks, ref.blocks, atol=1e-12)
        assert fast.group_blocks is None and ref.group_blocks is None
