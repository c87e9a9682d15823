"""The coordinator's other mocap systems: libmotioncapture (on its mock system), recorded logs
played back at their own times, and `zenswarm mocap`, the lab's command that serves them."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from agent import messages as msg
from agent.errors import ConfigError
from agent.keys import Keys
from agent.transport import ZenohSettings, free_tcp_port, open_session
from coordinator import mc, qtm
from coordinator.replay import MocapLog, ReplaySource
from deploy import cli, roles

MOCK_BODIES = "tb3_0(1,2,0,1,0,0,0);tb3_1(3,-4,0.5,0.70710678,0,0,0.70710678)"


class Frames:
    """Collects what a source hands on."""

    def __init__(self, until: int):
        self.got: list[tuple] = []
        self.enough = threading.Event()
        self.until = until

    def __call__(self, frame, stamp_s, pos, heading):
        self.got.append((frame, stamp_s, pos.copy(), heading.copy()))
        if len(self.got) >= self.until:
            self.enough.set()


def twenty_frames(source) -> Frames:
    """The first twenty frames a source hands on once attached; the source closed after."""
    frames = Frames(20)
    try:
        source.attach(frames)
        assert frames.enough.wait(5.0)
    finally:
        source.close()
    return frames


def test_libmotioncapture_frames_reach_the_coordinator_in_metres_with_their_heading():
    source = mc.MotionCaptureSource(
        "mock", {"rigid_bodies": MOCK_BODIES, "frequency": "100"}, ["tb3_1", "tb3_0"], 2
    )
    frames = twenty_frames(source)
    assert source.proc.poll() is not None  # the child is gone with the source
    numbers = [f[0] for f in frames.got]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # counted, in order
    _, _, pos, heading = frames.got[-1]
    np.testing.assert_allclose(pos, [[3.0, -4.0], [1.0, 2.0]])  # robot 0 is tb3_1
    np.testing.assert_allclose(heading, [np.pi / 2, 0.0], atol=1e-6)
    stamps = np.array([f[1] for f in frames.got])
    assert 0.005 < np.median(np.diff(stamps)) < 0.02  # the mock's 100 Hz


def test_a_body_libmotioncapture_does_not_track_is_named_with_the_ones_it_does():
    with pytest.raises(ConfigError) as err:
        mc.MotionCaptureSource("mock", {"rigid_bodies": MOCK_BODIES}, ["tb3_0", "tb3_5"], 2)
    assert str(err.value) == "mocap: mock tracks no body 'tb3_5' (it tracks 'tb3_0', 'tb3_1')"


def test_a_libmotioncapture_connect_that_hangs_times_out_in_one_line(monkeypatch):
    """libmotioncapture's Vicon client blocks in connect, holding the GIL, when no server is
    there: its child process is killed by its PID at the deadline."""
    monkeypatch.setattr(mc, "CONNECT_TIMEOUT_S", 1.0)
    port = free_tcp_port()  # nothing listens
    started = time.monotonic()
    with pytest.raises(ConfigError) as err:
        mc.MotionCaptureSource("vicon", {"hostname": f"127.0.0.1:{port}"}, ["cf1"], 3)
    assert time.monotonic() - started < 8.0
    assert str(err.value).startswith(f"mocap: no vicon at 127.0.0.1:{port} answered within 1 s")


def _log(tmp_path, frames: int = 20, period_s: float = 0.01):
    """A mocap log of two bodies, body tb3_1 lost at frame 3."""
    path = tmp_path / "poses.csv"
    log = MocapLog(path, ["tb3_0", "tb3_1"])
    for k in range(frames):
        pos = np.array([[0.1 * k, 1.0], [2.0, -0.05 * k]])
        heading = np.array([0.01 * k, -1.0])
        if k == 3:
            pos[1], heading[1] = np.nan, np.nan
        log.write(1000 + k, 50.0 + k * period_s, pos, heading)
    log.close()
    return path


def test_a_recorded_log_plays_back_at_its_own_times(tmp_path):
    path = _log(tmp_path)
    frames = twenty_frames(ReplaySource(path, ["tb3_1", "tb3_0"], 2))
    assert [f[0] for f in frames.got] == list(range(1000, 1020))  # the mocap's own numbers
    stamps = np.array([f[1] for f in frames.got])
    assert stamps[-1] - stamps[0] == pytest.approx(0.19, abs=0.05)  # at its own pace
    np.testing.assert_allclose(frames.got[7][2], [[2.0, -0.35], [0.7, 1.0]], atol=1e-6)
    np.testing.assert_allclose(frames.got[7][3], [-1.0, 0.07], atol=1e-6)
    assert np.isnan(frames.got[3][2][0]).all()  # lost when it was recorded: lost again


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t,frame,body\n", "is no mocap log"),
        (
            "time_s,frame,body,x_m,y_m,z_m,heading_rad\n0.0,1,tb3_0,1,2,3\n",
            "line 2: 6 fields, not 7",
        ),
        (
            "time_s,frame,body,x_m,y_m,z_m,heading_rad\n0.0,1,tb3_0,one,2,3,0\n",
            "line 2: could not convert string to float: 'one'",
        ),
        (
            "time_s,frame,body,x_m,y_m,z_m,heading_rad\n0.5,1,tb3_0,1,2,3,0\n0.1,2,tb3_0,1,2,3,0\n",
            "line 3: time_s 0.1 goes back",
        ),
        (
            "time_s,frame,body,x_m,y_m,z_m,heading_rad\n0.0,1,tb3_7,1,2,3,0\n",
            "tracks no body 'tb3_0' (it tracks 'tb3_7')",
        ),
    ],
)
def test_a_bad_mocap_log_is_refused_naming_the_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        ReplaySource(path, ["tb3_0"], 2)
    assert message in str(err.value) and "\n" not in str(err.value)


def _swarm_file(tmp_path, mocap: str) -> str:
    path = tmp_path / "lab.toml"
    path.write_text(
        "schema = 1\n[swarm]\nrobots = 2\ngroups = 2\nname = 'lab'\n[clock]\nmode = 'realtime'\n"
        "[robot]\nmodel = 'unicycle'\nbackend = 'ros2'\n[mocap]\n" + mocap
    )
    return str(path)


def test_zenswarm_mocap_reaches_no_network_when_the_mocap_system_is_not_there(
    tmp_path, monkeypatch, capsys
):
    """A lab's QTM that does not answer: one line, and no Zenoh session was ever opened."""
    monkeypatch.setattr(qtm, "CONNECT_TIMEOUT_S", 0.5)
    opened = []
    monkeypatch.setattr(roles, "open_session", lambda *a, **k: opened.append(a))
    port = free_tcp_port()
    config = _swarm_file(tmp_path, f"source = 'qtm'\nport = {port}\n")
    code = cli.main(["mocap", "--config", config, "--connect", "tcp/127.0.0.1:7447"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and opened == []
    assert err == f"zenswarm mocap: error: mocap: no QTM RT server answers at 127.0.0.1:{port}"


def test_zenswarm_mocap_serves_a_lab_s_system_to_the_agents_and_records_it(tmp_path):
    """`zenswarm mocap` with libmotioncapture (its mock) as a lab runs it: the robots' poses
    on their mocap keys with their headings, every frame in the log, a clean stop on SIGTERM."""
    port = free_tcp_port()
    log = tmp_path / "lab.csv"
    config = _swarm_file(
        tmp_path,
        "source = 'motioncapture'\nsystem = 'mock'\nrate_hz = 100\n"
        f"options = {{rigid_bodies = '{MOCK_BODIES}', frequency = '100'}}\n",
    )
    keys = Keys("lab")
    got: dict[int, list] = {0: [], 1: []}

    def on_pose(sample):
        pose, _ = msg.decode(bytes(sample.payload.to_bytes()), "mocap", dim=2)
        if pose is not None:
            got[keys.robot_id(str(sample.key_expr), "mocap")].append(pose)

    cmd = [sys.executable, "-m", "deploy.cli", "mocap", "--config", config, "--record", str(log)]
    proc = None
    try:
        with (
            open_session(ZenohSettings.loopback_router(port)),
            open_session(ZenohSettings.loopback_client(port)) as robots,
        ):
            sub = robots.declare_subscriber(keys.all_robots("mocap"), on_pose)
            proc = subprocess.Popen(
                [*cmd, "--connect", f"tcp/127.0.0.1:{port}"],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
            )
            deadline = time.monotonic() + 30.0
            while min(len(v) for v in got.values()) < 50 and time.monotonic() < deadline:
                time.sleep(0.1)
            sub.undeclare()
            os.kill(proc.pid, signal.SIGTERM)
            code = proc.wait(timeout=20.0)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10.0)
    assert code == 0, proc.stderr.read().decode()
    assert min(len(v) for v in got.values()) >= 50
    np.testing.assert_allclose(got[1][-1].pos, [3.0, -4.0])
    np.testing.assert_allclose(got[1][-1].heading, [0.0, 1.0], atol=1e-6)
    rows = log.read_text().splitlines()
    assert rows[0] == "time_s,frame,body,x_m,y_m,z_m,heading_rad"
    assert len(rows) - 1 >= 2 * 50 and rows[1].split(",")[2] == "tb3_0"
