"""The in-process commands of the CLI: `sim`, `train` and `eval` (deploy.cli parses their flags)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from agent.errors import ConfigError

PAPER_EVAL_TRIALS = 40  # the authors evaluated on the first 40 of their 42 samples


def scenario_from_flags(args: argparse.Namespace):
    """The Scenario the scenario flags describe, and the sample count of --inits (or None)."""
    from sim.scenario import DEFAULT_DISTANCES_M, Scenario, Task, infer_shape_from_file

    task = Task(args.task)
    n_robots, n_samples = args.robots, None
    if args.inits is not None:
        n_samples, file_dim, file_n = infer_shape_from_file(args.inits)
        if file_dim != args.dim:
            raise ConfigError(
                f"inits: {str(args.inits)!r} holds {file_dim}D positions but --dim is {args.dim}"
            )
        if n_robots is not None and n_robots != file_n:
            raise ConfigError(f"robots: {n_robots} but {str(args.inits)!r} holds {file_n} robots")
        n_robots = file_n
    d_same, d_diff = DEFAULT_DISTANCES_M[task]
    scenario = Scenario(
        n_robots=n_robots or 20,
        n_groups=args.groups,
        dim=args.dim,
        task=task,
        d_same_m=d_same if args.d_same is None else args.d_same,
        d_diff_m=d_diff if args.d_diff is None else args.d_diff,
        radius_m=args.radius,
        **_robot_model(args),
    )
    return scenario, n_samples


def _robot_model(args: argparse.Namespace) -> dict:
    """The Scenario fields of --model, --offset-m and --altitude (flags only `sim` has)."""
    model = getattr(args, "model", "point_mass")
    robot = {}
    for flag, name, owner in (
        ("offset-m", "offset_m", "unicycle"),
        ("altitude", "altitude_m", "quadrotor"),
    ):
        value = getattr(args, flag.replace("-", "_"), None)
        if value is None:
            continue
        if model != owner:
            raise ConfigError(f"{flag}: {value} given, but --model is {model}")
        robot[name] = value
    return {"dynamics": model, "robot": robot}


def run_sim(args: argparse.Namespace) -> int:
    # Heavy imports only once the flags are known to be good.
    from sim.report import plot_metrics, plot_snapshots, write_result
    from sim.rollout import rollout
    from sim.scenario import (
        draw_initial_positions,
        load_initial_positions,
    )

    scenario, n_samples = scenario_from_flags(args)
    if args.inits is not None:
        trials = args.trials or min(PAPER_EVAL_TRIALS, n_samples)
        pos0 = load_initial_positions(args.inits, scenario, trials)
    else:
        trials = args.trials or 10
        pos0 = draw_initial_positions(scenario, trials, args.seed)
    step_controller, label, policy_file = _controller(args, scenario)
    out = args.out or Path("runs") / f"sim-{label}-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    run = rollout(
        scenario,
        step_controller,
        pos0,
        n_steps=args.steps,
        every=args.every,
        progress=not args.quiet,
        desc=f"{label} {scenario.dim}D N={scenario.n_robots} W={scenario.n_groups}",
    )
    wall_s = time.perf_counter() - started
    config = {
        "command": "sim",
        "trials": trials,
        "steps": args.steps,
        "every": args.every,
        "seed": None if args.inits else args.seed,
        "inits": str(args.inits) if args.inits else None,
        "wall_s": round(wall_s, 3),
        "policy": policy_file,
        "precision": args.precision if label == "gnn" else "float64",
    }
    title = f"{label}, {scenario.label}"
    path = write_result(run, label, config, out)
    plot_metrics(run, title, out / "metrics.png")
    plot_snapshots(run, title, out / "snapshots.png")
    _print_summary(run, path, wall_s)
    return 0


def _controller(args: argparse.Namespace, scenario) -> tuple:
    """The step controller for --controller, its name, and the policy file it uses (if any)."""
    if args.controller == "gnn":
        from agent import policy
        from sim.gnn import GNNController

        path = args.policy or policy.shipped_path(scenario.dim)
        pol = policy.load(path, dim=scenario.dim)
        return GNNController(pol, scenario, precision=args.precision), "gnn", str(path)
    if args.precision != "float64":
        raise ConfigError(f"precision: {args.precision} is for --controller gnn only")
    if args.policy is not None:
        raise ConfigError(
            f"policy: {str(args.policy)!r} given, but --controller is {args.controller}"
        )
    from sim import controllers

    law = controllers.CONTROLLERS[controllers.ControllerName(args.controller)]
    return (lambda p, v: law(p, v, scenario)), args.controller, None


def run_train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from sim.train import CURRICULA, QUICK, RECIPES, export_checkpoint, train

    if args.export_only:
        if args.out is None:
            raise ConfigError("export-only: name the run directory with --out")
        print(f"wrote {export_checkpoint(args.out)}")
        return 0

    stages = (args.recipe,) if args.recipe else CURRICULA[args.dim or 2]
    if args.quick and not args.recipe:
        stages = stages[:1]  # a small usable policy: the first stage, shortened
    for recipe in stages:
        if recipe not in RECIPES:
            raise ConfigError(f"recipe: unknown {recipe!r} (choose from {', '.join(RECIPES)})")
    out = args.out or Path("runs") / f"train-{time.strftime('%Y%m%d-%H%M%S')}"
    start = str(args.init_from) if args.init_from else None
    for i, recipe in enumerate(stages):
        cfg = replace(RECIPES[recipe], seed=args.seed)
        if args.dim:
            cfg = replace(cfg, dim=args.dim)
        if args.quick:
            cfg = replace(cfg, **QUICK)
        if args.episodes:
            cfg = replace(cfg, episodes=args.episodes)
        if start is not None:
            cfg = replace(cfg, init_from=start)
        # Every stage but the last in a folder of its own; the last writes OUT/policy.pt.
        stage_out = out if i == len(stages) - 1 else out / f"stage{i + 1}-{recipe}"
        if len(stages) > 1:
            print(f"stage {i + 1} of {len(stages)}: {recipe}", file=sys.stderr)
        path = train(cfg, stage_out, resume=args.resume, progress=not args.quiet)
        start = str(path)
    print(f"wrote {path} (history in {out / 'history.json'})")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from agent import policy
    from sim import evaluate

    if args.merge:
        evaluate.merge(args.merge, args.out)
        print(f"wrote {args.out / 'report.md'} and {args.out / 'results.json'}")
        return 0
    defaults = {
        "paper": (40, 6000, 3000),
        "settings": (20, 3000, 2000),
        "tb3": (40, evaluate.TB3_STEPS, None),
        "quadrotor": (evaluate.QUADROTOR_TRIALS, 3000, 2000),
    }[args.suite]
    trials, steps_2d, steps_3d = (
        given if given is not None else default
        for given, default in zip(
            (args.trials, args.steps_2d, args.steps_3d), defaults, strict=True
        )
    )
    if args.suite == "tb3":
        if args.steps_3d is not None:
            raise ConfigError(f"steps-3d: {args.steps_3d} given, but the tb3 suite is 2D only")
        experiments = evaluate.tb3_suite(steps_2d)
    else:
        suite = {
            "paper": evaluate.paper_suite,
            "settings": evaluate.settings_suite,
            "quadrotor": evaluate.quadrotor_suite,
        }[args.suite]
        experiments = suite(steps_2d, steps_3d)
    if args.only:
        experiments = [x for x in experiments if args.only in x.name]
        if not experiments:
            raise ConfigError(f"only: no experiment name contains {args.only!r}")
    dims = {x.dim for x in experiments}
    given = {2: args.policy_2d, 3: args.policy_3d}
    policies = {d: given[d] or policy.shipped_path(d) for d in dims if "gnn" in args.controllers}
    evaluate.run_suite(
        args.out,
        experiments,
        policies,
        tuple(args.controllers),
        trials,
        args.inits,
        precision=args.precision,
    )
    print(f"wrote {args.out / 'report.md'} and {args.out / 'results.json'}")
    return 0


def _print_summary(run, path: Path, wall_s: float) -> None:
    from sim.report import summarize

    s = summarize(run)["summary"]
    med = s["median_steps_to_success"]
    f = s["final"]
    print(
        f"success {s['success_rate']:.0%} of {s['trials']} trials"
        f" | median steps to success {med if med is not None else '—'}"
        f" | final: overlap {f['intersection']:.3g}, components {f['components']:.2f},"
        f" clusters (paper) {f['clusters']:.2f}, r_avg same/diff"
        f" {f['r_avg_same']:.2f}/{f['r_avg_diff']:.2f}"
        f" | {wall_s:.1f} s"
    )
    print(f"wrote {path}, {path.parent / 'metrics.png'}, {path.parent / 'snapshots.png'}")
