"""Simulator speed: batched expert step vs per-trial loops, and the cost of metrics in a run.

    python -m benchmarks.sim_speed [--repeats 7] [--out benchmarks/results/sim_speed.json]

All variants run in this one process, interleaved round by round; medians are reported.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from benchmarks.timing import interleaved_medians, write_result
from sim import controllers
from sim.dynamics import point_mass
from sim.rollout import rollout
from sim.scenario import Scenario, draw_initial_positions

B, N = 40, 100


def plain_expert_one_trial(pos: np.ndarray, vel: np.ndarray, sc: Scenario) -> np.ndarray:
    """The same maths written plainly for one trial: (N, N, D) differences, norms, masks."""
    r = pos[:, None, :] - pos[None, :, :]
    dist = np.linalg.norm(r, axis=-1)
    np.fill_diagonal(dist, 1.0)
    d = sc.d_matrix
    grad = sc.alpha * ((dist - d) * (1 + 1 / dist**2) / dist)[..., None] * r
    off = ~np.eye(len(pos), dtype=bool)
    grad = (grad * off[..., None]).sum(axis=1)
    consensus = ((vel[:, None, :] - vel[None, :, :]) * off[..., None]).sum(axis=1)
    return np.clip(-consensus - grad - vel, -sc.a_max, sc.a_max)


def step_batched(state, sc, params):
    return point_mass.step(state, controllers.expert(state.pos, state.vel, sc), params, sc.dt_s)


def step_loop(law):
    def run(state, sc, params):
        u = np.stack([law(state.pos[b], state.vel[b], sc) for b in range(len(state.pos))])
        return point_mass.step(state, u, params, sc.dt_s)

    return run


def ours_one_trial(pos, vel, sc):
    return controllers.expert(pos[None], vel[None], sc)[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/sim_speed.json"))
    args = ap.parse_args()

    sc = Scenario(N, 5)
    params = point_mass.Params(sc.a_max)
    pos0 = draw_initial_positions(sc, B, seed=0)
    state = point_mass.State(pos0, np.zeros_like(pos0))
    variants = {
        "batched": (step_batched, 50),
        "loop_plain_numpy": (step_loop(plain_expert_one_trial), 10),
        "loop_our_kernel": (step_loop(ours_one_trial), 10),
    }
    step_s = interleaved_medians(
        {k: (lambda fn=fn: fn(state, sc, params), n) for k, (fn, n) in variants.items()},
        args.repeats,
    )

    # Metric cost in a run: the same 600-step rollout with metrics every 10 steps and only at the
    # start and end, interleaved.
    law = lambda p, v: controllers.expert(p, v, sc)  # noqa: E731
    with_m, without_m = [], []
    for _ in range(max(3, args.repeats // 2)):
        t0 = time.perf_counter()
        rollout(sc, law, pos0, 600, every=10)
        with_m.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rollout(sc, law, pos0, 600, every=600)
        without_m.append(time.perf_counter() - t0)
    t_with, t_without = float(np.median(with_m)), float(np.median(without_m))

    robot_steps = {k: B * N / v for k, v in step_s.items()}
    result = {
        "machine": {"python": platform.python_version(), "cpus": __import__("os").cpu_count()},
        "config": {"trials": B, "robots": N, "dim": 2, "repeats": args.repeats},
        "step_ms_median": {k: round(v * 1e3, 3) for k, v in step_s.items()},
        "robot_steps_per_s": {k: round(v) for k, v in robot_steps.items()},
        "speedup_batched_vs_loop_plain_numpy": round(
            step_s["loop_plain_numpy"] / step_s["batched"], 2
        ),
        "speedup_batched_vs_loop_our_kernel": round(
            step_s["loop_our_kernel"] / step_s["batched"], 2
        ),
        "run_600_steps_s": {
            "metrics_every_10": round(t_with, 3),
            "no_metrics": round(t_without, 3),
        },
        "metrics_share_of_run": round((t_with - t_without) / t_with, 3),
        "targets": {"robot_steps_per_s": 1_000_000, "speedup": 5, "metrics_share_below": 0.5},
    }
    write_result(args.out, "sim_speed", result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
