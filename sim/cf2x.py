"""A Crazyflie 2.x in "X" configuration: its rigid body with four rotors and the DSL cascaded
PID that flies it, batched over any leading axes.

The constants are the published CF2X ones (gym-pybullet-drones' cf2x.urdf: mass, arm, inertia,
thrust and torque coefficients, thrust-to-weight 2.25) with a first-order rotor lag (0.03 s,
the drone-models identification). The controller is DSLPIDControl's two-stage cascade with its
gains: a position stage that asks for a force [N] and so a collective thrust and a desired
attitude, and an attitude stage that turns the rotation error into torques in PWM units,
mixed onto the four motors and mapped to rotor speeds.

Frames: world x, y horizontal, z up [m]; body x forward, y left, z up. Rotor i sits at
(±L/√2, ±L/√2): 0 front-left, 1 back-left, 2 back-right, 3 front-right; 0 and 2 spin one way, 1
and 3 the other (yaw torque km·(−ω0² + ω1² − ω2² + ω3²)). The URDF the PyBullet back end loads
(sim/data/cf2x.urdf) places its propellers the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from agent.errors import ConfigError

GRAVITY_MPS2 = 9.8  # gym-pybullet-drones' g
PWM_TO_RPM_SCALE = 0.2685
PWM_TO_RPM_CONST = 4070.3
PWM_MIN, PWM_MAX = 20000.0, 65535.0
# DSLPIDControl's gains: the position stage gives a force [N], the attitude stage torques [PWM].
KP_FORCE = np.array([0.4, 0.4, 1.25])
KI_FORCE = np.array([0.05, 0.05, 0.05])
KD_FORCE = np.array([0.2, 0.2, 0.5])
KP_TORQUE = np.array([70000.0, 70000.0, 60000.0])
KI_TORQUE = np.array([0.0, 0.0, 500.0])
KD_TORQUE = np.array([20000.0, 20000.0, 12000.0])
TORQUE_LIMIT_PWM = 3200.0
POS_INTEGRAL_LIMIT = np.array([2.0, 2.0, 0.15])  # [m·s]
ROT_INTEGRAL_LIMIT = np.array([1.0, 1.0, 1500.0])
# The thrust direction's limits (limit_tilt): PX4's defaults for MPC_TILTMAX_AIR and, as a
# share of the weight, about its MPC_THR_MIN.
MAX_TILT_RAD = math.radians(45.0)
MIN_LIFT = 0.12
# PWM per unit of roll, pitch and yaw torque, one row per rotor (CF2X).
MIXER = np.array([[0.5, -0.5, -1.0], [0.5, 0.5, 1.0], [-0.5, 0.5, -1.0], [-0.5, -0.5, 1.0]])


@dataclass(frozen=True)
class Quad:
    """A quadrotor's constants; the defaults are a Crazyflie 2.x's (CF2X)."""

    mass_kg: float = 0.027
    arm_m: float = 0.0397  # centre to each motor
    ixx: float = 1.4e-5  # inertia diagonal [kg·m²]
    iyy: float = 1.4e-5
    izz: float = 2.17e-5
    kf: float = 3.16e-10  # thrust per rotor [N/rpm²]
    km: float = 7.94e-12  # drag torque per rotor [N·m/rpm²]
    thrust_to_weight: float = 2.25  # sets the top rotor speed
    rotor_tau_s: float = 0.03  # first-order lag of each rotor's speed [s]

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"robot.{f.name}: {value!r} must be a number > 0")
        if self.thrust_to_weight <= 1:
            raise ConfigError(
                f"robot.thrust_to_weight: {self.thrust_to_weight!r} must exceed 1 (or it cannot "
                "hover)"
            )

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_MPS2

    @property
    def hover_rpm(self) -> float:
        return math.sqrt(self.weight_n / (4 * self.kf))

    @property
    def max_rpm(self) -> float:
        return math.sqrt(self.thrust_to_weight * self.weight_n / (4 * self.kf))

    @property
    def inertia(self) -> np.ndarray:
        return np.array([self.ixx, self.iyy, self.izz])


@dataclass
class Body:
    """Rigid-body state, arrays with leading axes (...): position, velocity [m, m/s; world],
    rotation body→world (..., 3, 3), body angular rate [rad/s] and rotor speeds [rpm] (..., 4)."""

    pos: np.ndarray
    vel: np.ndarray
    rot: np.ndarray
    omega: np.ndarray
    rpm: np.ndarray

    def copy(self) -> Body:
        return Body(*(np.array(a) for a in (self.pos, self.vel, self.rot, self.omega, self.rpm)))


@dataclass
class Pid:
    """DSLPIDControl's memory (..., 3): the integrals of the position and rotation errors and the
    last Euler angles (their finite difference is the rate the D term damps)."""

    int_pos: np.ndarray
    int_rot: np.ndarray
    last_rpy: np.ndarray

    @classmethod
    def at(cls, body: Body) -> Pid:
        """A controller starting on this body (its rates begin at zero, not at a jump from 0)."""
        shape = body.pos.shape
        return cls(np.zeros(shape), np.zeros(shape), euler(body.rot))

    def copy(self) -> Pid:
        return Pid(self.int_pos.copy(), self.int_rot.copy(), self.last_rpy.copy())


def resting(pos: np.ndarray, yaw: np.ndarray) -> Body:
    """Quadrotors standing level at pos (..., 3), facing yaw (...) [rad], rotors still."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.zeros((*yaw.shape, 3, 3))
    rot[..., 0, 0], rot[..., 0, 1], rot[..., 1, 0], rot[..., 1, 1] = c, -s, s, c
    rot[..., 2, 2] = 1.0
    zeros = np.zeros_like(pos)
    return Body(pos.copy(), zeros, rot, zeros.copy(), np.zeros((*yaw.shape, 4)))


