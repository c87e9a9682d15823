"""The coordinator: motion capture for every robot, nothing else: from the sim server's truth,
or from a mocap system (coordinator.sources: Qualisys QTM, libmotioncapture, a replayed log).

Each robot gets its own `mocap/<id>` (position; velocity, which the simulator measures and QTM
does not; heading, for robots that face a direction), optionally with Gaussian position noise;
a body the mocap system does not track gets no pose, as in a mocap dropout. No control and no
global state reach an agent here.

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
from coordinator.sources import FrameSource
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
        source: FrameSource | None = None,
        frames_per_tick: int = 1,
    ):
        self.signer, self.plan, self.at_once = signer, plan or Plan(), at_once
        # A mocap system (coordinator.sources, connected already): the poses come from its
        # frames, and a truth, where a sim server runs, only tells the run's ticks.
        self.source = source
        self.from_truth = source is None
        self.dropped_poses = 0
        self.keys, self.n, self.dim, self.noise_m = keys, n_robots, dim, noise_m
        self.seed = seed
        # A pose's tick is its mocap frame; the fault plan goes by control ticks, each
        # frames_per_tick frames (a QTM at 100 Hz under 20 Hz control: 5).
        self.per = frames_per_tick
        self.guard = None  # a ROS 2 swarm's guard (coordinator.guard), closed with it
        self.truth = TickInbox()  # run() follows it to the run's end
        self.lock, self.last_tick = threading.Lock(), -1
        handler = self.truth.fixed_sender_callback(msg.SIM_SERVER, signer)
        if at_once:

            def on_truth(sample: zenoh.Sample) -> None:
                payload = msg.open_sealed(bytes(sample.payload.to_bytes()), signer)
                if payload is not None and self.from_truth:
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
        self.stop = threading.Event()
        self.seq = msg.first_seq()
        if source is not None:  # streaming before it says it is up: no frame of the run is missed
            source.attach(self._publish_frame)
        self.token = session.liveliness().declare_token(keys.service_alive("coordinator"))

    def run(self, ticks: int, wait_s: float, first_wait_s: float = 60.0) -> None:
        """Mocap for every truth the sim server publishes, as it comes: the same in lockstep and
        in realtime (wait_s is unused: there is no round to wait out here)."""
        for _, payload in follow_truth(self.truth, ticks, self.stop, idle_s=first_wait_s + 20):
            if not self.at_once and self.from_truth:  # at once, its callback has published it
                self._publish(payload)

    def _publish(self, payload: bytes) -> None:
        """Every robot's pose from one truth, unless the truth is bad or not newer than the
        last one published."""
        truth, _ = msg.decode(payload, "truth", sender=msg.SIM_SERVER)
        if truth is not None:
            self._poses(
                truth.header.tick, truth.header.stamp_s, truth.pos, truth.vel, truth.heading
            )

    def _publish_frame(self, frame: int, stamp_s: float, pos, heading_rad) -> None:
        """Every robot's pose from one mocap frame (no velocity; an untracked body: no
        pose)."""
        try:
            self._poses(frame, stamp_s, pos, None, heading_rad)
        except zenoh.ZError:  # the session closed under it (a stop): nothing to send
            return

    def _poses(self, t: int, stamp_s: float, pos, vel, heading_rad) -> None:
        with self.lock:
            if t <= self.last_tick:
                return
            self.last_tick = t
            sigmas, dropped = self.plan.mocap_at(t // self.per, self.n, self.noise_m)
            if sigmas.any():
                pos = mocap_noise.perturb(pos, sigmas, tick_rng(self.seed, t))
            dropped = dropped | ~np.isfinite(pos).all(axis=1)  # untracked: a lost marker
            sent = np.flatnonzero(~dropped)  # a lost marker: no pose for that robot
            self.dropped_poses += self.n - len(sent)
            header = msg.Header(msg.COORDINATOR, t, stamp_s, self.seq + 1)
            heading = None
            if heading_rad is not None:  # a robot that faces a direction: its unit vector
                theta = heading_rad[sent]
                heading = np.zeros_like(pos[sent])
                heading[:, 0], heading[:, 1] = np.cos(theta), np.sin(theta)
            poses = msg.encode_mocaps(
                header, pos[sent], None if vel is None else vel[sent], heading
            )
            self.seq += len(sent)
            for i, mocap in zip(sent.tolist(), poses, strict=True):
                self.pubs[i].put(msg.seal(mocap, self.signer))

    def close(self) -> None:
        if self.source is not None:
            self.source.close()
        if self.guard is not None:
            self.guard.close()
        self.token.undeclare()
        self.sub.undeclare()
