"""How far the local controller is from the expert on expert-visited states: the non-local part
of the imitation target (docs/training.md, "Diagnosis"), and where the expert's pull comes from:
the share of its pair forces from robots beyond R, and the share of in-range pairs that push
apart (closer than their rest distance). Writes benchmarks/results/imitation_floor.json.

    python -m benchmarks.imitation_floor [--trials 10] [--steps 500]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sim import controllers
from sim.dynamics import point_mass
from sim.scenario import Scenario, draw_initial_positions

RESULTS = Path("benchmarks/results/imitation_floor.json")

CASES = (
    (21, 3, 6.0, 3.0, 5.0),
    (20, 5, 4.0, 3.0, 5.0),
    (20, 5, 6.0, 3.0, 5.0),
    (20, 5, 6.0, 5.0, 10.0),
    (20, 5, 8.0, 5.0, 10.0),
    (20, 5, 10.0, 5.0, 10.0),
    (20, 5, 12.0, 5.0, 10.0),
    (50, 5, 12.0, 5.0, 10.0),
    (100, 5, 12.0, 5.0, 10.0),
)


def pull_shares(pos: np.ndarray, sc: Scenario) -> tuple[float, float]:
    """(share of the expert's pair-force magnitude from robots beyond R, share of in-range
    pairs closer than their rest distance), over all robots of all trials."""
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    dist = np.linalg.norm(diff, axis=-1)
    d = sc.d_matrix
    off = ~np.eye(sc.n_robots, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        force = np.abs(sc.alpha * (dist - d) * (1 + 1 / dist**2))  # |∇U_ij|
    force = np.where(off, force, 0.0)
    near = (dist < sc.radius_m) & off
    beyond = float(force[~near & off].sum() / force.sum())
    pushing = float(((dist < d) & near).sum() / max(1, near.sum()))
    return beyond, pushing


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
        gap, power, beyond, pushing = [], [], [], []
        for _ in range(args.steps):
            b, p = pull_shares(state.pos, sc)
            beyond.append(b)
            pushing.append(p)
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
                "force_share_beyond_R": round(float(np.mean(beyond)), 3),
                "in_range_pairs_pushing_apart": round(float(np.mean(pushing)), 3),
            }
        )
    text = json.dumps(out, indent=1)
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text + "\n")


if __name__ == "__main__":
    main()
