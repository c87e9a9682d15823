"""Batched in-process rollouts: integrate B trials × N robots under a controller, record metrics."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from sim.dynamics import model
from sim.metrics import METRIC_NAMES, evaluate
from sim.scenario import Scenario

# A controller maps positions and velocities (B, N, D) to accelerations (B, N, D) [m/s²]. It may
# keep state between calls (the GNN keeps its aggregation blocks); it is called once per step.
StepController = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Rollout:
    """What a run recorded. Metrics are sampled at `steps` (every K steps and at the end)."""

    scenario: Scenario
    steps: np.ndarray  # (T,) step index of each sample
    metrics: dict[str, np.ndarray]  # name -> (T, B), names of METRIC_NAMES plus "success"
    frames: np.ndarray  # (T, N, D) positions of trial 0 at each sample [m]
    final_pos: np.ndarray  # (B, N, D) [m]
    final_vel: np.ndarray  # (B, N, D) [m/s]
    horizon: int = 0
    # "headings": (T, N) heading of trial 0's robots at each sample [rad], for models that have
    # one (sim.dynamics.unicycle, quadrotor); and the model's envelope figures, (B,) each
    # (sim.dynamics.quadrotor: lowest_altitude_m, largest_tilt_deg)
    extra: dict = field(default_factory=dict)

    @property
    def n_trials(self) -> int:
        return self.final_pos.shape[0]

    def steps_to_success(self) -> np.ndarray:
        """Per trial, the first sampled step from which success holds to the end; -1 if never."""
        ok = self.metrics["success"]  # (T, B)
        out = np.full(ok.shape[1], -1)
        for b in range(ok.shape[1]):
            if not ok[-1, b]:
                continue
            failed = np.flatnonzero(~ok[:, b])
            out[b] = self.steps[failed[-1] + 1] if len(failed) else self.steps[0]
        return out


def rollout(
    scenario: Scenario,
    controller: StepController,
    pos0: np.ndarray,
    n_steps: int,
    every: int = 10,
    vel0: np.ndarray | None = None,
    progress: bool = False,
    desc: str = "sim",
) -> Rollout:
    """Run n_steps control steps of dt_s from pos0 (B, N, D), evaluating metrics every `every`."""
    if n_steps < 1:
        raise ValueError(f"n_steps must be at least 1, got {n_steps}")
    if every < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    dynamics = model(scenario.dynamics)
    params = dynamics.params(scenario)
    state = dynamics.initial(pos0, vel0, params)
    samples: dict[str, list[np.ndarray]] = {k: [] for k in (*METRIC_NAMES, "success")}
    steps, frames, headings = [], [], []
    heading = getattr(dynamics, "heading", None)  # models whose robots face a direction

    def record(t: int) -> None:
        pos, _ = dynamics.observe(state)
        m = evaluate(pos, scenario)
        for k, v in m.items():
            samples[k].append(v)
        steps.append(t)
        frames.append(pos[0].copy())
        if heading is not None:
            headings.append(heading(state)[0].copy())

    record(0)
    with tqdm(total=n_steps, desc=desc, unit="step", disable=not progress, leave=False) as bar:
        for t in range(1, n_steps + 1):
            u = controller(*dynamics.observe(state))
            state = dynamics.step(state, u, params, scenario.dt_s)
            if t % every == 0 or t == n_steps:
                record(t)
                if progress:
                    bar.set_postfix(success=f"{samples['success'][-1].mean():.0%}", refresh=False)
            bar.update(1)
    return Rollout(
        scenario=scenario,
        steps=np.array(steps),
        metrics={k: np.stack(v) for k, v in samples.items()},
        frames=np.stack(frames),
        final_pos=dynamics.observe(state)[0],
        final_vel=dynamics.observe(state)[1],
        horizon=n_steps,
        extra=({"headings": np.stack(headings)} if headings else {})
        | (dynamics.envelope(state) if hasattr(dynamics, "envelope") else {}),
    )


# Table 1 starts aggregation where segregation ends: the expert's segregation at the test
# settings (d = 5/10 m, R = 12 m) run this many steps from the drawn positions.
SEGREGATED_START_STEPS = 1500


def segregated_state(pos0: np.ndarray, n_groups: int) -> np.ndarray:
    """The expert's segregated state (B, N, D) reached from pos0 (B, N, D) at the test settings."""
    from sim import controllers

    seg = Scenario(pos0.shape[1], n_groups, dim=pos0.shape[2])
    run = rollout(
        seg,
        lambda p, v: controllers.expert(p, v, seg),
        pos0,
        SEGREGATED_START_STEPS,
        every=SEGREGATED_START_STEPS,
    )
    return run.final_pos
