"""How much a sleep before it slows one agent tick down on this machine.

    python -m benchmarks.cold_wake [--out benchmarks/results/cold_wake.json]

The agent's per-tick work (decoding a 19-peer bundle, features, relays, forward pass; no I/O)
is timed by the thread's CPU clock right after the previous tick (back to back) and after a
sleep of 1, 10 and 50 ms, as a realtime agent at 20 Hz sleeps between poses. A pure Python
loop that touches almost no memory is timed the same way: its slow-down is what the CPU's wake
costs, the rest of the agent's is cold caches. The runtime's figures
(docs/runtime_performance.md) follow from these: each agent process sleeps between its rounds.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from agent import messages as msg
from agent import policy as policy_mod
from agent.core import AgentCore
from benchmarks.timing import write_result

GAPS_S = (0.0, 0.001, 0.01, 0.05)


def agent_tick(n_peers: int = 19, n_groups: int = 4):
    """A function doing one agent's tick of work on a fixed bundle of n_peers tx records."""
    pol = policy_mod.load(policy_mod.shipped_path(2), dim=2)
    rng = np.random.default_rng(0)
    n = n_peers + 1
    pos, vel = rng.uniform(-5, 5, (n, 2)), rng.normal(scale=0.1, size=(n, 2))
    cores = [AgentCore(i, i % n_groups, n_groups, pol, 5.0, 10.0, 12.0) for i in range(n)]
    records = []
    for i, c in enumerate(cores):
        blocks, groups = c.outgoing()
        header = msg.Header(i, 5, time.monotonic(), 10)
        records.append(msg.encode(msg.Tx(header, c.group, pos[i], vel[i], blocks, groups)))
    bundle = msg.encode(msg.Rx(msg.Header(msg.RADIO, 5, 0.0, 1), tuple(records[1:])))
    core, m = cores[0], pol.manifest

    def tick() -> None:
        rx, _ = msg.decode(bundle, "rx", sender=msg.RADIO)
        peers, _ = msg.decode_tx_batch(rx.peers, 5, 2, m.exchanges, m.n_features, n_groups)
        msg.SeqGuard().accept_many(peers.ids, peers.seqs, allow_equal=True)
        core.reset()
        core.step(pos[0], vel[0], peers)

    return tick


def pure_loop() -> None:
    x = 0
    for i in range(2000):
        x += i * i


def cpu_us_after(fn, gap_s: float, calls: int) -> float:
    """Median thread CPU time of fn [µs], each call after a sleep of gap_s."""
    for _ in range(20):
        fn()
    out = []
    for _ in range(calls):
        if gap_s:
            time.sleep(gap_s)
        t0 = time.thread_time_ns()
        fn()
        out.append(time.thread_time_ns() - t0)
    return float(np.median(out) / 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/cold_wake.json"))
    args = ap.parse_args()
    tick = agent_tick()
    rows = []
    for gap in GAPS_S:
        calls = 2000 if gap == 0 else max(100, int(4.0 / gap) // 10)
        rows.append(
            {
                "gap_ms": gap * 1e3,
                "agent_tick_us": round(cpu_us_after(tick, gap, calls), 1),
                "pure_loop_us": round(cpu_us_after(pure_loop, gap, calls), 1),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    hot = rows[0]
    for r in rows:
        r["agent_slowdown"] = round(r["agent_tick_us"] / hot["agent_tick_us"], 2)
        r["pure_loop_slowdown"] = round(r["pure_loop_us"] / hot["pure_loop_us"], 2)
    result = {
        "rows": rows,
    }
    write_result(args.out, "cold_wake", result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
