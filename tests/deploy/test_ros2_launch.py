"""Turtlebot3s driven through ROS 2 over Zenoh: agents publish each robot's cmd_vel, the sim
server reads it as the robot would (slow: `make test` runs them)."""

import numpy as np
import pytest

from agent import policy as policy_mod
from deploy.launch import launch
from sim.scenario import Scenario
from sim.spec import RunSpec

from .helpers import deviation_from_in_process, kill_one_agent

pytestmark = pytest.mark.slow


def tb3_spec(robots: int, groups: int, ticks: int, **ros2) -> RunSpec:
    sc = Scenario(robots, groups, dynamics="unicycle")
    pol = str(policy_mod.shipped_path(2))
    return RunSpec(sc, ticks, pol, seed=3, backend="ros2", ros2=ros2 or None)


@pytest.mark.parametrize(
    ("robots", "groups", "ros2"),
    [
        (20, 5, {}),  # Jazzy, rmw_zenoh keys: TwistStamped, attachment, tokens
        (10, 2, {"distro": "humble"}),  # Twist, TypeHashNotSupported, the attachment's time
        (10, 2, {"keys": "bridge", "namespace": "robot{id}"}),  # CDR alone, the header's time
    ],
)
def test_a_lockstep_turtlebot3_run_over_ros2_reproduces_the_in_process_rollout(
    tmp_path, robots, groups, ros2
):
    spec = tb3_spec(robots, groups, 300 if robots == 20 else 100, **ros2)
    res = launch(spec, tmp_path / "run", progress=False)
    traj = np.load(tmp_path / "run" / "trajectory.npz")["trajectory"]
    runtime = res["runtime"]
    assert traj.shape == (spec.ticks + 1, robots, 2) and runtime["missed_commands"] == 0
    assert runtime["ros2_dropped"] == {"not_cmd_vel": 0, "no_attachment": 0, "no_stamp": 0}
    assert deviation_from_in_process(spec, traj) < 1e-6


def _moving_after(traj: np.ndarray, robot: int, tick: int, dt_s: float) -> float:
    """How long [s] after `tick` the robot still moved (its last step of more than 1 µm)."""
    step = np.linalg.norm(np.diff(traj[tick:, robot], axis=0), axis=-1)
    moved = np.flatnonzero(step > 1e-6)
    return 0.0 if len(moved) == 0 else (moved[-1] + 1) * dt_s


def test_the_guard_stops_a_turtlebot3_whose_agent_is_killed(tmp_path):
    """A Turtlebot3 drives on with its last command; SIGKILL one agent mid-run (realtime, 20 Hz):
    the guard sees its liveliness token go and its robot stands still within 0.5 s."""
    import time
    from dataclasses import replace

    sc = replace(Scenario(10, 2, dynamics="unicycle"), dt_s=1 / 20)
    spec = RunSpec(
        sc, 300, str(policy_mod.shipped_path(2)), seed=3, backend="ros2", clock="realtime"
    )
    killed: dict = {}

    on_poll = kill_one_agent(killed, 10, 6.0)
    started = time.monotonic()  # the launch's own start is a moment later
    res = launch(spec, tmp_path / "run", progress=False, on_poll=on_poll)
    traj = np.load(tmp_path / "run" / "trajectory.npz")["trajectory"]
    runtime = res["runtime"]
    assert "at" in killed
    first_round_at = started + runtime["startup_s"]  # the sim server's tick 0 (or just after)
    tick = int((killed["at"] - first_round_at) * spec.rate_hz)
    robot = int(np.argmin(runtime["last_command_tick"]))  # the one whose commands stopped
    speed = np.linalg.norm(traj[tick] - traj[tick - 10], axis=-1)[robot] / 0.5
    assert speed > 0.01  # it was moving when its agent died
    assert _moving_after(traj, robot, tick, sc.dt_s) <= 0.5
    others = [r for r in range(10) if r != robot]
    assert min(runtime["last_command_tick"][r] for r in others) >= spec.ticks - 1


