"""Policy speed: one agent's step at batch 1, and the batched GNN rollout against the expert.

    python -m benchmarks.policy_speed [--policy FILE] [--out benchmarks/results/policy_speed.json]

Agent step = features from 20 neighbours + aggregation (+ the group relay when the policy uses
it) + policy forward: the numpy reference (agent.features), with the numpy or the TorchScript
forward, and the compiled step the agents run (agent.kernel), timed per call with
perf_counter_ns. Batched = one control step of
B = 40 trials × N = 100 robots, 2D, GNN (float64, the reference, and float32) vs expert,
interleaved rounds, medians.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from agent import policy as policy_mod
from agent.core import AgentCore
from agent.features import (
    group_inputs,
    robot_blocks,
    robot_features,
    robot_group_blocks,
)
from agent.messages import TxBatch
from benchmarks.timing import interleaved_medians, write_result
from sim import controllers
from sim.gnn import GNNController
from sim.scenario import Scenario, draw_initial_positions


def agent_step_latencies(pol: policy_mod.Policy, use_torch: bool, calls: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    m, dim = 20, pol.manifest.dim
    k, f = pol.manifest.exchanges, pol.manifest.n_features
    own_vel = rng.normal(size=dim)
    rel_pos = rng.uniform(-8, 8, size=(m, dim))
    rel_vel = rng.normal(size=(m, dim))
    d = np.where(rng.random(m) < 0.3, 5.0, 10.0)
    peer_blocks = rng.normal(size=(m, k, f))
    n_groups = 5
    peer_group_blocks = rng.normal(size=(m, k, n_groups, dim + 1))
    own_pos = rng.normal(size=dim)
    act = pol.act_torch if use_torch else pol.act
    relay = pol.manifest.group_relay
    out = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        x = robot_features(own_vel, rel_pos, rel_vel, d, 12.0)
        z = robot_blocks(x, peer_blocks, pol.manifest.exchange).reshape(-1)
        if relay:
            g = robot_group_blocks(own_pos, 1, n_groups, peer_group_blocks)
            z = np.concatenate([z, group_inputs(g, own_pos, np.asarray(1))])
        act(z[None])
        out[i] = time.perf_counter_ns() - t0
    return out / 1e3  # µs


def compiled_step_latencies(pol: policy_mod.Policy, calls: int) -> np.ndarray:
    """The same step as the agents run it: AgentCore.step (agent.kernel) on 20 peers' tx."""
    rng = np.random.default_rng(0)
    m, dim = 20, pol.manifest.dim
    k, f, n_groups = pol.manifest.exchanges, pol.manifest.n_features, 5
    core = AgentCore(0, 1, n_groups, pol, 5.0, 10.0, 12.0)
    peers = TxBatch(
        np.arange(1, m + 1),
        rng.integers(0, n_groups, m),
        rng.uniform(-8, 8, size=(m, dim)),
        rng.normal(size=(m, dim)),
        rng.normal(size=(m, k, f)),
        rng.normal(size=(m, k, n_groups, dim + 1)),
    )
    pos, vel = rng.normal(size=dim), rng.normal(size=dim)
    out = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        core.step(pos, vel, peers)
        out[i] = time.perf_counter_ns() - t0
    return out / 1e3  # µs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/policy_speed.json"))
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    torch.set_num_threads(1)
    pol = policy_mod.load(args.policy or policy_mod.shipped_path(2), dim=2)

    lat = {}
    variants = {
        "numpy": lambda calls: agent_step_latencies(pol, False, calls),
        "torchscript": lambda calls: agent_step_latencies(pol, True, calls),
        "compiled": lambda calls: compiled_step_latencies(pol, calls),
    }
    for name, latencies in variants.items():
        latencies(500)  # warm-up
        us = latencies(20_000)
        lat[name] = {
            "p50_us": round(float(np.percentile(us, 50)), 1),
            "p99_us": round(float(np.percentile(us, 99)), 1),
        }

    sc = Scenario(100, 5)
    pos = draw_initial_positions(sc, 40, seed=0)
    vel = np.zeros_like(pos)
    gnn = GNNController(pol, sc)
    gnn32 = GNNController(pol, sc, precision="float32")
    step = interleaved_medians(
        {
            "expert": (lambda: controllers.expert(pos, vel, sc), 20),
            "gnn": (lambda: gnn(pos, vel), 20),
            "gnn_float32": (lambda: gnn32(pos, vel), 20),
        },
        args.rounds,
    )
    # The whole rollout as `zenswarm sim` runs it: 300 steps, metrics every 10 (default).
    from sim.rollout import rollout

    def run_expert():
        rollout(sc, lambda p, v: controllers.expert(p, v, sc), pos, 300, every=10)

    def run_gnn(precision):
        return lambda: rollout(sc, GNNController(pol, sc, precision=precision), pos, 300, every=10)

    roll = interleaved_medians(
        {
            "expert": (run_expert, 1),
            "gnn": (run_gnn("float64"), 1),
            "gnn_float32": (run_gnn("float32"), 1),
        },
        3,
    )
    result = {
        "agent_step_20_neighbours": lat,
        "batched_step_ms": {k: round(v * 1e3, 3) for k, v in step.items()},
        "batched_robot_steps_per_s": {k: round(4000 / v) for k, v in step.items()},
        "gnn_over_expert_throughput": round(step["expert"] / step["gnn"], 3),
        "gnn_float32_over_expert_throughput": round(step["expert"] / step["gnn_float32"], 3),
        "rollout_300_steps_metrics_every_10_s": {k: round(v, 2) for k, v in roll.items()},
        "rollout_gnn_over_expert_throughput": round(roll["expert"] / roll["gnn"], 3),
        "rollout_gnn_float32_over_expert_throughput": round(
            roll["expert"] / roll["gnn_float32"], 3
        ),
        "targets": {"p50_us": 50, "p99_us": 200, "gnn_over_expert_throughput": 0.5},
    }
    write_result(args.out, "policy_speed", result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
