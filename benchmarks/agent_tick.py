"""A lockstep agent's round, its two callbacks, timed hot and with its caches emptied: the
general path against the lane (agent.lane), and the lane's compiled calls with numba's
dispatch against without (agent.kernel.compiled).

    python -m benchmarks.agent_tick [--peers 17 90] [--ticks 400] [--out FILE]

The agent runs on an OfflineSession (tests.offline): its callbacks are called as Zenoh's thread
calls them, with a pose and then a bundle of `peers` in-range robots' tx each tick, and what it
publishes is kept; no transport is in the figures. Each callback is timed by its thread's CPU
clock. Hot: the ticks back to back. Cold: before each callback a 64 MiB buffer is written over
(each cache line of it), as a process of a swarm on two cores wakes to each message after the
others have run. The real swarm's agents spend about what the cold figure says (README,
Benchmarks). Both paths must send the same commands; the run stops if they do not.

The dispatch comparison runs two lane agents in one process, taking turns tick by tick (which
goes first alternating), each callback after the buffer is written over, so that the host's
drift falls on both alike; it reports the median of the per-tick differences.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from agent import kernel
from agent import messages as msg
from agent import policy as policy_mod
from agent.core import AgentCore, Peer
from agent.keys import Keys
from agent.lockstep import LockstepAgent
from agent.loop import LoopSettings
from benchmarks.timing import write_result
from tests.offline import OfflineSession

EVICT_BYTES = 64 << 20  # twice this machine's L3 cache
N_GROUPS = 4


class GeneralAgent(LockstepAgent):
    """The agent without its lane: every message decoded, checked and stepped in Python."""

    uses_lane = False


def messages(n_peers: int, ticks: int, seed: int = 0) -> list[tuple[bytes, bytes]]:
    """(pose, bundle) of robot 0 for each tick: its peers within R, their blocks filled by a
    few rounds of stepping with each other first (blocks of zeros would spare the forward
    pass its work)."""
    pol = policy_mod.load(policy_mod.shipped_path(2), dim=2)
    rng = np.random.default_rng(seed)
    cores = [AgentCore(j, j % N_GROUPS, N_GROUPS, pol, 5.0, 10.0, 12.0) for j in range(n_peers + 1)]
    radius = rng.uniform(0.5, 5.5, n_peers + 1)  # all within R = 12 of each other
    angle = rng.uniform(0, 2 * np.pi, n_peers + 1)
    pos = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    vel = rng.normal(scale=0.2, size=pos.shape)
    for _ in range(3):
        peers = [Peer(j, c.group, pos[j], vel[j], *c.outgoing()) for j, c in enumerate(cores)]
        for j, c in enumerate(cores):
            c.step(pos[j], vel[j], peers)
    records = []
    for j, c in enumerate(cores[1:], start=1):
        records.append((j, c.group, pos[j], vel[j], *c.outgoing()))
    out = []
    for t in range(ticks):
        pose = msg.Mocap(msg.Header(msg.COORDINATOR, t, 1.0, t + 1), pos[0], vel[0])
        txs = tuple(
            msg.encode(msg.Tx(msg.Header(j, t, 1.0, t + 1), group, p, v, blocks, groups))
            for j, group, p, v, blocks, groups in records
        )
        bundle = msg.Rx(msg.Header(msg.RADIO, t, 1.0, t + 1), txs)
        out.append((msg.encode(pose), msg.encode(bundle)))
    return out


def agent(loop: type[LockstepAgent]) -> tuple[LockstepAgent, OfflineSession]:
    """Robot 0's agent on an offline session, its loop begun (as `run` begins it)."""
    pol = policy_mod.load(policy_mod.shipped_path(2), dim=2)
    core = AgentCore(0, 0, N_GROUPS, pol, 5.0, 10.0, 12.0)
    session = OfflineSession()
    ag = loop(core, session, Keys("bench"), LoopSettings(dt_s=0.05, wait_s=60.0))
    r = ag.round
    r.tick, r.phase, r.max_ticks = 0, "pose", None
    return ag, session


def time_callbacks(session: OfflineSession, rounds, evict: np.ndarray | None) -> np.ndarray:
    """Thread CPU time [µs] of each tick's pose and bundle callbacks, (ticks, 2)."""
    out = np.empty((len(rounds), 2))
    for t, payloads in enumerate(rounds):
        for k, (topic, payload) in enumerate(zip(("mocap", "rx"), payloads, strict=True)):
            if evict is not None:
                evict[::64] += 1  # every cache line
            started = time.thread_time_ns()
            session.deliver(topic, payload)
            out[t, k] = (time.thread_time_ns() - started) / 1e3
    return out


