"""Point-mass double integrator with an exact zero-order-hold update (SPEC a), 2D or 3D."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Params:
    a_max: float = 1.0  # element-wise acceleration bound [m/s²]


@dataclass(frozen=True)
class State:
    pos: np.ndarray  # (B, N, D) position [m; world frame]
    vel: np.ndarray  # (B, N, D) velocity [m/s; world frame]


def step(state: State, action: np.ndarray, params: Params, dt_s: float) -> State:
    """r⁺ = r + dt·v + ½dt²·u, v⁺ = v + dt·u, with u clipped element-wise to ±a_max."""
    u = np.clip(action, -params.a_max, params.a_max)
    pos = state.pos + dt_s * state.vel + (0.5 * dt_s * dt_s) * u
    vel = state.vel + dt_s * u
    return State(pos=pos, vel=vel)
