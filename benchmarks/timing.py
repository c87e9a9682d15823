"""Shared helpers of the benchmark scripts: interleaved rounds and medians, results files."""

from __future__ import annotations

import json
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


def write_result(out: Path, benchmark: str, fields: dict) -> dict:
    """A benchmark's results file: its name, when it ran, then its fields (JSON)."""
    doc = {"benchmark": benchmark, "when": time.strftime("%Y-%m-%d %H:%M:%S"), **fields}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1))
    return doc
