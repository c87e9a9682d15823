"""MAVLink 2 to PX4 / ArduPilot (agent.mavlink) against the vehicle emulator (sim.vehicle), over
UDP on loopback: engaging by each autopilot's rules, refusals said in one line, signing, the
offboard-loss failsafe, and the swarm file's [mavlink] table."""

import threading
import time

import numpy as np
import pytest

from agent import mavlink as ml
from agent.errors import ConfigError
from agent.transport import free_tcp_port
from sim.vehicle import Fleet

KEY = bytes(range(32))


class Running:
    """A fleet served and flown on a thread, stopped (and its sockets closed) by `close`."""

    def __init__(self, n=1, kind="px4", key=None, failsafe="hold"):
        self.ports = [free_tcp_port() for _ in range(n)]
        start = np.array([[2.0 * i, 0.0, 0.0] for i in range(n)])
        urls = [f"udpin:127.0.0.1:{p}" for p in self.ports]
        self.fleet = Fleet(urls, kind, start=start, key=key, failsafe=failsafe)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            self.fleet.step(self.fleet.now() + 0.05)

    def config(self, robot=0, **over):
        return ml.MavlinkConfig(url=f"udpout:127.0.0.1:{self.ports[robot]}", **over)

    def close(self):
        self.stop.set()
        self.thread.join(5)
        self.fleet.close()


@pytest.fixture
def running():
    made = []

    def make(*args, **kw):
        made.append(Running(*args, **kw))
        return made[-1]

    yield make
    for r in made:
        r.close()


class Vision:
    """The agent's 30 Hz mocap forwarding, from the emulator's truth, on a thread."""

    def __init__(self, autopilot, fleet, robot=0):
        self.stop = threading.Event()

        def run():
            while not self.stop.wait(1 / 30):
                autopilot.vision(fleet.body.pos[robot].copy(), 0.0)

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def close(self):
        self.stop.set()
        self.thread.join(2)


def _wait(cond, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_a_px4_is_engaged_by_its_rules_and_flies_the_setpoints(running):
    r = running(kind="px4")
    ap = ml.Autopilot(r.config(), 0)
    try:
        ap.wait_heartbeat()
        assert ap.mode == "POSCTL" and not ap.armed
        with pytest.raises(
            ml.AutopilotError, match="refused MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_DENIED"
        ):
            ap.command(ml.mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)  # no vision estimate yet
        vision = Vision(ap, r.fleet)
        with pytest.raises(ml.AutopilotError, match="TEMPORARILY_REJECTED"):
            ap.set_mode("OFFBOARD")  # no setpoints streamed yet
        ap.engage(np.array([0.0, 0.0, 1.0]))
        vehicle = r.fleet.autopilots[0]
        assert vehicle.mode == "OFFBOARD" and vehicle.armed
        for _ in range(60):  # 3 s of setpoints: climb to 1 m and hold
            ap.setpoint(np.array([0.0, 0.5, 1.0]), np.zeros(3), np.zeros(3))
            time.sleep(0.05)
        np.testing.assert_allclose(r.fleet.body.pos[0], [0.0, 0.5, 1.0], atol=0.08)
        assert _wait(lambda: (ap.drain(), ap.armed)[1], 2.0)  # its heartbeat says armed
        assert ap.mode == "OFFBOARD"
        vision.close()
    finally:
        ap.close()


def _count_for(ap, kind: str, seconds: float) -> int:
    """How many `kind` messages the agent's link receives in the next `seconds`."""
    n, until = 0, time.monotonic() + seconds
    while ap._recv(until, {kind}) is not None:
        n += 1
    return n


@pytest.mark.parametrize(("kind", "hz"), [("px4", 2.0), ("ardupilot", 5.0), ("px4", 0.0)])
def test_the_agent_asks_its_autopilot_to_stream_position_and_attitude_at_telemetry_hz(
    running, kind, hz
):
    r = running(kind=kind)
    ap = ml.Autopilot(r.config(autopilot=kind, telemetry_hz=hz, origin=[47.0, 8.0, 400.0]), 0)
    try:
        ap.wait_heartbeat()
        assert _count_for(ap, "LOCAL_POSITION_NED", 1.0) >= 15  # the emulator's own 30 Hz
        vision = Vision(ap, r.fleet)
        ap.engage(np.array([0.0, 0.0, 1.0]))
        expect = 1.0 / hz if hz else 1.0 / 30.0  # 0: the autopilot's own rate, not asked
        np.testing.assert_allclose(r.fleet.stream_dt[0], [expect, expect])
        if hz:
            assert ("MAV_CMD_SET_MESSAGE_INTERVAL", "MAV_RESULT_ACCEPTED") in r.fleet.autopilots[
                0
            ].commands
        _count_for(ap, "ATTITUDE", 0.3)  # what was sent before the new rate
        got = _count_for(ap, "ATTITUDE", 2.0)
        assert abs(got - 2.0 * hz) <= 2 if hz else got >= 30
        vision.close()
    finally:
        ap.close()


def test_a_px4_whose_setpoints_stop_holds_within_its_offboard_loss_timeout(running):
    r = running(kind="px4", failsafe="land")
    ap = ml.Autopilot(r.config(), 0)
    vision = Vision(ap, r.fleet)
    try:
        ap.wait_heartbeat()
        ap.engage(np.array([0.0, 0.0, 1.0]))
        for _ in range(20):
            ap.setpoint(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3))
            time.sleep(0.05)
        vehicle = r.fleet.autopilots[0]
        assert _wait(lambda: vehicle.failsafes, 3.0)
        at, before, after = vehicle.failsafes[0]
        assert (before, after) == ("OFFBOARD", "LAND")
        # from the last setpoint it took: COM_OF_LOSS_T, within 0.2 s
        assert 1.0 <= at - vehicle.last_setpoint <= 1.0 + 0.2
    finally:
        vision.close()
        ap.close()


