"""Velocity from positions: converges on constant velocity, coasts through missing frames."""

import numpy as np
import pytest

from agent.errors import ConfigError
from agent.estimation import MAX_COAST_FRAMES, KalmanParams, VelocityEstimator


def test_estimates_a_constant_velocity_from_noisy_positions():
    rng = np.random.default_rng(0)
    est = VelocityEstimator(2, 0.05)
    v_true = np.array([0.4, -0.2])
    for t in range(100):
        pos = np.array([1.0, 2.0]) + v_true * 0.05 * t + rng.normal(scale=0.002, size=2)
        _, vel = est.step(pos)
    np.testing.assert_allclose(vel, v_true, atol=0.03)


def test_missing_frames_predict_and_grow_the_uncertainty():
    est = VelocityEstimator(3, 0.05)
    for t in range(40):
        est.step(np.array([0.5 * 0.05 * t, 0.0, 1.0]))
    sigma_before = est.velocity_sigma.copy()
    pos, vel = est.step(None)  # a dropped frame: coast
    assert pos[0] == pytest.approx(0.5 * 0.05 * 40, abs=0.01)
    assert vel[0] == pytest.approx(0.5, abs=0.05)
    assert np.all(est.velocity_sigma > sigma_before)


def test_nothing_before_the_first_frame_and_bad_settings_are_refused():
    est = VelocityEstimator(2, 0.05)
    assert est.step(None) is None
    with pytest.raises(ConfigError, match="pos_noise_m"):
        KalmanParams(pos_noise_m=0.0)
    with pytest.raises(ConfigError, match="dt_s"):
        VelocityEstimator(2, 0.0)


def test_a_gap_of_missing_frames_is_coasted_not_read_as_one_periods_motion():
    """2 m/s along x, 10 frames, then 5 frames lost: coasted, the next position agrees with
    the estimate; read as one period's motion it would give 7.8 m/s."""
    coasted, naive = VelocityEstimator(2, 0.05), VelocityEstimator(2, 0.05)
    for t in range(10):
        for est in (coasted, naive):
            est.step(np.array([0.1 * t, 0.0]))
    coasted.coast(5)
    assert coasted.step(np.array([1.5, 0.0]))[1][0] == pytest.approx(2.0, abs=0.05)
    assert naive.step(np.array([1.5, 0.0]))[1][0] > 5.0


def test_a_gap_too_long_to_coast_restarts_the_filter():
    est = VelocityEstimator(2, 0.05)
    for t in range(10):
        est.step(np.array([0.1 * t, 0.0]))
    est.coast(MAX_COAST_FRAMES + 1)
    pos, vel = est.step(np.array([50.0, 1.0]))  # started again where the robot is now
    np.testing.assert_allclose(pos, [50.0, 1.0])
    np.testing.assert_allclose(vel, [0.0, 0.0])


@pytest.mark.parametrize(("dim", "dt_s"), [(2, 0.05), (3, 0.02)])
def test_the_compiled_filter_gives_filterpy_s_estimates(dim, dt_s):
    """The compiled predict and update (agent.kernel.kalman_step) against filterpy's own
    methods, frame by frame: noisy positions of a robot that turns and brakes, a fifth of the
    frames missing, a gap coasted; the state and covariance agree to 1e-12."""
    rng = np.random.default_rng(dim)
    compiled, reference = VelocityEstimator(dim, dt_s), VelocityEstimator(dim, dt_s, compiled=False)
    pos, vel = np.zeros(dim), np.zeros(dim)
    for t in range(400):
        vel += np.clip(rng.normal(0, 1, dim), -1, 1) * dt_s
        pos += vel * dt_s
        frame = None if rng.random() < 0.2 else pos + rng.normal(0, 0.002, dim)
        if t == 200:
            for est in (compiled, reference):
                est.coast(7)
        a, b = compiled.step(frame), reference.step(frame)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_allclose(a[1], b[1], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(compiled.kf.x, reference.kf.x, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(compiled.kf.P, reference.kf.P, rtol=1e-12, atol=1e-15)
    assert np.linalg.norm(compiled.kf.x[dim:] - vel) < 0.2  # and it tracked the robot
