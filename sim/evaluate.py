"""`zenswarm eval`: the paper's experiments for the centralized, local and GNN controllers on the
published inits, written to DIR/report.md, DIR/results.json and plots.

Experiments (SPEC j): 2D and 3D segregation on the published configurations; aggregation with
the segregation-trained policy (d_AA = 10, d_AB = 5); the radius sweep R ∈ {4, 6, 8, 10, 12} on
2D (20, 5) for segregation and for aggregation from a segregated state (Table 1).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agent import policy as policy_mod
from sim import controllers, paper
from sim.choices import CONTROLLERS
from sim.gnn import GNNController
from sim.report import plot_metrics, summarize
from sim.rollout import Rollout, rollout, segregated_state
from sim.scenario import Scenario, Task, draw_initial_positions, load_initial_positions

CONTROLLER_NAMES = CONTROLLERS

# The paper's numbers to print beside ours (SPEC j).
PAPER_AGGREGATION = {"2D (100,5)": (4.29, 4.13), "3D (30,5)": (5.81, 5.11)}
PAPER_TABLE1 = {
    4: (4.69, 4.05),
    6: (4.67, 3.93),
    8: (4.33, 3.63),
    10: (4.33, 3.63),
    12: (4.33, 3.63),
}


@dataclass(frozen=True)
class Experiment:
    name: str  # e.g. "segregation 2D (20,5)"
    group: str  # section of the report
    dim: int
    n_robots: int
    n_groups: int
    task: Task = Task.SEGREGATION
    radius_m: float = 12.0
    steps: int = 6000
    from_segregated: bool = False  # Table 1: start from the expert's segregated state
    seed: int | None = None  # draw inits from this seed instead of the paper's files
    d_same_m: float | None = None  # d_AA, d_AB [m]; None: the task's test distances
    d_diff_m: float | None = None
    inits_radius: int = 12  # the paper's init file drawn for this R (its "CR")
    dynamics: str = "point_mass"  # the robots' model (sim.dynamics.MODELS)
    trials: int | None = None  # this many trials instead of the suite's


# The settings sweep: every radius a user may set, the three distance pairs of the paper
# (hardware 2/4, training and PyBullet 3/5, test 5/10), two sizes, 2D and 3D.
SWEEP_RADII = (4.0, 6.0, 8.0, 10.0, 12.0)
SWEEP_DISTANCES = ((2.0, 4.0), (3.0, 5.0), (5.0, 10.0))
SWEEP_SIZES = ((20, 5), (50, 5))
# Where the paper's GNN succeeds (R ≥ 0.8·d_AB); below it the graph falls apart at the rest
# distances, and the sweep reports those cells without holding the policy to them.
CONNECTED_RATIO = 0.8


def settings_suite(steps_2d: int = 3000, steps_3d: int = 2000) -> list[Experiment]:
    """Segregation over the grid of settings, seeded inits (the same seed for every cell of a
    size, so a row differs only in its setting)."""
    out = []
    for dim, steps in ((2, steps_2d), (3, steps_3d)):
        for n, w in SWEEP_SIZES:
            for d_same, d_diff in SWEEP_DISTANCES:
                for r in SWEEP_RADII:
                    out.append(
                        Experiment(
                            f"settings {dim}D ({n},{w}) d={d_same:g}/{d_diff:g} R={r:g}",
                            "settings",
                            dim,
                            n,
                            w,
                            radius_m=r,
                            steps=steps,
                            seed=3000 + n,
                            d_same_m=d_same,
                            d_diff_m=d_diff,
                        )
                    )
    return out


def paper_suite(steps_2d: int = 6000, steps_3d: int = 3000) -> list[Experiment]:
    seg2 = [(10, 2), (20, 5), (21, 7), (30, 5), (50, 5), (100, 5), (50, 2), (50, 10)]
    seg3 = [(20, 5), (21, 7), (30, 5)]
    out = [
        Experiment(f"segregation 2D ({n},{w})", "segregation", 2, n, w, steps=steps_2d)
        for n, w in seg2
    ]
    out += [
        Experiment(f"segregation 3D ({n},{w})", "segregation", 3, n, w, steps=steps_3d)
        for n, w in seg3
    ]
    out += paper_setting_suite(steps_2d, steps_3d)
    agg = Task.AGGREGATION
    out += [
        Experiment("aggregation 2D (100,5)", "aggregation", 2, 100, 5, agg, steps=steps_2d),
        Experiment("aggregation 3D (30,5)", "aggregation", 3, 30, 5, agg, steps=steps_3d),
    ]
    out += [
        Experiment(
            "generalization 2D (200,8)", "generalization", 2, 200, 8, steps=steps_2d, seed=2026
        ),
        Experiment(
            "generalization 3D (60,6)", "generalization", 3, 60, 6, steps=steps_3d, seed=2026
        ),
    ]
    for r in (4, 6, 8, 10, 12):
        out.append(
            Experiment(
                f"R sweep 2D (20,5) segregation R={r}",
                "radius sweep",
                2,
                20,
                5,
                radius_m=r,
                steps=steps_2d,
            )
        )
        out.append(
            Experiment(
                f"R sweep 2D (20,5) aggregation R={r}",
                "radius sweep",
                2,
                20,
                5,
                agg,
                radius_m=r,
                steps=steps_2d,
                from_segregated=True,
            )
        )
    return out


# The paper's Turtlebot3 experiments: Gazebo (Table 2: d = 5/10 m, R = 12 m, d_a = 0.1 m, the
# paper's inits) and its hardware settings (d = 2/4 m, seeded, 20 trials), each for the
# Turtlebot3 model and for the point mass it was trained on. A Burger's wheels give its offset
# point at most 0.21 m/s (a point mass reaches 1 m/s within a second), so the horizon is longer.
TB3_STEPS = 8000
TB3_GAZEBO = ((10, 2), (20, 5), (50, 5))
TB3_HARDWARE = ((8, 2), (9, 3))
TB3_MODELS = {"unicycle": "TB3", "point_mass": "point mass"}


def tb3_suite(steps: int = TB3_STEPS) -> list[Experiment]:
    out = []
    for dyn, label in TB3_MODELS.items():
        common = {"steps": steps, "dynamics": dyn}
        out += [
            Experiment(f"{label} segregation ({n},{w})", "tb3", 2, n, w, **common)
            for n, w in TB3_GAZEBO
        ]
        out.append(
            Experiment(f"{label} aggregation (20,5)", "tb3", 2, 20, 5, Task.AGGREGATION, **common)
        )
        out += [
            Experiment(
                f"{label} hardware ({n},{w}) d=2/4",
                "tb3",
                2,
                n,
                w,
                seed=5000 + n,
                d_same_m=2.0,
                d_diff_m=4.0,
                trials=20,
                **common,
            )
            for n, w in TB3_HARDWARE
        ]
    return out


# The paper's PyBullet experiments (Table 2) on the quadrotor model: d = 3/5 m (aggregation 5/3),
# R = 6 m; fixed height (the 2D policy, 1 m) at its 50 / 5 and more sizes, varying height (the
# 3D policy) at 30 / 5 and aggregation 20 / 5. Seeded inits, 20 trials.
QUADROTOR_2D = ((20, 5), (50, 5), (100, 5))
QUADROTOR_TRIALS = 20


def quadrotor_suite(steps_2d: int = 3000, steps_3d: int = 2000) -> list[Experiment]:
    common = {"radius_m": 6.0, "dynamics": "quadrotor"}
    seg = {"d_same_m": 3.0, "d_diff_m": 5.0, **common}
    agg = {"task": Task.AGGREGATION, "d_same_m": 5.0, "d_diff_m": 3.0, **common}
    out = [
        Experiment(
            f"quadrotor 2D segregation ({n},{w})",
            "quadrotor",
            2,
            n,
            w,
            steps=steps_2d,
            seed=6000 + n,
            **seg,
        )
        for n, w in QUADROTOR_2D
    ]
    out.append(
        Experiment(
            "quadrotor 2D aggregation (50,5)",
            "quadrotor",
            2,
            50,
            5,
            steps=steps_2d,
            seed=6150,
            **agg,
        )
    )
    out.append(
        Experiment(
            "quadrotor 3D segregation (30,5)",
            "quadrotor",
            3,
            30,
            5,
            steps=steps_3d,
            seed=6030,
            **seg,
        )
    )
    out.append(
        Experiment(
            "quadrotor 3D aggregation (20,5)",
            "quadrotor",
            3,
            20,
            5,
            steps=steps_3d,
            seed=6120,
            **agg,
        )
    )
    return out


# The paper's training and PyBullet setting (d = 3/5 m, R = 6 m) at the sizes it trains and flies.
# The paper published 3D inits drawn for R = 6 for three of them; the others are seeded.
PAPER_SETTING_SIZES = ((20, 5), (21, 3), (30, 5), (50, 5))
PAPER_R6_INITS_3D = ((20, 5), (21, 3), (30, 5))


def paper_setting_suite(steps_2d: int = 6000, steps_3d: int = 3000) -> list[Experiment]:
    """Segregation at d_AA = 3, d_AB = 5, R = 6 m, 2D and 3D."""
    return [
        Experiment(
            f"paper setting {dim}D ({n},{w}) d=3/5 R=6",
            "paper setting",
            dim,
            n,
            w,
            radius_m=6.0,
            steps=steps,
            seed=None if dim == 3 and (n, w) in PAPER_R6_INITS_3D else 4000 + n,
            d_same_m=3.0,
            d_diff_m=5.0,
            inits_radius=6,
        )
        for dim, steps in ((2, steps_2d), (3, steps_3d))
        for n, w in PAPER_SETTING_SIZES
    ]


def _scenario(e: Experiment) -> Scenario:
    d_same, d_diff = (5.0, 10.0) if e.task is Task.SEGREGATION else (10.0, 5.0)
    d_same = d_same if e.d_same_m is None else e.d_same_m
    d_diff = d_diff if e.d_diff_m is None else e.d_diff_m
    return Scenario(
        e.n_robots,
        e.n_groups,
        dim=e.dim,
        task=e.task,
        d_same_m=d_same,
        d_diff_m=d_diff,
        radius_m=e.radius_m,
        dynamics=e.dynamics,
    )


def _inits(e: Experiment, folder: Path | None, trials: int) -> np.ndarray:
    if e.seed is not None:
        return draw_initial_positions(_scenario(e), trials, seed=e.seed)
    prefix = "Testsegregate3D" if e.dim == 3 else "Testsegregate"
    path = (
        paper.inits_dir(folder)
        / f"{prefix}_initPos_Agent{e.n_robots}_GR{e.n_groups}_CR{e.inits_radius}_Samples42.npy"
    )
    sc = _scenario(e)
    pos0 = load_initial_positions(path, sc, trials)
    if e.from_segregated:  # Table 1 starts from a segregated state: let the expert make it
        pos0 = segregated_state(pos0, e.n_groups)
    return pos0


def _make_controller(
    name: str, sc: Scenario, pol: dict[int, policy_mod.Policy], precision: str = "float64"
) -> Callable:
    if name == "gnn":
        return GNNController(pol[sc.dim], sc, precision=precision)
    law = controllers.CONTROLLERS[controllers.ControllerName(name)]
    return lambda p, v: law(p, v, sc)


def run_suite(
    out_dir: Path,
    experiments: list[Experiment],
    policies: dict[int, Path],
    controller_names: tuple[str, ...] = CONTROLLER_NAMES,
    trials: int = 40,
    inits_folder: Path | None = None,
    every: int = 20,
    precision: str = "float64",
) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "plots").mkdir(exist_ok=True)
    pol = {d: policy_mod.load(p, dim=d) for d, p in policies.items()}
    results: list[dict] = []
    doc = {
        "schema": 1,
        "trials": trials,
        "policies": {str(k): str(v) for k, v in policies.items()},
        "precision": precision,
        "results": results,
    }
    partial = out_dir / "results.partial.json"  # the rows so far: a long run stopped keeps them
    todo = [(e, c) for e in experiments for c in controller_names]
    for e, c in tqdm(todo, desc="eval", unit="run"):
        sc = _scenario(e)
        pos0 = _inits(e, inits_folder, e.trials or trials)
        t0 = time.perf_counter()
        run = rollout(sc, _make_controller(c, sc, pol, precision), pos0, e.steps, every=every)
        row = _row(e, c, run, time.perf_counter() - t0)
        results.append(row)
        partial.write_text(json.dumps(doc, indent=1))
        slug = e.name.replace(" ", "_").replace("(", "").replace(")", "").replace(",", "-")
        slug = slug.replace("/", "-")
        plot_metrics(run, f"{c}, {e.name}", out_dir / "plots" / f"{slug}_{c}.png")
        tqdm.write(
            f"{c:12s} {e.name:30s} success {row['success_rate']:.0%}"
            f" median {row['median_steps']} ({row['wall_s']:.0f} s)"
        )
    partial.unlink(missing_ok=True)
    _write(out_dir, doc)
    return doc


def _write(out_dir: Path, doc: dict) -> None:
    """results.json, report.md and, with a settings sweep in it, its heat map."""
    (out_dir / "results.json").write_text(json.dumps(doc, indent=1))
    (out_dir / "report.md").write_text(render(doc))
    if any(r["group"] == "settings" for r in doc["results"]):
        from sim.report import plot_settings

        (out_dir / "plots").mkdir(exist_ok=True)
        plot_settings(doc["results"], out_dir / "plots" / "settings.png")


def merge(dirs: list[Path], out_dir: Path) -> dict:
    """One report from several finished eval directories (e.g. the 2D and the 3D halves); a
    later directory's rows replace an earlier one's for the same experiment and controller."""
    from agent.errors import ConfigError

    docs = []
    for d in dirs:
        path = d / "results.json"
        if not path.is_file():
            raise ConfigError(f"merge: no results.json in {str(d)!r}")
        docs.append(json.loads(path.read_text()))
    if len({doc["trials"] for doc in docs}) != 1:
        raise ConfigError("merge: the eval directories were run with different trial counts")
    merged = {
        "schema": 1,
        "trials": docs[0]["trials"],
        "policies": {k: v for doc in docs for k, v in doc["policies"].items()},
        **{
            key: " ".join(dict.fromkeys(doc[key] for doc in docs if key in doc))
            for key in ("precision", "note")
            if any(key in doc for doc in docs)
        },
        # A later directory replaces an earlier one's rows for the same experiment and
        # controller (e.g. a re-run of the GNN with a new policy).
        "results": list(
            {(r["experiment"], r["controller"]): r for doc in docs for r in doc["results"]}.values()
        ),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    _write(out_dir, merged)
    return merged


def _row(e: Experiment, controller: str, run: Rollout, wall_s: float) -> dict:
    s = summarize(run)["summary"]
    f = s["final"]
    return {
        "experiment": e.name,
        "group": e.group,
        "controller": controller,
        "dim": e.dim,
        "n_robots": e.n_robots,
        "n_groups": e.n_groups,
        "task": e.task.value,
        "radius_m": e.radius_m,
        "d_same_m": run.scenario.d_same_m,
        "d_diff_m": run.scenario.d_diff_m,
        "steps": e.steps,
        "dynamics": e.dynamics,
        "trials": run.n_trials,
        "success_rate": s["success_rate"],
        "median_steps": s["median_steps_to_success"],
        "p90_steps": s["p90_steps_to_success"],
        "final": f,
        "initial": {k: float(run.metrics[k][0].mean()) for k in ("r_avg_same", "r_avg_diff")},
        "wall_s": round(wall_s, 1),
        **({"envelope": _worst(run.extra)} if "lowest_altitude_m" in run.extra else {}),
    }


def _worst(extra: dict) -> dict:
    """A quadrotor run's envelope over all its trials: the lowest altitude, the largest tilt."""
    return {
        "lowest_altitude_m": round(float(np.min(extra["lowest_altitude_m"])), 3),
        "largest_tilt_deg": round(float(np.max(extra["largest_tilt_deg"])), 1),
    }