def euler(rot: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (..., 3) [rad] of rotations (..., 3, 3), R = Rz(yaw)·Ry(pitch)·Rx(roll)
    (PyBullet's getEulerFromQuaternion)."""
    roll = np.arctan2(rot[..., 2, 1], rot[..., 2, 2])
    pitch = -np.arcsin(np.clip(rot[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def tilt(rot: np.ndarray) -> np.ndarray:
    """The angle between each body's z axis and the vertical (...) [rad]."""
    return np.arccos(np.clip(rot[..., 2, 2], -1.0, 1.0))


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp([w]×) (..., 3, 3) of rotation vectors w (..., 3) [rad]."""
    angle = np.linalg.norm(w, axis=-1)[..., None, None]
    k = np.zeros((*w.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    small = angle < 1e-12
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / (safe * safe))
    return np.eye(3) + a * k + b * (k @ k)


def physics_step(body: Body, rpm_cmd: np.ndarray, quad: Quad, dt_s: float) -> Body:
    """One physics step of dt_s (in place): the rotors lag toward rpm_cmd (clipped to
    [0, max_rpm]), then forces and torques, semi-implicit Euler for the translation and the body
    rates, the exact rotation of the rates for the attitude. The ground (z = 0) stops a fall."""
    target = np.clip(rpm_cmd, 0.0, quad.max_rpm)
    body.rpm += (target - body.rpm) * (1.0 - math.exp(-dt_s / quad.rotor_tau_s))
    sq = body.rpm * body.rpm
    f = quad.kf * sq
    thrust = f.sum(axis=-1)
    arm = quad.arm_m / math.sqrt(2.0)
    torque = np.stack(
        [
            arm * (f[..., 0] + f[..., 1] - f[..., 2] - f[..., 3]),
            arm * (-f[..., 0] + f[..., 1] + f[..., 2] - f[..., 3]),
            quad.km * (-sq[..., 0] + sq[..., 1] - sq[..., 2] + sq[..., 3]),
        ],
        axis=-1,
    )
    j = quad.inertia
    torque -= np.cross(body.omega, j * body.omega)
    body.vel += dt_s * (body.rot[..., :, 2] * (thrust / quad.mass_kg)[..., None])
    body.vel[..., 2] -= dt_s * GRAVITY_MPS2
    body.pos += dt_s * body.vel
    body.omega += dt_s * torque / j
    body.rot = body.rot @ _exp_so3(dt_s * body.omega)
    below = body.pos[..., 2] < 0.0
    if below.any():  # on the ground: no further down, no sliding, no spinning
        body.pos[..., 2] = np.where(below, 0.0, body.pos[..., 2])
        body.vel[below] = 0.0
        body.omega[below] = 0.0
    return body


def limit_tilt(force: np.ndarray, weight_n: float) -> None:
    """The position stage's force (..., 3) [N] held, in place, to a thrust direction within
    MAX_TILT_RAD of vertical and a vertical part of at least MIN_LIFT of the weight, as PX4's
    position controller holds it (MPC_TILTMAX_AIR, MPC_THR_MIN). DSLPIDControl has no such
    limit: a setpoint a metre or more away would have it lean past 60° and fall."""
    np.maximum(force[..., 2], MIN_LIFT * weight_n, out=force[..., 2])
    horizontal = np.linalg.norm(force[..., :2], axis=-1)
    most = force[..., 2] * math.tan(MAX_TILT_RAD)
    scale = np.where(horizontal > most, most / np.maximum(horizontal, 1e-12), 1.0)
    force[..., :2] *= scale[..., None]


def pid_rpm(
    body: Body,
    pid: Pid,
    target_pos: np.ndarray,
    target_vel: np.ndarray,
    target_yaw: np.ndarray,
    quad: Quad,
    dt_s: float,
) -> np.ndarray:
    """DSLPIDControl.computeControl for every drone (its memory `pid` updated in place): the
    rotor speeds [rpm] (..., 4) that track target_pos, target_vel (..., 3) at target_yaw (...)."""
    pos_e = target_pos - body.pos
    vel_e = target_vel - body.vel
    pid.int_pos = np.clip(pid.int_pos + pos_e * dt_s, -POS_INTEGRAL_LIMIT, POS_INTEGRAL_LIMIT)
    force = KP_FORCE * pos_e + KI_FORCE * pid.int_pos + KD_FORCE * vel_e
    force[..., 2] += quad.weight_n
    limit_tilt(force, quad.weight_n)
    z_body = body.rot[..., :, 2]
    scalar = np.maximum(0.0, np.einsum("...i,...i->...", force, z_body))
    thrust_pwm = (np.sqrt(scalar / (4 * quad.kf)) - PWM_TO_RPM_CONST) / PWM_TO_RPM_SCALE
    # The attitude that points the body's z axis along the force, at the target yaw.
    norm = np.linalg.norm(force, axis=-1, keepdims=True)
    z_ax = np.where(norm > 1e-9, force / np.maximum(norm, 1e-9), [0.0, 0.0, 1.0])
    x_c = np.stack([np.cos(target_yaw), np.sin(target_yaw), np.zeros_like(target_yaw)], -1)
    y_ax = np.cross(z_ax, x_c)
    y_ax /= np.linalg.norm(y_ax, axis=-1, keepdims=True)
    x_ax = np.cross(y_ax, z_ax)
    target_rot = np.stack([x_ax, y_ax, z_ax], axis=-1)  # columns
    e = np.swapaxes(target_rot, -1, -2) @ body.rot - np.swapaxes(body.rot, -1, -2) @ target_rot
    rot_e = np.stack([e[..., 2, 1], e[..., 0, 2], e[..., 1, 0]], axis=-1)
    rpy = euler(body.rot)
    # The Euler angles' change, wrapped: a yaw through ±π is a small turn, not a spin.
    rates = np.angle(np.exp(1j * (rpy - pid.last_rpy))) / dt_s
    pid.last_rpy = rpy
    pid.int_rot = np.clip(pid.int_rot - rot_e * dt_s, -ROT_INTEGRAL_LIMIT, ROT_INTEGRAL_LIMIT)
    torque = -KP_TORQUE * rot_e - KD_TORQUE * rates + KI_TORQUE * pid.int_rot
    torque = np.clip(torque, -TORQUE_LIMIT_PWM, TORQUE_LIMIT_PWM)
    pwm = np.clip(thrust_pwm[..., None] + torque @ MIXER.T, PWM_MIN, PWM_MAX)
    return PWM_TO_RPM_SCALE * pwm + PWM_TO_RPM_CONST
