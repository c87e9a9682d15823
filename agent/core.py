"""One robot's control step with no I/O: from its own pose and the tx messages its in-range
peers sent at this tick, to its command and its next broadcast (ARCHITECTURE.md, "One lockstep
tick").

Clock and transport are the caller's (a Zenoh loop on a robot, a test, a simulation), so the
same code runs everywhere, and it sees nothing but its own pose and its peers' messages.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agent.features import (
    group_inputs,
    n_features,
    robot_blocks,
    robot_features,
    robot_group_blocks,
)
from agent.messages import TxBatch

if TYPE_CHECKING:  # the policy module imports torch; processes without a policy skip it
    from agent.policy import Policy


def braking(vel: np.ndarray, dt_s: float, a_max: float) -> np.ndarray:
    """The acceleration [m/s²] that stops a point mass moving at vel [m/s] within one period
    dt_s [s], or as far as a_max allows (element-wise): what a robot's firmware watchdog does
    when its commands stop, and what an agent commands when its pose goes stale. Any shape."""
    return np.clip(-vel / dt_s, -a_max, a_max)


@dataclass(frozen=True)
class Peer:
    """What one peer's tx message says: its group, state at tick t and blocks from t − 1."""

    robot_id: int
    group: int
    pos: np.ndarray  # (D,) [m]
    vel: np.ndarray  # (D,) [m/s]
    blocks: np.ndarray  # (K, F)
    group_blocks: np.ndarray | None = None  # (K, W, D+1)


class AgentCore:
    """The onboard controller of one robot: features, aggregation blocks, policy."""

    def __init__(
        self,
        robot_id: int,
        group: int,
        n_groups: int,
        policy: Policy,
        d_same_m: float,
        d_diff_m: float,
        radius_m: float,
        goal: np.ndarray | None = None,
        compiled: bool = True,
    ):
        from agent.policy import Setting

        m = policy.manifest
        # At this run's setting (the fork server's policy is, and then this is the same one).
        policy = policy.at(Setting(radius_m, d_same_m, d_diff_m))
        self.robot_id, self.group, self.n_groups = robot_id, group, n_groups
        self.policy = policy
        self.d_same_m, self.d_diff_m, self.radius_m = d_same_m, d_diff_m, radius_m
        self.goal = goal
        self.dim, self.exchanges, self.exchange = m.dim, m.exchanges, m.exchange
        self.group_relay = m.group_relay
        # The compiled step (agent.kernel), or the numpy reference of agent.features.
        self.compiled = compiled
        if compiled:
            from agent import kernel  # compiles on first import, then numba's cache

            self._kernel = kernel.step
            # The policy's own arrays, not copies: an agent shares them with its fork server.
            self._weights = (policy._w_in, policy.b1, policy._w2_t, policy.b2, float(m.a_max))
            self._goal = np.zeros(0) if goal is None else np.asarray(goal, dtype=float)
        self.reset()

    def reset(self) -> None:
        """Forget every block (a restarted agent rebuilds them from empty)."""
        k1 = self.exchanges + 1
        self.blocks = np.zeros((k1, n_features(self.dim)))
        self.group_blocks = (
            np.zeros((k1, self.n_groups, self.dim + 1)) if self.group_relay else None
        )

    @property
    def tx_shape(self) -> tuple[int, int, int, int | None]:
        """(D, K, F, W or None without the group relay): the shape of its peers' tx records."""
        n_groups = self.n_groups if self.group_relay else None
        return self.dim, self.exchanges, self.policy.manifest.n_features, n_groups

    def no_peers(self) -> TxBatch:
        """An empty batch of peers' tx records of that shape."""
        group_shape = (self.n_groups, self.dim + 1) if self.group_relay else None
        return TxBatch.empty(self.dim, self.exchanges, self.policy.manifest.n_features, group_shape)

    def outgoing(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The blocks to broadcast at tick t: z^(0..K−1)(t−1) and G^(0..K−1)(t−1)."""
        group = None if self.group_blocks is None else self.group_blocks[:-1].copy()
        return self.blocks[:-1].copy(), group

    def step(self, pos: np.ndarray, vel: np.ndarray, peers: TxBatch | list[Peer]) -> np.ndarray:
        """The command u_i(t) [m/s²] from the robot's pose at t and its peers' tx of tick t.

        Peers at or beyond radius_m (by this robot's own view of the poses) are ignored."""
        if isinstance(peers, list):
            peers = TxBatch.from_peers(peers)
        if self.compiled:
            return self._step_compiled(pos, vel, peers)
        dim, k = self.dim, self.exchanges
        rel_pos = pos - peers.pos.reshape(-1, dim)
        dist2 = np.einsum("md,md->m", rel_pos, rel_pos)
        near = (peers.ids != self.robot_id) & (dist2 > 0) & (dist2 < self.radius_m**2)
        rel_pos = rel_pos[near]
        rel_vel = vel - peers.vel.reshape(-1, dim)[near]
        d = np.where(peers.groups[near] == self.group, self.d_same_m, self.d_diff_m)
        goal_offset = None if self.goal is None else self.goal - pos
        x = robot_features(vel, rel_pos, rel_vel, d, self.radius_m, goal_offset)
        peer_blocks = peers.blocks.reshape(-1, k, x.shape[0])[near]
        self.blocks = robot_blocks(x, peer_blocks, self.exchange)
        inputs = self.blocks.reshape(-1)
        if self.group_relay:
            shape = (-1, k, self.n_groups, dim + 1)
            if peers.group_blocks is None:
                peer_groups = np.zeros((0, *shape[1:]))
            else:
                peer_groups = peers.group_blocks.reshape(shape)[near]
            self.group_blocks = robot_group_blocks(pos, self.group, self.n_groups, peer_groups)
            relay = group_inputs(self.group_blocks, pos, np.asarray(self.group))
            inputs = np.concatenate([inputs, relay])
        return self.policy.act(inputs[None])[0]

    def _step_compiled(self, pos: np.ndarray, vel: np.ndarray, peers: TxBatch) -> np.ndarray:
        dim, k = self.dim, self.exchanges
        f, w = self.blocks.shape[1], self.n_groups if self.group_relay else 0
        m = len(peers)
        blocks, group_blocks = np.empty_like(self.blocks), np.empty((k + 1, w, dim + 1))
        peer_groups = peers.group_blocks
        if not self.group_relay or peer_groups is None:
            peer_groups = np.zeros((m, k, w, dim + 1))
        u = np.empty(dim)
        self._kernel(
            self.robot_id,
            self.group,
            np.asarray(pos, dtype=float),
            np.asarray(vel, dtype=float),
            peers.ids.astype(np.int64, copy=False),
            peers.groups.astype(np.int64, copy=False),
            peers.pos.reshape(m, dim),
            peers.vel.reshape(m, dim),
            peers.blocks.reshape(m, k, f),
            peer_groups.reshape(m, k, w, dim + 1),
            self.d_same_m,
            self.d_diff_m,
            self.radius_m,
            self._goal,
            self.exchange == "mean",
            blocks,
            group_blocks,
            *self._weights,
            u,
        )
        self.blocks = blocks
        self.group_blocks = group_blocks if self.group_relay else None
        return u