def _table(title: str, head: str, n_cols: int) -> list[str]:
    return [title, "", f"| {head} |", "|" + "---|" * n_cols]


def _fmt(x, spec=".0f") -> str:
    return "—" if x is None else format(x, spec)


def render(doc: dict) -> str:
    rows = doc["results"]
    by = {(r["experiment"], r["controller"]): r for r in rows}
    names = list(dict.fromkeys(r["experiment"] for r in rows))
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    suites = (
        "the settings sweep" if all(r["group"] == "settings" for r in rows) else "the paper's inits"
    )
    lines = [f"# Evaluation on {suites} ({doc['trials']} trials each)", ""]
    lines += [
        "Success: segregation = W connected components (links ≤ 1.1·d_AA) and hull overlap "
        "< 1e-3 (true volume in 3D) holding to the end; aggregation = r_avgAA > r_avgAB at "
        "the end. Median steps over successful trials. From the random initial mixtures of the "
        "paper's files r_avgAA > r_avgAB often holds from step 0, so aggregation from them is "
        "judged by the final distances; the radius sweep starts aggregation from a segregated "
        "state (Table 1), where it does not hold at the start.",
        "",
    ]
    for group, title in (
        ("segregation", "## Segregation"),
        ("generalization", "## Generalization (seeded: sizes beyond the paper's training)"),
        ("paper setting", "## The paper's training and PyBullet setting (d = 3/5 m, R = 6 m)"),
    ):
        lines += _success_table(group, title, names, ctrls, by)
    lines += settings_tables(rows)
    lines += _robot_table(
        "tb3",
        "## Turtlebot3 (d_a = 0.1 m; Gazebo: d = 5/10 m, R = 12 m; hardware: d = 2/4 m)",
        "Aggregation rows add the final r_avgAA / r_avgAB [m].",
        names,
        ctrls,
        by,
    )
    lines += _robot_table(
        "quadrotor",
        "## Quadrotors (Crazyflie 2.x under its PID; d = 3/5 m, aggregation 5/3 m, R = 6 m)",
        "Aggregation rows add the final r_avgAA / r_avgAB [m]; every cell ends with the lowest"
        " altitude [m] and the largest tilt [°] any drone of the experiment flew at.",
        names,
        ctrls,
        by,
    )
    return _render_rest(lines, names, ctrls, by)


