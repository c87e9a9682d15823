"""Classical baselines on the paper's published inits: the centralized expert and the local
controller on every 2D and 3D configuration, 40 trials each. Writes docs/baselines.md.

    python -m benchmarks.baselines [--dims 2 3] [--steps 6000] [--trials 40] [--inits DIR]

Per-configuration results go to benchmarks/results/baselines/<name>.json as they finish, so the
table can be rebuilt from whatever has run (`--report-only`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sim import controllers, paper
from sim.report import summarize
from sim.rollout import rollout
from sim.scenario import Scenario, load_initial_positions

RESULTS = Path("benchmarks/results/baselines")
DOC = Path("docs/baselines.md")


def run_config(cfg: paper.PaperConfig, name: str, steps: int, trials: int, every: int) -> dict:
    sc = Scenario(cfg.n_robots, cfg.n_groups, dim=cfg.dim, radius_m=cfg.radius_m)
    pos0 = load_initial_positions(cfg.path, sc, trials)
    law = controllers.CONTROLLERS[controllers.ControllerName(name)]
    t0 = time.perf_counter()
    run = rollout(
        sc,
        lambda p, v: law(p, v, sc),
        pos0,
        steps,
        every=every,
        progress=True,
        desc=f"{name} {cfg.label}",
    )
    summary = summarize(run)["summary"]
    return {
        "config": cfg.label,
        "dim": cfg.dim,
        "n_robots": cfg.n_robots,
        "n_groups": cfg.n_groups,
        "radius_m": cfg.radius_m,
        "file": cfg.path.name,
        "controller": name,
        "steps": steps,
        "every": every,
        "wall_s": round(time.perf_counter() - t0, 1),
        "summary": summary,
        "steps_to_success": run.steps_to_success().tolist(),
    }


def result_path(cfg: paper.PaperConfig, controller: str) -> Path:
    return RESULTS / f"{cfg.path.stem}_{controller}.json"


def fmt(x, spec=".0f") -> str:
    return "—" if x is None else format(x, spec)


def write_report(rows: list[dict]) -> None:
    by_cfg: dict[str, dict] = {}
    for r in rows:
        by_cfg.setdefault(r["file"], {})[r["controller"]] = r
    order = sorted(
        by_cfg.values(),
        key=lambda d: next(
            (r["dim"], r["n_robots"], r["n_groups"], r["radius_m"]) for r in d.values()
        ),
    )
    lines = [
        "# Baselines: centralized expert and local controller on the paper's inits",
        "",
        "Produced by `python -m benchmarks.baselines` (raw results in `benchmarks/results/"
        "baselines/`). Segregation, d_AA = 5 m, d_AB = 10 m, α = 3, a_max = 1, Ts = 0.05 s, "
        "the first 40 samples of each published file, zero initial velocity, no goal term. "
        "The local controller uses the radius R the file was drawn for (CR in its name).",
        "",
        "Success (zenswarm's definition): connected components of same-group robots linked within "
        "1.1·d_AA equal W, and the summed hull overlap M over ordered group pairs is < 1e-3 (area "
        "in m² in 2D, the true intersection volume in m³ in 3D), holding from some step to the end "
        "of the run. Steps to success: the first sampled step (every 20) from which success holds; "
        "median and p90 over the trials that succeeded. Beside ours, the paper's own metrics at "
        "the end of the run: its greedy chain count (τ = d_AA) and, in 3D, the x-y projection "
        "area.",
        "",
        "| config | horizon | expert success | expert median / p90 steps | expert final "
        "components / greedy (paper) | local success | local median steps | local final "
        "components / greedy (paper) | local final M (ours / x-y) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for d in order:
        e, loc = d.get("centralized"), d.get("local")
        ref = e or loc
        cells = [ref["config"], str(ref["steps"])]
        for r, full in ((e, True), (loc, False)):
            if r is None:
                cells += ["—"] * (3 if full else 4)
                continue
            s, f = r["summary"], r["summary"]["final"]
            cells.append(f"{s['success_rate']:.0%}")
            if full:
                cells.append(
                    f"{fmt(s['median_steps_to_success'])} / {fmt(s['p90_steps_to_success'])}"
                )
            else:
                cells.append(fmt(s["median_steps_to_success"]))
            cells.append(f"{f['components']:.2f} / {f['clusters']:.2f}")
            if not full:
                cells.append(f"{f['intersection']:.2f} / {f['intersection_xy']:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    walls = sum(r["wall_s"] for r in rows)
    lines += ["", f"Total simulation wall time: {walls / 60:.1f} min on this 2-core machine."]
    DOC.parent.mkdir(parents=True, exist_ok=True)
    DOC.write_text("\n".join(lines) + "\n")
    print(f"wrote {DOC}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dims", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--controllers", nargs="+", default=["centralized", "local"])
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("--inits", type=Path, help=f"folder of init files (else ${paper.ENV_VAR})")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--missing", action="store_true", help="skip runs that have a result file")
    args = ap.parse_args()

    RESULTS.mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        todo = [
            (c, n)
            for c in paper.configs(args.inits)
            if c.dim in args.dims
            for n in args.controllers
        ]
        for cfg, name in tqdm(todo, desc="baselines", unit="run"):
            row = run_config(cfg, name, args.steps, args.trials, args.every)
            result_path(cfg, name).write_text(json.dumps(row, indent=1))
            s = row["summary"]
            tqdm.write(
                f"{name:12s} {cfg.label:22s} success {s['success_rate']:.0%} "
                f"median {s['median_steps_to_success']} ({row['wall_s']} s)"
            )
    rows = [json.loads(p.read_text()) for p in sorted(RESULTS.glob("*.json"))]
    write_report(rows)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
