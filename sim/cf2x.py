"""A Crazyflie 2.x in "X" configuration: its rigid body with four rotors and the DSL cascaded
PID that flies it, batched over any leading axes.

The constants are the published CF2X ones (gym-pybullet-drones' cf2x.urdf: mass, arm, inertia,
thrust and torque coefficients, thrust-to-weight 2.25) with a first-order rotor lag (0.03 s,
the drone-models identification). The controller is DSLPIDControl's two-stage cascade with its
gains: a position stage that asks for a force [N] and so a collective thrust and a desired
attitude, and an attitude stage that turns the rotation error into torques in PWM units,
mixed onto the four motors and mapped to rotor speeds.

Frames: world x, y horizontal, z up [m]; body x forward, y left, z up. Rotor i sits at
(±L/√2, ±L/√2): 0 front-left, 1 back-left, 2 back-right, 3 front-right; 0 and 2 spin one way, 1
and 3 the other (yaw torque km·(−ω0² + ω1² − ω2² + ω3²)). The URDF the PyBullet back end loads
(sim/data/cf2x.urdf) places its propellers the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from agent.errors import ConfigError

GRAVITY_MPS2 = 9.8  # gym-pybullet-drones' g
PWM_TO_RPM_SCALE = 0.2685
PWM_TO_RPM_CONST = 4070.3
PWM_MIN, PWM_MAX = 20000.0, 65535.0
# DSLPIDControl's gains: the position stage gives a force [N], the attitude stage torques [PWM].
KP_FORCE = np.array([0.4, 0.4, 1.25])
KI_FORCE = np.array([0.05, 0.05, 0.05])
KD_FORCE = np.array([0.2, 0.2, 0.5])
KP_TORQUE = np.array([70000.0, 70000.0, 60000.0])
KI_TORQUE = np.array([0.0, 0.0, 500.0])
KD_TORQUE = np.array([20000.0, 20000.0, 12000.0])
TORQUE_LIMIT_PWM = 3200.0
POS_INTEGRAL_LIMIT = np.array([2.0, 2.0, 0.15])  # [m·s]
ROT_INTEGRAL_LIMIT = np.array([1.0, 1.0, 1500.0])
# The thrust direction's limits (limit_tilt): PX4's defaults for MPC_TILTMAX_AIR and, as a
# share of the weight, about its MPC_THR_MIN.
MAX_TILT_RAD = math.radians(45.0)
MIN_LIFT = 0.12
# PWM per unit of roll, pitch and yaw torque, one row per rotor (CF2X).
MIXER = np.array([[0.5, -0.5, -1.0], [0.5, 0.5, 1.0], [-0.5, 0.5, -1.0], [-0.5, -0.5, 1.0]])


@dataclass(frozen=True)
class Quad:
    """A quadrotor's constants; the defaults are a Crazyflie 2.x's (CF2X)."""

    mass_kg: float = 0.027
    arm_m: float = 0.0397  # centre to each motor
    ixx: float = 1.4e-5  # inertia diagonal [kg·m²]
    iyy: float = 1.4e-5
    izz: float = 2.17e-5
    kf: float = 3.16e-10  # thrust per rotor [N/rpm²]
    km: float = 7.94e-12  # drag torque per rotor [N·m/rpm²]
    thrust_to_weight: float = 2.25  # sets the top rotor speed
    rotor_tau_s: float = 0.03  # first-order lag of each rotor's speed [s]

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"robot.{f.name}: {value!r} must be a number > 0")
        if self.thrust_to_weight <= 1:
            raise ConfigError(
                f"robot.thrust_to_weight: {self.thrust_to_weight!r} must exceed 1 (or it cannot "
                "hover)"
            )

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_MPS2

    @property
    def hover_rpm(self) -> float:
        return math.sqrt(self.weight_n / (4 * self.kf))

    @property
    def max_rpm(self) -> float:
        return math.sqrt(self.thrust_to_weight * self.weight_n / (4 * self.kf))

    @property
    def inertia(self) -> np.ndarray:
        return np.array([self.ixx, self.iyy, self.izz])


@dataclass
class Body:
    """Rigid-body state, arrays with leading axes (...): position, velocity [m, m/s; world],
    rotation body→world (..., 3, 3), body angular rate [rad/s] and rotor speeds [rpm] (..., 4)."""

    pos: np.ndarray
    vel: np.ndarray
    rot: np.ndarray
    omega: np.ndarray
    rpm: np.ndarray

    def copy(self) -> Body:
        return Body(*(np.array(a) for a in (self.pos, self.vel, self.rot, self.omega, self.rpm)))


@dataclass
class Pid:
    """DSLPIDControl's memory (..., 3): the integrals of the position and rotation errors and the
    last Euler angles (their finite difference is the rate the D term damps)."""

    int_pos: np.ndarray
    int_rot: np.ndarray
    last_rpy: np.ndarray

    @classmethod
    def at(cls, body: Body) -> Pid:
        """A controller starting on this body (its rates begin at zero, not at a jump from 0)."""
        shape = body.pos.shape
        return cls(np.zeros(shape), np.zeros(shape), euler(body.rot))

    def copy(self) -> Pid:
        return Pid(self.int_pos.copy(), self.int_rot.copy(), self.last_rpy.copy())


def resting(pos: np.ndarray, yaw: np.ndarray) -> Body:
    """Quadrotors standing level at pos (..., 3), facing yaw (...) [rad], rotors still."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.zeros((*yaw.shape, 3, 3))
    rot[..., 0, 0], rot[..., 0, 1], rot[..., 1, 0], rot[..., 1, 1] = c, -s, s, c
    rot[..., 2, 2] = 1.0
    zeros = np.zeros_like(pos)
    return Body(pos.copy(), zeros, rot, zeros.copy(), np.zeros((*yaw.shape, 4)))