ORIGIN = (47.397742, 8.545594, 488.0)  # [°, °, m]


def test_an_ardupilot_gets_its_ekf_origin_then_guided_armed_and_taken_off(running):
    r = running(kind="ardupilot")
    ap = ml.Autopilot(r.config(autopilot="ardupilot", takeoff_m=0.8, origin=ORIGIN), 0)
    try:
        ap.wait_heartbeat()
        with pytest.raises(ml.AutopilotError, match="DENIED"):
            ap.command(ml.mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)  # not in GUIDED
        ap.engage(np.zeros(3))
        assert r.fleet.autopilots[0].origin == ml.origin_fields(ORIGIN)
        assert _wait(lambda: abs(r.fleet.body.pos[0, 2] - 0.8) < 0.05, 6.0)
        assert r.fleet.autopilots[0].mode == "GUIDED"
        # an autopilot takes the first origin only, and reports the one it has
        other = ml.Autopilot(r.config(autopilot="ardupilot", origin=[0.0, 0.0, 0.0]), 0)
        try:
            assert other.set_origin() == pytest.approx(ORIGIN, abs=1e-6)
        finally:
            other.close()
    finally:
        ap.close()


def test_an_ardupilot_without_an_origin_refuses_guided_and_the_error_names_the_setting(running):
    r = running(kind="ardupilot")
    ap = ml.Autopilot(r.config(autopilot="ardupilot"), 0)
    try:
        ap.wait_heartbeat()
        with pytest.raises(
            ml.AutopilotError, match=r"refused MAV_CMD_DO_SET_MODE.*mavlink\.origin"
        ):
            ap.engage(np.zeros(3))
        assert not r.fleet.autopilots[0].armed
    finally:
        ap.close()


@pytest.mark.parametrize("message", ml.VISION_MESSAGES)
def test_the_mocap_pose_reaches_the_autopilot_in_ned_as_either_message(running, message):
    r = running(kind="px4")
    ap = ml.Autopilot(r.config(vision_message=message), 0)
    try:
        ap.wait_heartbeat()
        ap.vision(np.array([1.0, 2.0, 3.0]), yaw=0.3)  # east, north, up; yaw from east
        vehicle = r.fleet.autopilots[0]
        assert _wait(lambda: vehicle.vision_pose is not None, 2.0)
        expected = [2.0, 1.0, -3.0, np.pi / 2 - 0.3]  # NED, yaw from north
        np.testing.assert_allclose(vehicle.vision_pose, expected, atol=1e-6)
    finally:
        ap.close()


