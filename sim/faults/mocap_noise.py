"""mocap_noise: Gaussian noise of `noise_m` (1 sigma, per axis) on the positions of the robots
listed (all, if none are): a badly calibrated or jittery tracking system.

Applied by the coordinator; velocity stays as measured.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from sim.faults.base import Fault, Param, Rule, hitting

# The most noise a pose may get [m, 1 sigma], planned, live or as the run's base noise
# (RunSpec.mocap_noise_m): beyond it the positions say nothing of where the robots are.
MAX_NOISE_M = 10.0
RULE = Rule(
    "mocap_noise",
    applied_by="coordinator",
    param=Param(
        "noise_m",
        lambda v: 0.0 <= v <= MAX_NOISE_M,
        f"in [0, {MAX_NOISE_M:g}] m",
        help="one sigma [m]",
    ),
    summary="the coordinator adds this much noise (1 σ per axis) to their poses",
)


def sigma_m(faults: Iterable[Fault], robot: int, tick: int, base: float) -> float:
    return max([base, *(f.value for f in hitting(faults, robot, tick))])


def perturb(pos: np.ndarray, sigmas: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """pos (N, D) with noise of sigmas (N,) added; robots with sigma 0 draw nothing, so a
    fault on one robot leaves the others' (seeded) noise as it was."""
    out = pos.copy()
    for i in np.flatnonzero(sigmas > 0):
        out[i] += rng.normal(scale=sigmas[i], size=pos.shape[1])
    return out
