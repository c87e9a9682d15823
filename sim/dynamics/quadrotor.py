"""Quadrotors (Crazyflie 2.x by default) under the point-mass policy: the paper's PyBullet
transfer loop (SPEC i) on the numpy model of sim.cf2x.

Each drone follows a point mass that its policy drives (agent.quadrotor, what its agent
computes): each control period the policy's acceleration u advances that point, r⁺ = r + T·v +
½T²·u and v⁺ = v + T·u (`command`), and the drone's DSL PID tracks (r⁺, v⁺), held for the
period, at `pid_hz` while its body is integrated at `physics_hz` (`drive`); both rates are
whole multiples of the control rate. The point restarts at the drone when the drone falls
`reanchor_m` behind it. (Predicting r⁺ from the drone's measured r and v each period instead
makes the PID chase a target always T·v ahead: its position gain exceeds its velocity gain, so
that loop feeds velocity back positively and a swarm told to brake speeds up.) A run over
MAVLink (sim.server with robot.backend "mavlink") flies the setpoints the agents sent with
`drive`.

In 2D (fixed height) the policy moves x, y and the setpoint holds z at `altitude_m` with
v_z = 0; in 3D (varying height) it moves all three, and a trial whose lowest start lies below
`altitude_m` is lifted as a whole so that it starts there (the swarm's shape, all the policy
sees, is unchanged). Drones start on the ground below their start points and take off to them
first under the same PID, facing their `headings`: the setpoint climbs at `climb_mps` and is
held for `settle_s`; the policy then takes over, its point starting where each drone hovers.

A missing command (a non-finite action row, what `brake` returns) leaves the drone on its last
setpoint, as an autopilot does until its offboard-loss timeout.

The swarm sees each drone's centre of mass (D coordinates of it), measured as motion capture
does, and the velocity of the point it follows: the agent's own integrator, as the unicycle's
agent takes its velocity from its own last command. (Feeding the measured velocity back instead
puts the PID's lag inside the policy's damping and consensus terms; with the expert's gains,
up to one per neighbour, that loop oscillates until drones flip.) `envelope` reports how low
and how tilted each trial's drones flew since the take-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from agent import quadrotor as quad_point
from agent.errors import ConfigError
from sim import cf2x

if TYPE_CHECKING:
    from sim.scenario import Scenario

GOLDEN_ANGLE_RAD = np.pi * (3.0 - np.sqrt(5.0))  # start yaws: spread, no two alike


@dataclass(frozen=True)
class Flight:
    """How the drones fly the policy: rates, height and take-off."""

    altitude_m: float = 1.0  # 2D: the fixed height; 3D: the lowest start height
    physics_hz: float = 240.0
    pid_hz: float = 60.0
    climb_mps: float = 1.0  # take-off: the setpoint rises at this speed to the start height
    settle_s: float = 2.0  # and is held there this long before the policy starts [s]
    # The setpoint is a point mass the policy drives and the drone follows; it restarts from
    # the drone's own state when the drone falls this far behind it (a gust, a collision) [m].
    reanchor_m: float = 0.5
    # 3D: the lowest the point a drone follows goes [m] (agent.quadrotor.advance)
    floor_m: float = 0.5


@dataclass(frozen=True)
class Params:
    quad: cf2x.Quad
    flight: Flight
    dim: int
    a_max: float  # the policy's acceleration bound [m/s²]
    dt_s: float  # the control period the rates divide
    physics: str = "numpy"  # PHYSICS: sim.cf2x's integration, or PyBullet's (sim.pybullet_quad)


PHYSICS = ("numpy", "pybullet")


@dataclass(frozen=True)
class State:
    body: cf2x.Body  # (B, N, ...) world frame, z up
    pid: cf2x.Pid
    target_pos: np.ndarray  # (B, N, 3) the setpoint the PID tracks [m]
    target_vel: np.ndarray  # (B, N, 3) [m/s]
    yaw: np.ndarray  # (B, N) the yaw each drone holds [rad]
    dim: int
    lowest_m: np.ndarray  # (B, N) lowest altitude since the take-off ended [m]
    most_tilt_rad: np.ndarray  # (B, N) largest tilt from level since then [rad]
    # With physics "pybullet": the PyBullet world that holds the bodies' true state (a state
    # is then stepped once: the one a step returns is the one to step next).
    engine: object | None = None


def _split(table: dict) -> tuple[cf2x.Quad, Flight, str]:
    quad_names = [f.name for f in fields(cf2x.Quad)]
    flight_names = [f.name for f in fields(Flight)]
    physics = table.pop("physics", "numpy")
    if physics not in PHYSICS:
        raise ConfigError(f"robot.physics: {physics!r} (choose from {', '.join(PHYSICS)})")
    for key in table:
        if key not in quad_names + flight_names:
            raise ConfigError(
                f"robot.{key}: not a quadrotor constant (choose from"
                f" {[*quad_names, *flight_names, 'physics']})"
            )
    try:
        values = {k: float(v) for k, v in table.items()}
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"robot: {exc}") from None
    quad = cf2x.Quad(**{k: v for k, v in values.items() if k in quad_names})
    flight = Flight(**{k: v for k, v in values.items() if k in flight_names})
    for f in fields(Flight):
        value = getattr(flight, f.name)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"robot.{f.name}: {value!r} must be a number > 0")
    return quad, flight, physics


def _whole(ratio: float, what: str) -> int:
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9:
        raise ConfigError(f"robot: {what} is {ratio:g}, not a whole number")
    return n


def params(scenario: Scenario) -> Params:
    if scenario.dim not in (2, 3):
        raise ConfigError(f"dim: {scenario.dim} is not a quadrotor's (2: fixed height, 3)")
    quad, flight, physics = _split(dict(scenario.robot))
    p = Params(quad, flight, scenario.dim, scenario.a_max, scenario.dt_s, physics)
    if physics == "pybullet":
        from sim import pybullet_quad

        pybullet_quad.check(quad)
    substeps(p)  # the rates' checks
    return p


def substeps(p: Params) -> tuple[int, int]:
    """Physics steps per control period and per PID step."""
    per_period = _whole(p.flight.physics_hz * p.dt_s, "robot.physics_hz × the control period")
    per_pid = _whole(p.flight.physics_hz / p.flight.pid_hz, "robot.physics_hz / robot.pid_hz")
    _whole(per_period / per_pid, "robot.pid_hz × the control period")
    return per_period, per_pid


def headings(n_robots: int) -> np.ndarray:
    """The yaw each drone holds [rad] (N,)."""
    return np.angle(np.exp(1j * GOLDEN_ANGLE_RAD * np.arange(n_robots)))


def start_points(pos: np.ndarray, p: Params) -> np.ndarray:
    """The world points (B, N, 3) the drones take off to, for policy positions (B, N, D)."""
    alt = p.flight.altitude_m
    if pos.shape[-1] == 2:
        return np.concatenate([pos, np.full((*pos.shape[:-1], 1), alt)], axis=-1)
    lift = np.maximum(0.0, alt - pos[..., 2].min(axis=-1))  # (B,)
    out = pos.copy()
    out[..., 2] += lift[:, None]
    return out


def initial(pos: np.ndarray, vel: np.ndarray | None, params: Params) -> State:
    """Drones taken off to their start points for policy positions pos (B, N, D) [m]; at rest,
    or handed over moving at vel (B, N, D) [m/s]."""
    if pos.shape[-1] != params.dim:
        raise ConfigError(f"dim: positions of {pos.shape[-1]} axes for a {params.dim}D flight")
    start = start_points(pos, params)
    yaw = np.broadcast_to(headings(pos.shape[-2]), pos.shape[:-1]).copy()
    ground = start.copy()
    ground[..., 2] = 0.0
    body = cf2x.resting(ground, yaw)
    engine = None
    if params.physics == "pybullet":
        from sim.pybullet_quad import PybulletBodies

        engine = PybulletBodies(body, params.quad, 1.0 / params.flight.physics_hz)
    state = State(
        body,
        cf2x.Pid.at(body),
        ground.copy(),
        np.zeros_like(start),
        yaw,
        params.dim,
        np.zeros(yaw.shape),
        np.zeros(yaw.shape),
        engine,
    )
    climb, dt = params.flight.climb_mps, params.dt_s
    climbing = int(np.ceil(start[..., 2].max() / (climb * dt)))
    for k in range(1, climbing + round(params.flight.settle_s / dt) + 1):
        rising = climb * k * dt < start[..., 2]
        state.target_pos[..., 2] = np.where(rising, climb * k * dt, start[..., 2])
        state.target_vel[..., 2] = np.where(rising, climb, 0.0)
        state = _fly(state, params)
    # The policy takes over: the point the drone follows starts where the drone is, at rest
    # (or handed over moving at vel), as an agent starts it from its first pose.
    d = params.dim
    state.target_pos[..., :d] = quad_point.as_sent(state.body.pos[..., :d])
    state.target_vel[..., :d] = 0.0
    if vel is not None:
        state.body.vel[..., :d] = vel
        state.target_vel[..., :d] = quad_point.as_sent(vel)
    state.lowest_m[...] = state.body.pos[..., 2]
    state.most_tilt_rad[...] = cf2x.tilt(state.body.rot)
    return state


def observe(state: State) -> tuple[np.ndarray, np.ndarray]:
    d = state.dim
    return state.body.pos[..., :d], state.target_vel[..., :d]


def heading(state: State) -> np.ndarray:
    """Yaw (B, N) [rad]."""
    return cf2x.euler(state.body.rot)[..., 2]


def command(state: State, action: np.ndarray, params: Params, dt_s: float) -> np.ndarray:
    """Each drone's setpoint (B, N, 6), world position and velocity, for the policy's action
    (B, N, D) [m/s²]: the point it follows advanced (agent.quadrotor); NaN rows where the
    action is missing."""
    d = params.dim
    u = np.clip(action, -params.a_max, params.a_max)
    pos, vel = quad_point.advance(
        state.target_pos[..., :d],
        state.target_vel[..., :d],
        state.body.pos[..., :d],
        u,
        dt_s,
        params.flight.reanchor_m,
        params.flight.floor_m,
    )
    target = np.concatenate(quad_point.setpoint(pos, vel, params.flight.altitude_m), axis=-1)
    return np.where(np.isfinite(action).all(-1, keepdims=True), target, np.nan)


def drive(state: State, cmd: np.ndarray, params: Params, dt_s: float) -> State:
    """dt_s (a control period, or a whole part of one: physics_steps) of flight toward the
    setpoints cmd (B, N, 6) that arrive at its start (NaN rows: none came; the autopilot keeps
    the last)."""
    arrived = np.isfinite(cmd).all(-1, keepdims=True)
    held = State(
        state.body,
        state.pid,
        np.where(arrived, cmd[..., :3], state.target_pos),
        np.where(arrived, cmd[..., 3:], state.target_vel),
        state.yaw,
        state.dim,
        state.lowest_m,
        state.most_tilt_rad,
        state.engine,
    )
    return _fly(held, params, dt_s)


def physics_steps(params: Params, dt_s: float) -> tuple[int, int]:
    """How many physics steps dt_s is (a control period, or a whole part of one that holds
    whole PID periods: a mocap frame of a faster mocap system), and how many make a PID
    period."""
    _, per_pid = substeps(params)
    steps = dt_s * params.flight.physics_hz
    if abs(steps - round(steps)) > 1e-6 or round(steps) < 1 or round(steps) % per_pid:
        raise ConfigError(
            f"dt_s: {dt_s!r} s is not a whole number of the quadrotor's PID periods"
            f" (1/{params.flight.pid_hz:g} s)"
        )
    return round(steps), per_pid


def _fly(state: State, params: Params, dt_s: float | None = None) -> State:
    """dt_s of flight toward the state's setpoint (default: one control period)."""
    steps, per_pid = physics_steps(params, params.dt_s if dt_s is None else dt_s)
    body, pid = state.body.copy(), state.pid.copy()
    dt_phys = 1.0 / params.flight.physics_hz
    lowest, tilt = state.lowest_m.copy(), state.most_tilt_rad.copy()
    if state.engine is None:  # the numpy model: the whole period in one compiled call
        target = (state.target_pos, state.target_vel, state.yaw)
        cf2x.fly(body, pid, target, params.quad, steps, per_pid, dt_phys, None, lowest, tilt)
    else:  # PyBullet's physics, one of its steps at a time
        rpm_cmd = body.rpm
        for k in range(steps):
            if k % per_pid == 0:
                rpm_cmd = cf2x.pid_rpm(
                    body,
                    pid,
                    state.target_pos,
                    state.target_vel,
                    state.yaw,
                    params.quad,
                    per_pid * dt_phys,
                )
            state.engine.step(body, rpm_cmd, params.quad)
            np.minimum(lowest, body.pos[..., 2], out=lowest)
            np.maximum(tilt, cf2x.tilt(body.rot), out=tilt)
    return State(
        body,
        pid,
        state.target_pos,
        state.target_vel,
        state.yaw,
        state.dim,
        lowest,
        tilt,
        state.engine,
    )


def step(state: State, action: np.ndarray, params: Params, dt_s: float) -> State:
    """The setpoint from the policy's action, then one period of flight toward it."""
    return drive(state, command(state, action, params, dt_s), params, dt_s)


def brake(state: State, params: Params, dt_s: float) -> np.ndarray:
    """No command: the autopilot keeps the last setpoint (NaN actions, see `drive`)."""
    return np.full(state.body.pos.shape[:-1] + (state.dim,), np.nan)


def envelope(state: State) -> dict[str, np.ndarray]:
    """Per trial (B,): the lowest altitude [m] and the largest tilt [deg] any drone flew at since
    the take-off."""
    return {
        "lowest_altitude_m": state.lowest_m.min(axis=-1),
        "largest_tilt_deg": np.degrees(state.most_tilt_rad.max(axis=-1)),
    }