def test_an_agent_told_px4_refuses_an_ardupilot_in_one_line(running):
    r = running(kind="ardupilot")
    ap = ml.Autopilot(r.config(autopilot="px4"), 0)
    try:
        with pytest.raises(ml.AutopilotError, match="says it is MAV_AUTOPILOT_ARDUPILOTMEGA"):
            ap.wait_heartbeat()
    finally:
        ap.close()


def test_an_autopilot_that_never_answers_is_one_line_after_the_timeout():
    port = free_tcp_port()
    ap = ml.Autopilot(ml.MavlinkConfig(url=f"udpout:127.0.0.1:{port}", timeout_s=0.5), 0)
    try:
        t0 = time.monotonic()
        with pytest.raises(ml.AutopilotError, match="no heartbeat from robot 0's autopilot"):
            ap.wait_heartbeat()
        assert time.monotonic() - t0 < 2.0
    finally:
        ap.close()


def test_signed_swarms_refuse_and_count_unsigned_and_wrongly_signed_commands(running):
    r = running(kind="px4", key=KEY)
    good = ml.Autopilot(r.config(key=KEY), 0)
    rogue = ml.Autopilot(r.config(key=bytes(32), timeout_s=0.5), 0)
    plain = ml.Autopilot(r.config(timeout_s=0.5), 0)
    try:
        good.wait_heartbeat()
        for intruder in (rogue, plain):  # their frames never reach the autopilot's logic
            for _ in range(3):
                intruder.vision(np.zeros(3), 0.0)
            with pytest.raises(ml.AutopilotError, match="did not acknowledge"):
                intruder.command(ml.mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        vehicle = r.fleet.autopilots[0]
        assert not vehicle.armed and vehicle.commands == [] and vehicle.vision_count == 0
        assert vehicle.refused.as_dict() == {"unsigned": 4, "bad_signature": 4}
        # the rogue's frames carried later timestamps than the key holder's next one: being
        # refused, they do not make it "old" (pymavlink alone would refuse it)
        good.command(ml.mav.MAV_CMD_SET_MESSAGE_INTERVAL, ml.mav.MAVLINK_MSG_ID_ATTITUDE, 1e6)
        assert vehicle.refused.as_dict() == {"unsigned": 4, "bad_signature": 4}
        # one with another key cannot read the vehicle either: its heartbeats are refused there
        assert _wait(lambda: (rogue.drain(), rogue.refused.bad_signature)[1] > 0, 3.0)
        vision = Vision(good, r.fleet)
        good.engage(np.array([0.0, 0.0, 1.0]))  # the key holder flies it
        assert vehicle.armed and vehicle.mode == "OFFBOARD"
        vision.close()
    finally:
        for ap in (good, rogue, plain):
            ap.close()


def test_world_vectors_map_to_ned_and_back():
    v = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(ml.to_ned(v), [[2.0, 1.0, -3.0]])
    np.testing.assert_array_equal(ml.from_ned(ml.to_ned(v)), v)
    assert ml.yaw_to_ned(0.0) == pytest.approx(np.pi / 2)  # facing east
    assert ml.yaw_to_ned(np.pi / 2) == pytest.approx(0.0)  # facing north


def test_the_connection_string_template_names_each_robot_s_autopilot():
    cfg = ml.MavlinkConfig(url="udpout:127.0.0.1:{14540+id}")
    assert cfg.url_for(3) == "udpout:127.0.0.1:14543"
    assert ml.MavlinkConfig(url="/dev/ttyACM{id}").url_for(2) == "/dev/ttyACM2"


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ({"url": "udpout:127.0.0.1:{port}"}, "mavlink.url: .* only {id} and {N\\+id}"),
        ({"url": "http://127.0.0.1:80"}, "mavlink.url: .* not a pymavlink connection string"),
        ({"autopilot": "inav"}, "mavlink.autopilot: 'inav' \\(choose from px4, ardupilot\\)"),
        ({"vision_message": "pose"}, "mavlink.vision_message: 'pose' \\(choose from"),
        ({"origin": [91.0, 0.0, 0.0]}, "mavlink.origin: \\[91.0, 0.0, 0.0\\] must be"),
        ({"origin": [47.0, 8.0]}, "mavlink.origin: \\[47.0, 8.0\\] must be"),
        ({"setpoint": "attitude"}, "mavlink.setpoint"),
        ({"on_stop": "crash"}, "mavlink.on_stop"),
        ({"vision_hz": 0}, "mavlink.vision_hz: 0 must be a number > 0"),
        ({"telemetry_hz": -1}, "mavlink.telemetry_hz: -1 must be a number >= 0"),
        ({"baud": 57600}, "mavlink.baud: not a MAVLink setting"),
        ({"signing_key_file": "/nonexistent/key"}, "mavlink.signing_key_file: '/nonexistent/key'"),
    ],
)
def test_a_bad_mavlink_table_is_one_line_naming_the_field(table, needle):
    with pytest.raises(ConfigError, match=needle):
        ml.MavlinkConfig.from_table(table)


