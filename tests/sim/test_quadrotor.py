"""The quadrotor model: a Crazyflie 2.x under its DSL PID flying the point-mass policy's loop."""

import numpy as np
import pytest

from agent.errors import ConfigError
from sim import cf2x
from sim.dynamics import quadrotor as quad
from sim.scenario import Scenario


def _params(dim=2, **robot):
    return quad.params(Scenario(4, 2, dim=dim, dynamics="quadrotor", robot=robot))


START_2D = np.array([[[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [3.0, 3.0]]])


def test_drones_take_off_to_their_start_points_and_hover_level_at_the_hover_speed():
    p = _params()
    state = quad.initial(START_2D, None, p)
    pos, vel = quad.observe(state)
    np.testing.assert_allclose(pos, START_2D, atol=1e-6)  # x, y held through the climb
    np.testing.assert_allclose(state.body.pos[..., 2], 1.0, atol=0.01)
    assert np.abs(vel).max() < 1e-3
    np.testing.assert_allclose(state.body.rpm, cf2x.Quad().hover_rpm, rtol=0.01)  # 14 468 rpm
    assert abs(cf2x.Quad().hover_rpm - 14468) < 1
    # each holds its own yaw (the golden-angle spread), level
    np.testing.assert_allclose(quad.heading(state)[0], quad.headings(4), atol=1e-3)
    assert np.degrees(cf2x.tilt(state.body.rot)).max() < 0.1


def test_a_constant_acceleration_is_flown_as_the_point_mass_flies_it():
    p = _params()
    state = quad.initial(START_2D, None, p)
    x0 = state.body.pos[..., 0].copy()
    for _ in range(40):  # 2 s at 0.5 m/s² along x
        state = quad.step(state, np.tile([0.5, 0.0], (1, 4, 1)), p, 0.05)
    np.testing.assert_allclose(state.body.pos[..., 0] - x0, 1.0, rtol=0.03)  # ½·a·t²
    np.testing.assert_allclose(state.body.vel[..., 0], 1.0, rtol=0.06)
    np.testing.assert_allclose(state.body.pos[..., 1], START_2D[..., 1], atol=0.02)
    np.testing.assert_allclose(state.body.pos[..., 2], 1.0, atol=0.02)  # height held
    env = quad.envelope(state)
    assert 1.0 < env["largest_tilt_deg"][0] < 15.0  # it leaned into it, moderately


def test_a_policy_that_brakes_stops_the_drones():
    """The expert's −v_i: drones handed over at 1 m/s come to rest (a loop that re-predicted
    the setpoint from the measured state each period would speed up instead)."""
    p = _params()
    state = quad.initial(START_2D, np.tile([1.0, -0.5], (1, 4, 1)), p)
    for _ in range(100):  # 5 s
        _, vel = quad.observe(state)
        state = quad.step(state, -vel, p, 0.05)
    assert np.linalg.norm(state.body.vel, axis=-1).max() < 0.05


def test_the_swarm_sees_measured_positions_and_the_velocity_its_agents_commanded():
    p = _params()
    state = quad.step(quad.initial(START_2D, None, p), np.full((1, 4, 2), 1.0), p, 0.05)
    pos, vel = quad.observe(state)
    np.testing.assert_array_equal(pos, state.body.pos[..., :2])
    np.testing.assert_allclose(vel, 0.05, atol=1e-3)  # v⁺ = v + T·u of the point it follows
    assert np.abs(state.body.vel[..., :2]).max() < 0.04  # the drone itself lags behind it


def test_a_drone_far_behind_its_setpoint_restarts_it_from_where_it_is():
    p = _params()
    state = quad.initial(START_2D, None, p)
    state.body.pos[0, 1, 0] += 2.0  # drone 1 blown 2 m off, beyond reanchor_m
    target = quad.command(state, np.zeros((1, 4, 2)), p, 0.05)
    assert abs(target[0, 1, 0] - state.body.pos[0, 1, 0]) < 1e-6  # float32, as sent
    np.testing.assert_allclose(target[0, 0, :2], state.target_pos[0, 0, :2])  # the others keep it
    assert (target[0, :, 2] == 1.0).all() and not target[0, :, 3:].any()  # at height, at rest


def test_a_missing_command_holds_the_last_setpoint():
    p = _params()
    state = quad.initial(START_2D, None, p)
    state = quad.step(state, np.full((1, 4, 2), 0.3), p, 0.05)
    held = quad.step(state, quad.brake(state, p, 0.05), p, 0.05)
    np.testing.assert_array_equal(held.target_pos, state.target_pos)
    np.testing.assert_array_equal(held.target_vel, state.target_vel)


def test_3d_flights_lift_a_trial_whose_start_lies_below_the_lowest_height_as_a_whole():
    p = _params(dim=3)
    start = np.array([[[0.0, 0.0, -1.0], [2.0, 0.0, 0.5], [0.0, 2.0, 3.0], [3.0, 3.0, 0.0]]])
    state = quad.initial(start, None, p)
    pos, _ = quad.observe(state)
    np.testing.assert_allclose(pos - start, np.tile([0.0, 0.0, 2.0], (1, 4, 1)), atol=0.01)
    high = start + [0.0, 0.0, 5.0]  # already above: flown where it is
    np.testing.assert_allclose(quad.observe(quad.initial(high, None, p))[0], high, atol=0.01)


def test_a_3d_swarm_told_to_descend_stops_above_the_floor():
    p = _params(dim=3)
    start = np.array([[[0.0, 0.0, 1.0], [2.0, 0.0, 1.5], [0.0, 2.0, 2.0], [3.0, 3.0, 1.2]]])
    state = quad.initial(start, None, p)
    for _ in range(200):  # 10 s of full downward acceleration
        state = quad.step(state, np.tile([0.0, 0.0, -1.0], (1, 4, 1)), p, 0.05)
    env = quad.envelope(state)
    assert env["lowest_altitude_m"][0] > 0.3  # the floor (0.5 m) less the PID's overshoot
    np.testing.assert_allclose(state.body.pos[..., 2], 0.5, atol=0.05)


def test_a_sharp_turn_stays_inside_the_safe_envelope():
    """The policy's hardest command, full acceleration reversed every second for 6 s: the
    drones stay above 0.2 m below their height and within 30° of level."""
    p = _params()
    state = quad.initial(START_2D, None, p)
    for k in range(120):
        sign = 1.0 if (k // 20) % 2 == 0 else -1.0
        state = quad.step(state, np.tile([sign, -sign], (1, 4, 1)), p, 0.05)
    env = quad.envelope(state)
    assert env["lowest_altitude_m"][0] > 0.8 and env["largest_tilt_deg"][0] < 30.0


def test_a_setpoint_metres_away_is_flown_to_without_a_fall():
    """The position stage's thrust held within 45° of vertical (as PX4 holds it): a 3 m jump
    of the setpoint, which DSL's PID alone answers by leaning past 60° and falling."""
    p = _params()
    state = quad.initial(START_2D, None, p)
    jump = np.concatenate([state.body.pos + [3.0, 0.0, 0.0], np.zeros((1, 4, 3))], axis=-1)
    for _ in range(100):  # 5 s
        state = quad.drive(state, jump, p, 0.05)
    np.testing.assert_allclose(state.body.pos, jump[..., :3], atol=0.2)
    env = quad.envelope(state)
    assert env["lowest_altitude_m"][0] > 0.6 and env["largest_tilt_deg"][0] < 60.0


@pytest.mark.parametrize(
    ("robot", "needle"),
    [
        ({"mass_kg": -1.0}, "robot.mass_kg"),
        ({"thrust_to_weight": 0.9}, "robot.thrust_to_weight"),
        ({"pid_hz": 50.0}, "robot.physics_hz / robot.pid_hz"),
        ({"physics_hz": 250.0}, "robot.physics_hz × the control period"),
        ({"propellers": 6}, "robot.propellers: not a quadrotor constant"),
        ({"altitude_m": "high"}, "robot"),
    ],
)
def test_bad_constants_are_refused_naming_the_field(robot, needle):
    with pytest.raises(ConfigError, match=needle.replace("×", ".").replace("(", r"\(")):
        _params(**robot)


def test_a_quadrotor_flies_in_2d_or_3d_only():
    with pytest.raises(ConfigError, match="dim"):
        quad.params(Scenario(4, 2, dim=1, dynamics="quadrotor"))


def test_pybullet_flies_the_same_commands_within_centimetres_of_the_numpy_model():
    """The cross-check: the same take-off, 2 s of acceleration and 3 s of braking, with
    PyBullet's rigid-body solver on the shipped URDF and with the numpy integration."""
    pytest.importorskip("pybullet")
    ends = {}
    for physics in quad.PHYSICS:
        p = _params(physics=physics)
        state = quad.initial(START_2D, None, p)
        for k in range(100):
            _, vel = quad.observe(state)
            u = np.tile([0.5, -0.3], (1, 4, 1)) if k < 40 else -vel
            state = quad.step(state, u, p, 0.05)
        ends[physics] = state.body.pos.copy()
        if state.engine is not None:
            state.engine.close()
    assert np.abs(ends["numpy"][..., :2] - START_2D).max() > 0.5  # they flew somewhere
    np.testing.assert_allclose(ends["pybullet"], ends["numpy"], atol=0.02)


def test_an_unknown_physics_engine_is_refused_naming_the_choices():
    with pytest.raises(
        ConfigError, match=r"robot.physics: 'mujoco' \(choose from numpy, pybullet\)"
    ):
        _params(physics="mujoco")
