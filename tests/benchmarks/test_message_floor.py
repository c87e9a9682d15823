"""The floor swarm (the lockstep tick's messages with nothing else in them) runs a round per
tick over real processes, times every process of it, and leaves none behind."""

import json
import sys

import psutil
import pytest

from agent import messages as m
from benchmarks import message_floor


def test_the_floor_swarm_sends_what_a_run_sends():
    sizes = message_floor.payload_sizes(4, 2, 3)
    tx = sizes["tx"]
    assert sizes["mocap"] == 72 and sizes["cmd"] == 56  # 2D records with velocity
    bundle = m.encode(m.Rx(m.Header(m.RADIO, 0, 0.0, 1), (b"\0" * tx,) * 3))
    assert sizes["rx"] == len(bundle) > 3 * tx
    assert sizes["truth"] > 4 * 2 * 2 * 8  # every robot's position and velocity


@pytest.mark.slow
def test_a_floor_run_times_every_process_and_leaves_none(tmp_path, monkeypatch):
    out = tmp_path / "floor.json"
    argv = ["message_floor", "--robots", "4", "--ticks", "40", "--rt-priority", "0"]
    argv += ["--rounds", "1", "--loads", "bare", "--no-real", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    message_floor.main()
    doc = json.loads(out.read_text())
    (run,) = doc["runs"]
    assert run["swarm"] == "floor" and run["robots"] == 4 and run["agents_timed"] == 4
    assert run["ticks_per_s"] > 0 and all(v > 0 for v in run["cpu_ms_per_tick"].values())
    assert run["ticks_per_s_unstalled"] >= run["ticks_per_s"] * 0.9 and run["round_ms_p50"] > 0
    assert doc["medians_ticks_per_s"] == {
        "n4-rt0-floor": run["ticks_per_s"],
        "n4-rt0-floor-unstalled": run["ticks_per_s_unstalled"],
    }
    assert psutil.Process().children(recursive=True) == []
