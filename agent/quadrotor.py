"""The point a quadrotor follows: what its agent computes from the policy's acceleration and sends
to the autopilot as its setpoint (SPEC i). The simulated drones (sim.dynamics.quadrotor) and the
MAVLink back end (agent.mavlink_drive) both take it from here.

The point is a point mass the policy drives: r⁺ = r + T·v + ½T²·u, v⁺ = v + T·u from the point's
own last state, not from the drone's measured one (a PID chasing a target always T·v ahead of
the drone feeds velocity back positively). It restarts, at rest, at the drone's measured
position when the drone has fallen `reanchor_m` behind it. Its values are kept in float32, the
precision a MAVLink setpoint carries and an autopilot holds, so that a setpoint sent and the
point it came from are the same numbers.

In 2D (fixed height) the point moves in x, y and the setpoint's z is the flight altitude with
v_z = 0; in 3D all three axes move.
"""

from __future__ import annotations

import numpy as np


def as_sent(x: np.ndarray) -> np.ndarray:
    """x rounded to float32 (as float64): what a MAVLink setpoint field holds."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def advance(
    pos: np.ndarray,
    vel: np.ndarray,
    measured: np.ndarray,
    u: np.ndarray,
    dt_s: float,
    reanchor_m: float,
    floor_m: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The point's next position and velocity (..., D) from its own (pos, vel), the drone's
    measured position and the policy's acceleration u (already clipped) [m, m/s, m/s²]. In 3D
    the point stays at floor_m or above (it stops there, as on a floor): the policy does not
    know the ground, and a swarm that drifts down would fly into it."""
    lost = np.linalg.norm(measured - pos, axis=-1, keepdims=True) > reanchor_m
    if lost.any():
        pos = np.where(lost, measured, pos)
        vel = np.where(lost, 0.0, vel)
    new_pos, new_vel = pos + dt_s * vel + (0.5 * dt_s * dt_s) * u, vel + dt_s * u
    if pos.shape[-1] == 3:
        low = new_pos[..., 2] < floor_m
        if low.any():
            new_pos[..., 2] = np.where(low, floor_m, new_pos[..., 2])
            new_vel[..., 2] = np.where(low, np.maximum(new_vel[..., 2], 0.0), new_vel[..., 2])
    return as_sent(new_pos), as_sent(new_vel)


def at_height(x: np.ndarray, z: float) -> np.ndarray:
    """World-frame vectors (..., 3) of x (..., D): in 2D with z as their third coordinate."""
    if x.shape[-1] == 3:
        return x
    return np.concatenate([x, np.full((*x.shape[:-1], 1), z)], axis=-1)


def setpoint(pos: np.ndarray, vel: np.ndarray, altitude_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The autopilot's world-frame setpoint (..., 3) for a point (..., D): in 2D at the fixed
    altitude, not climbing."""
    return at_height(pos, as_sent(altitude_m)), at_height(vel, 0.0)
