"""Point-mass dynamics: exact zero-order hold and the symmetric element-wise clip."""

import numpy as np

from sim.dynamics import MODELS, point_mass


def test_zero_order_hold_update_is_exact_for_constant_acceleration():
    rng = np.random.default_rng(1)
    pos, vel = rng.normal(size=(3, 4, 2)), rng.normal(size=(3, 4, 2))
    u = rng.uniform(-1, 1, size=(3, 4, 2))
    state = point_mass.State(pos, vel)
    for _ in range(20):
        state = point_mass.step(state, u, point_mass.Params(), 0.05)
    t = 20 * 0.05  # closed form under constant acceleration
    np.testing.assert_allclose(state.pos, pos + t * vel + 0.5 * t * t * u, atol=1e-12)
    np.testing.assert_allclose(state.vel, vel + t * u, atol=1e-12)


def test_acceleration_clip_is_symmetric_and_element_wise():
    state = point_mass.State(np.zeros((1, 1, 3)), np.zeros((1, 1, 3)))
    nxt = point_mass.step(state, np.array([[[5.0, -5.0, 0.3]]]), point_mass.Params(1.0), 1.0)
    np.testing.assert_allclose(nxt.vel, [[[1.0, -1.0, 0.3]]])


def test_registry_matches_modules_on_disk():
    from pathlib import Path

    folder = Path(point_mass.__file__).parent
    on_disk = {p.stem for p in folder.glob("*.py") if p.stem != "__init__"}
    assert set(MODELS) == on_disk
    from sim.choices import MODELS as OFFERED  # what the CLI and swarm file offer

    assert tuple(MODELS) == OFFERED


def test_every_model_keeps_the_registry_s_contract():
    """What every simulation path calls of a model: params, initial, observe, step, brake."""
    from sim.scenario import Scenario

    # How far from its start and its rest a robot may begin: a quadrotor has taken off to it
    # under its PID, the others are placed.
    settled = {"quadrotor": (0.02, 0.01)}
    for name, dyn in MODELS.items():
        sc = Scenario(4, 2, dynamics=name)
        pos = np.random.default_rng(0).normal(size=(2, 4, 2))
        params = dyn.params(sc)
        state = dyn.initial(pos, None, params)
        seen, vel = dyn.observe(state)
        near, still = settled.get(name, (1e-12, 0.0))
        np.testing.assert_allclose(seen, pos, atol=near)
        assert np.abs(vel).max() <= still, f"{name}: not at rest"
        moving = dyn.step(state, np.full((2, 4, 2), 0.5), params, sc.dt_s)
        assert dyn.observe(moving)[1].any(), f"{name}: an acceleration moved nothing"
        brake = dyn.brake(moving, params, sc.dt_s)
        after = dyn.observe(dyn.step(moving, brake, params, sc.dt_s))[1]
        if np.isfinite(brake).all():  # a firmware watchdog: the robot stops within a period
            assert np.abs(after).max() < 1e-12, f"{name}: braking did not stop it"
        elif name == "quadrotor":  # the autopilot holds its last setpoint: it flies on
            assert np.abs(after).min() > 1e-3, f"{name}: stopped without a watchdog"
        else:  # no watchdog: the robot keeps its last command (and so its speed)
            np.testing.assert_allclose(
                np.linalg.norm(after, axis=-1), np.linalg.norm(dyn.observe(moving)[1], axis=-1)
            )


def test_a_scenario_names_a_model_of_the_registry():
    import pytest

    from agent.errors import ConfigError
    from sim.scenario import Scenario

    assert Scenario(4, 2).dynamics == "point_mass"
    with pytest.raises(ConfigError, match="dynamics: 'hovercraft' is not a model"):
        Scenario(4, 2, dynamics="hovercraft")
