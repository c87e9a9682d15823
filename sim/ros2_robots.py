"""The sim server's side of robots driven through ROS 2 (robot.backend "ros2").

Each simulated robot listens to its own cmd_vel key, as a Turtlebot3's host node does: the
payload is decoded with rosbags as the distro's type, and with rmw_zenoh keys a sample without
rmw_zenoh's attachment is dropped, as rmw_zenoh's subscriptions drop it. The command (v, ω)
is then filed as that robot's command record (agent.records' cmd, its two numbers v and ω), so
the sim server's rounds, misses and replay checks treat it as any command:

- lockstep: under the tick its stamp names (the header's for TwistStamped, else the
  attachment's source timestamp), stamp / dt rounded; the agents stamp simulated time;
- realtime: as the robot's newest command.

Nothing in the agents knows the robots are simulated: they publish what a real robot takes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from agent import messages as msg
from agent import ros2

MAX_ARRIVALS = 1_000_000  # cmd_vel arrival times kept (20 robots at 20 Hz: 40 min)


class Ros2Robots:
    def __init__(
        self,
        session: zenoh.Session,
        config: ros2.Ros2Config,
        n_robots: int,
        dt_s: float,
        file: Callable[[int, bytes], None],
        sim_time: bool,
    ):
        self.config, self.cmd = config, ros2.CmdVel(config)
        self.dt_ns, self.file, self.sim_time = dt_s * 1e9, file, sim_time
        self.lock = threading.Lock()
        self.seq = [msg.first_seq()] * n_robots
        self.dropped = {"not_cmd_vel": 0, "no_attachment": 0, "no_stamp": 0}
        self.keys = [ros2.cmd_vel_key(config, self.cmd, r) for r in range(n_robots)]
        self.robot_of = {key: robot for robot, key in enumerate(self.keys)}
        self.others = 0  # cmd_vel samples of robots outside this swarm: not ours, ignored
        # For the mocap-to-cmd_vel latency, on this host's monotonic clock [s], bounded: when
        # each cmd_vel came, and when its sender stamped it (realtime: the sender's wall clock
        # of the publish, turned monotonic by the offset between the two clocks here).
        self.arrived: list[float] = []
        self.stamped: list[float] = []
        self.wall_minus_monotonic_s = time.time() - time.monotonic()
        # One subscriber for every robot's cmd_vel (one callback thread, not one a robot),
        # each sample filed by its key.
        self.sub = session.declare_subscriber(ros2.every_cmd_vel_key(config, self.cmd), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        arrived = time.monotonic()
        robot = self.robot_of.get(str(sample.key_expr))
        if robot is None:
            self.others += 1
            return
        twist = self.take(robot, bytes(sample.payload.to_bytes()), sample.attachment, arrived)
        if twist is not None:
            self.file(robot, twist)

    def take(self, robot: int, payload: bytes, att, arrived: float | None = None) -> bytes | None:
        """The command record of one cmd_vel sample, or None (dropped and counted); with the
        time it `arrived` (realtime), also its latency figures."""
        try:
            v, w, stamp = self.cmd.decode(payload)
        except ValueError:
            return self._drop("not_cmd_vel")
        if self.config.keys == "rmw_zenoh":
            if att is None:
                return self._drop("no_attachment")
            try:
                _, source_ns, _ = ros2.parse_attachment(bytes(att.to_bytes()))
            except ValueError:
                return self._drop("no_attachment")
            stamp = source_ns if stamp is None else stamp
        if self.sim_time:
            if stamp is None:
                return self._drop("no_stamp")
            tick = round(stamp / self.dt_ns)
        else:
            tick = 0  # realtime takes each robot's newest
            if arrived is not None and stamp is not None and len(self.arrived) < MAX_ARRIVALS:
                self.arrived.append(arrived)
                self.stamped.append(stamp * 1e-9 - self.wall_minus_monotonic_s)
        with self.lock:
            self.seq[robot] += 1
            seq = self.seq[robot]
        return msg.encode_cmd(robot, tick, time.monotonic(), seq, np.array([v, w]))

    def _drop(self, why: str) -> None:
        with self.lock:
            self.dropped[why] += 1
        return None

    def close(self) -> None:
        self.sub.undeclare()
