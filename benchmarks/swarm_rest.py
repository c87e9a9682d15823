"""Does a segregated swarm come to rest? (docs/training.md, "A swarm that does not stop")

    python -m benchmarks.swarm_rest [--policy-2d P ...] [--policy-3d P ...] [--damping K]

The success metrics look at the swarm's shape only. This measures its motion:

1. End speed: segregation from seeded inits (10 trials, 2000 steps; the (100, 5) swarm 3000),
   each robot's speed at the end, for each policy and the expert. The expert's −v_i term
   brings its swarms to rest.
2. Common velocity: the expert's segregated rest state with every robot given the same
   velocity V along x; the mean x-acceleration each policy answers (the expert: −V, clipped).
3. A policy whose last stage added a damping prior (sim.train.add_damping: the shipped ones)
   is measured also without it (the prior taken off again): what the prior does, side by
   side. With --damping K, each policy also with −K·v_i added, to try another prior.

Writes benchmarks/results/swarm_rest.json.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np

from agent import policy as policy_mod
from sim import controllers
from sim.dynamics import point_mass
from sim.gnn import GNNController
from sim.scenario import Scenario, draw_initial_positions

OUT = Path("benchmarks/results/swarm_rest.json")
CASES = (  # name, scenario fields, steps
    ("(20,5) test setting", {"n_robots": 20, "n_groups": 5}, 2000),
    ("(100,5) test setting", {"n_robots": 100, "n_groups": 5}, 3000),
    (
        "(20,5) d=3/5 R=6",
        {"n_robots": 20, "n_groups": 5, "d_same_m": 3, "d_diff_m": 5, "radius_m": 6},
        2000,
    ),
    ("(8,2) d=2/4 R=12", {"n_robots": 8, "n_groups": 2, "d_same_m": 2, "d_diff_m": 4}, 2000),
)
COMMON_SPEEDS = (0.0, 0.3, 1.0, 2.0)


def run(sc: Scenario, ctrl, pos0: np.ndarray, steps: int) -> point_mass.State:
    state = point_mass.initial(pos0)
    params = point_mass.params(sc)
    for _ in range(steps):
        state = point_mass.step(state, ctrl(state.pos, state.vel), params, sc.dt_s)
    return state


def expert_of(sc: Scenario):
    return lambda p, v: controllers.expert(p, v, sc)


def speeds(state: point_mass.State) -> dict:
    s = np.linalg.norm(state.vel, axis=-1)
    swarm = np.linalg.norm(state.vel.mean(axis=1), axis=-1)
    return {
        "median_mps": round(float(np.median(s)), 3),
        "max_mps": round(float(s.max()), 3),
        "swarm_mean_velocity_mps": round(float(np.median(swarm)), 3),
    }


def prior_of(pol: policy_mod.Policy) -> float:
    """The damping prior a policy's last stage added (0 for none)."""
    return float((pol.manifest.training or {}).get("damping_prior", 0.0))


def damped(path: str, dim: int, kappa: float) -> policy_mod.Policy:
    import torch

    from sim.train import add_damping

    pol = policy_mod.load(path, dim=dim)
    m, state = pol.manifest, pol.module.state_dict()
    model = policy_mod.build(
        dim,
        m.exchanges,
        m.a_max,
        m.architecture,
        hidden=state["hidden.weight"].shape[0],
        group_relay=m.group_relay,
        setting_inputs=m.setting_inputs,
    )
    model.load_state_dict({k: v.to(torch.float64) for k, v in state.items()})
    add_damping(model, dim, kappa)
    return policy_mod.from_module(model, pol.manifest)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy-2d", nargs="*", default=[str(policy_mod.shipped_path(2))])
    ap.add_argument("--policy-3d", nargs="*", default=[str(policy_mod.shipped_path(3))])
    ap.add_argument("--damping", type=float, help="also each policy with −K·v_i added")
    args = ap.parse_args()
    warnings.simplefilter("ignore", policy_mod.SettingWarning)
    doc: dict = {"end_speed": {}, "common_velocity_answer": {}}
    for dim, paths in ((2, args.policy_2d), (3, args.policy_3d)):
        pols = {p: policy_mod.load(p, dim=dim) for p in paths}
        for p, pol in list(pols.items()):
            if prior_of(pol):
                pols[f"{p} without its damping prior"] = damped(p, dim, -prior_of(pol))
        if args.damping:
            pols.update({f"{p} −{args.damping}·v_i": damped(p, dim, args.damping) for p in paths})
        cases = CASES if dim == 2 else CASES[:2]
        for name, fields, steps in cases:
            sc = Scenario(dim=dim, **fields)
            pos0 = draw_initial_positions(sc, 10, seed=7)
            key = f"{dim}D {name}"
            row = {"expert": speeds(run(sc, expert_of(sc), pos0, steps))}
            for label, pol in pols.items():
                row[label] = speeds(run(sc, GNNController(pol, sc), pos0, steps))
            doc["end_speed"][key] = row
            print(key, json.dumps(row), flush=True)
        sc = Scenario(dim=dim, n_robots=20, n_groups=5)
        rest = run(
            sc,
            expert_of(sc),
            draw_initial_positions(sc, 4, seed=7),
            1500,
        )
        answers: dict = {"expert": []}
        for speed in COMMON_SPEEDS:
            vel = np.zeros_like(rest.vel)
            vel[..., 0] = speed
            answers["expert"].append(
                round(float(controllers.expert(rest.pos, vel, sc)[..., 0].mean()), 3)
            )
            for label, pol in pols.items():
                ctrl = GNNController(pol, sc)
                for _ in range(policy_mod.DEFAULT_EXCHANGES + 2):  # fill the relayed blocks
                    u = ctrl(rest.pos, vel)
                answers.setdefault(label, []).append(round(float(u[..., 0].mean()), 3))
        doc["common_velocity_answer"][f"{dim}D (20,5) test setting"] = {
            "speeds_mps": list(COMMON_SPEEDS),
            "mean_ux_mps2": answers,
        }
        print(dim, "D common velocity", json.dumps(answers), flush=True)
    OUT.write_text(json.dumps(doc, indent=1))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
