"""The ceiling that the messages alone set on a lockstep swarm on this machine.

    python -m benchmarks.message_floor [--robots 20 100] [--ticks 300] [--rt-priority 0 10]
        [--rounds 2] [--loads bare runtime] [--no-real]
        [--out benchmarks/results/message_floor.json]

A lockstep tick of the runtime is a chain of four message bursts: the sim server's truth goes to
the coordinator and the radio, the coordinator sends each robot its pose, each agent sends its
tx to the radio, the radio sends each agent its bundle, each agent sends its command to the sim
server, which then publishes the next truth. This benchmark runs that chain with nothing else in
it ("the floor swarm"): the same processes (three hubs and N agent processes, forked from one
parent after `import zenoh`, as the fork server does), linked the same way (the hubs network of
`deploy.launch`), the same key expressions under their own swarm name, the same Zenoh settings
(`deploy.roles.launched`'s, the round's QoS, the agents' one Zenoh runtime thread, one
malloc arena), the same message sizes (encoded by `agent.messages` for the shipped 2D policy)
and the same Python callbacks of zenoh-python. But a callback only reads the tick from the
payload and sends a payload built in advance: no decoding, checking, features, policy, physics,
ranges or recording. Each hub also does no more hops than the real one: the coordinator
publishes from its callback's thread, where the lockstep coordinator wakes its loop first.

So the floor swarm's ticks per second bound what the runtime can reach with this transport on
this machine, whatever its own code does. Each round runs the floor swarm and then the real
swarm (`benchmarks.runtime_speed.run_one`, lockstep) at the same N and scheduler, one right after
the other, so the ratio of the two compares them on the same host; the CPU per tick is measured
in each process from the start to the end of the timed ticks (all its threads). With
`--loads runtime` the floor swarm's agents are forked from a parent that has loaded what the
runtime's fork server loads (torch, numba's kernel, the policy, a warmed-up agent), to see
whether the larger processes cost the messages anything. Targets of issue 4 for comparison:
≥ 200 ticks/s at N = 20, ≥ 40 at N = 100.

The floor swarm has no deadlines, so a lost message would stop it. Its sim server sends a
round's truth again once the round has not moved for RESEND_S, and every process takes that
round's messages again (a hub counts each robot once per round); the timed rounds that waited
so are counted (`stalled_rounds`) and left out of `ticks_per_s_unstalled`. A run that cannot
go on is run again, up to ATTEMPTS times (`failed_attempts`). Each process's file says how far
it got (`newest`, and an agent's `posed`), to find where a chain stopped.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

import numpy as np
import zenoh

from agent.keys import Keys
from agent.transport import free_tcp_port, open_session, round_qos
from benchmarks.timing import write_result
from deploy import priority
from deploy.launch import child_env
from deploy.processes import ProcessGroup, wait_until
from deploy.roles import launched, stop_event
from sim.server import wait_for_tokens

KEYS = Keys("floor")  # the runtime's key expressions, under a swarm name of their own
ATTEMPTS = 3
RESEND_S = 1.0
WARM_TICKS = 30  # rounds before the timed ones: links up, caches and allocators settled
HUBS = ("sim-server", "coordinator", "radio")
# What the agents' parent has loaded when it forks them: zenoh alone, or what the runtime's fork
# server loads (torch, numba's kernel, the policy, a warmed-up agent) and so every agent maps.
LOADS = ("bare", "runtime")


def payload_sizes(n: int, groups: int, peers: int) -> dict[str, int]:
    """The bytes of each message of a lockstep tick of the real runtime at N robots (2D, the
    shipped policy's blocks): pose, tx, a bundle of `peers` tx, command, truth."""
    import numpy as np

    from agent import messages as msg
    from agent import policy
    from agent.core import AgentCore

    pol = policy.load(policy.shipped_path(2), dim=2)
    core = AgentCore(0, 0, groups, pol, 5.0, 10.0, 12.0)
    z = np.zeros(2)
    tx = msg.encode(msg.Tx(msg.Header(1, 0, 0.0, 1), 0, z, z, *core.outgoing()))
    rx = msg.encode(msg.Rx(msg.Header(msg.RADIO, 0, 0.0, 1), (tx,) * peers))
    truth = msg.Truth(msg.Header(msg.SIM_SERVER, 0, 0.0, 1), np.zeros((n, 2)), np.zeros((n, 2)))
    return {
        "mocap": len(msg.encode(msg.Mocap(msg.Header(msg.COORDINATOR, 0, 0.0, 1), z, z))),
        "tx": len(tx),
        "rx": len(rx),
        "cmd": len(msg.encode_cmd(0, 0, 0.0, 1, z)),
        "truth": len(msg.encode(truth)),
    }


# ---- the floor swarm's processes ------------------------------------------------------------


def _tick(payload: bytes) -> int:
    return int.from_bytes(payload[:8], "little")


def _sender(sample: zenoh.Sample, topic: str) -> int | None:
    return KEYS.robot_id(str(sample.key_expr), topic)


def _stamped(size: int, tick: int) -> bytes:
    return tick.to_bytes(8, "little") + bytes(max(0, size - 8))


class _Timed:
    """The process's CPU time (all threads) at the first and the last timed tick."""

    def __init__(self, first: int, last: int):
        self.first, self.last, self.cpu = first, last, {}
        self.newest = -1

    def mark(self, tick: int) -> None:
        self.newest = tick
        if tick == self.first or tick == self.last:
            self.cpu[tick] = (time.monotonic(), time.process_time())

    def spent(self) -> dict:
        if len(self.cpu) < 2:
            return {"newest": self.newest}
        (w0, c0), (w1, c1) = self.cpu[self.first], self.cpu[self.last]
        return {"wall_s": w1 - w0, "cpu_s": c1 - c0}


def _routed(pubs: list, timeout_s: float) -> None:
    """Wait until every publisher has its subscriber: a process's token then says that its
    messages will reach their receivers (the floor swarm has no deadlines to recover a lost
    one, where the runtime's lockstep round has)."""
    if not wait_until(lambda: all(p.matching_status for p in pubs), timeout_s):
        raise SystemExit("message_floor: a publisher never found its subscriber")


def _serve(role: str, args: argparse.Namespace, stop: threading.Event) -> dict:
    n, sizes, last = args.n, json.loads(args.sizes), WARM_TICKS + args.ticks
    hubs = dict(zip(HUBS, args.hubs.split(","), strict=True))
    qos = round_qos()
    timed = _Timed(WARM_TICKS, last)
    lock = threading.Lock()
    links = [] if role == "sim-server" else [hubs["sim-server"]]
    resent: list[int] = []  # the sim server: the rounds whose truth went again
    with open_session(launched("peer", links, [hubs[role]])) as s:
        if role == "sim-server":
            truth_pub = s.declare_publisher(KEYS.truth, **qos)
            got: dict[int, set[int]] = {}  # tick -> the robots whose command came
            done = [-1]  # the last round completed
            ends: list[float] = []  # when each timed round completed

            def on_cmd(sample: zenoh.Sample) -> None:
                t = _tick(sample.payload.to_bytes())
                with lock:
                    if t <= done[0]:  # a resent round's command again
                        return
                    heard = got.setdefault(t, set())
                    heard.add(_sender(sample, "cmd"))
                    if len(heard) < n:
                        return
                    del got[t]
                    done[0] = t
                if WARM_TICKS <= t <= last:
                    ends.append(time.monotonic())
                timed.mark(t)
                if t >= last:
                    stop.set()
                else:
                    truth_pub.put(_stamped(sizes["truth"], t + 1))

            subs = [s.declare_subscriber(KEYS.all_robots("cmd"), on_cmd)]
            # Everyone's subscriptions are declared before their tokens: once all tokens are
            # here (and a moment for the declarations to reach every hub), the first truth goes.
            everyone = {str(i) for i in range(n)} | {"coordinator", "radio"}
            missing = wait_for_tokens(s, KEYS, everyone, args.timeout_s, stop)
            if missing:
                raise SystemExit(f"message_floor: {len(missing)} processes did not come up")
            _routed([truth_pub], args.timeout_s)
            truth_pub.put(_stamped(sizes["truth"], 0))
            # A round takes milliseconds. One that has not moved for RESEND_S lost a message
            # (seen at N = 100, mostly in the first round): its truth goes again, and every
            # process takes a round's messages again as they come (the floor swarm has no
            # deadlines to get past a lost one, as the runtime's rounds have).
            seen = -2
            while not stop.wait(RESEND_S):
                if done[0] != seen:
                    seen = done[0]
                    continue
                resent.append(seen + 1)
                if resent.count(seen + 1) > 20:
                    raise SystemExit(f"message_floor: N = {n} wedged after round {seen}")
                truth_pub.put(_stamped(sizes["truth"], seen + 1))
        elif role == "coordinator":
            pubs = [s.declare_publisher(KEYS.robot("mocap", i), **qos) for i in range(n)]
            routed = pubs

            def on_truth(sample: zenoh.Sample) -> None:
                t = _tick(sample.payload.to_bytes())
                timed.mark(t)
                pose = _stamped(sizes["mocap"], t)
                for pub in pubs:
                    pub.put(pose)

            subs = [s.declare_subscriber(KEYS.truth, on_truth)]
        else:  # the radio
            pubs = [s.declare_publisher(KEYS.robot("rx", i), **qos) for i in range(n)]
            routed = pubs
            heard: dict[int, set[int]] = {}  # tick -> the robots whose tx came
            again: dict[int, set[int]] = {}  # a delivered tick's tx heard again (a resend)

            def on_tx(sample: zenoh.Sample) -> None:
                t, sender = _tick(sample.payload.to_bytes()), _sender(sample, "tx")
                with lock:
                    # Delivered already (a resend): delivered again once all have come again.
                    pending = again[t] if t in again else heard.setdefault(t, set())
                    pending.add(sender)
                    if len(pending) < n:
                        return
                    heard.pop(t, None)
                    again[t] = set()
                    for old in [k for k in again if k < t - 4]:
                        del again[old]
                timed.mark(t)
                bundle = _stamped(sizes["rx"], t)
                for pub in pubs:
                    pub.put(bundle)

            def on_truth(sample: zenoh.Sample) -> None:  # the real radio judges range on it
                sample.payload.to_bytes()

            subs = [
                s.declare_subscriber(KEYS.all_robots("tx"), on_tx),
                s.declare_subscriber(KEYS.truth, on_truth),
            ]
        if role != "sim-server":
            _routed(routed, args.timeout_s)
        token = s.liveliness().declare_token(KEYS.service_alive(role))
        stop.wait(args.timeout_s)
        token.undeclare()
        for sub in subs:
            sub.undeclare()
    rounds = {"round_s": np.diff(ends).tolist()} if role == "sim-server" else {}
    return {**timed.spent(), "resent": resent, **rounds}


def _agent(i: int, args: argparse.Namespace, stop: threading.Event) -> dict:
    sizes, last = json.loads(args.sizes), WARM_TICKS + args.ticks
    qos = round_qos()
    timed = _Timed(WARM_TICKS, last)
    with open_session(launched("peer", args.hubs.split(","), [])) as s:
        pub_tx = s.declare_publisher(KEYS.robot("tx", i), **qos)
        pub_cmd = s.declare_publisher(KEYS.robot("cmd", i), **qos)
        posed = [-1]

        def on_pose(sample: zenoh.Sample) -> None:
            t = _tick(sample.payload.to_bytes())
            posed[0] = t
            pub_tx.put(_stamped(sizes["tx"], t))

        def on_bundle(sample: zenoh.Sample) -> None:
            t = _tick(sample.payload.to_bytes())
            timed.mark(t)
            pub_cmd.put(_stamped(sizes["cmd"], t))

        subs = [
            s.declare_subscriber(KEYS.robot("mocap", i), on_pose),
            s.declare_subscriber(KEYS.robot("rx", i), on_bundle),
        ]
        _routed([pub_tx, pub_cmd], args.timeout_s)
        token = s.liveliness().declare_token(KEYS.robot("alive", i))
        stop.wait(args.timeout_s)
        token.undeclare()
        for sub in subs:
            sub.undeclare()
    return {**timed.spent(), "posed": posed[0]}


def _role_main(args: argparse.Namespace) -> int:
    """One process of the floor swarm (or the agents' parent, which forks N of them): runs
    until SIGTERM or its timeout, then writes its timed CPU to <out>/<name>.json."""
    out = Path(args.out)
    priority.use_fifo(args.rt_priority)  # before any session: Zenoh's threads inherit it

    def run(name: str, work) -> None:
        stop = stop_event()  # a child's own: it is asked for after the fork
        (out / f"{name}.json").write_text(json.dumps(work(stop)))

    if args.role != "agents":
        run(args.role, lambda stop: _serve(args.role, args, stop))
        return 0
    if args.agents_load == "runtime":  # what the fork server holds when it forks
        from agent import core, kernel, lockstep, policy, realtime  # noqa: F401
        from deploy.roles import _warm_up
        from sim.scenario import Scenario
        from sim.spec import RunSpec

        sc = Scenario(args.n, 4 if args.n == 20 else 5)
        spec = RunSpec(sc, args.ticks, str(policy.shipped_path(2)), seed=1)
        _warm_up(spec, policy.load(spec.policy, dim=2))
    children = []
    for i in range(args.n):
        pid = os.fork()
        if pid == 0:  # the child: its own session after the fork, never before
            code = 0
            try:
                run(f"agent-{i}", lambda stop, i=i: _agent(i, args, stop))
            except BaseException:  # to the agents' log
                traceback.print_exc()
                sys.stderr.flush()
                code = 1
            os._exit(code)
        children.append(pid)
    stop = stop_event()
    stop.wait(args.timeout_s)
    for pid in children:  # the group had the signal too; pass it on in case it did not
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)

    def reaped() -> bool:
        """Every child that has exited reaped; whether none is left."""
        while children:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                return False
            if pid in children:
                children.remove(pid)
                if status:
                    why = f"message_floor: agent process {pid}: wait status {status}"
                    print(why, file=sys.stderr)
        return True

    wait_until(reaped, 10.0)
    return 0


