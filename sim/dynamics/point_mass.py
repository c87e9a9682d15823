"""Point-mass double integrator with an exact zero-order-hold update (SPEC a), 2D or 3D."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agent.core import braking
from agent.errors import ConfigError

if TYPE_CHECKING:
    from sim.scenario import Scenario


@dataclass(frozen=True)
class Params:
    a_max: float = 1.0  # element-wise acceleration bound [m/s²]


@dataclass(frozen=True)
class State:
    pos: np.ndarray  # (B, N, D) position [m; world frame]
    vel: np.ndarray  # (B, N, D) velocity [m/s; world frame]


def params(scenario: Scenario) -> Params:
    if scenario.robot:
        raise ConfigError(f"robot: {dict(scenario.robot)} has no meaning for a point mass")
    return Params(a_max=scenario.a_max)


def initial(pos: np.ndarray, vel: np.ndarray | None = None, params: Params | None = None) -> State:
    """Robots at pos (B, N, D) [m], at rest unless vel (B, N, D) [m/s] is given (copies)."""
    return State(pos.copy(), np.zeros_like(pos) if vel is None else vel.copy())


def observe(state: State) -> tuple[np.ndarray, np.ndarray]:
    return state.pos, state.vel


def step(state: State, action: np.ndarray, params: Params, dt_s: float) -> State:
    """r⁺ = r + dt·v + ½dt²·u, v⁺ = v + dt·u, with u clipped element-wise to ±a_max."""
    u = np.clip(action, -params.a_max, params.a_max)
    pos = state.pos + dt_s * state.vel + (0.5 * dt_s * dt_s) * u
    vel = state.vel + dt_s * u
    return State(pos=pos, vel=vel)


def brake(state: State, params: Params, dt_s: float) -> np.ndarray:
    """The deceleration that stops each robot within a period, as far as a_max allows."""
    return braking(state.vel, dt_s, params.a_max)
