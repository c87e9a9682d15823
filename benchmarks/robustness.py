"""Robustness benchmark (issue 5): 2D segregation, 30 robots in 3 groups, lockstep, shipped GNN,
seeded trials, under each fault of the acceptance list.

    python -m benchmarks.robustness [--trials 10] [--ticks 1200] [--only NAME ...]
        [--out benchmarks/results/robustness.json]

Success is the foundation's (W connected components, no hull overlap, holding at the end);
with killed agents it is computed on the survivors only (their groups' components and hulls).
Results go to the JSON file; docs/robustness.md summarises them.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from agent import policy as policy_mod
from benchmarks.timing import write_result
from deploy.launch import launch
from sim.metrics import (
    COMPONENT_LINK_FACTOR,
    SEGREGATION_OVERLAP_TOL,
    connected_clusters,
    hull_overlap_2d,
)
from sim.scenario import Scenario
from sim.spec import RunSpec

KILLED = [0, 5, 10, 15, 20, 25]  # 20% of 30, two per group
SCENARIOS: dict[str, dict] = {
    "no fault": {},
    "kill 20% at tick 200": {"faults": ({"kind": "kill", "at_tick": 200, "robots": KILLED},)},
    "radio loss 30%": {"radio_loss": 0.3},
    "radio loss 50%": {"radio_loss": 0.5},
    "radio delay 1 tick": {"radio_delay_ticks": 1},
    "radio delay 2 ticks": {"radio_delay_ticks": 2},
    "freeze 20% for 200 ticks": {
        "faults": ({"kind": "freeze", "at_tick": 200, "until_tick": 400, "robots": KILLED},)
    },
    "partition for 200 ticks, then healed": {
        "faults": (
            {
                "kind": "radio_partition",
                "at_tick": 100,
                "until_tick": 300,
                "robots": list(range(15)),
            },
        )
    },
}


def survivors_succeed(final: np.ndarray, sc: Scenario, lost: list[int]) -> bool:
    keep = np.array([r not in lost for r in range(sc.n_robots)])
    pos, groups = final[keep][None], sc.groups[keep]
    link = COMPONENT_LINK_FACTOR * sc.d_same_m
    components = int(connected_clusters(pos, groups, link)[0])
    overlap = float(hull_overlap_2d(pos, groups)[0])
    return components == len(np.unique(groups)) and overlap < SEGREGATION_OVERLAP_TOL


def run(name: str, options: dict, seed: int, ticks: int, workdir: Path) -> dict:
    sc = Scenario(30, 3)
    spec = RunSpec(
        sc,
        ticks,
        str(policy_mod.shipped_path(2)),
        seed=seed,
        wait_s=1.0,
        radio_seed=seed,
        **options,
    )
    res = launch(spec, workdir / f"{seed}", progress=False, plots=False)
    rt, summary = res["runtime"], res["result"]["summary"]
    lost = [r for f in spec.plan.faults if f.kind == "kill" for r in f.robots]
    final = np.load(workdir / f"{seed}" / "trajectory.npz")["trajectory"][-1]
    trial = res["result"]["trials"][0]
    return {
        "seed": seed,
        "success": survivors_succeed(final, sc, lost) if lost else bool(trial["success"]),
        "steps_to_success": trial.get("steps_to_success"),
        "missed_commands": rt["missed_commands"],
        "rounds_at_deadline": rt["rounds_at_deadline"],
        "radio": rt.get("radio", {}),
        "final_components": summary["final"]["components"],
        "wall_s": round(res["wall_s"], 1),
    }


def previous_doc(path: Path) -> dict:
    """A results file's fields, without the ones write_result sets ({} if it cannot be read)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(doc, dict) or not isinstance(doc.get("scenarios"), dict):
        return {}
    return {k: v for k, v in doc.items() if k not in ("benchmark", "when", "host")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first-seed, first-seed+1, …")
    ap.add_argument("--ticks", type=int, default=1200)
    ap.add_argument("--only", nargs="*", help="scenario names (default: all)")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/robustness.json"))
    args = ap.parse_args()
    names = args.only or list(SCENARIOS)
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        ap.error(f"--only: no scenario {unknown[0]!r}; the scenarios: {', '.join(SCENARIOS)}")
    # --only adds to the results file: the scenarios not run keep their rows (and the file
    # its other fields, such as a note on how its trials were run).
    previous = previous_doc(args.out) if args.only else {}
    rows = dict(previous.get("scenarios", {}))
    with tempfile.TemporaryDirectory(prefix="zenswarm-robust-") as tmp:
        for name in names:
            trials = []
            for seed in range(args.first_seed, args.first_seed + args.trials):
                trials.append(run(name, SCENARIOS[name], seed, args.ticks, Path(tmp) / name))
            ok = [t for t in trials if t["success"]]
            steps = [t["steps_to_success"] for t in ok if t["steps_to_success"] is not None]
            rows[name] = {
                "success_rate": len(ok) / len(trials),
                "median_steps_to_success": float(np.median(steps)) if steps else None,
                "trials": trials,
            }
            print(name, json.dumps(rows[name]["success_rate"]), flush=True)
            # Written after every scenario: a long run keeps what it has measured.
            doc = {
                **previous,
                "setting": "2D segregation, 30 robots, 3 groups, lockstep, deadline 1 s",
                "ticks": args.ticks,
                "trials_per_scenario": args.trials,
                "scenarios": rows,
            }
            write_result(args.out, "robustness", doc)


if __name__ == "__main__":
    main()
