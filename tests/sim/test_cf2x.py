"""The compiled physics step and DSL PID of sim.cf2x against their numpy array form
(tests/sim/cf2x_reference.py): the same numbers over a flight, for any batch shape."""

import numpy as np

from sim import cf2x
from tests.sim import cf2x_reference as ref


def _flying(shape, seed):
    """Drones in the air, tilted, turning, rotors spinning, and setpoints away from them."""
    rng = np.random.default_rng(seed)
    yaw = rng.uniform(-np.pi, np.pi, shape)
    body = cf2x.resting(rng.uniform(-3, 3, (*shape, 3)) + [0, 0, 4.0], yaw)
    tilt = rng.normal(scale=0.1, size=(*shape, 3))
    body.rot = body.rot @ ref._exp_so3(tilt)
    body.vel = rng.normal(scale=0.5, size=(*shape, 3))
    body.omega = rng.normal(scale=0.5, size=(*shape, 3))
    body.rpm = cf2x.Quad().hover_rpm + rng.uniform(-2000, 2000, (*shape, 4))
    pid = cf2x.Pid.at(body)
    pid.int_pos = rng.normal(scale=0.5, size=(*shape, 3))
    target = (
        body.pos + rng.normal(scale=0.3, size=(*shape, 3)),
        rng.normal(scale=1.0, size=(*shape, 3)),
        yaw + rng.normal(scale=0.1, size=shape),  # a yaw step of a radian saturates the motors
    )
    return body, pid, target


def _assert_same(a: cf2x.Body, b: cf2x.Body, pa: cf2x.Pid, pb: cf2x.Pid, tol: float):
    for name in ("pos", "vel", "rot", "omega", "rpm"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=tol, atol=tol)
    for name in ("int_pos", "int_rot", "last_rpy"):
        np.testing.assert_allclose(getattr(pa, name), getattr(pb, name), rtol=tol, atol=tol)


def test_a_period_of_flight_is_the_reference_pid_and_physics_steps_in_a_loop():
    quad, dt = cf2x.Quad(), 1 / 240
    body, pid, target = _flying((3, 7), seed=1)
    body_ref, pid_ref = body.copy(), pid.copy()
    armed = np.ones((3, 7), dtype=bool)
    armed[1, 2] = armed[2, 5] = False
    lowest, most = np.full((3, 7), np.inf), np.zeros((3, 7))
    for _ in range(40):  # 2 s: 40 control periods of 12 physics steps, the PID every 4th
        cf2x.fly(body, pid, target, quad, 12, 4, dt, armed, lowest, most)
        for k in range(12):
            if k % 4 == 0:
                rpm = ref.pid_rpm(body_ref, pid_ref, *target, quad, 4 * dt)
                rpm[~armed] = 0.0
            ref.physics_step(body_ref, rpm, quad, dt)
    # the loop's gains (70 000 PWM per radian) grow rounding's last bits over 960 steps
    _assert_same(body, body_ref, pid, pid_ref, tol=1e-6)
    # the disarmed ones fell to the ground and lie there; the others flew
    assert (body.pos[~armed, 2] == 0.0).all() and (body.pos[armed, 2] > 0.5).all()
    assert (lowest[~armed] == 0.0).all()
    assert (most > 0).all() and (most < np.pi).all()


def test_one_pid_call_and_one_physics_step_are_the_reference_s():
    quad = cf2x.Quad()
    for shape in ((5,), (2, 3)):
        body, pid, target = _flying(shape, seed=2)
        body_ref, pid_ref = body.copy(), pid.copy()
        rpm = cf2x.pid_rpm(body.copy(), pid.copy(), *target, quad, 1 / 240)
        assert rpm.shape == (*shape, 4)
        cf2x.fly(body, pid, target, quad, 1, 1, 1 / 240)  # one PID step, one physics step
        ref_rpm = ref.pid_rpm(body_ref, pid_ref, *target, quad, 1 / 240)
        np.testing.assert_allclose(rpm, ref_rpm)
        ref.physics_step(body_ref, ref_rpm, quad, 1 / 240)
        _assert_same(body, body_ref, pid, pid_ref, tol=1e-12)
    # a body whose arrays are views of something else still flies (copied in, in place after)
    body, pid, target = _flying((4,), seed=3)
    body.pos = np.asfortranarray(np.broadcast_to(body.pos, (4, 3)))
    before = body.pos.copy()
    cf2x.fly(body, pid, target, cf2x.Quad(), 1, 1, 1 / 240)
    assert not np.array_equal(body.pos, before) and body.pos.flags.c_contiguous
