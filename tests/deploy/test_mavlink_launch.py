"""Quadrotors driven over MAVLink 2: each agent engages its drone's autopilot and streams
setpoints; the sim server's drones answer as PX4 or ArduPilot (slow: `make test` runs them)."""

import threading
from dataclasses import replace

import numpy as np
import pytest

from agent import policy as policy_mod
from agent.errors import ConfigError
from agent.transport import free_udp_ports
from deploy.launch import launch
from sim.metrics import evaluate
from sim.scenario import Scenario
from sim.spec import RunSpec

from .helpers import deviation_from_in_process, kill_one_agent

KEY = bytes(range(1, 33))


def drone_spec(robots, groups, ticks, dim=2, clock="lockstep", **mavlink) -> RunSpec:
    sc = Scenario(
        robots, groups, dim=dim, dynamics="quadrotor", d_same_m=3.0, d_diff_m=5.0, radius_m=6.0
    )
    if clock == "realtime":
        sc = replace(sc, dt_s=1 / 20)
    table = {"url": f"udpout:127.0.0.1:{{{free_udp_ports(robots)}+id}}", **mavlink}
    pol = str(policy_mod.shipped_path(dim))
    return RunSpec(sc, ticks, pol, seed=3, backend="mavlink", mavlink=table, clock=clock)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("dim", "mavlink"),
    [
        (2, {}),  # PX4, position + velocity + acceleration setpoints, fixed height
        (3, {"autopilot": "ardupilot"}),  # ArduPilot Copter, varying height
    ],
)
def test_a_lockstep_drone_run_over_mavlink_reproduces_the_in_process_rollout(
    tmp_path, dim, mavlink
):
    spec = drone_spec(10, 2, 200, dim=dim, **mavlink)
    res = launch(spec, tmp_path / "run", progress=False)
    traj = np.load(tmp_path / "run" / "trajectory.npz")["trajectory"]
    runtime = res["runtime"]
    assert traj.shape == (spec.ticks + 1, 10, dim) and runtime["missed_commands"] == 0
    fly = "OFFBOARD" if dim == 2 else "GUIDED"
    assert runtime["mavlink_modes"] == [fly] * 10 and runtime["mavlink_failsafes"] == []
    assert deviation_from_in_process(spec, traj) < 1e-6


@pytest.mark.slow
def test_drones_segregate_in_realtime_over_mavlink_and_a_killed_agent_s_drone_holds(tmp_path):
    """Realtime at 20 Hz: the swarm segregates; SIGKILL one agent once it has (30 s): its
    autopilot sees the setpoints stop and holds within COM_OF_LOSS_T + 0.2 s where it is, and
    the others fly on."""
    spec = drone_spec(10, 2, 900, clock="realtime")
    killed: dict = {}

    on_poll = kill_one_agent(killed, 10, 30.0)
    res = launch(spec, tmp_path / "run", progress=False, on_poll=on_poll)
    runtime = res["runtime"]
    assert "at" in killed
    robot = int(np.argmin(runtime["last_command_tick"]))  # the one whose setpoints stopped
    (failsafe,) = runtime["mavlink_failsafes"]
    assert failsafe[0] == robot and failsafe[2:] == ["OFFBOARD", "HOLD"]
    # its last setpoint's tick and the failsafe's time, on the vehicle's clock
    held_after_s = failsafe[1] - runtime["mavlink_last_setpoint_s"][robot]
    assert 1.0 <= held_after_s <= 1.2
    others = [r for r in range(10) if r != robot]
    assert min(runtime["last_command_tick"][r] for r in others) >= spec.ticks - 2
    # segregated when its agent died (after that the others no longer hear it, and the held
    # drone drops out of its group's shape)
    traj = np.load(tmp_path / "run" / "trajectory.npz")["trajectory"]
    last = runtime["last_command_tick"][robot]
    assert evaluate(traj[last][None], spec.scenario)["success"][0]


def _rogue_sender(port: int, key: bytes | None, sent: list, stop: threading.Event):
    """Every 0.2 s, an order to land robot 0, as a companion computer would send it."""
    from agent import mavlink as ml

    conn = ml.connect(f"udpout:127.0.0.1:{port}", 1, ml.COMPANION_COMPONENT, key)
    try:
        while not stop.wait(0.2):
            conn.mav.command_long_send(1, 1, ml.mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
            sent.append(key)
    finally:
        conn.close()


@pytest.mark.slow
def test_a_signed_swarm_flies_and_refuses_what_a_rogue_sender_orders(tmp_path):
    key_file = tmp_path / "mavlink.key"
    key_file.write_bytes(KEY)
    spec = drone_spec(6, 2, 200, signing_key_file=str(key_file))
    port = int(spec.mavlink["url"].split("{")[1].split("+")[0])
    sent: list = []
    stop = threading.Event()
    threads = [
        threading.Thread(target=_rogue_sender, args=(port, k, sent, stop), daemon=True)
        for k in (bytes(32), None)  # another key, and none
    ]
    for t in threads:
        t.start()
    try:
        res = launch(spec, tmp_path / "run", progress=False)
    finally:
        stop.set()
        for t in threads:
            t.join(2)
    runtime = res["runtime"]
    traj = np.load(tmp_path / "run" / "trajectory.npz")["trajectory"]
    assert runtime["mavlink_modes"][0] == "OFFBOARD"  # never landed
    refused = runtime["mavlink_refused"]
    assert refused["bad_signature"] >= 5 and refused["unsigned"] >= 5
    assert deviation_from_in_process(spec, traj) < 1e-6  # the swarm flew as if alone


def test_a_simulated_run_refuses_autopilots_off_this_host_before_starting(tmp_path):
    for url, needle in (
        ("udpout:10.1.2.3:{14540+id}", "listen on this host"),
        ("tcp:127.0.0.1:{5760+id}", "answer UDP"),
    ):
        spec = drone_spec(4, 2, 10, url=url)
        with pytest.raises(ConfigError, match=needle):
            launch(spec, tmp_path / "run", progress=False)
        assert not (tmp_path / "run").exists()  # nothing written, nothing started
