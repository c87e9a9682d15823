"""Shared helpers of the benchmark scripts: interleaved rounds and medians, results files."""

from __future__ import annotations

import json
import os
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


def host_probe(steps: int = PROBE_STEPS) -> dict:
    """How fast this host is right now, beside a benchmark's figures: the seconds a pure
    Python loop of `steps` steps takes (it has varied several-fold between the shared hosts
    this machine ran on, so figures of different sessions compare only as ratios), the load
    average and the CPU idle driver."""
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
