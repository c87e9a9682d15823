"""The lockstep round's common case in two compiled calls: a pose to its tx, a bundle to its
command.

In a swarm of agent processes sharing a few cores, each process wakes to each message with cold
caches, and then what costs is not the arithmetic but how much code and data a message's path
touches: each Python call, each numpy array made, each struct. Here each message takes one
compiled call that checks it, keeps the replay guard, steps and writes the next message's
record in place (agent.kernel.pose_tx and bundle_cmd). `benchmarks.agent_tick` times both paths
with hot and cold caches; docs/runtime_performance.md gives the figures.

A realtime agent takes its poses through the lane too (`pose`: the check and the tx record of
the tick, ready for its broadcast), and steps on the peers it heard as before.

The lane takes a message only when agent.messages would take it whole: a pose with measured
velocity, a bundle all of whose records pass, no sequence number replayed, robots' ids within
the replay guard's table, no swarm key. For any other the call changes nothing and says no,
and the agent's general path decodes it, says why it drops what it drops and counts it
(agent.lockstep.LockstepAgent). Tests prove that both paths send the same bytes (but the
stamps) and keep the same guard, and that the lane takes no message the decoder would not.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from agent import messages as msg

if TYPE_CHECKING:
    from agent.core import AgentCore


class LockstepLane:
    """One robot's compiled lockstep path. `pose` and `bundle` return whether they took the
    message; when they did, `tx` / `cmd` hold the record to send, and pos, vel and accel the
    round's pose and command (views of the lane's buffers, rewritten by the next call that
    takes a message)."""

    def __init__(self, core: AgentCore, guard: msg.SeqGuard):
        if not core.compiled:
            raise ValueError("a lockstep lane needs the compiled step (AgentCore compiled=True)")
        from agent import kernel  # numba: only agent processes load it, not the hubs

        self.core, self.guard = core, guard
        # The two compiled calls without numba's dispatch (kernel.compiled): every argument
        # below is a buffer of this lane's or its core's, a Python int or float, or a payload.
        self._pose_tx = kernel.compiled(kernel.pose_tx)
        self._bundle_cmd = kernel.compiled(kernel.bundle_cmd)
        d, k, f, w = core.tx_shape
        records = msg.lane_records(core.robot_id, core.group, (d, k, f, w or 0))
        self.tx, self.cmd = records.tx, records.cmd
        self.pose_words = (records.pose_first_word, records.pose_who_dim)
        self.rx_layout = records.rx_layout
        self.state = np.zeros(2 * d)
        self.pos, self.vel = self.state[:d], self.state[d:]
        self.accel = np.zeros(d)
        self.no_groups = np.zeros((k + 1, 0, d + 1))  # group_blocks without the group relay

    def pose(self, payload: bytes, tick: int, stamp_s: float, seq: int) -> bool:
        """Take `payload` as the pose of `tick` and write this robot's tx of it (stamp_s, seq)."""
        core = self.core
        groups = core.group_blocks  # (each call here costs a cold agent µs: none to a helper)
        return self._pose_tx(
            payload,
            *self.pose_words,
            tick,
            self.guard.services,
            self.state,
            core.blocks,
            self.no_groups if groups is None else groups,
            self.tx,
            stamp_s,
            seq,
        )

    def bundle(
        self, payload: bytes, tick: int, oldest: int, pos, vel, stamp_s: float, seq: int
    ) -> bool:
        """Take `payload` as the bundle of `tick` (peers' tx of ticks oldest..tick), step from
        the pose (pos, vel) and write the command (stamp_s, seq)."""
        core = self.core
        if pos is not self.pos:  # a pose the general path decoded: into the lane's buffers
            self.pos[:], self.vel[:] = pos, vel
            pos, vel = self.pos, self.vel
        groups = core.group_blocks
        return self._bundle_cmd(
            payload,
            self.rx_layout,
            tick,
            oldest,
            self.guard.services,
            self.guard.table,
            core.robot_id,
            core.group,
            pos,
            vel,
            core.d_same_m,
            core.d_diff_m,
            core.radius_m,
            core._goal,
            core.exchange == "mean",
            core.blocks,
            self.no_groups if groups is None else groups,
            *core._weights,
            self.accel,
            self.cmd,
            stamp_s,
            seq,
        )
