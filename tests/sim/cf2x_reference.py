"""The numpy array form of sim.cf2x's physics step and DSL PID (the equations as written,
over any leading axes): the reference the compiled kernels are tested against."""

from __future__ import annotations

import math

import numpy as np

from sim.cf2x import (
    GRAVITY_MPS2,
    KD_FORCE,
    KD_TORQUE,
    KI_FORCE,
    KI_TORQUE,
    KP_FORCE,
    KP_TORQUE,
    MAX_TILT_RAD,
    MIN_LIFT,
    MIXER,
    POS_INTEGRAL_LIMIT,
    PWM_MAX,
    PWM_MIN,
    PWM_TO_RPM_CONST,
    PWM_TO_RPM_SCALE,
    ROT_INTEGRAL_LIMIT,
    TORQUE_LIMIT_PWM,
    Body,
    Pid,
    Quad,
    euler,
)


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
