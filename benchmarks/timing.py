"""Shared helpers of the benchmark scripts: interleaved rounds and medians, results files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np


def interleaved_medians(
    variants: dict[str, tuple[Callable[[], object], int]], rounds: int
) -> dict[str, float]:
    """Seconds per call of each variant (fn, calls per round), its rounds interleaved with the
    others' so that load on a shared machine falls on all of them alike; median over rounds."""
    samples: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(rounds):
        for name, (fn, calls) in variants.items():
            fn()  # warm
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            samples[name].append((time.perf_counter() - t0) / calls)
    return {k: float(np.median(v)) for k, v in samples.items()}


PROBE_STEPS = 10_000_000
_ECHO = "import os\nwhile b := os.read(0, 1):\n    os.write(1, b)"


def pipe_round_trip_us(trips: int = 2000) -> float:
    """Microseconds for one byte to go to a child process through a pipe and back: two
    wake-ups of a sleeping process, which a swarm's every message costs beyond its work."""
    child = subprocess.Popen(
        [sys.executable, "-c", _ECHO], stdin=subprocess.PIPE, stdout=subprocess.PIPE
    )
    try:
        out, back = child.stdin.fileno(), child.stdout.fileno()
        for n in range(100 + trips):
            if n == 100:  # the first trips warm up the child
                t0 = time.perf_counter()
            os.write(out, b"x")
            if os.read(back, 1) != b"x":
                raise RuntimeError("the echo child did not answer")
        return (time.perf_counter() - t0) / trips * 1e6
    finally:
        child.stdin.close()
        try:
            child.wait(timeout=5)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait(timeout=5)
        child.stdout.close()


def host_probe(steps: int = PROBE_STEPS) -> dict:
    """How fast this host is right now, beside a benchmark's figures: the seconds a pure
    Python loop of `steps` steps takes (it has varied several-fold between the shared hosts
    this machine ran on, so figures of different sessions compare only as ratios), a pipe's
    round trip to another process, the load average and the CPU idle driver."""
    t0 = time.perf_counter()
    i = 0
    while i < steps:
        i += 1
    loop_s = time.perf_counter() - t0
    try:
        driver = Path("/sys/devices/system/cpu/cpuidle/current_driver").read_text().strip()
    except OSError:
        driver = None
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {
        "python_loop_steps": steps,
        "python_loop_s": round(loop_s, 3),
        "pipe_round_trip_us": round(pipe_round_trip_us(), 1),
        "load_average": load and [round(x, 2) for x in load],
        "cpuidle_driver": driver,
    }


def write_result(out: Path, benchmark: str, fields: dict, probe_steps: int = PROBE_STEPS) -> dict:
    """A benchmark's results file: its name, when it ran, the host's speed after it (host_probe;
    probe_steps 0: none), then its fields (JSON)."""
    doc = {"benchmark": benchmark, "when": time.strftime("%Y-%m-%d %H:%M:%S")}
    if probe_steps:
        doc["host"] = host_probe(probe_steps)
    doc.update(fields)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1))
    return doc


def rounds_of_cases(cases: dict, rounds: int, run, figures, say) -> tuple[dict, dict]:
    """Every case run once in each round, one right after the other, so that they see the same
    machine (every other round in the reverse order, so that a host drifting within a round
    favours no case): cases {label: spec}, run(spec) -> {figure: value}, say(round, label, got)
    prints a line. Returns the runs {label: [figures of each round]} and each figure's median
    over the rounds {label: {figure: median}}."""
    import statistics

    runs: dict[str, list[dict]] = {name: [] for name in cases}
    for r in range(rounds):
        order = list(cases.items())
        for name, make in order[::-1] if r % 2 else order:
            got = run(make())
            runs[name].append(got)
            say(r, name, got)
    medians = {
        name: {k: statistics.median(run_[k] for run_ in got) for k in figures}
        for name, got in runs.items()
    }
    return runs, medians