def commands(session: OfflineSession) -> list:
    sent = [msg.decode(p, "cmd", dim=2)[0] for topic, p in session.sent if topic == "cmd"]
    return [(c.header.tick, c.accel.tolist()) for c in sent]


def measure(n_peers: int, ticks: int) -> list[dict]:
    rounds = messages(n_peers, 2 * ticks + 50)
    warm, hot, cold = rounds[:50], rounds[50 : 50 + ticks], rounds[50 + ticks :]
    evict = np.zeros(EVICT_BYTES, np.uint8)
    rows, sent = [], {}
    for name, loop in (("general", GeneralAgent), ("lane", LockstepAgent)):
        ag, session = agent(loop)
        time_callbacks(session, warm, None)
        times = {
            "hot": time_callbacks(session, hot, None),
            "cold": time_callbacks(session, cold, evict),
        }
        sent[name] = commands(session)
        assert ag.round.tick == len(rounds), f"{name}: the rounds did not all complete"
        row = {"peers": n_peers, "path": name}
        for mode, t in times.items():
            row[f"{mode}_tick_us"] = round(float(np.median(t.sum(axis=1))), 1)
            row[f"{mode}_pose_us"] = round(float(np.median(t[:, 0])), 1)
            row[f"{mode}_bundle_us"] = round(float(np.median(t[:, 1])), 1)
        rows.append(row)
        print(json.dumps(row), flush=True)
    if sent["general"] != sent["lane"]:
        raise SystemExit(f"{n_peers} peers: the two paths sent different commands")
    return rows


def dispatch_ab(n_peers: int, ticks: int) -> dict:
    """The lane with numba's dispatch on every call against the lane as it is, cold, in
    turns (see the module's docstring): the medians [µs] and of their per-tick difference."""
    real = kernel.compiled
    kernel.compiled = lambda dispatcher: dispatcher  # the dispatcher itself, as before
    try:
        dispatched = agent(LockstepAgent)[1]
    finally:
        kernel.compiled = real
    direct = agent(LockstepAgent)[1]
    rounds = messages(n_peers, ticks + 50)
    evict = np.zeros(EVICT_BYTES, np.uint8)
    times = {"dispatched": [], "direct": []}
    for t, payloads in enumerate(rounds):
        turns = [("dispatched", dispatched), ("direct", direct)]
        for name, session in turns if t % 2 else turns[::-1]:
            tick_us = time_callbacks(session, [payloads], evict if t >= 50 else None)[0]
            if t >= 50:
                times[name].append(tick_us)
    if commands(dispatched) != commands(direct):
        raise SystemExit(f"{n_peers} peers: with and without dispatch sent different commands")
    a, b = np.array(times["dispatched"]), np.array(times["direct"])
    row = {"peers": n_peers}
    for name, t in (("dispatched", a), ("direct", b)):
        row[f"{name}_pose_us"] = round(float(np.median(t[:, 0])), 1)
        row[f"{name}_bundle_us"] = round(float(np.median(t[:, 1])), 1)
        row[f"{name}_tick_us"] = round(float(np.median(t.sum(axis=1))), 1)
    row["saved_per_tick_us"] = round(float(np.median(a.sum(axis=1) - b.sum(axis=1))), 1)
    print(json.dumps(row), flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--peers", type=int, nargs="+", default=[17, 90])
    ap.add_argument("--ticks", type=int, default=400)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/agent_tick.json"))
    args = ap.parse_args()
    if min(args.peers) < 1 or args.ticks < 1:
        ap.error(f"--peers {args.peers} and --ticks {args.ticks} must be positive")
    rows = [row for n in args.peers for row in measure(n, args.ticks)]
    by = {(r["peers"], r["path"]): r for r in rows}
    ratios = {
        f"{n}_peers": {
            mode: round(by[n, "lane"][f"{mode}_tick_us"] / by[n, "general"][f"{mode}_tick_us"], 3)
            for mode in ("hot", "cold")
        }
        for n in args.peers
    }
    dispatch = [dispatch_ab(n, args.ticks) for n in args.peers]
    doc = write_result(
        args.out,
        "agent_tick",
        {"ticks": args.ticks, "rows": rows, "lane_over_general": ratios, "dispatch": dispatch},
    )
    print(json.dumps(doc["lane_over_general"], indent=1))


if __name__ == "__main__":
    main()
