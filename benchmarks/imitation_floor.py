"""How far the local controller is from the expert on expert-visited states: the non-local part
of the imitation target (docs/training.md, "Diagnosis").

    python -m benchmarks.imitation_floor [--trials 10] [--steps 500]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from sim import controllers
from sim.dynamics import point_mass
from sim.scenario import Scenario, draw_initial_positions

CASES = (
    (21, 3, 6.0, 3.0, 5.0),
    (20, 5, 12.0, 5.0, 10.0),
    (50, 5, 12.0, 5.0, 10.0),
    (100, 5, 12.0, 5.0, 10.0),
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--steps", type=int, default=500)
    args = ap.parse_args()
    out = []
    for n, w, r, d_same, d_diff in CASES:
        sc = Scenario(n, w, d_same_m=d_same, d_diff_m=d_diff, radius_m=r)
        pos = draw_initial_positions(sc, args.trials, seed=5)
        state = point_mass.State(pos, np.zeros_like(pos))
        gap, power = [], []
        for _ in range(args.steps):
            u_expert = controllers.expert(state.pos, state.vel, sc)
            u_local = controllers.local(state.pos, state.vel, sc)
            gap.append(np.mean((u_expert - u_local) ** 2))
            power.append(np.mean(u_expert**2))
            state = point_mass.step(state, u_expert, point_mass.Params(), sc.dt_s)
        out.append(
            {
                "case": f"({n},{w}) R={r:g} d={d_same:g}/{d_diff:g}",
                "local_vs_expert_mse": round(float(np.mean(gap)), 3),
                "expert_mean_square": round(float(np.mean(power)), 3),
            }
        )
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