# ---- the benchmark ---------------------------------------------------------------------------


def run_floor(
    n: int, ticks: int, rt_priority: int, workdir: Path, timeout_s: float, load: str = "bare"
) -> dict:
    """One run of the floor swarm: its ticks per second and CPU per tick by role."""
    groups = 4 if n == 20 else 5
    peers = round(0.9 * (n - 1))  # about what the real runs' bundles hold (90 of 99 at N = 100)
    sizes = payload_sizes(n, groups, peers)
    me = [sys.executable, "-m", "benchmarks.message_floor", "role"]
    failed, resent = [], []
    for _ in range(ATTEMPTS):  # a run that lost a message in its timed rounds is run again
        ports: set[int] = set()
        while len(ports) < len(HUBS):
            ports.add(free_tcp_port())
        hubs = ",".join(f"tcp/127.0.0.1:{p}" for p in sorted(ports))
        out = Path(tempfile.mkdtemp(prefix=f"floor-n{n}-rt{rt_priority}-", dir=workdir))
        common = [
            *("--n", str(n), "--ticks", str(ticks), "--rt-priority", str(rt_priority)),
            *("--sizes", json.dumps(sizes), "--hubs", hubs, "--out", str(out)),
            *("--timeout-s", str(timeout_s), "--agents-load", load),
        ]
        with ProcessGroup(grace_s=10.0, log_dir=out / "logs") as group:
            for role in (*HUBS, "agents"):
                group.start(role, [*me, role, *common], env=child_env(role))
            with contextlib.suppress(subprocess.TimeoutExpired):
                group.procs["sim-server"].wait(timeout=timeout_s + 30)
            group.stop_all()
        spent = {p.stem: json.loads(p.read_text()) for p in out.glob("*.json")}
        sim = spent.get("sim-server", {})
        if "wall_s" in sim:
            resent = sim["resent"]
            break
        log = (out / "logs" / "sim-server.log").read_text(errors="replace").strip()
        failed.append(log.splitlines()[-1] if log else "the sim server timed no round")
    else:
        raise SystemExit(f"message_floor: N = {n}: {ATTEMPTS} attempts failed: {failed}")
    wall = spent["sim-server"]["wall_s"]
    cpu = {role: spent[role]["cpu_s"] for role in HUBS if "cpu_s" in spent.get(role, {})}
    agents = [v["cpu_s"] for k, v in spent.items() if k.startswith("agent-") and "cpu_s" in v]
    if not agents:
        raise SystemExit(f"message_floor: N = {n}: no agent timed its ticks ({out / 'logs'})")
    cpu["agent"] = statistics.mean(agents) * n  # should one not have timed them (its log says)
    rounds = np.array(sim["round_s"])
    calm = rounds[rounds < RESEND_S]  # the rounds that lost no message
    return {
        "swarm": "floor" if load == "bare" else f"floor-{load}",
        "robots": n,
        "rt_priority": rt_priority,
        "ticks": ticks,
        "bytes": sizes,
        "ticks_per_s": round(ticks / wall, 1),
        # The rounds that lost a message waited RESEND_S for their truth to go again; without
        # them (their count: stalled_rounds):
        "ticks_per_s_unstalled": round(len(calm) / calm.sum(), 1),
        "stalled_rounds": int(len(rounds) - len(calm)),
        "round_ms_p50": round(float(np.median(rounds)) * 1e3, 2),
        "cpu_ms_per_tick": {k: round(v / ticks * 1e3, 2) for k, v in cpu.items()},
        "agents_timed": len(agents),
        "hubs_untimed": [role for role in HUBS if role not in cpu],
        "failed_attempts": failed,
        "resent_rounds": resent,
        "cores_used": round(sum(cpu.values()) / wall, 2),
    }


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "role":
        ap = argparse.ArgumentParser(prog="message_floor role")
        ap.add_argument("role", choices=(*HUBS, "agents"))
        for name, kind in (("--n", int), ("--ticks", int), ("--rt-priority", int)):
            ap.add_argument(name, type=kind, required=True)
        for name in ("--sizes", "--hubs", "--out"):
            ap.add_argument(name, required=True)
        ap.add_argument("--timeout-s", type=float, required=True)
        ap.add_argument("--agents-load", choices=LOADS, required=True)
        sys.exit(_role_main(ap.parse_args(sys.argv[2:])))
    from benchmarks.runtime_speed import add_rt_priority, run_one

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[20, 100])
    ap.add_argument("--ticks", type=int, default=300)
    add_rt_priority(ap)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument(
        "--loads",
        nargs="+",
        choices=LOADS,
        default=list(LOADS),
        help="floor swarms whose agents' parent loaded zenoh alone (bare) or what the fork"
        " server loads (runtime)",
    )
    ap.add_argument("--no-real", action="store_true", help="the floor swarms alone")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/message_floor.json"))
    args = ap.parse_args()
    if args.rounds < 1 or args.ticks < 10:
        ap.error(f"--rounds {args.rounds} must be ≥ 1 and --ticks {args.ticks} ≥ 10")
    runs: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="zenswarm-floor-") as tmp:
        for r in range(args.rounds):
            for n in args.robots:
                for prio in args.rt_priority:
                    timeout_s = 120 + args.ticks
                    for load in args.loads:
                        floor = run_floor(n, args.ticks, prio, Path(tmp), timeout_s, load)
                        runs.append({"round": r + 1, **floor})
                        print(json.dumps(runs[-1]), flush=True)
                    if args.no_real:
                        continue
                    real = run_one(n, args.ticks, Path(tmp), None, prio)
                    runs.append({"round": r + 1, "swarm": "real", **real})
                    print(json.dumps(runs[-1]), flush=True)
    medians = {}
    for n in args.robots:
        for prio in args.rt_priority:
            for swarm in sorted({x["swarm"] for x in runs}):
                got = [
                    x["ticks_per_s"]
                    for x in runs
                    if (x["robots"], x["rt_priority"], x["swarm"]) == (n, prio, swarm)
                ]
                if got:
                    medians[f"n{n}-rt{prio}-{swarm}"] = statistics.median(got)
                calm = [
                    x["ticks_per_s_unstalled"]
                    for x in runs
                    if (x["robots"], x["rt_priority"], x["swarm"]) == (n, prio, swarm)
                    and "ticks_per_s_unstalled" in x
                ]
                if calm:
                    medians[f"n{n}-rt{prio}-{swarm}-unstalled"] = statistics.median(calm)
    fields = {
        "rounds": args.rounds,
        "runs": runs,
        "medians_ticks_per_s": medians,
        "targets": {"20": 200, "100": 40},
        "command": "python -m benchmarks.message_floor " + " ".join(sys.argv[1:]),
    }
    write_result(args.out, "message_floor", fields)


if __name__ == "__main__":
    main()
