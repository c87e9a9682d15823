"""What one Zenoh message costs the Python process that receives it, on this machine.

    python -m benchmarks.zenoh_cost [--messages 400] [--sizes 200 15000]
        [--networks router hubs] [--out benchmarks/results/zenoh_cost.json]

A publisher sends messages of 200 bytes (a pose) and 15 kB (a 19-peer bundle) to a subscriber
in a fresh interpreter, which counts its CPU time (all its threads, and its main thread alone)
over the messages. The two link as a run's processes do: through a loopback router, both its
clients (`router`), or (`hubs`, the launcher's default) the subscriber a peer linked straight
to the publisher's peer, with an agent's one Zenoh runtime thread (deploy.launch's
AGENT_ZENOH_RUNTIME). Zenoh's shared memory is on, as in a run: a message of 3072 bytes or more
is handed over through it. Messages come 10 ms apart (an agent's wait between
two messages of a lockstep round at N = 20) or 0.5 ms apart (back to back). The subscriber takes
them with a Python callback (zenoh-python runs it on a thread of its own) that wakes the main
loop (`callback`: a loop that waits for its messages) or that does all there is to do
(`callback_alone`, as the message-driven agents do now: the main thread sleeps), or from a FIFO
channel read by the main thread (`fifo`).

Every agent tick receives two messages (pose, bundle) and sends two (tx, command), so these
figures bound what an agent process costs per tick whatever its own code does: the lockstep
targets of issue 4 at N = 20 (200 ticks/s = 4000 agent ticks a second on 2 cores) leave each
agent tick 0.5 ms of CPU for everything, its share of router, radio, coordinator and sim server
included.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import statistics
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from agent.transport import ZenohSettings, free_tcp_port
from benchmarks.timing import write_result
from deploy.launch import AGENT_ZENOH_RUNTIME

SIZES = (200, 15000)
GAPS_S = (0.01, 0.0005)
MODES = ("callback", "callback_alone", "fifo")
KEY = "zenswarm/bench/cost"

SUBSCRIBER = """
import sys, threading, time, zenoh
from agent.transport import ZenohSettings
port, mode, n, network = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4]
if network == "hubs":
    settings = ZenohSettings(mode="peer", connect=(f"tcp/127.0.0.1:{port}",))
else:
    settings = ZenohSettings.loopback_client(port)
with zenoh.open(settings.config()) as s:
    got, cond, wake_at = [0], threading.Condition(), [1]
    if mode in ("callback", "callback_alone"):
        def on_sample(sample):
            sample.payload.to_bytes()
            with cond:
                got[0] += 1
                if mode == "callback" or got[0] >= wake_at[0]:
                    cond.notify_all()
        sub = s.declare_subscriber(KEY, on_sample)
        def take(k, deadline):
            with cond:
                wake_at[0] = k
                while got[0] < k and time.monotonic() < deadline:
                    cond.wait(0.5)
            return got[0] >= k
    else:
        sub = s.declare_subscriber(KEY, zenoh.handlers.FifoChannel(256))
        def take(k, deadline):  # blocks: the benchmark kills a subscriber that hangs
            while got[0] < k:
                sub.recv().payload.to_bytes()
                got[0] += 1
            return True
    print("ready", flush=True)
    ok = take(1, time.monotonic() + 30)
    cpu, main = time.process_time(), time.thread_time()
    ok = ok and take(n, time.monotonic() + 60)
    cpu, main = time.process_time() - cpu, time.thread_time() - main
    print(f"{cpu / (n - 1) * 1e6:.1f} {main / (n - 1) * 1e6:.1f} {int(ok)}", flush=True)
    sub.undeclare()
""".replace("KEY", repr(KEY))


def measure(network: str, port: int, pub, mode: str, size: int, gap_s: float, n: int) -> dict:
    """One subscriber process over n messages: CPU µs per message, all threads and main."""
    env = {**os.environ, "MALLOC_ARENA_MAX": "1"}
    if network == "hubs":
        env["ZENOH_RUNTIME"] = AGENT_ZENOH_RUNTIME
    cmd = [sys.executable, "-c", SUBSCRIBER, str(port), mode, str(n), network]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 30.0)
        if not ready or proc.stdout.readline().strip() != "ready":
            raise RuntimeError(f"subscriber ({mode}) did not start")
        time.sleep(0.3)  # its subscription reaches the router or the publisher
        payload = bytes(size)
        for _ in range(n):
            pub.put(payload)
            time.sleep(gap_s)
        out, _ = proc.communicate(timeout=30)
        cpu, main, ok = out.split()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    if ok != "1":
        raise RuntimeError(f"subscriber ({mode}) missed messages")
    return {"process_us": float(cpu), "main_thread_us": float(main)}


NETWORKS = ("router", "hubs")


@contextlib.contextmanager
def publisher(network: str, port: int):
    """The publisher's side of a network: its publisher on KEY (router: a router and a client
    of it in this process; hubs: a peer that listens, as the sim server, coordinator and radio
    do)."""
    with contextlib.ExitStack() as stack:
        if network == "hubs":
            settings = ZenohSettings(mode="peer", listen=(f"tcp/127.0.0.1:{port}",))
        else:
            stack.enter_context(zenoh.open(ZenohSettings.loopback_router(port).config()))
            settings = ZenohSettings.loopback_client(port)
        session = stack.enter_context(zenoh.open(settings.config()))
        pub = session.declare_publisher(KEY, congestion_control=zenoh.CongestionControl.BLOCK)
        try:
            yield pub
        finally:
            pub.undeclare()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--messages", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; medians kept")
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="payload bytes")
    ap.add_argument("--networks", nargs="+", choices=NETWORKS, default=list(NETWORKS))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/zenoh_cost.json"))
    args = ap.parse_args()
    cases = [(m, s, g) for s in args.sizes for g in GAPS_S for m in MODES]
    samples: dict[tuple, list[dict]] = {(n, *c): [] for n in args.networks for c in cases}
    for r in range(args.rounds):
        for network in args.networks:  # each network its own port: no link outlives its round
            port = free_tcp_port()
            with publisher(network, port) as pub:
                for case in cases:
                    samples[(network, *case)].append(
                        measure(network, port, pub, *case, args.messages)
                    )
        print(f"round {r + 1}/{args.rounds} done", flush=True)
    rows = []
    for (network, mode, size, gap), got in samples.items():
        row = {"network": network, "mode": mode, "bytes": size, "gap_ms": gap * 1e3}
        for key in ("process_us", "main_thread_us"):
            row[key] = round(statistics.median(s[key] for s in got), 1)
        rows.append(row)
        print(json.dumps(row))
    result = {
        "messages": args.messages,
        "rounds": args.rounds,
        "rows": rows,
    }
    write_result(args.out, "zenoh_cost", result)


if __name__ == "__main__":
    main()
