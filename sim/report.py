"""Run outputs: `result.json` (schema 1), `metrics.png` and `snapshots.png` of a rollout."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy import stats

from sim.rollout import Rollout
from sim.scenario import Task

RESULT_SCHEMA = 1
FINAL_KEYS = (
    "intersection",
    "intersection_xy",
    "clusters",
    "components",
    "r_avg_same",
    "r_avg_diff",
)


def confidence_band(
    x: np.ndarray, level: float = 0.95
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over axis 1 of (T, B) samples and its t-based confidence band (Santos's plots)."""
    x = np.asarray(x, dtype=float)
    mean = x.mean(axis=1)
    n = x.shape[1]
    if n < 2:
        return mean, mean.copy(), mean.copy()
    half = stats.t.ppf(0.5 + level / 2, n - 1) * x.std(axis=1, ddof=1) / np.sqrt(n)
    return mean, mean - half, mean + half


def _num(x: float) -> float | None:
    """A JSON-safe float: NaN and infinities become null."""
    x = float(x)
    return x if np.isfinite(x) else None


def summarize(run: Rollout) -> dict:
    """The `summary` and `trials` parts of result.json.

    Median and p90 steps to success are taken over the trials that succeeded (null if none).
    """
    sts = run.steps_to_success()
    ok = sts >= 0
    final = {k: run.metrics[k][-1] for k in FINAL_KEYS}
    summary = {
        "trials": run.n_trials,
        "horizon_steps": run.horizon,
        "success_rate": float(ok.mean()),
        "median_steps_to_success": _num(np.median(sts[ok])) if ok.any() else None,
        "p90_steps_to_success": _num(np.percentile(sts[ok], 90)) if ok.any() else None,
        "final": {k: _num(v.mean()) for k, v in final.items()},
    }
    trials = [
        {
            "success": bool(ok[b]),
            "steps_to_success": int(sts[b]) if ok[b] else None,
            "final": {k: _num(v[b]) for k, v in final.items()},
        }
        for b in range(run.n_trials)
    ]
    return {"summary": summary, "trials": trials}


def curves(run: Rollout) -> dict:
    """Means and 95% confidence bands of every metric against step."""
    out: dict[str, list] = {"step": run.steps.tolist()}
    for k in (*FINAL_KEYS, "success"):
        mean, lo, hi = confidence_band(run.metrics[k])
        out[f"{k}_mean"] = [_num(v) for v in mean]
        out[f"{k}_lo"] = [_num(v) for v in lo]
        out[f"{k}_hi"] = [_num(v) for v in hi]
    return out


def result_document(run: Rollout, controller: str, config: dict) -> dict:
    scenario = asdict(run.scenario)
    scenario["task"] = run.scenario.task.value
    scenario["robot"] = dict(run.scenario.robot)
    return {
        "schema": RESULT_SCHEMA,
        "config": {**config, "scenario": scenario},
        "controller": controller,
        "metrics_note": (
            "intersection: overlap of group convex hulls over ordered pairs, area [m^2] in 2D and "
            "true volume [m^3] in 3D; intersection_xy: the paper's x-y projection area [m^2]; "
            "components: connected components of same-group robots linked within 1.1*d_same "
            "(decides success); clusters: the paper's greedy chain with tau = d_same"
        ),
        **summarize(run),
        # the model's safety figures per trial (sim.dynamics.quadrotor.envelope), if it has any
        **({"envelope": envelope} if (envelope := _envelope(run)) else {}),
        "curves": curves(run),
    }


def _envelope(run: Rollout) -> dict:
    return {k: np.round(v, 3).tolist() for k, v in run.extra.items() if k != "headings"}


