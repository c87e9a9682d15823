"""Training experiments on the scale gap (docs/training.md): one named recipe per run.

    python -m benchmarks.train_experiments RECIPE [--seed S] [--episodes E] [--dim D]

Each run trains with DAgger, keeps the checkpoint with the best closed-loop validation on
(20, 5) and (100, 5) at the test settings, and writes runs/train-<recipe>-<D>d-s<seed>/ with the
exported policy and history.json; a summary line is appended to
benchmarks/results/training.jsonl.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from sim.train import RECIPES, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("recipe", choices=sorted(RECIPES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int)
    ap.add_argument("--dim", type=int, help="default: the recipe's")
    ap.add_argument("--init-from", help="a policy file to start from (a curriculum's next stage)")
    args = ap.parse_args()
    cfg = replace(RECIPES[args.recipe], seed=args.seed)
    if args.dim:
        cfg = replace(cfg, dim=args.dim)
    if args.episodes:
        cfg = replace(cfg, episodes=args.episodes)
    if args.init_from:
        cfg = replace(cfg, init_from=args.init_from)
    out = Path("runs") / f"train-{args.recipe}-{cfg.dim}d-s{args.seed}"
    t0 = time.perf_counter()
    path = train(cfg, out)
    history = json.loads((out / "history.json").read_text())
    line = {
        "recipe": args.recipe,
        "dim": cfg.dim,
        "seed": args.seed,
        "episodes": cfg.episodes,
        "wall_s": round(time.perf_counter() - t0, 1),
        "validations": [
            {"episode": h["episode"], **h["validation"]} for h in history if "validation" in h
        ],
        "policy": str(path),
    }
    results = Path("benchmarks/results/training.jsonl")
    results.parent.mkdir(parents=True, exist_ok=True)
    with results.open("a") as fh:
        fh.write(json.dumps(line) + "\n")
    print(json.dumps(line, indent=1))


if __name__ == "__main__":
    main()
