"""The coordinator: motion capture for every robot from the sim server's truth, nothing else.

Each robot gets its own `mocap/<id>` (position, and velocity, which the simulator measures),
optionally with Gaussian position noise. No control and no global state reach an agent here.

In realtime (`at_once`) the poses go out from the truth's Zenoh callback, on Zenoh's own
thread, so that no Python thread of this process has to wake before the robots' poses leave
(the mocap-to-command latency). Lockstep keeps its loop on a thread of its own: there the
truths come in bursts, and a callback that publishes N poses would hold up Zenoh's thread.
"""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from agent import messages as msg
from agent.inbox import TickInbox, follow_truth
from agent.keys import Keys
from agent.transport import round_qos
from sim.faults import Plan, mocap_noise
from sim.faults.base import tick_rng


class Coordinator:
    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        n_robots: int,
        dim: int,
        noise_m: float = 0.0,
        seed: int = 0,
        signer: msg.Signer | None = None,
        plan=None,
        at_once: bool = False,
    ):
        self.signer, self.plan, self.at_once = signer, plan or Plan(), at_once
        self.dropped_poses = 0
        self.keys, self.n, self.dim, self.noise_m = keys, n_robots, dim, noise_m
        self.seed = seed
        self.guard = None  # a ROS 2 swarm's guard (coordinator.guard), closed with it
        self.truth = TickInbox()  # run() follows it to the run's end
        self.lock, self.last_tick = threading.Lock(), -1
        handler = self.truth.fixed_sender_callback(msg.SIM_SERVER, signer)
        if at_once:

            def on_truth(sample: zenoh.Sample) -> None:
                payload = msg.open_sealed(bytes(sample.payload.to_bytes()), signer)
                if payload is not None:
                    try:
                        self._publish(payload)
                    except zenoh.ZError:  # the session closed under it (a stop): nothing to send
                        return
                self.truth.file(msg.SIM_SERVER, payload)  # then: run() may end with it, and close

            handler = zenoh.handlers.Callback(on_truth, indirect=False)
        self.sub = session.declare_subscriber(keys.truth, handler)
        qos = round_qos()
        self.pubs = [
            session.declare_publisher(keys.robot("mocap", i), **qos) for i in range(n_robots)
        ]
        self.token = session.liveliness().declare_token(keys.service_alive("coordinator"))
        self.stop = threading.Event()
        self.seq = msg.first_seq()

    def run(self, ticks: int, wait_s: float, first_wait_s: float = 60.0) -> None:
        """Mocap for every truth the sim server publishes, as it comes: the same in lockstep and
        in realtime (wait_s is unused: there is no round to wait out here)."""
        for _, payload in follow_truth(self.truth, ticks, self.stop, idle_s=first_wait_s + 20):
            if not self.at_once:  # at once, the truth's callback has published it
                self._publish(payload)

    def _publish(self, payload: bytes) -> None:
        """Every robot's pose from one truth, unless the truth is bad or not newer than the
        last one published."""
        truth, _ = msg.decode(payload, "truth", sender=msg.SIM_SERVER)
        with self.lock:
            if truth is None or truth.header.tick <= self.last_tick:
                return
            t = self.last_tick = truth.header.tick
            sigmas, dropped = self.plan.mocap_at(t, self.n, self.noise_m)
            pos = truth.pos
            if sigmas.any():
                pos = mocap_noise.perturb(pos, sigmas, tick_rng(self.seed, t))
            sent = np.flatnonzero(~dropped)  # a lost marker: no pose for that robot
            self.dropped_poses += self.n - len(sent)
            header = msg.Header(msg.COORDINATOR, t, truth.header.stamp_s, self.seq + 1)
            heading = None
            if truth.heading is not None:  # a robot that faces a direction: its unit vector
                theta = truth.heading[sent]
                heading = np.zeros_like(pos[sent])
                heading[:, 0], heading[:, 1] = np.cos(theta), np.sin(theta)
            poses = msg.encode_mocaps(header, pos[sent], truth.vel[sent], heading)
            self.seq += len(sent)
            for i, mocap in zip(sent.tolist(), poses, strict=True):
                self.pubs[i].put(msg.seal(mocap, self.signer))

    def close(self) -> None:
        if self.guard is not None:
            self.guard.close()
        self.token.undeclare()
        self.sub.undeclare()
