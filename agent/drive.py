"""An agent's side of a differential-drive robot reached through ROS 2 (robot.backend "ros2").

The agent sees its robot as the offset point (agent.unicycle): its pose from motion capture
(the offset point's position and the heading), its velocity from the heading and its own last
command. Each step, the policy's acceleration goes through the transfer to the next command
(v, ω), which leaves as the robot's cmd_vel (agent.ros2). Braking is the command (0, 0): the
robot stands.

In lockstep the command's stamp is the tick's simulated time (tick · dt), as ROS's
use_sim_time would give it, and it tells the sim server which round the command answers; in
realtime it is the wall clock.
"""

from __future__ import annotations

import math
import time

import numpy as np

from agent import unicycle as uni
from agent.ros2 import CmdVelPublisher


class UnicycleDrive:
    def __init__(
        self,
        robot: uni.Robot,
        publisher: CmdVelPublisher,
        dt_s: float,
        a_max: float,
        sim_time: bool,
    ):
        self.robot, self.publisher = robot, publisher
        self.dt_s, self.a_max, self.sim_time = dt_s, a_max, sim_time
        self.twist = np.zeros(2)  # the last command: the transfer's integrator
        self.theta = 0.0  # the heading of the last pose [rad]

    def stamp_ns(self, tick: int) -> int:
        return round(tick * self.dt_s * 1e9) if self.sim_time else time.time_ns()

    def observe(self, pos: np.ndarray, heading: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The offset point's position and velocity from a pose (its position, the heading's
        unit vector; a pose without one keeps the last heading)."""
        if heading is not None:
            self.theta = math.atan2(heading[1], heading[0])
        return pos, uni.offset_velocity(np.array(self.theta), self.twist, self.robot.offset_m)

    def command(self, tick: int, accel: np.ndarray) -> None:
        u = np.clip(accel, -self.a_max, self.a_max)
        self.twist = uni.transfer(np.array(self.theta), self.twist, u, self.dt_s, self.robot)
        self.publisher.publish(float(self.twist[0]), float(self.twist[1]), self.stamp_ns(tick))

    def stop(self, tick: int) -> None:
        self.twist = np.zeros(2)
        self.publisher.publish(0.0, 0.0, self.stamp_ns(tick))

    def close(self, tick: int) -> None:
        self.twist = np.zeros(2)
        self.publisher.close(self.stamp_ns(tick))