def euler(rot: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (..., 3) [rad] of rotations (..., 3, 3), R = Rz(yaw)·Ry(pitch)·Rx(roll)
    (PyBullet's getEulerFromQuaternion)."""
    roll = np.arctan2(rot[..., 2, 1], rot[..., 2, 2])
    pitch = -np.arcsin(np.clip(rot[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def tilt(rot: np.ndarray) -> np.ndarray:
    """The angle between each body's z axis and the vertical (...) [rad]."""
    return np.arccos(np.clip(rot[..., 2, 2], -1.0, 1.0))


# The physics step and the PID as compiled loops over the drones (numba): at a swarm's sizes
# (20-100 drones) the numpy array form's ~60 small operations a step cost twenty times their
# arithmetic. `fly` runs a whole control period (its PID and physics steps) in one call.
# tests/sim/cf2x_reference.py holds the array form they are tested against.


def _contiguous(obj, names: tuple[str, ...]) -> None:
    """obj's arrays C-contiguous float64, in place (the kernels update them through views)."""
    for name in names:
        value = getattr(obj, name)
        if not (
            isinstance(value, np.ndarray)
            and value.dtype == np.float64
            and value.flags.c_contiguous
            and value.flags.writeable
        ):
            setattr(obj, name, np.array(value, dtype=np.float64, order="C"))


def _flat(body: Body, pid: Pid | None) -> tuple[np.ndarray, ...]:
    _contiguous(body, ("pos", "vel", "rot", "omega", "rpm"))
    arrays = [
        body.pos.reshape(-1, 3),
        body.vel.reshape(-1, 3),
        body.rot.reshape(-1, 3, 3),
        body.omega.reshape(-1, 3),
        body.rpm.reshape(-1, 4),
    ]
    if pid is not None:
        _contiguous(pid, ("int_pos", "int_rot", "last_rpy"))
        arrays += [
            pid.int_pos.reshape(-1, 3),
            pid.int_rot.reshape(-1, 3),
            pid.last_rpy.reshape(-1, 3),
        ]
    return tuple(arrays)


def _constants(quad: Quad) -> np.ndarray:
    """The quad's numbers in the order the kernels read them."""
    return np.array(
        [quad.kf, quad.km, quad.arm_m / math.sqrt(2.0), quad.mass_kg, quad.ixx, quad.iyy]
        + [quad.izz, quad.max_rpm, quad.rotor_tau_s, quad.weight_n]
    )


@njit(cache=True, nogil=True)
def _physics_one(i, pos, vel, rot, omega, rpm, rpm_cmd, c, dt):  # pragma: no cover (compiled)
    """Drone i, one physics step of dt: rotor lag, forces and torques, semi-implicit Euler, the
    rates' exact rotation (Rodrigues), the ground (z = 0) stopping a fall."""
    kf, km, arm, mass, max_rpm, tau = c[0], c[1], c[2], c[3], c[7], c[8]
    inertia = (c[4], c[5], c[6])
    lag = 1.0 - math.exp(-dt / tau)
    f = np.empty(4)
    sq = np.empty(4)
    for k in range(4):
        target = min(max(rpm_cmd[i, k], 0.0), max_rpm)
        rpm[i, k] += (target - rpm[i, k]) * lag
        sq[k] = rpm[i, k] * rpm[i, k]
        f[k] = kf * sq[k]
    thrust = f[0] + f[1] + f[2] + f[3]
    w0, w1, w2 = omega[i, 0], omega[i, 1], omega[i, 2]
    h0, h1, h2 = inertia[0] * w0, inertia[1] * w1, inertia[2] * w2
    torque = (
        arm * (f[0] + f[1] - f[2] - f[3]) - (w1 * h2 - w2 * h1),
        arm * (-f[0] + f[1] + f[2] - f[3]) - (w2 * h0 - w0 * h2),
        km * (-sq[0] + sq[1] - sq[2] + sq[3]) - (w0 * h1 - w1 * h0),
    )
    for k in range(3):
        vel[i, k] += dt * (rot[i, k, 2] * (thrust / mass))
    vel[i, 2] -= dt * GRAVITY_MPS2
    for k in range(3):
        pos[i, k] += dt * vel[i, k]
        omega[i, k] += dt * torque[k] / inertia[k]
    # rot <- rot @ exp([dt·ω]×)
    x, y, z = dt * omega[i, 0], dt * omega[i, 1], dt * omega[i, 2]
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / (angle * angle)
    # exp = I + a·[w]× + b·[w]×², and [w]×² = w·wᵀ − |w|²·I
    diag = 1.0 - b * angle * angle
    step = (
        (diag + b * x * x, -a * z + b * x * y, a * y + b * x * z),
        (a * z + b * y * x, diag + b * y * y, -a * x + b * y * z),
        (-a * y + b * z * x, a * x + b * z * y, diag + b * z * z),
    )
    for r in range(3):
        row = (rot[i, r, 0], rot[i, r, 1], rot[i, r, 2])
        for k in range(3):
            rot[i, r, k] = row[0] * step[0][k] + row[1] * step[1][k] + row[2] * step[2][k]
    if pos[i, 2] < 0.0:  # on the ground: no further down, no sliding, no spinning
        pos[i, 2] = 0.0
        for k in range(3):
            vel[i, k] = 0.0
            omega[i, k] = 0.0


@njit(cache=True, nogil=True)
def _euler_one(r):  # pragma: no cover (compiled)
    return (
        math.atan2(r[2, 1], r[2, 2]),
        -math.asin(min(max(r[2, 0], -1.0), 1.0)),
        math.atan2(r[1, 0], r[0, 0]),
    )


@njit(cache=True, nogil=True)
def _pid_one(
    i, pos, vel, rot, int_pos, int_rot, last_rpy, target_pos, target_vel, yaw, c, dt, out
):  # pragma: no cover (compiled)
    """DSLPIDControl.computeControl for drone i: its rotor speeds [rpm] into out[i]."""
    kf, weight = c[0], c[9]
    force = np.empty(3)
    for k in range(3):
        pos_e = target_pos[i, k] - pos[i, k]
        vel_e = target_vel[i, k] - vel[i, k]
        lim = POS_INTEGRAL_LIMIT[k]
        int_pos[i, k] = min(max(int_pos[i, k] + pos_e * dt, -lim), lim)
        force[k] = KP_FORCE[k] * pos_e + KI_FORCE[k] * int_pos[i, k] + KD_FORCE[k] * vel_e
    force[2] += weight
    # limit_tilt: within MAX_TILT_RAD of vertical, at least MIN_LIFT of the weight upward
    force[2] = max(force[2], MIN_LIFT * weight)
    horizontal = math.sqrt(force[0] * force[0] + force[1] * force[1])
    most = force[2] * math.tan(MAX_TILT_RAD)
    if horizontal > most:
        scale = most / max(horizontal, 1e-12)
        force[0] *= scale
        force[1] *= scale
    r = rot[i]
    scalar = max(0.0, force[0] * r[0, 2] + force[1] * r[1, 2] + force[2] * r[2, 2])
    thrust_pwm = (math.sqrt(scalar / (4 * kf)) - PWM_TO_RPM_CONST) / PWM_TO_RPM_SCALE
    # The attitude that points the body's z axis along the force, at the target yaw.
    norm = math.sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2])
    if norm > 1e-9:
        zx, zy, zz = force[0] / norm, force[1] / norm, force[2] / norm
    else:
        zx, zy, zz = 0.0, 0.0, 1.0
    cx, cy = math.cos(yaw[i]), math.sin(yaw[i])
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx  # z_ax × (cos ψ, sin ψ, 0)
    size = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / size, yy / size, yz / size
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # y_ax × z_ax
    # The rotation error e = Tᵀ·R − Rᵀ·T (T's columns x, y, z_ax): its (2,1), (0,2), (1,0).
    rot_e = (
        (zx * r[0, 1] + zy * r[1, 1] + zz * r[2, 1]) - (r[0, 2] * yx + r[1, 2] * yy + r[2, 2] * yz),
        (xx * r[0, 2] + xy * r[1, 2] + xz * r[2, 2]) - (r[0, 0] * zx + r[1, 0] * zy + r[2, 0] * zz),
        (yx * r[0, 0] + yy * r[1, 0] + yz * r[2, 0]) - (r[0, 1] * xx + r[1, 1] * xy + r[2, 1] * xz),
    )
    rpy = _euler_one(r)
    torque = np.empty(3)
    for k in range(3):
        change = rpy[k] - last_rpy[i, k]
        rate = math.atan2(math.sin(change), math.cos(change)) / dt  # through ±π: a small turn
        last_rpy[i, k] = rpy[k]
        lim = ROT_INTEGRAL_LIMIT[k]
        int_rot[i, k] = min(max(int_rot[i, k] - rot_e[k] * dt, -lim), lim)
        t = -KP_TORQUE[k] * rot_e[k] - KD_TORQUE[k] * rate + KI_TORQUE[k] * int_rot[i, k]
        torque[k] = min(max(t, -TORQUE_LIMIT_PWM), TORQUE_LIMIT_PWM)
    for m in range(4):
        pwm = (
            thrust_pwm + MIXER[m, 0] * torque[0] + MIXER[m, 1] * torque[1] + MIXER[m, 2] * torque[2]
        )
        pwm = min(max(pwm, PWM_MIN), PWM_MAX)
        out[i, m] = PWM_TO_RPM_SCALE * pwm + PWM_TO_RPM_CONST


@njit(cache=True, nogil=True)
def _pid_all(
    pos, vel, rot, int_pos, int_rot, last_rpy, tp, tv, yaw, c, dt, out
):  # pragma: no cover
    for i in range(len(pos)):
        _pid_one(i, pos, vel, rot, int_pos, int_rot, last_rpy, tp, tv, yaw, c, dt, out)


@njit(cache=True, nogil=True)
def _fly_all(
    pos,
    vel,
    rot,
    omega,
    rpm,
    int_pos,
    int_rot,
    last_rpy,
    tp,
    tv,
    yaw,
    armed,
    c,
    steps,
    per_pid,
    dt,
    lowest,
    most_tilt,
):  # pragma: no cover (compiled)
    rpm_cmd = np.empty((len(pos), 4))  # row i: drone i's, held between its PID steps
    for i in range(len(pos)):
        for k in range(steps):
            if k % per_pid == 0:
                _pid_one(
                    i,
                    pos,
                    vel,
                    rot,
                    int_pos,
                    int_rot,
                    last_rpy,
                    tp,
                    tv,
                    yaw,
                    c,
                    per_pid * dt,
                    rpm_cmd,
                )
                if not armed[i]:
                    rpm_cmd[i, :] = 0.0
            _physics_one(i, pos, vel, rot, omega, rpm, rpm_cmd, c, dt)
            lowest[i] = min(lowest[i], pos[i, 2])
            most_tilt[i] = max(most_tilt[i], math.acos(min(max(rot[i, 2, 2], -1.0), 1.0)))


def pid_rpm(
    body: Body,
    pid: Pid,
    target_pos: np.ndarray,
    target_vel: np.ndarray,
    target_yaw: np.ndarray,
    quad: Quad,
    dt_s: float,
) -> np.ndarray:
    """DSLPIDControl.computeControl for every drone (its memory `pid` updated in place): the
    rotor speeds [rpm] (..., 4) that track target_pos, target_vel (..., 3) at target_yaw (...).
    The position stage's force is held to a thrust direction within MAX_TILT_RAD of vertical
    and a vertical part of at least MIN_LIFT of the weight, as PX4's position controller holds
    it (MPC_TILTMAX_AIR, MPC_THR_MIN); DSLPIDControl has no such limit, and a setpoint a metre
    or more away would have it lean past 60° and fall."""
    pos, vel, rot, _, _, int_pos, int_rot, last_rpy = _flat(body, pid)
    shape = body.pos.shape[:-1]
    out = np.empty((len(pos), 4))
    _pid_all(
        pos,
        vel,
        rot,
        int_pos,
        int_rot,
        last_rpy,
        *_targets(target_pos, target_vel, target_yaw, shape),
        _constants(quad),
        float(dt_s),
        out,
    )
    return out.reshape(*shape, 4)


def _targets(target_pos, target_vel, target_yaw, shape) -> tuple[np.ndarray, ...]:
    return (
        np.ascontiguousarray(np.broadcast_to(target_pos, (*shape, 3)), np.float64).reshape(-1, 3),
        np.ascontiguousarray(np.broadcast_to(target_vel, (*shape, 3)), np.float64).reshape(-1, 3),
        np.ascontiguousarray(np.broadcast_to(target_yaw, shape), np.float64).reshape(-1),
    )


def fly(
    body: Body,
    pid: Pid,
    target: tuple[np.ndarray, np.ndarray, np.ndarray],
    quad: Quad,
    steps: int,
    per_pid: int,
    dt_s: float,
    armed: np.ndarray | None = None,
    lowest_m: np.ndarray | None = None,
    most_tilt_rad: np.ndarray | None = None,
) -> None:
    """`steps` physics steps of dt_s, the PID (pid_rpm) every `per_pid` of them from the first,
    all in place. A physics step: the rotors lag toward their command (clipped to [0,
    max_rpm]), then forces and torques, semi-implicit Euler for the translation and the body
    rates, the exact rotation of the rates for the attitude; the ground (z = 0) stops a fall.
    target: (position, velocity,
    yaw) the PID tracks. A drone not `armed` (...) gets its rotors commanded to 0. lowest_m and
    most_tilt_rad (...), if given, keep the lowest altitude [m] and the largest tilt [rad]."""
    arrays = _flat(body, pid)
    shape = body.pos.shape[:-1]
    m = len(arrays[0])
    lowest = np.full(m, np.inf) if lowest_m is None else lowest_m.reshape(-1).copy()
    most = np.zeros(m) if most_tilt_rad is None else most_tilt_rad.reshape(-1).copy()
    on = np.ones(m, dtype=np.bool_) if armed is None else np.broadcast_to(armed, shape).reshape(-1)
    _fly_all(
        *arrays,
        *_targets(*target, shape),
        np.ascontiguousarray(on),
        _constants(quad),
        int(steps),
        int(per_pid),
        float(dt_s),
        lowest,
        most,
    )
    if lowest_m is not None:
        lowest_m[...] = lowest.reshape(shape)
    if most_tilt_rad is not None:
        most_tilt_rad[...] = most.reshape(shape)
