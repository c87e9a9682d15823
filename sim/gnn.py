"""The learned controller in batched in-process rollouts, with the decentralized information
structure: each robot sees only neighbours within R, and multi-hop blocks arrive one hop per step.
"""

from __future__ import annotations

import numpy as np

from agent.features import (
    batch_blocks,
    batch_features,
    batch_group_blocks,
    group_inputs,
    n_features,
)
from agent.policy import Policy
from sim.scenario import Scenario


class BatchObserver:
    """What every robot of a batch feeds its policy, step after step: features, the relayed
    blocks z (and the group blocks G with the group relay), kept from one step to the next.
    Used by the in-process GNN controller and by the trainer alike."""

    def __init__(
        self,
        scenario: Scenario,
        exchanges: int,
        exchange: str,
        group_relay: bool,
        goal: np.ndarray | None = None,
    ):
        self.scenario = scenario
        self.exchanges, self.exchange, self.group_relay = exchanges, exchange, group_relay
        self.goal = goal
        self.blocks: np.ndarray | None = None  # (B, N, K+1, F)
        self.group_blocks: np.ndarray | None = None  # (B, N, K+1, W, D+1)

    @classmethod
    def for_policy(cls, policy: Policy, scenario: Scenario, goal=None) -> BatchObserver:
        m = policy.manifest
        return cls(scenario, m.exchanges, m.exchange, m.group_relay, goal)

    def __call__(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Policy inputs (B, N, I) at this step."""
        sc = self.scenario
        b, n, dim = pos.shape
        x, adjacency = batch_features(pos, vel, sc.d_matrix, sc.radius_m, self.goal)
        if self.blocks is None:  # blocks before t = 0 are zero
            self.blocks = np.zeros((b, n, self.exchanges + 1, n_features(dim)))
        self.blocks = batch_blocks(x, adjacency, self.blocks, self.exchange)
        inputs = self.blocks.reshape(b, n, -1)
        if not self.group_relay:
            return inputs
        if self.group_blocks is None:
            shape = (b, n, self.exchanges + 1, sc.n_groups, dim + 1)
            self.group_blocks = np.zeros(shape)
        self.group_blocks = batch_group_blocks(
            pos, sc.groups, sc.n_groups, adjacency, self.group_blocks
        )
        groups = np.broadcast_to(sc.groups, (b, n))
        return np.concatenate([inputs, group_inputs(self.group_blocks, pos, groups)], axis=-1)


class GNNController:
    """A stateful step controller: the policy on what each robot observes."""

    def __init__(self, policy: Policy, scenario: Scenario, goal: np.ndarray | None = None):
        self.policy = policy
        self.observe = BatchObserver.for_policy(
            policy, scenario, goal if goal is not None else scenario.goal
        )

    def __call__(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        return self.policy.act(self.observe(pos, vel))
