"""Turtlebot3s driven through ROS 2 over Zenoh: agents publish each robot's cmd_vel, the sim
server reads it as the robot would (slow: `make test` runs them)."""

import numpy as np
import pytest

from agent import policy as policy_mod
from deploy.launch import launch
from sim.scenario import Scenario
from sim.spec import RunSpec

from .helpers import deviation_from_in_process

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
