"""A differential-drive robot under a point-mass policy: the offset point, feedback
linearization and the wheel limits (the paper's eqs. (20)-(28); Lawton, Beard & Young 2003).

The policy controls the point P = (x, y) + d_a·(cos θ, sin θ) a distance d_a ahead of the axle.
Its acceleration u = (u_x, u_y) becomes the unicycle's (a, Υ) = (v̇, ω̇) by inverting
[P̈] = M(θ)[a; Υ] + b, whose matrix has determinant d_a, so the inverse exists for every heading
whenever d_a > 0:

    a = u_x cos θ + u_y sin θ + d_a ω²
    Υ = (−u_x sin θ + u_y cos θ − v ω) / d_a

and (v, ω) are integrated over the control period. The wheels bound |v ± ω·L/2| by the wheel
speed: `transfer` scales (v, ω) jointly so that the curvature ω/v survives, and keeps the scaled
values as its integrator state (anti-windup). The robot's firmware side (`firmware`) is what a
Turtlebot3 does with a command: the host node truncates it to 0.01 m/s and 0.01 rad/s steps and
the motor controller saturates each wheel on its own.

Every function takes arrays of any leading shape (a batch of trials and robots, or one robot),
so the batched simulator and an agent compute the same numbers with the same code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from agent.errors import ConfigError


@dataclass(frozen=True)
class Robot:
    """A differential-drive robot's constants; the defaults are a Turtlebot3 Burger's."""

    offset_m: float = 0.1  # d_a: how far ahead of the axle the controlled point sits [m]
    wheel_separation_m: float = 0.160  # L [m]
    # The ROS 2 firmware's limit: 0.033 m wheel radius × 2π × 61 rpm / 60 [m/s].
    wheel_speed_mps: float = 0.2108
    cmd_step_mps: float = 0.01  # the host node sends int(v·100): v truncates to 0.01 m/s steps
    cmd_step_radps: float = 0.01  # and ω to 0.01 rad/s steps
    motor_period_s: float = 0.02  # the motor controller applies the newest command every 20 ms

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            ok = isinstance(value, int | float) and math.isfinite(value)
            low_ok = value >= 0 if f.name.startswith("cmd_step") else value > 0
            if not (ok and low_ok):
                bound = "≥ 0" if f.name.startswith("cmd_step") else "> 0"
                raise ConfigError(f"robot.{f.name}: {value!r} must be a number {bound}")

    @property
    def max_turn_radps(self) -> float:
        """ω with both wheels at full speed in opposite directions [rad/s] (Burger: 2.635)."""
        return self.wheel_speed_mps / (0.5 * self.wheel_separation_m)

    @classmethod
    def from_table(cls, table: dict, where: str = "robot") -> Robot:
        """The constants a swarm file's table gives, the defaults for the rest; an unknown
        name is an error that names it and the choices."""
        names = [f.name for f in fields(cls)]
        for key in table:
            if key not in names:
                raise ConfigError(f"{where}.{key}: not a robot constant (choose from {names})")
        try:
            return cls(**{k: float(v) for k, v in table.items()})
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: {exc}") from None


def offset_point(pose: np.ndarray, offset_m: float) -> np.ndarray:
    """P (..., 2) [m] of poses (..., 3) = (x, y, θ) [m, m, rad]."""
    theta = pose[..., 2]
    return pose[..., :2] + offset_m * np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def axle_pose(point: np.ndarray, theta: np.ndarray, offset_m: float) -> np.ndarray:
    """The poses (..., 3) whose offset point is `point` (..., 2) at heading θ (...)."""
    axle = point - offset_m * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    return np.concatenate([axle, theta[..., None]], axis=-1)


def offset_velocity(theta: np.ndarray, twist: np.ndarray, offset_m: float) -> np.ndarray:
    """Ṗ (..., 2) [m/s] at heading θ (...) and twist (..., 2) = (v, ω) [m/s, rad/s], eq. (23)."""
    v, w = twist[..., 0], twist[..., 1]
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([v * c - offset_m * w * s, v * s + offset_m * w * c], axis=-1)


def wheel_scale(twist: np.ndarray, robot: Robot) -> np.ndarray:
    """(v, ω) scaled jointly so that each wheel's |v ± ω·L/2| stays within its speed."""
    need = np.abs(twist[..., 0]) + 0.5 * robot.wheel_separation_m * np.abs(twist[..., 1])
    scale = np.minimum(1.0, robot.wheel_speed_mps / np.maximum(need, 1e-300))
    return twist * scale[..., None]


def transfer(
    theta: np.ndarray, twist: np.ndarray, accel: np.ndarray, dt_s: float, robot: Robot
) -> np.ndarray:
    """The next command (v, ω) (..., 2) of a robot at heading θ (...) [rad] whose integrator
    holds `twist` (..., 2) when its policy asks the offset point for `accel` (..., 2) [m/s²]:
    eq. (27), one Euler step of dt_s [s], then the joint wheel scaling. The result is also the
    integrator's next state (anti-windup: it never integrates past a wheel limit)."""
    v, w = twist[..., 0], twist[..., 1]
    ux, uy = accel[..., 0], accel[..., 1]
    c, s = np.cos(theta), np.sin(theta)
    d = robot.offset_m
    a = ux * c + uy * s + d * w * w
    alpha = (-ux * s + uy * c - v * w) / d
    return wheel_scale(np.stack([v + dt_s * a, w + dt_s * alpha], axis=-1), robot)


def truncate(twist: np.ndarray, robot: Robot) -> np.ndarray:
    """The command as the Turtlebot3 host node passes it on: int(v·100) and int(ω·100), a C
    cast, so toward zero to whole steps (0.29 m/s becomes 0.28); a step of 0 passes it as is."""
    steps = np.array([robot.cmd_step_mps, robot.cmd_step_radps])
    per_unit = np.where(steps > 0, 1.0 / np.where(steps > 0, steps, 1.0), 1.0)
    return np.where(steps > 0, np.trunc(twist * per_unit) / per_unit, twist)


def firmware(twist: np.ndarray, robot: Robot) -> np.ndarray:
    """What the wheels do with a command: truncation, then each wheel saturated on its own
    (which bends the path where the command asked for more than the wheels give)."""
    v, w = np.moveaxis(truncate(twist, robot), -1, 0)
    half = 0.5 * robot.wheel_separation_m
    right = np.clip(v + half * w, -robot.wheel_speed_mps, robot.wheel_speed_mps)
    left = np.clip(v - half * w, -robot.wheel_speed_mps, robot.wheel_speed_mps)
    return np.stack([0.5 * (right + left), (right - left) / (2 * half)], axis=-1)


def drive(pose: np.ndarray, twist: np.ndarray, dt_s: float) -> np.ndarray:
    """Poses (..., 3) after dt_s [s] at a constant twist (..., 2): the exact arc (a chord of
    length 2v/ω·sin(ωt/2) in the direction θ + ωt/2; a straight line at ω = 0)."""
    theta = pose[..., 2]
    v, w = twist[..., 0], twist[..., 1]
    half = 0.5 * w * dt_s
    chord = v * dt_s * np.sinc(half / np.pi)
    mid = theta + half
    x = pose[..., 0] + chord * np.cos(mid)
    y = pose[..., 1] + chord * np.sin(mid)
    heading = np.angle(np.exp(1j * (theta + w * dt_s)))  # wrapped to (−π, π]
    return np.stack([x, y, heading], axis=-1)
