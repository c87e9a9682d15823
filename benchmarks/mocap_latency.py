"""Mocap-to-cmd_vel latency of a Turtlebot3 swarm on Qualisys motion capture.

    python -m benchmarks.mocap_latency [--robots 20] [--groups 5] [--seconds 30]
        [--mocap-hz 100 20] [--rt-priority 0 10] [--rounds 2]
        [--out benchmarks/results/mocap_latency.json]

Each run is a realtime `deploy.launch` of Turtlebot3s (unicycle, ROS 2 back end with rmw_zenoh
keys) at 20 Hz control, their poses served by the simulated QTM (sim/qtm_server.py) at each
--mocap-hz and read by the coordinator with qtm-rt. The latency is taken on the host's one
clock (sim.server.answer_latency_ms): from the moment the frame of a control tick leaves the
QTM emulator to each robot's cmd_vel on the wire (the stamp its agent gives it as it publishes:
`mocap_to_cmd_vel`), and to its arrival at the robot's ROS 2 subscriber (`mocap_to_robot`);
each command is charged to the newest such frame sent before it. Beside them: the coordinator
to agent hop (`pose_arrival`), the agents' own pose-to-publish time (`mocap_to_cmd`, from the
coordinator's stamp) and the frames each step's estimator took. With several --rt-priority
values (0: the normal scheduler; P: every process on SCHED_FIFO at P, deploy/priority.py) and
mocap rates, every combination runs one right after the other in each round, so that they see
the same machine.

All twenty agents, the coordinator, the radio and the simulated robots share this host's two
cores here; on robots, each agent has a computer of its own. Target: p99 ≤ 10 ms to the wire
at 20 robots, QTM at 100 Hz, control at 20 Hz (Crazyswarm measured 26 ms at 49 Crazyflies on
Vicon). Writes benchmarks/results/mocap_latency.json.
"""

from __future__ import annotations

import argparse
import functools
import tempfile
from dataclasses import replace
from pathlib import Path

from agent import policy as policy_mod
from benchmarks.timing import rounds_of_cases, write_result
from deploy.launch import launch
from sim.scenario import Scenario
from sim.spec import RunSpec

OUT = Path("benchmarks/results/mocap_latency.json")
RATE_HZ = 20.0
TARGET_P99_MS = 10.0
FIGURES = (  # runtime.json's, per run
    "mocap_to_cmd_vel_ms_p50",
    "mocap_to_cmd_vel_ms_p99",
    "mocap_to_cmd_vel_ms_max",
    "mocap_to_cmd_vel_count",
    "mocap_to_robot_ms_p50",
    "mocap_to_robot_ms_p99",
    "mocap_to_cmd_ms_p50",
    "mocap_to_cmd_ms_p99",
    "pose_arrival_ms_p50",
    "pose_arrival_ms_p99",
    "frames_per_step_p50",
    "period_ms_p99",
    "missed_commands",
)


def spec_for(
    robots: int, groups: int, seconds: float, mocap_hz: float, rt_priority: int = 0
) -> RunSpec:
    sc = replace(Scenario(robots, groups, dynamics="unicycle"), dt_s=1 / RATE_HZ)
    return RunSpec(
        sc,
        round(seconds * RATE_HZ),
        str(policy_mod.shipped_path(2)),
        seed=3,
        backend="ros2",
        clock="realtime",
        rate_hz=RATE_HZ,
        mocap_source="qtm",
        mocap_rate_hz=mocap_hz,
        rt_priority=rt_priority,
    )


def label(mocap_hz: float, rt_priority: int) -> str:
    sched = f"SCHED_FIFO {rt_priority}" if rt_priority else "normal scheduler"
    return f"QTM {mocap_hz:g} Hz, {sched}"


def one_run(spec: RunSpec) -> dict:
    with tempfile.TemporaryDirectory(prefix="zenswarm-latency-") as tmp:
        res = launch(spec, Path(tmp) / "run", progress=False)
    rt = res["runtime"]
    missing = [k for k in FIGURES if k not in rt]
    if missing:
        raise RuntimeError(f"the run reported no {', '.join(missing)}")
    return {k: rt[k] for k in FIGURES}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--groups", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=30.0, help="each run's length [s]")
    ap.add_argument("--mocap-hz", type=float, nargs="+", default=[100.0, 20.0])
    ap.add_argument("--rt-priority", type=int, nargs="+", default=[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    cases = {
        label(hz, prio): functools.partial(
            spec_for, args.robots, args.groups, args.seconds, hz, prio
        )
        for prio in args.rt_priority
        for hz in args.mocap_hz
    }

    def say(r: int, name: str, got: dict) -> None:
        print(
            f"round {r + 1}/{args.rounds}, {name}: mocap→cmd_vel p50"
            f" {got['mocap_to_cmd_vel_ms_p50']:.2f} ms, p99"
            f" {got['mocap_to_cmd_vel_ms_p99']:.2f} ms ({got['mocap_to_cmd_vel_count']}"
            f" commands), frames a step {got['frames_per_step_p50']:g}",
            flush=True,
        )

    runs, medians = rounds_of_cases(cases, args.rounds, one_run, FIGURES, say)
    fields = {
        "setting": {
            "robots": args.robots,
            "groups": args.groups,
            "control_hz": RATE_HZ,
            "seconds": args.seconds,
            "rounds": args.rounds,
            "back end": "ros2 (rmw_zenoh keys, Jazzy TwistStamped)",
            "mocap": "qtm (the project's QTM RT emulator, read with qtm-rt)",
        },
        "target_p99_ms": TARGET_P99_MS,
        "met": {
            case: figures["mocap_to_cmd_vel_ms_p99"] <= TARGET_P99_MS
            for case, figures in medians.items()
        },
        "medians": medians,
        "runs": runs,
    }
    write_result(args.out, "mocap_latency", fields)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
