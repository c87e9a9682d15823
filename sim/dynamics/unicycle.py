"""Differential-drive robots (a Turtlebot3 Burger by default) under the point-mass policy, 2D.

Each period the agent's transfer (agent.unicycle.transfer) turns the policy's acceleration of
the offset point into a command (v, ω); the robot's host node truncates it, and the motor
controller applies the newest command at its own 20 ms ticks, each wheel saturated on its own.
Between ticks the robot drives the exact arc of its wheels' twist. The control period (50 ms)
is no multiple of the motor period, so a command waits 0 or 10 ms for its motor tick, in a
pattern that repeats every 100 ms, as on the robot.

A missing command (a non-finite action row, what `brake` returns) leaves the robot on its last
one: the Turtlebot3 firmware has no command timeout and keeps driving while its host node runs.

The swarm sees each robot as its offset point: position P = axle + d_a·(cos θ, sin θ) and
velocity eq. (23) from the heading and the agent's integrator (v, ω), which is what an agent
computes from a motion-capture pose and its own last command.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agent import unicycle as uni
from agent.errors import ConfigError

if TYPE_CHECKING:
    from sim.scenario import Scenario

# Robot i starts at heading i·(golden angle), wrapped: spread over the circle, no two alike,
# the same for every trial and every run.
GOLDEN_ANGLE_RAD = np.pi * (3.0 - np.sqrt(5.0))
# Motor ticks closer than this to a period's end belong to the next period [s].
TICK_TOLERANCE_S = 1e-9


@dataclass(frozen=True)
class Params:
    robot: uni.Robot
    a_max: float  # the policy's acceleration bound, applied before the transfer [m/s²]


@dataclass(frozen=True)
class State:
    pose: np.ndarray  # (B, N, 3) axle centre x, y [m] and heading θ [rad], world frame
    twist: np.ndarray  # (B, N, 2) the agent's integrator: its last command (v [m/s], ω [rad/s])
    pending: np.ndarray  # (B, N, 2) the newest command the robot received
    wheels: np.ndarray  # (B, N, 2) the twist the motors apply since their last tick
    robot: uni.Robot
    time_s: float = 0.0  # since the start, for the motor ticks [s]


def params(scenario: Scenario) -> Params:
    if scenario.dim != 2:
        raise ConfigError(f"dim: {scenario.dim} is not a unicycle's (it drives in 2D)")
    return Params(robot=uni.Robot.from_table(dict(scenario.robot)), a_max=scenario.a_max)


def headings(n_robots: int) -> np.ndarray:
    """The start heading of each robot [rad] (N,)."""
    return np.angle(np.exp(1j * GOLDEN_ANGLE_RAD * np.arange(n_robots)))


def initial(pos: np.ndarray, vel: np.ndarray | None, params: Params) -> State:
    """Robots whose offset points sit at pos (B, N, 2) [m]; at rest at the `headings`, or,
    with vel (B, N, 2) [m/s], heading along it at its speed (within the wheel limit)."""
    robot = params.robot
    theta = np.broadcast_to(headings(pos.shape[-2]), pos.shape[:-1]).copy()
    twist = np.zeros(pos.shape[:-1] + (2,))
    if vel is not None:
        speed = np.linalg.norm(vel, axis=-1)
        moving = speed > 0
        theta = np.where(moving, np.arctan2(vel[..., 1], vel[..., 0]), theta)
        twist[..., 0] = speed
        twist = uni.wheel_scale(twist, robot)
    pose = uni.axle_pose(pos, theta, robot.offset_m)
    return State(pose, twist, twist.copy(), uni.firmware(twist, robot), robot)


def observe(state: State) -> tuple[np.ndarray, np.ndarray]:
    d = state.robot.offset_m
    theta = state.pose[..., 2]
    return uni.offset_point(state.pose, d), uni.offset_velocity(theta, state.twist, d)


def heading(state: State) -> np.ndarray:
    """θ (B, N) [rad]."""
    return state.pose[..., 2]


def command(state: State, action: np.ndarray, params: Params, dt_s: float) -> np.ndarray:
    """Each robot's command (v, ω) (B, N, 2) for the policy's action (B, N, 2) [m/s²]; NaN
    where the action is missing."""
    u = np.clip(action, -params.a_max, params.a_max)
    twist = uni.transfer(state.pose[..., 2], state.twist, u, dt_s, params.robot)
    return np.where(np.isfinite(action).all(-1, keepdims=True), twist, np.nan)


def drive(state: State, cmd: np.ndarray, params: Params, dt_s: float) -> State:
    """One control period of the robots when command cmd (B, N, 2) (v, ω) arrives at its
    start (NaN rows: no command came; the robot keeps its last)."""
    arrived = np.isfinite(cmd).all(-1, keepdims=True)
    pending = np.where(arrived, cmd, state.pending)
    twist = np.where(arrived, cmd, state.twist)
    pose, wheels = state.pose, state.wheels
    period = params.robot.motor_period_s
    t0, t1 = state.time_s, state.time_s + dt_s
    tick = np.ceil((t0 - TICK_TOLERANCE_S) / period) * period  # the first motor tick ≥ t0
    t = t0
    for _ in range(int(np.ceil(dt_s / period)) + 1):  # the ticks in [t0, t1)
        if tick >= t1 - TICK_TOLERANCE_S:
            break
        pose = uni.drive(pose, wheels, tick - t)
        wheels, t = uni.firmware(pending, params.robot), tick
        tick += period
    pose = uni.drive(pose, wheels, t1 - t)
    return State(pose, twist, pending, wheels, state.robot, t1)


def step(state: State, action: np.ndarray, params: Params, dt_s: float) -> State:
    """The agent's transfer and one period of the robots."""
    return drive(state, command(state, action, params, dt_s), params, dt_s)


def brake(state: State, params: Params, dt_s: float) -> np.ndarray:
    """No command: a Turtlebot3 keeps its last (NaN actions, see `drive`)."""
    return np.full(state.twist.shape, np.nan)
