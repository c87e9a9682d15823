"""ROS 2 over Zenoh: cmd_vel bytes, keys, attachment and liveliness tokens as rmw_zenoh and
zenoh-bridge-ros2dds expect them; a plain Zenoh subscriber reads what an agent publishes."""

import threading
import time

import pytest

from agent import ros2
from agent.errors import ConfigError
from agent.transport import ZenohSettings, free_tcp_port, open_session

# The worked examples of CDR (little-endian, 4-byte encapsulation header), written out by hand
# from the layout (Twist = 6 float64; TwistStamped = Header{int32 sec, uint32 nanosec, string
# frame_id with its NUL, padding to 8} then Twist).
ZEROS_32 = "00" * 32
TWIST = "00010000" + "9a9999999999b93f" + ZEROS_32 + "000000000000e03f"
STAMPED_EMPTY = (
    "00010000"
    + "00000000"
    + "00000000"
    + "01000000"
    + "00000000"  # sec, nsec, len 1, "\0"+pad
    + "9a9999999999b93f"
    + ZEROS_32
    + "000000000000e03f"
)
STAMPED_BASE_LINK = (
    "00010000"
    + "00f15365"
    + "0065cd1d"
    + "0a000000"
    + "626173655f6c696e6b00"
    + "0000"
    + "9a9999999999b93f"
    + ZEROS_32
    + "000000000000e03f"
)
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
STAMPED_HASH = "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"


@pytest.mark.parametrize(
    ("config", "stamp_ns", "expected"),
    [
        (ros2.Ros2Config(distro="humble"), 0, TWIST),
        (ros2.Ros2Config(distro="jazzy", stamped=False), 0, TWIST),
        (ros2.Ros2Config(distro="jazzy"), 0, STAMPED_EMPTY),
        (
            ros2.Ros2Config(distro="jazzy", frame_id="base_link"),
            1_700_000_000_500_000_000,
            STAMPED_BASE_LINK,
        ),
    ],
)
def test_cmd_vel_bytes_are_the_worked_examples(config, stamp_ns, expected):
    cmd = ros2.CmdVel(config)
    payload = cmd.encode(0.1, 0.5, stamp_ns)
    assert payload.hex() == expected
    v, w, stamp = cmd.decode(payload)
    assert (v, w) == (0.1, 0.5) and stamp == (stamp_ns if config.is_stamped else None)


def test_keys_follow_rmw_zenoh_and_the_bridge():
    jazzy = ros2.Ros2Config(distro="jazzy", domain_id=7)
    assert ros2.cmd_vel_key(jazzy, ros2.CmdVel(jazzy), 3) == (
        f"7/tb3_3/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{STAMPED_HASH}"
    )
    iron = ros2.Ros2Config(distro="iron")
    assert ros2.cmd_vel_key(iron, ros2.CmdVel(iron), 0).endswith(f"Twist_/{TWIST_HASH}")
    humble = ros2.Ros2Config(distro="humble", namespace="robots/tb3_{id}")
    assert ros2.cmd_vel_key(humble, ros2.CmdVel(humble), 12) == (
        "0/robots/tb3_12/cmd_vel/geometry_msgs::msg::dds_::Twist_/TypeHashNotSupported"
    )
    bridge = ros2.Ros2Config(keys="bridge")
    assert ros2.cmd_vel_key(bridge, ros2.CmdVel(bridge), 3) == "tb3_3/cmd_vel"
    bare = ros2.Ros2Config(keys="bridge", namespace="")
    assert ros2.cmd_vel_key(bare, ros2.CmdVel(bare), 3) == "cmd_vel"


def test_the_attachment_is_rmw_zenoh_s_33_bytes():
    gid = bytes(range(16))
    data = ros2.attachment(5, 1_700_000_000_000_000_000, gid)
    assert len(data) == 33 and data[16] == 16 and data[17:] == gid
    assert data[:8] == (5).to_bytes(8, "little")
    assert ros2.parse_attachment(data) == (5, 1_700_000_000_000_000_000, gid)
    with pytest.raises(ValueError, match="32 bytes"):
        ros2.parse_attachment(data[:-1])