def write_result(run: Rollout, controller: str, config: dict, out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "result.json"
    path.write_text(json.dumps(result_document(run, controller, config), indent=1))
    return path


def _band(ax, steps, series, label, color) -> None:
    mean, lo, hi = confidence_band(series)
    ax.plot(steps, mean, color=color, label=label)
    ax.fill_between(steps, lo, hi, color=color, alpha=0.25, linewidth=0)


# A colour a fault kind, none of them the curves' (C0 blue, C1 orange).
FAULT_COLORS = {
    "kill": "black",
    "restart": "tab:red",
    "freeze": "tab:purple",
    "radio_loss": "tab:pink",
    "radio_delay": "tab:olive",
    "radio_partition": "tab:brown",
    "mocap_dropout": "tab:gray",
    "mocap_noise": "tab:cyan",
    "clock_stall": "tab:green",
}


def mark_faults(axes, faults: list[dict], horizon: int) -> list:
    """Each fault of a run (its JSON record, as in result.json) on every axis: its window
    [at_tick, until_tick) shaded, an event (kill, clock stall) a dashed line. Returns one legend
    handle a kind, in the order the kinds first occur."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from sim.faults import RULES, FaultKind, restart
    from sim.faults.base import Fault

    handles: dict[str, object] = {}
    for f in faults:
        kind = FaultKind(f["kind"])
        color = FAULT_COLORS[kind.value]
        at, until = f["at_tick"], f.get("until_tick")
        event = RULES[kind].event and until is None
        if kind is FaultKind.RESTART:
            end = restart.rejoin_at(Fault(kind, at, until))
        else:
            end = until if until is not None else horizon
        for ax in axes:
            if event:
                ax.axvline(at, color=color, linestyle="--", linewidth=1.2)
            else:
                ax.axvspan(at, end, color=color, alpha=0.18, linewidth=0)
        label = kind.value.replace("_", " ")
        if label not in handles:
            handles[label] = (
                Line2D([], [], color=color, linestyle="--", label=label)
                if event
                else Patch(color=color, alpha=0.35, label=label)
            )
    return list(handles.values())


def plot_metrics(run: Rollout, title: str, path: Path, faults: list[dict] = ()) -> Path:
    """The paper's plots: mean intersection and cluster count (or r_avg) vs step, 95% band;
    the faults of a run (their records, as in result.json) shaded where they acted."""
    sc = run.scenario
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8 if faults else 4))
    steps = run.steps
    if sc.task is Task.SEGREGATION:
        unit = "m²" if sc.dim == 2 else "m³"
        _band(axes[0], steps, run.metrics["intersection"], f"hull overlap M [{unit}]", "C0")
        if sc.dim == 3:
            _band(
                axes[0], steps, run.metrics["intersection_xy"], "x-y projection (paper) [m²]", "C1"
            )
        axes[0].set_ylabel("intersection")
        _band(axes[1], steps, run.metrics["components"], "connected components", "C0")
        _band(axes[1], steps, run.metrics["clusters"], "greedy chain (paper)", "C1")
        axes[1].axhline(sc.n_groups, color="k", linestyle=":", label=f"W = {sc.n_groups}")
        axes[1].set_ylabel("number of clusters")
    else:
        _band(axes[0], steps, run.metrics["r_avg_same"], "r_avg same group", "C0")
        _band(axes[0], steps, run.metrics["r_avg_diff"], "r_avg different groups", "C1")
        axes[0].set_ylabel("average distance [m]")
        _band(axes[1], steps, run.metrics["components"], "connected components", "C0")
        axes[1].set_ylabel("number of clusters")
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"{title} — mean over {run.n_trials} trials, 95% band")
    if faults:
        handles = mark_faults(axes, list(faults), run.horizon)
        rows = -(-len(handles) // 5)
        fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 5), title="faults")
        fig.tight_layout(rect=(0, 0.06 + 0.055 * rows, 1, 1))
    else:
        fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_snapshots(run: Rollout, title: str, path: Path) -> Path:
    """Trial 0 at the start, the middle and the end of the run, one colour per group."""
    sc = run.scenario
    picks = [0, len(run.steps) // 2, len(run.steps) - 1]
    fig = plt.figure(figsize=(13, 4.5))
    colors = plt.get_cmap("tab10")(sc.groups % 10)
    lo = run.frames[picks].reshape(-1, sc.dim).min(axis=0)
    hi = run.frames[picks].reshape(-1, sc.dim).max(axis=0)
    for col, i in enumerate(picks):
        p = run.frames[i]
        if sc.dim == 3:
            ax = fig.add_subplot(1, 3, col + 1, projection="3d")
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=colors, s=18, depthshade=True)
            ax.set_zlim(lo[2], hi[2])
            ax.set_zlabel("z [m]")
        else:
            ax = fig.add_subplot(1, 3, col + 1)
            ax.scatter(p[:, 0], p[:, 1], c=colors, s=18)
            if "headings" in run.extra:  # each robot's heading, a short arrow
                theta = run.extra["headings"][i]
                ax.quiver(
                    p[:, 0],
                    p[:, 1],
                    np.cos(theta),
                    np.sin(theta),
                    color=colors,
                    angles="xy",
                    scale=25,
                    width=0.004,
                )
            ax.set_aspect("equal", adjustable="box")
        ax.set_xlim(lo[0] - 1, hi[0] + 1)
        ax.set_ylim(lo[1] - 1, hi[1] + 1)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"step {run.steps[i]}")
    fig.suptitle(f"{title} — trial 0")
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def animate(
    frames: np.ndarray, groups: np.ndarray, steps: np.ndarray, title: str, path: Path, fps: int = 15
) -> Path:
    """An animated GIF of one trial: frames (T, N, D) at the given steps, one colour per group.

    The axes are drawn once; each frame restores them and draws only the robots and the step
    (Matplotlib's FuncAnimation with PillowWriter redraws the whole figure twice per frame,
    about ten times as long: `python -m benchmarks.animation_speed`). Every frame
    is mapped onto the first frame's palette, in which every robot, and so every group's
    colour, appears (unshaded in 3D, so that depth does not change it)."""
    from PIL import Image

    dim = frames.shape[2]
    fig = plt.figure(figsize=(5, 5), dpi=100)
    ax = fig.add_subplot(projection="3d") if dim == 3 else fig.add_subplot()
    colors = plt.get_cmap("tab10")(groups % 10)
    lo, hi = frames.reshape(-1, dim).min(axis=0) - 1, frames.reshape(-1, dim).max(axis=0) + 1
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    if dim == 3:
        ax.set_zlim(lo[2], hi[2])
    else:
        ax.set_aspect("equal", adjustable="box")
    ax.set_title(title, fontsize=9)
    shade = {"depthshade": False} if dim == 3 else {}  # a group keeps its colour at any depth
    scat = ax.scatter(*frames[0].T, c=colors, s=18, animated=True, **shade)
    label = fig.text(0.02, 0.02, "", fontsize=9, animated=True)
    canvas = fig.canvas
    canvas.draw()  # the static part: axes, ticks, title
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for i in range(len(frames)):
        canvas.restore_region(background)
        if dim == 3:
            scat._offsets3d = tuple(frames[i].T)
            scat.do_3d_projection()
        else:
            scat.set_offsets(frames[i])
        label.set_text(f"step {steps[i]}")
        fig.draw_artist(scat)
        fig.draw_artist(label)
        rgb = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy())
        images.append(
            rgb.quantize(colors=255, method=Image.Quantize.FASTOCTREE)
            if not images
            else rgb.quantize(palette=images[0], dither=Image.Dither.NONE)
        )
    plt.close(fig)
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
    )
    return path


def plot_settings(rows: list[dict], path: Path, ratio: float = 0.8) -> Path:
    """The settings sweep as heat maps of the GNN's success, one panel per dimension and size:
    a row per distance pair, a column per radius, each cell annotated with the GNN's and the
    expert's success; hatched where R < ratio·d_AB (the graph falls apart at rest)."""
    sweep = [r for r in rows if r["group"] == "settings"]
    panels = sorted({(r["dim"], r["n_robots"], r["n_groups"]) for r in sweep})
    radii = sorted({r["radius_m"] for r in sweep})
    pairs = sorted({(r["d_same_m"], r["d_diff_m"]) for r in sweep})
    rate = {
        (r["dim"], r["n_robots"], r["d_same_m"], r["d_diff_m"], r["radius_m"], r["controller"]): r[
            "success_rate"
        ]
        for r in sweep
    }
    cols = 2 if len(panels) > 1 else 1
    rows_n = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(
        rows_n, cols, figsize=(5.2 * cols, 2.8 * rows_n), squeeze=False, layout="constrained"
    )
    image = None
    for k, (ax, (dim, n, w)) in enumerate(zip(axes.flat, panels, strict=False)):
        grid = np.full((len(pairs), len(radii)), np.nan)
        for i, (d_same, d_diff) in enumerate(pairs):
            for j, radius in enumerate(radii):
                key = (dim, n, d_same, d_diff, radius)
                gnn, expert = rate.get((*key, "gnn")), rate.get((*key, "centralized"))
                if gnn is not None:
                    grid[i, j] = gnn
                text = "\n".join(
                    f"{label} {v:.0%}"
                    for label, v in (("GNN", gnn), ("exp", expert))
                    if v is not None
                )
                ax.text(j, i, text, ha="center", va="center", fontsize=7)
                if radius < ratio * d_diff:
                    ax.add_patch(
                        plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="//", lw=0)
                    )
        image = ax.imshow(grid, vmin=0, vmax=1, cmap="RdYlGn", aspect="auto")
        ax.set_xticks(range(len(radii)), [f"{r:g}" for r in radii])
        ax.set_yticks(range(len(pairs)), [f"{a:g}/{b:g}" for a, b in pairs])
        ax.set_xlabel("R [m]")
        if k % cols == 0:
            ax.set_ylabel("d_AA / d_AB [m]")
        ax.set_title(f"{dim}D ({n},{w})")
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    if image is not None:
        fig.colorbar(image, ax=axes, label="GNN success", shrink=0.8)
    fig.suptitle(f"GNN segregation success over settings (hatched: R < {ratio}·d_AB)")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
