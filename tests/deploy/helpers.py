"""Shared checks of the distributed-run tests."""

import numpy as np

from agent import policy as policy_mod
from sim.dynamics import point_mass
from sim.gnn import GNNController
from sim.spec import RunSpec


def deviation_from_in_process(spec: RunSpec, traj: np.ndarray) -> float:
    """The largest distance [m], over every tick, between a distributed run's trajectory
    (T + 1, N, D) and the in-process batched rollout of the same policy from the same start."""
    sc = spec.scenario
    gnn = GNNController(policy_mod.load(spec.policy, dim=sc.dim), sc)
    pos0 = spec.initial_positions()[None].copy()
    state = point_mass.State(pos0, np.zeros_like(pos0))
    worst = 0.0
    for t in range(len(traj) - 1):
        worst = max(worst, float(np.abs(state.pos[0] - traj[t]).max()))
        state = point_mass.step(state, gnn(state.pos, state.vel), point_mass.Params(), sc.dt_s)
    return max(worst, float(np.abs(state.pos[0] - traj[-1]).max()))
