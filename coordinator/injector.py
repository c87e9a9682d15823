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
from agent.runtime import TickInbox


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
    ):
        self.signer = signer
        self.keys, self.n, self.dim, self.noise_m = keys, n_robots, dim, noise_m
        self.rng = np.random.default_rng(seed)
        self.truth = TickInbox()
        self.sub = session.declare_subscriber(
            keys.truth, self.truth.fixed_sender_callback(msg.SIM_SERVER, signer)
        )
        qos = {"congestion_control": zenoh.CongestionControl.BLOCK}
        self.pubs = [
            session.declare_publisher(keys.robot("mocap", i), **qos) for i in range(n_robots)
        ]
        self.token = session.liveliness().declare_token(keys.service_alive("coordinator"))
        self.stop = threading.Event()
        self.seq = msg.first_seq()

    def run(
        self, ticks: int, wait_s: float, first_wait_s: float = 60.0, realtime: bool = False
    ) -> None:
        """Lockstep: every tick in turn. Realtime: whatever truth is newest, as it comes."""
        t = -1
        for n in range(ticks):
            if self.stop.is_set():
                return
            wait = first_wait_s if n == 0 else wait_s
            if realtime:
                t, got = self.truth.wait_newer(t, wait)
            else:
                t, got = n, self.truth.wait_all(n, {msg.SIM_SERVER}, wait)
            if realtime and not got and n > 0:
                return  # the sim server has stopped
            truth, _ = msg.decode(got.get(msg.SIM_SERVER, b""), "truth", sender=msg.SIM_SERVER)
            if truth is None:
                continue
            pos = truth.pos
            if self.noise_m > 0:
                pos = pos + self.rng.normal(scale=self.noise_m, size=pos.shape)
            for i in range(self.n):
                self.seq += 1
                header = msg.Header(msg.COORDINATOR, t, truth.header.stamp_s, self.seq)
                mocap = msg.encode(msg.Mocap(header, pos[i], truth.vel[i]))
                self.pubs[i].put(msg.seal(mocap, self.signer))

    def close(self) -> None:
        self.token.undeclare()
        self.sub.undeclare()
