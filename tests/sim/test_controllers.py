"""Expert and local controllers: equilibria, the potential's gradient, and a naive reference."""

import numpy as np
import pytest

from sim import controllers
from sim.dynamics import point_mass
from sim.scenario import Scenario, draw_initial_positions


def settle(scenario: Scenario, pos0: np.ndarray, steps: int) -> np.ndarray:
    state = point_mass.State(pos0, np.zeros_like(pos0))
    for _ in range(steps):
        u = controllers.expert(state.pos, state.vel, scenario)
        state = point_mass.step(state, u, point_mass.Params(), scenario.dt_s)
    return state.pos


@pytest.mark.parametrize(("n_groups", "expected"), [(1, 5.0), (2, 10.0)])
@pytest.mark.parametrize("dim", [2, 3])
def test_two_robots_settle_at_their_desired_distance(n_groups, expected, dim):
    scenario = Scenario(2, n_groups, dim=dim, d_same_m=5.0, d_diff_m=10.0)
    pos0 = np.zeros((1, 2, dim))
    pos0[0, 1, 0] = 1.5
    pos = settle(scenario, pos0, 3000)
    assert np.linalg.norm(pos[0, 0] - pos[0, 1]) == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("dim", [2, 3])
def test_gradient_matches_finite_differences_of_the_potential(dim):
    scenario = Scenario(6, 2, dim=dim)
    pos = draw_initial_positions(scenario, 1, seed=3)
    at_rest = np.zeros_like(pos)
    grad = -controllers.potential_control(pos, at_rest, scenario, None)  # Σ_j ∇_{r_i} U_ij
    h = 1e-6
    numeric = np.zeros_like(pos)
    for i in range(6):
        for k in range(dim):
            plus, minus = pos.copy(), pos.copy()
            plus[0, i, k] += h
            minus[0, i, k] -= h
            du = controllers.potential(plus, scenario) - controllers.potential(minus, scenario)
            numeric[0, i, k] = du[0] / (2 * h)
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-6)


def naive_control(pos, vel, scenario, radius_m):
    """Per-trial, per-pair transcription of SPEC (b)/(c), without clip or goal."""
    b, n, _ = pos.shape
    d = scenario.d_matrix
    out = np.zeros_like(pos)
    for t in range(b):
        for i in range(n):
            for j in range(n):
                r = pos[t, i] - pos[t, j]
                dist = np.linalg.norm(r)
                if j == i or (radius_m is not None and dist >= radius_m):
                    continue
                grad = scenario.alpha * (dist - d[i, j]) * (1 + 1 / dist**2) * r / dist
                out[t, i] -= (vel[t, i] - vel[t, j]) + grad
            out[t, i] -= vel[t, i]
    return out


@pytest.mark.parametrize("radius_m", [None, 4.0])
@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_kernel_matches_a_per_pair_reference(radius_m, dim):
    scenario = Scenario(75, 3, dim=dim)
    rng = np.random.default_rng(0)
    pos = draw_initial_positions(scenario, 4, seed=1)
    vel = rng.normal(size=pos.shape)
    fast = controllers.potential_control(pos, vel, scenario, radius_m)
    np.testing.assert_allclose(fast, naive_control(pos, vel, scenario, radius_m), atol=1e-9)
    # any layout and dtype of input: a strided float32 view gives its float64 copy's answer
    view = pos.astype(np.float32).transpose(0, 2, 1).copy().transpose(0, 2, 1)
    assert not view.flags.c_contiguous
    np.testing.assert_array_equal(
        controllers.potential_control(view, vel, scenario, radius_m),
        controllers.potential_control(view.astype(float), vel, scenario, radius_m),
    )


def test_local_controller_ignores_robots_out_of_range():
    scenario = Scenario(4, 2, radius_m=3.0)
    pos = np.array([[[0, 0], [1, 0], [0, 2], [10, 10]]], dtype=float)
    vel = np.zeros_like(pos)
    moved = pos.copy()
    moved[0, 3] = [20, -7]  # still out of everyone's range
    np.testing.assert_array_equal(
        controllers.local(pos, vel, scenario)[0, :3], controllers.local(moved, vel, scenario)[0, :3]
    )
    # ...while the expert feels it.
    assert not np.allclose(
        controllers.expert(pos, vel, scenario)[0, :3],
        controllers.expert(moved, vel, scenario)[0, :3],
    )


def test_expert_output_is_clipped_and_goal_pulls_towards_the_goal():
    scenario = Scenario(2, 1, goal=(100.0, 0.0))
    pos = np.array([[[0.0, 0.0], [5.0, 0.0]]])  # at equilibrium: only the goal acts
    u = controllers.expert(pos, np.zeros_like(pos), scenario)
    assert np.all(np.abs(u) <= scenario.a_max)
    assert np.all(u[0, :, 0] > 0) and np.allclose(u[0, :, 1], 0)
