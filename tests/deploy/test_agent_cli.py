"""`zenswarm agent`: one robot's agent as its own process against a given Zenoh endpoint, as on a
robot's computer; it commands, and on SIGTERM sends a stop command and exits cleanly."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agent import messages as m
from agent.keys import Keys
from agent.transport import ZenohSettings, free_tcp_port, open_session

pytestmark = pytest.mark.slow

SWARM = """schema = 1
[swarm]
name = "onboard"
robots = 4
groups = 2
[clock]
ticks = 1000
wait_s = 2.0
"""


@pytest.mark.parametrize("rt_priority", [0, 5])
def test_a_standalone_agent_commands_and_stops_cleanly(tmp_path, rt_priority):
    """On the normal scheduler, and on SCHED_FIFO as its swarm file asks (where allowed)."""
    from tests.deploy.test_priority import fifo_allowed

    if rt_priority and not fifo_allowed():
        pytest.skip("no right to SCHED_FIFO here")
    config = tmp_path / "swarm.toml"
    config.write_text(SWARM + f"rt_priority = {rt_priority}\n")
    port, keys = free_tcp_port(), Keys("onboard")
    cmds: list[m.Cmd] = []

    def on_cmd(sample):
        cmd, _ = m.decode(bytes(sample.payload.to_bytes()), "cmd", sender=1, dim=2)
        cmds.append(cmd)

    with (
        open_session(ZenohSettings.loopback_router(port)),
        open_session(ZenohSettings.loopback_client(port)) as world,
    ):
        world.declare_subscriber(keys.robot("cmd", 1), on_cmd)
        alive = world.liveliness().declare_subscriber(f"{keys.prefix}/alive/*", history=True)
        mocap = world.declare_publisher(keys.robot("mocap", 1))
        rx = world.declare_publisher(keys.robot("rx", 1))
        argv = [sys.executable, "-m", "deploy.cli", "agent", "--config", str(config), "--id", "1"]
        proc = subprocess.Popen(
            [*argv, "--connect", f"tcp/127.0.0.1:{port}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            deadline = time.monotonic() + 60
            token = None
            while token is None and time.monotonic() < deadline and proc.poll() is None:
                token = alive.try_recv()
                time.sleep(0.05)
            assert token is not None and str(token.key_expr).endswith("alive/1")
            want = (os.SCHED_FIFO, rt_priority) if rt_priority else (os.SCHED_OTHER, 0)
            got = (os.sched_getscheduler(proc.pid), os.sched_getparam(proc.pid).sched_priority)
            assert got == want
            time.sleep(0.3)  # its subscriptions reach the router
            for t in range(3):
                h = m.Header(m.COORDINATOR, t, time.monotonic(), t + 1)
                pose = m.Mocap(h, np.array([1.0 + 0.001 * t, 0.0]), np.array([0.02, 0.0]))
                mocap.put(m.encode(pose))
                rx.put(m.encode(m.Rx(m.Header(m.RADIO, t, time.monotonic(), t + 1), ())))
                until = time.monotonic() + 5
                while len(cmds) <= t and time.monotonic() < until:
                    time.sleep(0.01)
            assert [c.header.tick for c in cmds] == [0, 1, 2]
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=20) == 0
            stop = cmds[-1]
            # The stop command first: the braking that stops 0.02 m/s within a tick of 0.05 s.
            assert stop.header.tick == 3
            np.testing.assert_allclose(stop.accel, [-0.4, 0.0])
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)


def test_a_standalone_agent_refuses_no_endpoint_and_a_foreign_id(tmp_path):
    config = tmp_path / "swarm.toml"
    config.write_text(SWARM)
    base = [sys.executable, "-m", "deploy.cli", "agent", "--config", str(config)]
    out = subprocess.run([*base, "--id", "1"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "give --zenoh-config, --connect or --listen" in out.stderr
    out = subprocess.run(
        [*base, "--id", "9", "--connect", "tcp/127.0.0.1:1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "id: 9 is not a robot of this swarm (0..3)" in out.stderr
