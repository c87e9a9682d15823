"""The coordinator: motion capture for every robot from the sim server's truth, nothing else.

Each robot gets its own `mocap/<id>` (position, and velocity, which the simulator measures),
optionally with Gaussian position noise. No control and no global state reach an agent here.
"""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from agent import messages as msg
from agent.keys import Keys
from agent.runtime import TickInbox, follow_truth
from agent.transport import round_qos
from sim.faults import Plan, mocap_noise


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
    ):
        self.signer, self.plan = signer, plan or Plan()
        self.dropped_poses = 0
        self.keys, self.n, self.dim, self.noise_m = keys, n_robots, dim, noise_m
        self.rng = np.random.default_rng(seed)
        self.truth = TickInbox()
        self.sub = session.declare_subscriber(
            keys.truth, self.truth.fixed_sender_callback(msg.SIM_SERVER, signer)
        )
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
        for t, payload in follow_truth(self.truth, ticks, self.stop, idle_s=first_wait_s + 20):
            truth, _ = msg.decode(payload, "truth", sender=msg.SIM_SERVER)
            if truth is None:
                continue
            sigmas, dropped = self.plan.mocap_at(t, self.n, self.noise_m)
            pos = mocap_noise.perturb(truth.pos, sigmas, self.rng)
            sent = np.flatnonzero(~dropped)  # a lost marker: no pose for that robot
            self.dropped_poses += self.n - len(sent)
            header = msg.Header(msg.COORDINATOR, t, truth.header.stamp_s, self.seq + 1)
            poses = msg.encode_mocaps(header, pos[sent], truth.vel[sent])
            self.seq += len(sent)
            for i, mocap in zip(sent.tolist(), poses, strict=True):
                self.pubs[i].put(msg.seal(mocap, self.signer))

    def close(self) -> None:
        self.token.undeclare()
        self.sub.undeclare()