def test_turtlebot3s_segregate_on_poses_read_over_qualisys_protocol(tmp_path):
    """The lab's whole path in simulation: the sim server serves QTM's RT protocol, the
    coordinator reads it with qtm-rt (mm, rotation matrices, float32), the agents drive their
    robots over ROS 2: twenty Turtlebot3s in five groups segregate (seed 3: at step 690)."""
    spec = tb3_spec(20, 5, 1000)
    from dataclasses import replace

    spec = replace(spec, mocap_source="qtm")
    res = launch(spec, tmp_path / "run", progress=False)
    runtime = res["runtime"]
    assert runtime["qtm_frames_sent"] == spec.ticks and runtime["missed_commands"] == 0
    assert res["result"]["summary"]["success_rate"] == 1.0


def test_turtlebot3s_segregate_in_realtime_on_qualisys_at_100_hz_under_20_hz_control(tmp_path):
    """As in a lab: QTM streams 100 frames a second, the agents step at 20 Hz on the first
    frame of each period and take the other four into their estimators."""
    from dataclasses import replace

    sc = replace(Scenario(10, 2, dynamics="unicycle"), dt_s=1 / 20)
    spec = RunSpec(
        sc,
        900,
        str(policy_mod.shipped_path(2)),
        seed=3,
        backend="ros2",
        clock="realtime",
        mocap_source="qtm",
        mocap_rate_hz=100.0,
    )
    res = launch(spec, tmp_path / "run", progress=False)
    runtime = res["runtime"]
    assert runtime["qtm_frames_sent"] == 5 * (spec.truth_ticks - 1) + 1
    assert runtime["frames_per_step_p50"] == 5  # every frame reached the estimators
    assert runtime["period_ms_p50"] == pytest.approx(50.0, abs=2.0)  # the steps kept 20 Hz
    # Missed: the first ticks' (before the QTM link and each robot's first command are up; a few
    # tens with cold caches), and what a stall of the host costs: at most 1% of the commands.
    assert runtime["missed_commands"] <= 0.01 * spec.ticks * spec.scenario.n_robots
    assert res["result"]["summary"]["success_rate"] == 1.0


def test_a_plain_zenoh_subscriber_decodes_every_cmd_vel_of_a_run_with_rosbags(tmp_path):
    """An observer on the run's router, knowing nothing of zenswarm: every robot's command of
    every tick is there, on rmw_zenoh's key, with its attachment, and decodes as Jazzy's
    TwistStamped."""
    import json
    import threading

    from rosbags.typesys import Stores, get_typestore

    from agent import ros2
    from agent.transport import ZenohSettings, open_session

    store = get_typestore(Stores.ROS2_JAZZY)
    spec = tb3_spec(6, 2, 60)
    from dataclasses import replace

    spec = replace(spec, network="router")
    seen: dict[int, set[int]] = {r: set() for r in range(6)}
    bad: list[str] = []
    lock = threading.Lock()
    observer: dict = {}
    keys = {f"0/tb3_{r}/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/": r for r in range(6)}

    def on_sample(sample):
        key = str(sample.key_expr)
        robot = next((r for head, r in keys.items() if key.startswith(head)), None)
        try:
            msg = store.deserialize_cdr(bytes(sample.payload.to_bytes()), store_type)
            ros2.parse_attachment(bytes(sample.attachment.to_bytes()))
        except Exception as exc:  # anything that does not decode is a failure of the test
            with lock:
                bad.append(f"{key}: {exc}")
            return
        tick = round((msg.header.stamp.sec * 1e9 + msg.header.stamp.nanosec) / 5e7)
        with lock:
            seen[robot].add(tick)

    store_type = "geometry_msgs/msg/TwistStamped"

    def on_poll(group):
        if "session" in observer or "router" not in group.procs:
            return
        endpoint = json.loads((tmp_path / "run" / "network.json").read_text())["router"][0]
        session = open_session(ZenohSettings(mode="client", connect=(endpoint,)))
        observer["session"] = session
        observer["sub"] = session.declare_subscriber("0/**", on_sample)

    try:
        res = launch(spec, tmp_path / "run", progress=False, on_poll=on_poll)
    finally:
        if "session" in observer:
            observer["sub"].undeclare()
            observer["session"].close()
    assert res["runtime"]["missed_commands"] == 0 and not bad
    assert all(set(range(spec.ticks)) <= ticks for ticks in seen.values())