def _robot_table(group, title, note, names, ctrls, by) -> list[str]:
    """A robot model's suite: success, median steps, (aggregation) the final distances and
    (quadrotors) the envelope."""
    rows = [n for n in names if _any(by, n, ctrls)["group"] == group]
    if not rows:
        return []

    def fmt(r):
        text = f"{r['success_rate']:.0%} / {_fmt(r['median_steps'])}"
        text += f", {_distances(r)}" if r["task"] == "aggregation" else ""
        if "envelope" in r:
            env = r["envelope"]
            text += f", ≥ {env['lowest_altitude_m']:.2f} m, ≤ {env['largest_tilt_deg']:.0f}°"
        return text

    head = " | ".join(f"{c} success / median steps" for c in ctrls)
    lines = _table(title, f"experiment | trials | horizon | {head}", len(ctrls) + 3)
    for n in rows:
        r = _any(by, n, ctrls)
        cells = _cells(by, n, ctrls, fmt)
        lines.append(f"| {n} | {r.get('trials', '—')} | {r['steps']} | " + " | ".join(cells) + " |")
    return [*lines, "", note, ""]


def settings_tables(rows: list[dict]) -> list[str]:
    """The settings sweep as one table per dimension and size: a row per distance pair, a
    column per radius, each cell the success of every controller (GNN first); cells below
    R = 0.8·d_AB are marked ° (the graph falls apart at the rest distances)."""
    sweep = [r for r in rows if r["group"] == "settings"]
    if not sweep:
        return []
    ctrls = sorted({r["controller"] for r in sweep}, key=lambda c: (c != "gnn", c))
    cell = {
        (
            r["dim"],
            r["n_robots"],
            r["n_groups"],
            r["d_same_m"],
            r["d_diff_m"],
            r["radius_m"],
            r["controller"],
        ): r
        for r in sweep
    }
    radii = sorted({r["radius_m"] for r in sweep})
    lines = [
        "## Settings sweep (seeded inits, segregation)",
        "",
        f"Each cell: success of {' / '.join(ctrls)}. ° marks R < {CONNECTED_RATIO}·d_AB.",
        "",
    ]
    for dim, n, w in sorted({(r["dim"], r["n_robots"], r["n_groups"]) for r in sweep}):
        steps = next(r["steps"] for r in sweep if (r["dim"], r["n_robots"]) == (dim, n))
        lines += _table(
            f"### {dim}D ({n},{w}), {steps} steps",
            "d_AA / d_AB | " + " | ".join(f"R = {r:g}" for r in radii),
            len(radii) + 1,
        )
        pairs = sorted({(r["d_same_m"], r["d_diff_m"]) for r in sweep if r["dim"] == dim})
        for d_same, d_diff in pairs:
            cells = []
            for radius in radii:
                got = [cell.get((dim, n, w, d_same, d_diff, radius, c)) for c in ctrls]
                text = " / ".join("—" if g is None else f"{g['success_rate']:.0%}" for g in got)
                cells.append(text + ("°" if radius < CONNECTED_RATIO * d_diff else ""))
            lines.append(f"| {d_same:g} / {d_diff:g} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _any(by: dict, name: str, ctrls: list[str]) -> dict:
    """The experiment's row of the first controller that ran it (each row names its group,
    steps and setting, the same for every controller)."""
    return next(by[(name, c)] for c in ctrls if (name, c) in by)


def _cells(by: dict, name: str, ctrls: list[str], fmt) -> list[str]:
    """One row's cells, one per controller; "not run" where a controller has no row."""
    return [fmt(by[(name, c)]) if (name, c) in by else "not run" for c in ctrls]


def _distances(row: dict) -> str:
    return f"{row['final']['r_avg_same']:.2f} / {row['final']['r_avg_diff']:.2f}"


def _success_table(group, title, names, ctrls, by) -> list[str]:
    lines: list[str] = []
    seg = [n for n in names if _any(by, n, ctrls)["group"] == group]
    if seg:
        head = " | ".join(f"{c} success / median steps" for c in ctrls)
        lines += _table(title, f"experiment | horizon | {head}", len(ctrls) + 2)
        for n in seg:
            cells = _cells(
                by, n, ctrls, lambda r: f"{r['success_rate']:.0%} / {_fmt(r['median_steps'])}"
            )
            lines.append(f"| {n} | {_any(by, n, ctrls)['steps']} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _render_rest(lines, names, ctrls, by) -> str:
    agg = [n for n in names if _any(by, n, ctrls)["group"] == "aggregation"]
    if agg:
        head = " | ".join(f"{c} r_avgAA / r_avgAB" for c in ctrls)
        title = "## Aggregation (segregation-trained policy, d_AA = 10, d_AB = 5)"
        lines += _table(title, f"experiment | paper GNN | {head}", len(ctrls) + 2)
        for n in agg:
            key = n.replace("aggregation ", "")
            p = PAPER_AGGREGATION.get(key)
            cells = _cells(by, n, ctrls, _distances)
            paper_cell = f"{p[0]} / {p[1]}" if p else "—"
            lines.append(f"| {n} | {paper_cell} | " + " | ".join(cells) + " |")
        lines.append("")
    sweep = [n for n in names if _any(by, n, ctrls)["group"] == "radius sweep"]
    if sweep:
        head = "experiment | " + " | ".join(ctrls) + " | paper GNN (Table 1)"
        lines += _table("## Radius sweep, 2D (20,5)", head, len(ctrls) + 2)
        for n in sweep:
            r = _any(by, n, ctrls)
            if r["task"] == "segregation":
                cells = _cells(
                    by,
                    n,
                    ctrls,
                    lambda r: f"{r['success_rate']:.0%}, comps {r['final']['components']:.1f}",
                )
                ref = "succeeds for R ≥ 8" if r["radius_m"] >= 8 else "> W clusters"
            else:
                cells = _cells(by, n, ctrls, _distances)
                p = PAPER_TABLE1.get(int(r["radius_m"]))
                ref = f"{p[0]} / {p[1]}" if p else "—"
            lines.append(f"| {n} | " + " | ".join(cells) + f" | {ref} |")
        init = [_any(by, n, ctrls)["initial"] for n in sweep if "aggregation" in n]
        if init:
            lines += [
                "",
                f"Aggregation sweep initial state: r_avgAA {init[0]['r_avg_same']:.2f}"
                f" / r_avgAB {init[0]['r_avg_diff']:.2f} (paper: 2.17 / 9.44).",
            ]
    return "\n".join(lines) + "\n"
