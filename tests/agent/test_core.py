"""AgentCore: N independent robot controllers reproduce the batched in-process GNN."""

import numpy as np
import pytest

from agent import policy as policy_mod
from agent.core import AgentCore, Peer
from sim.dynamics import point_mass
from sim.gnn import GNNController
from sim.scenario import Scenario, draw_initial_positions


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("dim", [2, 3])
def test_independent_agents_reproduce_the_batched_rollout(dim, compiled):
    pol = policy_mod.load(policy_mod.shipped_path(dim), dim=dim)
    sc = Scenario(12, 3, dim=dim)
    pos0 = draw_initial_positions(sc, 1, seed=11)
    batch = GNNController(pol, sc)
    agents = [
        AgentCore(
            i, int(g), sc.n_groups, pol, sc.d_same_m, sc.d_diff_m, sc.radius_m, compiled=compiled
        )
        for i, g in enumerate(sc.groups)
    ]
    params = point_mass.Params(sc.a_max)
    a = point_mass.State(pos0.copy(), np.zeros_like(pos0))  # batched
    b = point_mass.State(pos0.copy(), np.zeros_like(pos0))  # one controller per robot
    worst = 0.0
    for _ in range(300):
        u_batch = batch(a.pos, a.vel)
        outgoing = [ag.outgoing() for ag in agents]  # every tx of tick t, then every step
        peers = [
            Peer(j, agents[j].group, b.pos[0, j], b.vel[0, j], *outgoing[j]) for j in range(12)
        ]
        u_agents = np.stack(
            [ag.step(b.pos[0, i], b.vel[0, i], peers) for i, ag in enumerate(agents)]
        )[None]
        a = point_mass.step(a, u_batch, params, sc.dt_s)
        b = point_mass.step(b, u_agents, params, sc.dt_s)
        worst = max(worst, float(np.abs(a.pos - b.pos).max()))
    assert worst < 1e-6


def test_a_reset_agent_rebuilds_its_blocks_from_empty():
    pol = policy_mod.load(policy_mod.shipped_path(2), dim=2)
    ag = AgentCore(0, 0, 5, pol, 5.0, 10.0, 12.0)
    peer = Peer(1, 1, np.array([3.0, 0.0]), np.zeros(2), np.ones((3, 14)), np.ones((3, 5, 3)))
    ag.step(np.zeros(2), np.zeros(2), [peer])
    assert np.abs(ag.outgoing()[0]).sum() > 0
    ag.reset()
    blocks, group_blocks = ag.outgoing()
    assert not blocks.any() and not group_blocks.any()


def test_agents_of_one_policy_step_on_its_own_weights_not_copies():
    """An agent forked from the fork server reads the weights the server loaded: the pages of
    one copy for the whole swarm, not a copy per agent in the caches of two cores."""
    pol = policy_mod.load(policy_mod.shipped_path(2), dim=2)
    a, b = (AgentCore(i, 0, 5, pol, 5.0, 10.0, 12.0) for i in range(2))
    for wa, wb in zip(a._weights[:4], b._weights[:4], strict=True):
        assert wa.flags.c_contiguous and np.shares_memory(wa, wb)
    assert np.shares_memory(a._weights[0], pol._w_in)
