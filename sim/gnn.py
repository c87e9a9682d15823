"""The learned controller in batched in-process rollouts, with the decentralized information
structure: each robot sees only neighbours within R, and multi-hop blocks arrive one hop per step.
"""

from __future__ import annotations

import numpy as np

from agent.features import batch_blocks, batch_features
from agent.policy import Policy
from sim.scenario import Scenario


class GNNController:
    """A stateful step controller: keeps every robot's aggregation blocks z(t−1) between calls."""

    def __init__(self, policy: Policy, scenario: Scenario, goal: np.ndarray | None = None):
        self.policy = policy
        self.scenario = scenario
        self.goal = goal if goal is not None else scenario.goal
        self.blocks: np.ndarray | None = None  # (B, N, K+1, F)

    def reset(self) -> None:
        self.blocks = None

    def __call__(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        sc = self.scenario
        x, adjacency = batch_features(pos, vel, sc.d_matrix, sc.radius_m, self.goal)
        if self.blocks is None:  # blocks before t = 0 are zero
            k1 = self.policy.manifest.exchanges + 1
            self.blocks = np.zeros(x.shape[:2] + (k1, x.shape[2]))
        self.blocks = batch_blocks(x, adjacency, self.blocks, self.policy.manifest.exchange)
        b, n = pos.shape[:2]
        return self.policy.act(self.blocks.reshape(b, n, -1))
