"""How long a run's animation (`swarm.gif`) takes to write, ours against Matplotlib's usual way.

    python -m benchmarks.animation_speed [--robots 12 20] [--frames 120] [--rounds 3]
        [--out benchmarks/results/animation_speed.json]

`sim.report.animate` draws the axes once and then only each frame's robots over them. The
usual way, `FuncAnimation(...).save(path, writer=PillowWriter(...))`, which `animate` used
before commit d1f2520, redraws the whole figure twice per frame (once to advance, once to
grab) and leaves the palette to Pillow. Both draw the same figure (5 × 5 in at 100 dpi, one
colour per group) of a random walk of the robots; each round times each way once,
interleaved, and the medians are kept.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from benchmarks.timing import write_result
from sim.report import animate


def animate_usual(frames, groups, steps, title: str, path: Path, fps: int = 15) -> Path:
    """The same animation the usual way: FuncAnimation with PillowWriter."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    fig = plt.figure(figsize=(5, 5), dpi=100)
    ax = fig.add_subplot()
    lo, hi = frames.reshape(-1, 2).min(axis=0) - 1, frames.reshape(-1, 2).max(axis=0) + 1
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    scat = ax.scatter(*frames[0].T, c=plt.get_cmap("tab10")(groups % 10), s=18)

    def draw(i: int):
        scat.set_offsets(frames[i])
        ax.set_title(f"{title}\nstep {steps[i]}", fontsize=9)
        return (scat,)

    anim = FuncAnimation(fig, draw, frames=len(frames), interval=1000 / fps, blit=False)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[12, 20])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/animation_speed.json"))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.robots:
            rng = np.random.default_rng(n)
            frames = rng.normal(scale=0.3, size=(args.frames, n, 2)).cumsum(axis=0)
            groups, steps = np.arange(n) % 4, np.arange(args.frames) * 10
            times: dict[str, list[float]] = {"ours": [], "usual": []}
            for _ in range(args.rounds):
                for name, fn in (("ours", animate), ("usual", animate_usual)):
                    t0 = time.perf_counter()
                    fn(frames, groups, steps, f"{n} robots", Path(tmp) / f"{name}.gif")
                    times[name].append(time.perf_counter() - t0)
            ours, usual = float(np.median(times["ours"])), float(np.median(times["usual"]))
            rows.append(
                {
                    "robots": n,
                    "frames": args.frames,
                    "ours_s": round(ours, 2),
                    "usual_s": round(usual, 2),
                    "speedup": round(usual / ours, 1),
                    "rounds_s": {k: [round(t, 2) for t in v] for k, v in times.items()},
                }
            )
            print(f"N = {n}, {args.frames} frames: ours {ours:.2f} s, usual {usual:.2f} s")
    write_result(args.out, "animation_speed", {"rounds": args.rounds, "runs": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
