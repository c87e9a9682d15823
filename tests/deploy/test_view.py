"""The live view, the recording and the replay of a run (deploy/observe.py,
deploy/foxglove_view.py, deploy/replay.py), read back as a user's tools read them: a plain
Foxglove WebSocket client and the mcap library."""

import sys
import threading

import numpy as np
import pytest

from agent import policy as policy_mod
from agent.transport import free_tcp_port
from deploy.foxglove_view import read_json_channel
from deploy.launch import launch
from deploy.processes import ProcessGroup
from sim.scenario import Scenario
from sim.spec import RunSpec
from tests.deploy.foxglove_client import FoxgloveClient

pytestmark = pytest.mark.slow

ROBOTS, TICKS = 20, 300


def _scene_positions(update) -> tuple[int, np.ndarray]:
    """(tick, (N, 2) sphere centres) of a decoded foxglove.SceneUpdate."""
    robots = next(e for e in update.entities if e.id == "robots")
    tick = int(next(kv.value for kv in robots.metadata if kv.key == "tick"))
    pos = np.array([[s.pose.position.x, s.pose.position.y] for s in robots.spheres])
    return tick, pos


def _watch(port: int, into: dict, topics=("/scene", "/metrics")) -> threading.Thread:
    """A viewer on a thread: connects, subscribes, collects until the server goes."""

    def run():
        try:
            client = FoxgloveClient(f"ws://127.0.0.1:{port}")
            client.wait_for_topics(topics)
            client.subscribe(topics)
            into.update(client.collect(lambda got: False, timeout_s=120.0))
            client.close()
        except Exception as exc:  # reported by the test, not lost on the thread
            into["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _count(path, topic: str) -> int:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages(topics=[topic]))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 20-robot 300-tick lockstep run recorded whole, with a viewer watching it live."""
    out = tmp_path_factory.mktemp("viewed")
    spec = RunSpec(Scenario(ROBOTS, 4), TICKS, str(policy_mod.shipped_path(2)), seed=1)
    port, live = free_tcp_port(), {}
    viewer = _watch(port, live)
    res = launch(spec, out, progress=False, plots=False, record="all", view=port)
    viewer.join(timeout=30.0)
    assert "error" not in live, live.get("error")
    return out, res, live


def test_a_live_viewer_sees_the_robots_where_the_run_had_them(recorded):
    out, _, live = recorded
    traj = np.load(out / "trajectory.npz")["trajectory"]
    scenes = [_scene_positions(u) for u in live.get("/scene", [])]
    assert len(scenes) >= 10, "the viewer saw too little of the run"
    for tick, pos in scenes:
        assert pos.shape == (ROBOTS, 2)
        np.testing.assert_allclose(pos, traj[tick], atol=1e-6)
    metrics = live["/metrics"]
    assert {"tick", "components", "intersection", "success"} <= set(metrics[-1])
    assert 1 <= metrics[-1]["components"] <= ROBOTS


def test_run_mcap_holds_every_tick_s_positions_and_every_command(recorded):
    out, _, _ = recorded
    traj = np.load(out / "trajectory.npz")["trajectory"]
    truth = read_json_channel(out / "run.mcap", "/zenswarm/truth")
    assert [m["tick"] for _, m in truth] == list(range(TICKS))
    np.testing.assert_allclose(np.array([m["pos"] for _, m in truth]), traj[:TICKS], atol=1e-12)
    cmds = read_json_channel(out / "run.mcap", "/zenswarm/cmd")
    seen = {(m["sender"], m["tick"]) for _, m in cmds}
    assert {(r, t) for r in range(ROBOTS) for t in range(TICKS)} <= seen
    times = [log_time for log_time, _ in cmds]
    assert times == sorted(times)  # logged as they arrived
    for topic in ("/zenswarm/mocap", "/zenswarm/tx", "/zenswarm/status", "/health"):
        assert read_json_channel(out / "run.mcap", topic), topic
    # the metrics, sampled at 5 Hz of wall time, end with the run's last tick
    assert read_json_channel(out / "run.mcap", "/metrics")[-1][1]["tick"] == TICKS - 1


def test_replay_serves_the_recording_on_the_same_websocket(recorded, tmp_path):
    out, _, _ = recorded
    traj = np.load(out / "trajectory.npz")["trajectory"]
    port, got = free_tcp_port(), {}
    argv = [sys.executable, "-m", "deploy.cli", "replay", str(out / "run.mcap")]
    argv += ["--view", str(port), "--speed", "4", "--wait-client", "60"]
    with ProcessGroup(grace_s=5.0, log_dir=tmp_path) as group:
        proc = group.start("replay", argv)
        _watch(port, got).join(timeout=90.0)
        assert proc.wait(timeout=30.0) == 0
    assert "error" not in got, got.get("error")
    scenes = [_scene_positions(u) for u in got["/scene"]]
    assert len(scenes) == _count(out / "run.mcap", "/scene")  # every one, in order
    assert [t for t, _ in scenes] == sorted(t for t, _ in scenes)
    for tick, pos in scenes:
        np.testing.assert_allclose(pos, traj[tick], atol=1e-6)
    assert got["/metrics"][-1]["tick"] >= TICKS - 1  # the recording ends with the run's end


def test_a_ros2_swarm_s_cmd_vel_is_recorded_as_ros2_messages(tmp_path):
    """Turtlebot3s over rmw_zenoh: every robot's cmd_vel lands in a rosbag2 bag that rosbags
    reads (the CDR as it travelled), and in run.mcap on the robot's own ROS topic."""
    from rosbags.highlevel import AnyReader

    sc = Scenario(6, 2, dynamics="unicycle")
    spec = RunSpec(sc, 60, str(policy_mod.shipped_path(2)), seed=3, backend="ros2")
    launch(spec, tmp_path, progress=False, plots=False, record="all")
    per_topic: dict[str, list] = {}
    with AnyReader([tmp_path / "cmd_vel"]) as bag:
        for conn, _, raw in bag.messages():
            assert conn.msgtype == "geometry_msgs/msg/TwistStamped"  # Jazzy's Turtlebot3
            per_topic.setdefault(conn.topic, []).append(bag.deserialize(raw, conn.msgtype))
    assert sorted(per_topic) == [f"/tb3_{i}/cmd_vel" for i in range(6)]
    for msgs in per_topic.values():
        assert len(msgs) >= spec.ticks  # one a tick, and the stop
        assert msgs[-1].twist.linear.x == 0.0 and msgs[-1].twist.angular.z == 0.0
        assert any(abs(m.twist.linear.x) > 0 for m in msgs)
    assert _count(tmp_path / "run.mcap", "/tb3_0/cmd_vel") == len(per_topic["/tb3_0/cmd_vel"])
