"""The differential-drive model: feedback linearization of the offset point, the Turtlebot3's
wheel limits, command truncation and motor ticks, and no command timeout."""

import numpy as np
import pytest

from agent import unicycle as uni
from agent.errors import ConfigError
from sim.dynamics import unicycle
from sim.rollout import rollout
from sim.scenario import Scenario, draw_initial_positions

BURGER = uni.Robot()


def _offset_path(theta0, v0, w0, a, alpha, d, t):
    """The offset point at times t (either side of 0) of a unicycle with constant
    (v̇, ω̇) = (a, alpha), integrated from eq. (20) alone: independent of the closed forms."""
    from scipy.integrate import solve_ivp

    def f(_, s):
        return [s[3] * np.cos(s[2]), s[3] * np.sin(s[2]), s[4], a, alpha]

    out = []
    for target in t:
        if target == 0:
            s = [0.0, 0.0, theta0, v0, w0]
        else:
            s = solve_ivp(f, (0, target), [0, 0, theta0, v0, w0], rtol=1e-12, atol=1e-14).y[:, -1]
        out.append([s[0] + d * np.cos(s[2]), s[1] + d * np.sin(s[2])])
    return np.array(out)


def test_the_transfer_gives_the_offset_point_the_policy_s_acceleration():
    rng = np.random.default_rng(3)
    robot = uni.Robot(wheel_speed_mps=1e9)  # no wheel limit: the linearization alone
    for _ in range(5):
        theta, v, w = rng.uniform(-np.pi, np.pi), rng.uniform(-0.2, 0.2), rng.uniform(-2, 2)
        u = rng.uniform(-1, 1, size=2)
        dt = 1.0
        nxt = uni.transfer(np.array(theta), np.array([v, w]), u, dt, robot)
        a, alpha = (nxt - [v, w]) / dt
        h = 1e-3
        p = _offset_path(theta, v, w, a, alpha, robot.offset_m, [-h, 0.0, h])
        accel = (p[2] - 2 * p[1] + p[0]) / (h * h)  # central: O(h²)
        np.testing.assert_allclose(accel, u, atol=1e-4)


def test_commands_respect_each_wheel_and_keep_their_curvature():
    rng = np.random.default_rng(0)
    theta = rng.uniform(-np.pi, np.pi, size=(4, 50))
    twist = rng.uniform(-0.3, 0.3, size=(4, 50, 2)) * [1, 10]
    u = rng.uniform(-1, 1, size=(4, 50, 2))
    free = uni.transfer(theta, twist, u, 0.05, uni.Robot(wheel_speed_mps=1e9))
    cmd = uni.transfer(theta, twist, u, 0.05, BURGER)
    half = 0.5 * BURGER.wheel_separation_m
    need = np.abs(cmd[..., 0]) + half * np.abs(cmd[..., 1])
    assert (need <= BURGER.wheel_speed_mps + 1e-12).all()
    scaled = ~np.isclose(free, cmd).all(-1)
    assert scaled.sum() > 10  # the sample does reach the limits
    np.testing.assert_allclose(  # the same curvature: cmd is free times one factor
        cmd[..., 0] * free[..., 1], cmd[..., 1] * free[..., 0], atol=1e-12
    )
    assert np.isclose(BURGER.max_turn_radps, 2.635)


def test_the_firmware_truncates_to_hundredths_and_saturates_each_wheel():
    got = uni.truncate(np.array([[0.29, -0.29], [0.005, 0.07], [0.2108, -2.635]]), BURGER)
    np.testing.assert_allclose(got, [[0.28, -0.28], [0.0, 0.07], [0.21, -2.63]])
    # 0.2 m/s while turning at 2 rad/s asks the outer wheel for 0.28 m/s: it gives 0.2108
    v, w = uni.firmware(np.array([0.2, 2.0]), BURGER)
    right, left = v + 0.08 * w, v - 0.08 * w
    assert np.isclose(right, BURGER.wheel_speed_mps) and np.isclose(left, 0.04)
    assert w < 2.0  # the path bends less than asked: why the agent scales jointly


def test_drive_follows_the_exact_arc():
    pose = np.array([1.0, 2.0, 0.3])
    w = 0.5
    lap = uni.drive(pose, np.array([0.2, w]), 2 * np.pi / w)
    np.testing.assert_allclose(lap, pose, atol=1e-12)  # a full circle comes back
    half = uni.drive(pose, np.array([0.2, w]), np.pi / w)  # half a circle: the diameter
    assert np.isclose(np.linalg.norm(half[:2] - pose[:2]), 2 * 0.2 / w)
    line = uni.drive(pose, np.array([0.2, 0.0]), 1.0)
    np.testing.assert_allclose(line, [1 + 0.2 * np.cos(0.3), 2 + 0.2 * np.sin(0.3), 0.3])