def test_a_payload_of_another_type_is_refused():
    jazzy = ros2.CmdVel(ros2.Ros2Config(distro="jazzy"))
    with pytest.raises(ValueError, match="not a geometry_msgs/msg/TwistStamped"):
        jazzy.decode(bytes.fromhex("0001000001"))


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ({"distro": "rolling"}, "ros2.distro: 'rolling'"),
        ({"keys": "dds"}, "ros2.keys: 'dds'"),
        ({"domain_id": 300}, "ros2.domain_id: 300"),
        ({"domain_id": "0"}, "ros2.domain_id: '0'"),
        ({"namespace": "tb3_{robot}"}, "ros2.namespace: 'tb3_{robot}'"),
        ({"namespace": "3tb_{id}"}, "ros2.namespace: '3tb_0' is not a ROS namespace"),
        ({"stamped": "yes"}, "ros2.stamped: 'yes'"),
        ({"qos": "best_effort"}, "ros2.qos: not a setting"),
    ],
)
def test_bad_ros2_settings_name_the_field(table, needle):
    with pytest.raises(ConfigError) as err:
        ros2.Ros2Config.from_table(table)
    assert needle in str(err.value)


def test_a_plain_zenoh_subscriber_reads_an_agent_s_cmd_vel_with_rosbags():
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    config = ros2.Ros2Config(distro="jazzy", namespace="tb3_{id}")
    port = free_tcp_port()
    got, arrived = [], threading.Event()

    def on_sample(sample):
        att = sample.attachment
        got.append(
            (
                str(sample.key_expr),
                bytes(sample.payload.to_bytes()),
                None if att is None else bytes(att.to_bytes()),
            )
        )
        arrived.set()

    with (
        open_session(ZenohSettings.loopback_router(port)),
        open_session(ZenohSettings.loopback_client(port)) as rx,
        open_session(ZenohSettings.loopback_client(port)) as tx,
    ):
        sub = rx.declare_subscriber("0/tb3_3/cmd_vel/**", on_sample)
        pub = ros2.CmdVelPublisher(tx, config, 3)
        zid = str(tx.info.zid())
        for _ in range(50):  # the subscription takes a moment to reach the router
            pub.publish(0.12, -0.4, 2_500_000_000)
            if arrived.wait(0.1):
                break
        tokens = [str(r.ok.key_expr) for r in rx.liveliness().get("@ros2_lv/0/**", timeout=2.0)]
        arrived.clear()
        n_before = len(got)
        pub.close(2_550_000_000)
        assert arrived.wait(2.0)
        # the router forgets undeclared tokens asynchronously: ask until they are gone (bounded)
        deadline = time.monotonic() + 3.0
        while True:
            after = [r for r in rx.liveliness().get("@ros2_lv/0/**", timeout=1.0) if r.ok]
            if not after or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        sub.undeclare()
    key, payload, att = got[0]
    assert key == f"0/tb3_3/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{STAMPED_HASH}"
    msg = store.deserialize_cdr(payload, "geometry_msgs/msg/TwistStamped")
    assert (msg.twist.linear.x, msg.twist.angular.z) == (0.12, -0.4)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 500_000_000)
    seq, stamp, gid = ros2.parse_attachment(att)
    assert seq == 1 and stamp == 2_500_000_000 and len(gid) == 16
    assert {t.split("/")[2] for t in tokens} == {zid}  # both tokens name the publisher's session
    assert sorted(t.split("/", 3)[3] for t in tokens) == [
        "0/0/NN/%/%tb3_3/zenswarm_agent_3",
        "0/1/MP/%/%tb3_3/zenswarm_agent_3/%tb3_3%cmd_vel/geometry_msgs::msg::dds_::"
        f"TwistStamped_/{STAMPED_HASH}/::,:,:,:,,",
    ]
    last = store.deserialize_cdr(got[-1][1], "geometry_msgs/msg/TwistStamped")
    assert len(got) > n_before and (last.twist.linear.x, last.twist.angular.z) == (0.0, 0.0)
    assert not after  # the tokens went with the publisher


def test_the_simulated_robot_drops_what_its_host_node_would_not_take():
    from agent import messages as msg
    from sim.ros2_robots import Ros2Robots

    class Attachment:
        def __init__(self, data):
            self.data = data

        def to_bytes(self):
            return self.data

    class NoSession:
        def declare_subscriber(self, key, handler):
            return None

    filed = []
    robots = Ros2Robots(NoSession(), ros2.Ros2Config(), 2, 0.05, filed.append, sim_time=True)
    cmd = robots.cmd
    good = cmd.encode(0.1, -0.2, 150_000_000)  # stamped at 0.15 s: tick 3
    att = Attachment(ros2.attachment(1, 150_000_000, bytes(16)))
    record = robots.take(1, good, att)
    got, _ = msg.decode(record, "cmd", sender=1, dim=2)
    assert got.header.tick == 3 and list(got.accel) == [0.1, -0.2]
    assert robots.take(1, good, None) is None  # rmw_zenoh drops a sample without attachment
    assert robots.take(1, b"\x00\x01\x00\x00junk", att) is None
    assert robots.take(1, good, Attachment(b"short")) is None
    assert robots.dropped == {"not_cmd_vel": 1, "no_attachment": 2, "no_stamp": 0}
