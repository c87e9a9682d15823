"""Motion capture from Qualisys: the project's QTM RT stand-in read with qtm-rt, the coordinator's
`qtm` source turning its frames into poses, and the errors a lab meets first."""

import threading

import numpy as np
import pytest

from agent import messages as msg
from agent.errors import ConfigError
from agent.keys import Keys
from agent.transport import ZenohSettings, free_tcp_port, open_session
from coordinator import qtm
from coordinator.injector import Coordinator
from sim.qtm_server import QtmServer


def test_a_qtm_frame_reaches_the_agents_as_poses_in_metres_with_their_heading():
    server = QtmServer(["tb3_0", "tb3_1", "tb3_2"], port=0)
    keys = Keys("qtmtest")
    port = free_tcp_port()
    got, lock, arrived = {}, threading.Lock(), threading.Event()

    def on_pose(sample):
        pose, _ = msg.decode(bytes(sample.payload.to_bytes()), "mocap", dim=2)
        with lock:
            got[keys.robot_id(str(sample.key_expr), "mocap")] = pose
            if len(got) == 2:
                arrived.set()

    try:
        with (
            open_session(ZenohSettings.loopback_router(port)),
            open_session(ZenohSettings.loopback_client(port)) as robots,
            open_session(ZenohSettings.loopback_client(port)) as coordinator_session,
        ):
            sub = robots.declare_subscriber(keys.all_robots("mocap"), on_pose)
            names = ["tb3_2", "tb3_0", "tb3_1"]  # robot i's body: the order is QTM's business
            source = qtm.QtmSource("127.0.0.1", server.port, names, 2)
            coord = Coordinator(coordinator_session, keys, 3, 2, source=source)
            try:
                pos = np.array([[1.25, -2.0], [0.5, 0.75], [np.nan, np.nan]])  # tb3_2 lost
                heading = np.array([0.3, -2.0, np.nan])
                for _ in range(50):  # until the subscription is through
                    server.frame(7, 1_000_000, pos, heading)
                    if arrived.wait(0.1):
                        break
            finally:
                coord.close()
                sub.undeclare()
    finally:
        server.close()
    assert sorted(got) == [1, 2]  # robot 0 tracks tb3_2, which QTM lost this frame: no pose
    assert got[1].header.tick == 7 and got[1].vel is None  # QTM measures no velocity
    np.testing.assert_allclose(got[1].pos, [1.25, -2.0], atol=1e-6)  # float32 mm
    np.testing.assert_allclose(got[2].pos, [0.5, 0.75], atol=1e-6)
    np.testing.assert_allclose(got[1].heading, [np.cos(0.3), np.sin(0.3)], atol=1e-6)
    np.testing.assert_allclose(got[2].heading, [np.cos(-2.0), np.sin(-2.0)], atol=1e-6)


def test_no_qtm_server_is_one_line_naming_where_it_was_looked_for(monkeypatch):
    monkeypatch.setattr(qtm, "CONNECT_TIMEOUT_S", 0.5)
    port = free_tcp_port()  # nothing listens
    with pytest.raises(ConfigError) as err:
        qtm.QtmSource("127.0.0.1", port, ["tb3_0"], 2, lambda *a: None)
    assert str(err.value) == f"mocap: no QTM RT server answers at 127.0.0.1:{port}"


def test_a_body_qtm_does_not_track_is_named_with_the_ones_it_does():
    server = QtmServer(["tb3_0", "tb3_1"], port=0)
    try:
        with pytest.raises(ConfigError) as err:
            qtm.QtmSource("127.0.0.1", server.port, ["tb3_0", "tb3_5"], 2, lambda *a: None)
    finally:
        server.close()
    assert "tracks no body 'tb3_5' (it tracks 'tb3_0', 'tb3_1')" in str(err.value)


def test_the_stand_in_answers_as_qtm_does_for_what_it_does_not_serve():
    import asyncio

    import qtm_rt

    server = QtmServer(["tb3_0"], port=0)

    async def ask():
        conn = await qtm_rt.connect("127.0.0.1", server.port, version="1.25", timeout=2)
        version = await conn.qtm_version()
        with pytest.raises(qtm_rt.QRTCommandException):
            await conn.get_current_frame(components=["3d"])
        conn.disconnect()
        return version

    try:
        assert b"QTM Version" in asyncio.run(ask())
    finally:
        server.close()


def test_the_latency_charges_each_command_to_the_newest_frame_before_it():
    from sim.server import LATENCY_WARMUP_S, answer_latency_ms

    sent = 100.0 + 0.05 * np.arange(100)  # a control tick's frame every 50 ms
    stamped = np.concatenate([[100.001], sent[50:] + 0.004, [sent[80] + 0.049]])
    arrived = stamped + 0.002
    got = answer_latency_ms(sent, stamped, arrived)
    assert got["mocap_to_cmd_vel_count"] == 51  # the first, inside the warm-up, left out
    assert sent[50] - sent[0] >= LATENCY_WARMUP_S
    assert got["mocap_to_cmd_vel_ms_p50"] == pytest.approx(4.0)
    assert got["mocap_to_cmd_vel_ms_max"] == pytest.approx(49.0)  # late: still the frame before
    assert got["mocap_to_robot_ms_p50"] == pytest.approx(6.0)
    assert answer_latency_ms(sent, np.zeros(0), np.zeros(0)) == {}
