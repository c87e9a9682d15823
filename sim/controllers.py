"""The centralized expert (SPEC b) and the local controller (SPEC c), one compiled code path.

Both are u_i = clip(−Σ_j m_ij (v_i − v_j) − Σ_j m_ij ∇_{r_i}U_ij − v_i + g_i, ±a_max) with the
Santos potential U_ij(r) = α(½(r − d_ij)² + ln r + d_ij/r). The expert sums over all robots
(m_ij = 1); the local controller only over neighbours with ‖r_ij‖ < R and has no goal term.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import StrEnum

import numpy as np
from numba import njit, types

from sim.scenario import Scenario

Controller = Callable[[np.ndarray, np.ndarray, Scenario], np.ndarray]


class ControllerName(StrEnum):
    CENTRALIZED = "centralized"
    LOCAL = "local"


# The pair sums in one compiled loop (numba): each pair once, its force added to both robots
# (U_ij = U_ji). At N = 20 a call is one tenth of the numpy array version's time, where some
# thirty small array operations cost more than their arithmetic; at N = 100 to 200, B = 20 to
# 40, it is 1.3 to 1.8 times faster. Compiled at first import, then loaded from numba's cache.
_ARRAY3 = types.Array(types.float64, 3, "C", readonly=True)
_PAIR_SIGNATURE = types.void(
    _ARRAY3,  # pos (B, N, D)
    _ARRAY3,  # vel (B, N, D)
    types.Array(types.float64, 2, "C", readonly=True),  # α·d_ij (N, N), symmetric
    types.float64,  # α
    types.float64,  # R² (inf: every pair)
    types.Array(types.float64, 3, "C"),  # out (B, N, D)
)


@njit(_PAIR_SIGNATURE, cache=True, nogil=True)
def _pair_sums(pos, vel, alpha_d, alpha, radius2, out):  # pragma: no cover (compiled)
    """out_i = −Σ_j [(v_i − v_j) + c_ij (r_i − r_j)] − v_i over pairs with ‖r_ij‖² < radius2,
    c_ij = (α − α·d_ij/‖r_ij‖)(1 + 1/‖r_ij‖²), so that c_ij (r_i − r_j) = ∇_{r_i} U_ij."""
    b, n, dim = pos.shape
    for t in range(b):
        for i in range(n):
            for k in range(dim):
                out[t, i, k] = -vel[t, i, k]
        for i in range(n):
            for j in range(i + 1, n):
                d2 = 0.0
                for k in range(dim):
                    dx = pos[t, i, k] - pos[t, j, k]
                    d2 += dx * dx
                if d2 >= radius2:
                    continue
                c = (alpha - alpha_d[i, j] / math.sqrt(d2)) * (1.0 + 1.0 / d2)
                for k in range(dim):
                    f = (vel[t, i, k] - vel[t, j, k]) + c * (pos[t, i, k] - pos[t, j, k])
                    out[t, i, k] -= f
                    out[t, j, k] += f


def goal_pull(pos: np.ndarray, goal: np.ndarray, alpha: float, a_max: float) -> np.ndarray:
    """g_i = α·a_max·min(1, ‖r_g − r_i‖/20)·(r_g − r_i)/‖r_g − r_i‖.

    pos: (B, N, D); goal: (D,) one goal for all trials, or (B, D) one per trial.
    """
    goal = np.asarray(goal, dtype=float)
    offset = (goal[:, None, :] if goal.ndim == 2 else goal) - pos
    dist = np.linalg.norm(offset, axis=-1, keepdims=True)
    gain = alpha * a_max * np.minimum(1.0, dist / 20.0)
    return gain * offset / np.maximum(dist, 1e-12)


def goal_term(pos: np.ndarray, scenario: Scenario) -> np.ndarray | float:
    """The scenario's goal pull, or 0 without a goal."""
    if scenario.goal is None:
        return 0.0
    return goal_pull(pos, np.asarray(scenario.goal), scenario.alpha, scenario.a_max)


def potential_control(
    pos: np.ndarray, vel: np.ndarray, scenario: Scenario, radius_m: float | None
) -> np.ndarray:
    """Unclipped −Σ m_ij v_ij − Σ m_ij ∇U_ij − v_i, with no goal term; (B, N, D) -> (B, N, D).

    radius_m=None sums over all robots (m_ij = 1), else over neighbours closer than radius_m.
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    vel = np.ascontiguousarray(vel, dtype=np.float64)
    radius2 = math.inf if radius_m is None else float(radius_m) ** 2
    out = np.empty_like(pos)
    _pair_sums(pos, vel, scenario.alpha_d, float(scenario.alpha), radius2, out)
    return out


def clip_in_place(u: np.ndarray, a_max: float) -> np.ndarray:
    """u with each component held to [−a_max, a_max], in place (np.clip's own dispatch costs
    several times its arithmetic on a swarm's arrays)."""
    np.maximum(u, -a_max, out=u)
    return np.minimum(u, a_max, out=u)


def expert(pos: np.ndarray, vel: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Centralized expert u* (SPEC b), clipped. pos, vel: (B, N, D) -> (B, N, D) [m/s²]."""
    u = potential_control(pos, vel, scenario, radius_m=None)
    if scenario.goal is not None:
        u += goal_term(pos, scenario)
    return clip_in_place(u, scenario.a_max)


def local(pos: np.ndarray, vel: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Local controller u^loc (SPEC c): neighbours with ‖r_ij‖ < R, no goal term, clipped."""
    u = potential_control(pos, vel, scenario, radius_m=scenario.radius_m)
    return clip_in_place(u, scenario.a_max)


def pair_potential(r: np.ndarray, d: np.ndarray, alpha: float) -> np.ndarray:
    """The Santos pair potential U_ij at distances r [m] and desired distances d [m]."""
    return alpha * (0.5 * (r - d) ** 2 + np.log(r) + d / r)


def potential(pos: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Total Santos potential Σ_{i<j} U_ij per trial, shape (B,). For tests and diagnostics."""
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    r = np.linalg.norm(diff, axis=-1)
    iu = np.triu_indices(pos.shape[1], 1)
    r, d = r[:, iu[0], iu[1]], scenario.d_matrix[iu]
    return pair_potential(r, d, scenario.alpha).sum(axis=1)


CONTROLLERS: dict[ControllerName, Controller] = {
    ControllerName.CENTRALIZED: expert,
    ControllerName.LOCAL: local,
}
