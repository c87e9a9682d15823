"""What watching a swarm costs it: lockstep ticks per second with no observer, with the live
view and a viewer that subscribes to every channel and never reads (the slowest viewer there
is), and with the full recording (`--record all`), side by side.

    python -m benchmarks.view_cost [--robots 20 100] [--ticks 3000 600] [--rounds 5]

Each round runs the three cases one right after the other on the same machine (hosts drift;
every other round in the reverse order); a round's ratio is each case's ticks/s over the
unwatched run's of that round, and the figure is the median of the rounds' ratios. Runs of a
few seconds vary by ±20% from one to the next on a 2-core host, so each run is long (about
15 s at N = 20, 25 s at N = 100). Target: the view ≥ 0.95 of the unwatched ticks/s at N = 20
and 100.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import tempfile
import threading
import time
from pathlib import Path

from agent import policy as policy_mod
from agent.transport import free_tcp_port
from benchmarks.timing import rounds_of_cases, write_result
from deploy.launch import launch
from sim.scenario import Scenario
from sim.spec import RunSpec

OUT = Path("benchmarks/results/view_cost.json")
FIGURES = ("ticks_per_s", "round_ms_p50", "round_ms_p99")
CASES = ("unwatched", "view", "record all")


class StalledViewer:
    """A Foxglove client that subscribes to every channel once advertised, then reads nothing
    (its socket's buffers fill; the server must not wait for it)."""

    def __init__(self, port: int):
        self.port, self.stop = port, threading.Event()
        self.subscribed = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from tests.deploy.foxglove_client import FoxgloveClient

        with contextlib.suppress(Exception):
            client = FoxgloveClient(f"ws://127.0.0.1:{self.port}", timeout_s=60.0)
            client.wait_for_topics(["/scene", "/metrics", "/health"], timeout_s=60.0)
            end = time.monotonic() + 0.5  # the other channels' advertisements
            while time.monotonic() < end:
                client.collect(lambda got: False, timeout_s=0.1)
            client.subscribe(list(client.channels))
            self.subscribed = len(client.channels)
            self.stop.wait(600.0)
            client.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10.0)


def run_case(robots: int, ticks: int, case: str) -> dict:
    groups = 4 if robots == 20 else 5
    spec = RunSpec(Scenario(robots, groups), ticks, str(policy_mod.shipped_path(2)), seed=1)
    viewer = None
    with tempfile.TemporaryDirectory() as tmp:
        kwargs = {}
        if case == "view":
            port = free_tcp_port()
            kwargs = {"record": "none", "view": port}
            viewer = StalledViewer(port)
        elif case == "record all":
            kwargs = {"record": "all"}
        try:
            res = launch(spec, Path(tmp), progress=False, plots=False, **kwargs)
        finally:
            if viewer is not None:
                viewer.close()
        rt = res["runtime"]
        got = {k: rt[k] for k in FIGURES}
        got["missed_commands"] = rt["missed_commands"]
        if viewer is not None:
            got["viewer_channels"] = viewer.subscribed
        if case == "record all":
            got["mcap_mb"] = (Path(tmp) / "run.mcap").stat().st_size / 1e6
    return got


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[20, 100])
    ap.add_argument("--ticks", type=int, nargs="+", default=[3000, 600])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if len(args.ticks) != len(args.robots):
        ap.error("--ticks: one value per --robots value")
    results = {}
    for robots, ticks in zip(args.robots, args.ticks, strict=True):
        cases = {c: (lambda c=c: c) for c in CASES}

        def say(r, name, got, robots=robots):
            print(
                f"N={robots} round {r + 1} {name:>10}: {got['ticks_per_s']:.1f} ticks/s", flush=True
            )

        runs, medians = rounds_of_cases(
            cases,
            args.rounds,
            lambda c, robots=robots, ticks=ticks: run_case(robots, ticks, c),
            FIGURES,
            say,
        )
        base = medians["unwatched"]["ticks_per_s"]
        ratios = {c: medians[c]["ticks_per_s"] / base for c in CASES}
        # each round's own ratio too (the cases of one round saw the same machine)
        per_round = {
            c: [
                runs[c][r]["ticks_per_s"] / runs["unwatched"][r]["ticks_per_s"]
                for r in range(args.rounds)
            ]
            for c in CASES
        }
        results[f"N={robots}"] = {
            "robots": robots,
            "ticks": ticks,
            "medians": medians,
            "ratio_to_unwatched": ratios,
            "ratio_per_round": per_round,
            "ratio_median_of_rounds": {c: statistics.median(v) for c, v in per_round.items()},
            "runs": runs,
        }
        of_rounds = results[f"N={robots}"]["ratio_median_of_rounds"]
        view, full = of_rounds["view"], of_rounds["record all"]
        print(f"N={robots}: view {view:.3f}, record all {full:.3f} of unwatched (rounds' median)")
    return write_result(args.out, "view_cost", {"rounds": args.rounds, "results": results})


if __name__ == "__main__":
    main()