def _one_robot(theta=0.0):
    params = unicycle.Params(BURGER, a_max=1.0)
    state = unicycle.initial(np.zeros((1, 1, 2)), None, params)
    pose = uni.axle_pose(np.zeros((1, 1, 2)), np.full((1, 1), theta), BURGER.offset_m)
    return unicycle.State(pose, state.twist, state.pending, state.wheels, BURGER), params


def test_a_command_waits_for_the_next_20_ms_motor_tick():
    state, params = _one_robot()
    cmd = np.array([[[0.1, 0.0]]])
    first = unicycle.drive(state, cmd, params, 0.05)  # t = 0: a tick at once
    assert np.isclose(first.pose[0, 0, 0] - state.pose[0, 0, 0], 0.1 * 0.05)
    late = unicycle.drive(first, np.array([[[0.2, 0.0]]]), params, 0.05)  # t = 50 ms: tick at 60
    moved = late.pose[0, 0, 0] - first.pose[0, 0, 0]
    assert np.isclose(moved, 0.1 * 0.01 + 0.2 * 0.04)
    assert np.isclose(late.time_s, 0.1)


def test_a_robot_without_commands_keeps_driving_as_a_turtlebot3_does():
    start, params = _one_robot()
    state = unicycle.drive(start, np.array([[[0.15, 0.0]]]), params, 0.05)
    for _ in range(40):  # two seconds of silence: no firmware timeout
        state = unicycle.step(state, unicycle.brake(state, params, 0.05), params, 0.05)
    np.testing.assert_allclose(state.wheels, [[[0.15, 0.0]]])
    assert np.isclose(state.pose[0, 0, 0] - start.pose[0, 0, 0], 0.15 * 41 * 0.05)


def test_a_robot_on_the_batch_moves_as_it_does_alone():
    """The batched model and one robot's computation give the same numbers."""
    sc = Scenario(6, 2, dynamics="unicycle")
    params = unicycle.params(sc)
    pos = draw_initial_positions(sc, 3, seed=2)
    u = np.random.default_rng(1).uniform(-1, 1, size=(20, 3, 6, 2))
    batch = unicycle.initial(pos, None, params)
    alone = {
        (b, i): unicycle.State(*(x[b : b + 1, i : i + 1] for x in fields), BURGER)
        for b in range(3)
        for i in range(6)
        for fields in [(batch.pose, batch.twist, batch.pending, batch.wheels)]
    }
    for t in range(20):
        batch = unicycle.step(batch, u[t], params, sc.dt_s)
        for (b, i), s in alone.items():
            alone[b, i] = unicycle.step(s, u[t][b : b + 1, i : i + 1], params, sc.dt_s)
    for (b, i), s in alone.items():
        np.testing.assert_array_equal(s.pose[0, 0], batch.pose[b, i])
        np.testing.assert_array_equal(s.twist[0, 0], batch.twist[b, i])


def test_the_expert_segregates_turtlebots_through_the_transfer():
    from sim import controllers

    sc = Scenario(20, 5, dynamics="unicycle")
    pos0 = draw_initial_positions(sc, 4, seed=0)
    run = rollout(sc, lambda p, v: controllers.expert(p, v, sc), pos0, 3000, every=100)
    assert run.metrics["success"][-1].all()
    speed = np.linalg.norm(run.final_vel, axis=-1)
    assert speed.max() < 0.05  # and comes to rest


def test_robot_constants_are_checked_by_name():
    with pytest.raises(ConfigError, match="dim: 3 is not a unicycle"):
        Scenario(4, 2, dim=3, dynamics="unicycle")
    with pytest.raises(ConfigError, match=r"robot.wheel_radius_m: not a robot constant"):
        Scenario(4, 2, dynamics="unicycle", robot={"wheel_radius_m": 0.03})
    with pytest.raises(ConfigError, match=r"robot.offset_m: -0.1 must be a number > 0"):
        Scenario(4, 2, dynamics="unicycle", robot={"offset_m": -0.1})
    with pytest.raises(ConfigError, match=r"robot: .* no meaning for a point mass"):
        Scenario(4, 2, robot={"offset_m": 0.1})
    sc = Scenario(4, 2, dynamics="unicycle", robot={"offset_m": 0.15})
    assert unicycle.params(sc).robot.offset_m == 0.15
