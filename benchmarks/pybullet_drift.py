"""How far the numpy quadrotor model drifts from PyBullet's physics under the same commands.

    python -m benchmarks.pybullet_drift [--seconds 10] [--trials 2]
        [--out benchmarks/results/pybullet_drift.json]

For the paper's PyBullet settings (2D fixed height (20, 5) and 3D (30, 5), d = 3/5 m, R = 6 m;
seeded inits), the shipped policy flies the numpy model (sim.dynamics.quadrotor) and every
control period's setpoints are recorded. The same take-off and the same setpoint sequence are
then flown with PyBullet's rigid-body solver (robot.physics = "pybullet", the shipped CF2X
URDF, the same rotor lag and PID). Reported: each drone's position difference between the two
at 1, 5 and 10 s (median and max over the drones), and the envelope of each. Needs
`pip install 'zenswarm[pybullet]'`. Writes benchmarks/results/pybullet_drift.json.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np

from agent import policy as policy_mod
from benchmarks.timing import write_result
from sim.dynamics import quadrotor
from sim.gnn import GNNController
from sim.scenario import Scenario, draw_initial_positions

OUT = Path("benchmarks/results/pybullet_drift.json")
CASES = {"2D (20,5) fixed height": (2, 20, 5), "3D (30,5) varying height": (3, 30, 5)}
MARKS_S = (1.0, 5.0, 10.0)


def fly(sc: Scenario, pos0: np.ndarray, steps: int, setpoints=None):
    """The drones' positions (steps + 1, B, N, 3) and the setpoints flown (steps, B, N, 6):
    the policy's own (setpoints None), or the given sequence."""
    params = quadrotor.params(sc)
    state = quadrotor.initial(pos0, None, params)
    gnn = GNNController(policy_mod.load(policy_mod.shipped_path(sc.dim), dim=sc.dim), sc)
    path, sent = [state.body.pos.copy()], []
    for t in range(steps):
        if setpoints is None:
            cmd = quadrotor.command(state, gnn(*quadrotor.observe(state)), params, sc.dt_s)
        else:
            cmd = setpoints[t]
        sent.append(cmd)
        state = quadrotor.drive(state, cmd, params, sc.dt_s)
        path.append(state.body.pos.copy())
    if state.engine is not None:
        state.engine.close()
    return np.stack(path), np.stack(sent), quadrotor.envelope(state)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", policy_mod.SettingWarning)
    results = {}
    for name, (dim, n, w) in CASES.items():
        common = {"dim": dim, "dynamics": "quadrotor", "d_same_m": 3.0, "d_diff_m": 5.0}
        sc = Scenario(n, w, radius_m=6.0, **common)
        pos0 = draw_initial_positions(sc, args.trials, seed=6000 + n)
        steps = round(args.seconds / sc.dt_s)
        t0 = time.perf_counter()
        numpy_path, setpoints, numpy_env = fly(sc, pos0, steps)
        t1 = time.perf_counter()
        bullet = Scenario(n, w, radius_m=6.0, robot={"physics": "pybullet"}, **common)
        bullet_path, _, bullet_env = fly(bullet, pos0, steps, setpoints)
        t2 = time.perf_counter()
        gap = np.linalg.norm(numpy_path - bullet_path, axis=-1)  # (T + 1, B, N)
        results[name] = {
            "drones": n * args.trials,
            "drift_m": {
                f"{s:g} s": {
                    "median": round(float(np.median(gap[round(s / sc.dt_s)])), 4),
                    "max": round(float(gap[round(s / sc.dt_s)].max()), 4),
                }
                for s in MARKS_S
                if s <= args.seconds
            },
            "envelope": {
                engine: {
                    k: round(float(np.min(v) if "altitude" in k else np.max(v)), 3)
                    for k, v in env.items()
                }
                for engine, env in (("numpy", numpy_env), ("pybullet", bullet_env))
            },
            "wall_s": {"numpy": round(t1 - t0, 1), "pybullet": round(t2 - t1, 1)},
        }
        print(name, results[name], flush=True)
    fields = {
        "setting": {
            "seconds": args.seconds,
            "trials": args.trials,
            "d_same_m": 3.0,
            "d_diff_m": 5.0,
            "radius_m": 6.0,
            "physics_hz": 240,
            "pid_hz": 60,
        },
        "results": results,
    }
    write_result(args.out, "pybullet_drift", fields)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