def test_a_signing_key_file_holds_32_bytes_or_64_hex_digits(tmp_path):
    raw, text, short = tmp_path / "raw", tmp_path / "hex", tmp_path / "short"
    raw.write_bytes(KEY)
    text.write_text(KEY.hex() + "\n")
    short.write_bytes(b"abc")
    assert ml.read_key(raw) == KEY and ml.read_key(text) == KEY
    with pytest.raises(ConfigError, match="holds 3 bytes; a key is 32 bytes"):
        ml.read_key(short)


def test_zenswarm_vehicle_answers_an_agent_and_stops_on_sigterm(tmp_path):
    """The emulator as its own process (stopped by its PID, also when the test fails)."""
    import signal
    import subprocess
    import sys

    from agent.transport import free_udp_ports

    base = free_udp_ports(2)
    swarm = tmp_path / "drones.toml"
    swarm.write_text(
        "schema = 1\n[swarm]\nrobots = 2\ngroups = 2\n"
        '[robot]\nmodel = "quadrotor"\nbackend = "mavlink"\n'
        f'[mavlink]\nurl = "udpout:127.0.0.1:{{{base}+id}}"\nautopilot = "ardupilot"\n'
        "origin = [47.397742, 8.545594, 488.0]\n"
    )
    cmd = [sys.executable, "-m", "deploy.cli", "vehicle", "--config", str(swarm), "--robots", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ap = ml.Autopilot(
            ml.MavlinkConfig(
                url=f"udpout:127.0.0.1:{{{base}+id}}", autopilot="ardupilot", origin=ORIGIN
            ),
            1,
        )
        try:
            ap.wait_heartbeat()  # robot 1's autopilot, system 2, on base + 1
            assert ap.mode == "STABILIZE" and not ap.armed
            ap.engage(np.zeros(3))
            assert _wait(lambda: (ap.drain(), ap.armed)[1], 3.0)
        finally:
            ap.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert "1/1 armed" in out and "'GUIDED': 1" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_a_drive_whose_vehicle_failsafes_says_so_once_and_goes_on(running, capsys):
    from agent.mavlink_drive import MavlinkDrive

    r = running(kind="px4")
    drive = MavlinkDrive(
        r.config(), 0, dt_s=0.05, a_max=1.0, altitude_m=1.0, reanchor_m=1.0, sim_time=False
    )
    vision = Vision(drive.autopilot, r.fleet)
    try:
        drive.observe(np.array([0.0, 0.0, 0.0]), None)  # engages
        for tick in range(5):
            drive.command(tick, np.zeros(3))
            time.sleep(0.05)
        assert capsys.readouterr().err == ""
        time.sleep(1.4)  # past COM_OF_LOSS_T: the vehicle holds
        assert _wait(lambda: (drive.autopilot.drain(), drive.autopilot.mode)[1] == "HOLD", 3.0)
        for tick in range(5, 8):
            drive.command(tick, np.zeros(3))
        err = capsys.readouterr().err
        assert err.count("robot 0's autopilot left OFFBOARD for HOLD") == 1
    finally:
        vision.close()
        drive.close(8)
