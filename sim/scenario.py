"""Scenario parameters, group assignment and initial conditions (seeded or from paper files)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from functools import cached_property
from pathlib import Path

import numpy as np

from agent.errors import ConfigError


class Task(StrEnum):
    SEGREGATION = "segregation"
    AGGREGATION = "aggregation"


# The paper's test values (SPEC b, j): segregation needs d_same < d_diff, aggregation the reverse.
DEFAULT_DISTANCES_M = {Task.SEGREGATION: (5.0, 10.0), Task.AGGREGATION: (10.0, 5.0)}
DEFAULT_RADIUS_M = 12.0
MIN_INIT_SEPARATION_M = 0.1
# The largest swarm a scenario takes: the batched simulator keeps (B, N, N) pair arrays, which
# at N = 5000 take 200 MB a trial.
MAX_ROBOTS = 5000
# Distances [m] lie in this range: below it a float's rounding is the scale of the geometry.
DISTANCE_RANGE_M = (0.01, 1e4)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Scenario:
    """One swarm problem. Robot i (0-based) belongs to group floor(i·W/N).

    Distances are in metres, accelerations in m/s², the control period in seconds.
    """

    n_robots: int
    n_groups: int
    dim: int = 2
    task: Task = Task.SEGREGATION
    d_same_m: float = 5.0
    d_diff_m: float = 10.0
    radius_m: float = DEFAULT_RADIUS_M
    alpha: float = 3.0
    a_max: float = 1.0
    dt_s: float = 0.05
    goal: tuple[float, ...] | None = None  # goal position r_g [m], or None for no goal term
    dynamics: str = "point_mass"  # the robots' model, a name of sim.dynamics.MODELS
    # The model's constants where they differ from its defaults, as (name, value) pairs (a
    # mapping is taken too), e.g. (("offset_m", 0.15),) for a unicycle.
    robot: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "task", _parse_task(self.task))
        try:  # pairs in any form (a mapping, or lists from JSON) as one sorted tuple
            object.__setattr__(self, "robot", tuple(sorted(dict(self.robot).items())))
        except (TypeError, ValueError):
            raise ConfigError(f"robot: {self.robot!r} is not a table of constants") from None
        from sim.dynamics import model

        dynamics = model(self.dynamics)  # a name of the registry, or an error naming the choices
        _check(self.dim in (2, 3), "dim", self.dim, "must be 2 or 3")
        _check(self.n_groups >= 1, "groups", self.n_groups, "must be at least 1")
        _check(
            _integer(self.n_robots) and max(2, self.n_groups) <= self.n_robots <= MAX_ROBOTS,
            "robots",
            self.n_robots,
            f"must be an integer from 2 and the number of groups ({self.n_groups}) to {MAX_ROBOTS}",
        )
        for name in ("d_same_m", "d_diff_m", "radius_m", "alpha", "a_max", "dt_s"):
            value = getattr(self, name)
            _check(math.isfinite(value) and value > 0, name, value, "must be a positive number")
        low, high = DISTANCE_RANGE_M
        for name in ("d_same_m", "d_diff_m", "radius_m"):
            value = getattr(self, name)
            _check(low <= value <= high, name, value, f"must lie in [{low:g}, {high:g}] m")
        # Santos et al.: the pair potential is convex only for d > sqrt(3)/9.
        for name in ("d_same_m", "d_diff_m"):
            value = getattr(self, name)
            _check(value > math.sqrt(3) / 9, name, value, "must exceed sqrt(3)/9 ≈ 0.192 m")
        if self.goal is not None:
            _check(len(self.goal) == self.dim, "goal", self.goal, f"must have {self.dim} values")
            _check(all(map(math.isfinite, self.goal)), "goal", self.goal, "must be finite")
        dynamics.params(self)  # the model's own checks of its constants

    @property
    def label(self) -> str:
        """Short human-readable name, e.g. "segregation 2D, N=50, W=5"."""
        return f"{self.task.value} {self.dim}D, N={self.n_robots}, W={self.n_groups}"

    # The arrays below are computed once per scenario (every step of a rollout, the expert and
    # the environments ask for them) and read-only, since every caller shares them.

    @cached_property
    def groups(self) -> np.ndarray:
        """Group index of every robot, shape (N,)."""
        return _frozen(np.arange(self.n_robots) * self.n_groups // self.n_robots)

    @cached_property
    def same_group(self) -> np.ndarray:
        """(N, N) bool, True where robots i and j share a group (diagonal included)."""
        g = self.groups
        return _frozen(g[:, None] == g[None, :])

    @cached_property
    def d_matrix(self) -> np.ndarray:
        """Desired pair distances d_ij [m], shape (N, N)."""
        return _frozen(np.where(self.same_group, self.d_same_m, self.d_diff_m))

    @cached_property
    def alpha_d(self) -> np.ndarray:
        """α·d_ij [m], shape (N, N): the pair potential's gradient coefficient."""
        return _frozen(self.alpha * self.d_matrix)

    @property
    def spread_m(self) -> float:
        """Radius of the disk or ball that initial positions are drawn in: sqrt(6·sqrt(N))."""
        return math.sqrt(6.0 * math.sqrt(self.n_robots))


