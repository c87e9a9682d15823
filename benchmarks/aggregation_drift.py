"""Why aggregation at R = 4 m disperses (docs/training.md): what the shipped 2D policy does with
a robot that hears nobody, and the Table 1 run that shows it.

    python -m benchmarks.aggregation_drift [--policy P]

1. A lone robot: no peer in range, so every input but its own velocity (f6) is zero. The
   expert (which hears everyone) brakes it with its damping and consensus terms; the policy
   is integrated from rest for 60 s at three settings and its speed reported.
2. Aggregation (d_AA = 10, d_AB = 5 m) at R = 4 from the expert's segregated state (Table 1's
   start), 10 of the paper's inits, 6000 steps: r_avgAA / r_avgAB every 1000 steps for the
   GNN and the expert, and at the end how many robots hear nobody and how fast they move.

Writes benchmarks/results/aggregation_drift.json.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np

from agent import policy as policy_mod
from agent.features import own_velocity
from sim import controllers
from sim import evaluate as ev
from sim.gnn import GNNController
from sim.rollout import rollout

OUT = Path("benchmarks/results/aggregation_drift.json")


def lone_robot_speeds(pol: policy_mod.Policy, setting: policy_mod.Setting, dt_s: float) -> list:
    """Speed [m/s] every 10 s of a lone robot under the policy, from rest (2D)."""
    p = pol.at(setting)
    z = np.zeros(pol.w1.shape[1])
    own_vel = own_velocity(2)  # f6 of block 0
    v, out = np.zeros(2), []
    for step in range(1, int(60 / dt_s) + 1):
        z[own_vel] = v
        v = v + p.act(z) * dt_s
        if step % int(10 / dt_s) == 0:
            out.append(round(float(np.linalg.norm(v)), 3))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default=str(policy_mod.shipped_path(2)))
    ap.add_argument("--trials", type=int, default=10)
    args = ap.parse_args()
    warnings.simplefilter("ignore", policy_mod.SettingWarning)
    pol = policy_mod.load(args.policy, dim=2)
    (e,) = [x for x in ev.paper_suite() if x.name == "R sweep 2D (20,5) aggregation R=4"]
    sc = ev._scenario(e)
    pos0 = ev._inits(e, None, args.trials)
    doc = {
        "policy": args.policy,
        "lone_robot_speed_every_10s": {
            label: lone_robot_speeds(pol, policy_mod.Setting(*setting), sc.dt_s)
            for label, setting in (
                ("aggregation R=4 d=10/5", (sc.radius_m, sc.d_same_m, sc.d_diff_m)),
                ("test setting R=12 d=5/10", (12.0, 5.0, 10.0)),
                ("training setting R=6 d=3/5", (6.0, 3.0, 5.0)),
            )
        },
    }
    for name, ctrl in (
        ("gnn", GNNController(pol, sc)),
        ("centralized", lambda p, v: controllers.expert(p, v, sc)),
    ):
        run = rollout(sc, ctrl, pos0, 6000, every=1000)
        d = np.linalg.norm(run.final_pos[:, :, None] - run.final_pos[:, None], axis=-1)
        alone = (d < sc.radius_m).sum(axis=-1) == 1  # only itself
        speed = np.linalg.norm(run.final_vel, axis=-1)
        doc[name] = {
            "r_avg_same_diff": [
                [round(float(run.metrics[k][t].mean()), 2) for k in ("r_avg_same", "r_avg_diff")]
                for t in range(len(run.steps))
            ],
            "steps": run.steps.tolist(),
            "robots_hearing_nobody_at_end": round(float(alone.sum(axis=1).mean()), 1),
            "median_speed_at_end_mps": round(float(np.median(speed)), 3),
            "median_speed_of_lone_robots_mps": (
                round(float(np.median(speed[alone])), 3) if alone.any() else None
            ),
        }
        print(name, doc[name])
    print("lone robot speed every 10 s:", doc["lone_robot_speed_every_10s"])
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
