"""Velocity from position-only motion capture: a constant-velocity Kalman filter (filterpy).

Real mocap gives positions only; the simulator also gives velocity. With `measured` velocity the
agent uses what the source sends. With `kalman`, a frame with a position is a predict + update,
and a missing frame is a predict alone (the estimate coasts and its uncertainty grows).

The filter is filterpy's `KalmanFilter`, set up here (F, H, Q, R, the initial P). Each period runs
its predict and update equations compiled (`agent.kernel.kalman_step`, on the filter's own x and P)
rather than through filterpy's methods: those are some fifteen small numpy calls, which in an agent
process that wakes once a period with cold caches cost more than the rest of its control step.
`compiled=False` runs filterpy's own `predict` and `update`, and a test proves that both give the
same estimates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.errors import ConfigError

ESTIMATORS = ("measured", "kalman")
# A gap of more frames than this (5 s at 20 Hz) restarts the filter at the next position: a
# constant velocity coasted that long says nothing about the robot any more.
MAX_COAST_FRAMES = 100


@dataclass(frozen=True)
class KalmanParams:
    pos_noise_m: float = 0.002  # mocap position noise, one sigma [m]
    accel_noise_m_s2: float = 1.0  # unmodelled acceleration, one sigma [m/s²] (a_max is 1)

    def __post_init__(self) -> None:
        for name in ("pos_noise_m", "accel_noise_m_s2"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"estimator: {name} {value!r} must be a positive number")


class VelocityEstimator:
    """Constant-velocity filter over D axes: state [r, v] ∈ R^{2D}."""

    def __init__(
        self, dim: int, dt_s: float, params: KalmanParams | None = None, compiled: bool = True
    ):
        if dt_s <= 0:
            raise ConfigError(f"estimator: dt_s {dt_s!r} must be positive")
        p = params or KalmanParams()
        self.dim = dim
        # filterpy brings scipy and 70 MB: imported only by an agent that estimates velocity.
        from filterpy.kalman import KalmanFilter

        kf = KalmanFilter(dim_x=2 * dim, dim_z=dim)
        eye = np.eye(dim)
        kf.F = np.block([[eye, dt_s * eye], [np.zeros((dim, dim)), eye]])
        kf.H = np.hstack([eye, np.zeros((dim, dim))])
        kf.R = (p.pos_noise_m**2) * eye
        # Discrete white-noise acceleration, per axis.
        q = p.accel_noise_m_s2**2 * np.array([[dt_s**4 / 4, dt_s**3 / 2], [dt_s**3 / 2, dt_s**2]])
        kf.Q = np.kron(q, eye)
        self.kf = kf
        self.started = False
        self.compiled = compiled
        if compiled:  # numba: only in a process that estimates (the agents' fork server has it)
            from agent.kernel import kalman_step

            self._kalman_step = kalman_step
        self._no_z = np.zeros(dim)

    def step(self, pos: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """One control period: a measured position [m] or None for a missing frame. Returns the
        estimated (position, velocity), or None before the first position arrives."""
        if not self.started:
            if pos is None:
                return None
            self.kf.x = np.concatenate([pos, np.zeros(self.dim)]).astype(np.float64)
            self.kf.P = np.diag([self.kf.R[0, 0]] * self.dim + [1.0] * self.dim)
            self.started = True
            return pos.copy(), np.zeros(self.dim)
        self._period(pos)
        return self.kf.x[: self.dim].copy(), self.kf.x[self.dim :].copy()

    def _period(self, pos: np.ndarray | None) -> None:
        kf = self.kf
        if self.compiled:
            z = self._no_z if pos is None else np.ascontiguousarray(pos, dtype=np.float64)
            self._kalman_step(kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R, z, pos is not None)
            return
        kf.predict()
        if pos is not None:
            kf.update(pos)

    def coast(self, frames: int) -> None:
        """The frames that never came (a mocap dropout, a stalled link) between the last
        position and the next: a predict alone for each, so that the next position is judged
        against where the robot should be by then and not read as one period's motion. A gap
        longer than MAX_COAST_FRAMES restarts the filter instead."""
        if not self.started or frames <= 0:
            return
        if frames > MAX_COAST_FRAMES:
            self.started = False
            return
        for _ in range(frames):
            self._period(None)

    @property
    def velocity_sigma(self) -> np.ndarray:
        """One-sigma uncertainty of the velocity estimate per axis [m/s]."""
        return np.sqrt(np.diag(self.kf.P)[self.dim :])