def _parse_task(value: object) -> Task:
    try:
        return Task(value)
    except ValueError:
        choices = ", ".join(t.value for t in Task)
        raise ConfigError(f"task: unknown value {value!r} (choose from {choices})") from None


def _integer(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _check(ok: bool, field: str, value: object, why: str) -> None:
    if not ok:
        raise ConfigError(f"{field}: {value!r} {why}")


def is_connected(pos: np.ndarray, radius_m: float) -> bool:
    """True if the graph linking robots closer than radius_m is connected. pos: (N, D)."""
    dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    from scipy.sparse import csgraph  # here: the run's processes import this module, not scipy

    n_comp, _ = csgraph.connected_components(dist < radius_m, directed=False)
    return n_comp == 1


def min_separation(pos: np.ndarray) -> float:
    """Smallest pairwise distance [m] of (N, D) positions."""
    dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    return float(dist[np.triu_indices(len(pos), 1)].min())


def draw_initial_positions(
    scenario: Scenario, n_trials: int, seed: int, max_attempts: int = 10_000
) -> np.ndarray:
    """Test initial positions, shape (B, N, D): uniform in a disk/ball of radius sqrt(6·sqrt(N)),
    each trial re-drawn until its R-graph is connected and no two robots are closer than 0.1 m."""
    rng = np.random.default_rng(seed)
    n, d = scenario.n_robots, scenario.dim
    out = np.empty((n_trials, n, d))
    for b in range(n_trials):
        for _ in range(max_attempts):
            direction = rng.normal(size=(n, d))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            radius = scenario.spread_m * rng.uniform(size=(n, 1)) ** (1.0 / d)
            pos = radius * direction
            if min_separation(pos) >= MIN_INIT_SEPARATION_M and is_connected(
                pos, scenario.radius_m
            ):
                out[b] = pos
                break
        else:
            raise ConfigError(
                f"radius_m: {scenario.radius_m!r} gives no connected layout of "
                f"{n} robots in {max_attempts} draws; use a larger radius"
            )
    return out


def load_initial_positions(path: str | Path, scenario: Scenario, n_trials: int) -> np.ndarray:
    """The first n_trials samples of a paper-format file (shape (S, D, N)) as (B, N, D)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"inits: no such file {str(path)!r}")
    try:
        raw = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise ConfigError(f"inits: {str(path)!r} is not a numpy .npy array ({exc})") from None
    expected = f"(S, {scenario.dim}, {scenario.n_robots})"
    if raw.ndim != 3 or raw.shape[1] != scenario.dim or raw.shape[2] != scenario.n_robots:
        raise ConfigError(f"inits: {str(path)!r} has shape {raw.shape}, expected {expected}")
    if not np.issubdtype(raw.dtype, np.number):
        raise ConfigError(f"inits: {str(path)!r} has dtype {raw.dtype}, expected numbers")
    if n_trials > raw.shape[0]:
        raise ConfigError(f"trials: {n_trials} but {str(path)!r} holds only {raw.shape[0]} samples")
    pos = np.ascontiguousarray(np.transpose(raw[:n_trials], (0, 2, 1)), dtype=np.float64)
    bad = ~np.isfinite(pos)
    if bad.any():
        sample = int(np.argwhere(bad)[0][0])
        raise ConfigError(f"inits: {str(path)!r} sample {sample} contains NaN or infinity")
    return pos


def infer_shape_from_file(path: str | Path) -> tuple[int, int, int]:
    """(S, D, N) of a paper-format init file without loading it whole, for CLI defaults."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"inits: no such file {str(path)!r}")
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise ConfigError(f"inits: {str(path)!r} is not a numpy .npy array ({exc})") from None
    if arr.ndim != 3:
        raise ConfigError(f"inits: {str(path)!r} has shape {arr.shape}, expected (S, D, N)")
    return int(arr.shape[0]), int(arr.shape[1]), int(arr.shape[2])
