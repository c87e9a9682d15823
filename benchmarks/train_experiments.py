"""Training experiments on the scale gap (docs/training.md): one named recipe per run.

    python -m benchmarks.train_experiments RECIPE [--seed S] [--episodes E] [--dim D]

    python -m benchmarks.train_experiments RECIPE --record   # a run stopped by hand

Each run trains with DAgger, keeps the checkpoint with the best closed-loop validation, and
writes runs/train-<recipe>-<D>d-s<seed>/ with the exported policy and history.json; a summary
line is appended to benchmarks/results/training.jsonl. `--record` appends the line of a run
that was stopped before its end, from its last checkpoint (marked "stopped_at").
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
    ap.add_argument("--record", action="store_true", help="record a stopped run's checkpoint")
    args = ap.parse_args()
    cfg = replace(RECIPES[args.recipe], seed=args.seed)
    if args.dim:
        cfg = replace(cfg, dim=args.dim)
    if args.episodes:
        cfg = replace(cfg, episodes=args.episodes)
    if args.init_from:
        cfg = replace(cfg, init_from=args.init_from)
    out = Path("runs") / f"train-{args.recipe}-{cfg.dim}d-s{args.seed}"
    line = {"recipe": args.recipe, "dim": cfg.dim, "seed": args.seed, "episodes": cfg.episodes}
    if args.init_from:
        line["init_from"] = args.init_from
    if args.record:  # a stopped run: what its last checkpoint holds
        import torch

        saved = torch.load(out / "checkpoint.pt", weights_only=False)
        history = saved["history"]
        line |= {"stopped_at": saved["episode"], "wall_s": round(saved["wall_s"], 1)}
        line["best_episode"] = saved["best"]["episode"]
    else:
        t0 = time.perf_counter()
        path = train(cfg, out)
        history = json.loads((out / "history.json").read_text())
        line |= {"wall_s": round(time.perf_counter() - t0, 1), "policy": str(path)}
    line["validations"] = [
        {"episode": h["episode"], **h["validation"]} for h in history if "validation" in h
    ]
    results = Path("benchmarks/results/training.jsonl")
    results.parent.mkdir(parents=True, exist_ok=True)
    with results.open("a") as fh:
        fh.write(json.dumps(line) + "\n")
    print(json.dumps(line, indent=1))


if __name__ == "__main__":
    main()
