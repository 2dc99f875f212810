"""ROS 2 sensor_msgs/JointState the way rmw_zenoh publishes it, checked against the rosbags library
(an independent CDR serializer and REP-2011 type hashes) and over a real Zenoh session."""
import time

import numpy as np
import pytest

from teleop.bus import BusConfig
from teleop.bus import free_port
from teleop.ros2 import JOINT_STATE_HASH, Ros2JointStatePublisher, joint_state_cdr, topic_key

rosbags = pytest.importorskip("rosbags.typesys", reason="rosbags (the test oracle) is not installed")


@pytest.fixture(scope="module")
def typestore():
    return rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)


def test_type_hash_is_the_ros2_one(typestore):
    assert typestore.hash_rihs01("sensor_msgs/msg/JointState") == JOINT_STATE_HASH


@pytest.mark.parametrize("n", [0, 1, 3, 16])
def test_cdr_matches_an_independent_serializer(typestore, n):
    rng = np.random.default_rng(n)
    names = [f"joint_{'x' * int(k)}{i}" for i, k in enumerate(rng.integers(0, 7, n))]  # odd lengths: padding
    pos, vel = rng.normal(size=n), rng.normal(size=n)
    T = typestore.types
    msg = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1_700_000_000, nanosec=123_456_789),
                                        frame_id="palm_link"),
        name=names, position=pos, velocity=vel, effort=np.array([], dtype=float))
    ref = bytes(typestore.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    ours = joint_state_cdr(names, pos, 1_700_000_000_123_456_789, vel, None, "palm_link")
    assert ours == ref


def test_published_over_zenoh_with_rmw_zenoh_key_attachment_and_tokens(typestore):
    from zenoh.ext import Int64, z_deserialize

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = BusConfig(listen=[endpoint]).open()
    b = BusConfig(connect=[endpoint]).open()
    try:
        got = []
        sub = b.declare_subscriber("0/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes(),
                                                                 s.attachment.to_bytes() if s.attachment else None)))
        pub = Ros2JointStatePublisher(a, "/hand/joint_command", domain=0, node="teleop_test")
        deadline = time.monotonic() + 10  # the subscription reaches the publisher's session
        while not pub.pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
        names = ["j0", "j1", "j2"]
        for k in range(3):
            pub.publish(names, [0.1 * k, 0.2, -0.3], stamp_ns=10**18 + k)
        deadline = time.monotonic() + 3
        while len(got) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert len(got) == 3
        key, payload, att = got[-1]
        assert key == topic_key("/hand/joint_command") == \
            f"0/hand/joint_command/sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}"
        m = typestore.deserialize_cdr(payload, "sensor_msgs/msg/JointState")
        assert m.name == names and np.allclose(m.position, [0.2, 0.2, -0.3])
        assert m.header.stamp.sec == 1_000_000_000 and m.header.stamp.nanosec == 2
        k1, seq, k2, ts, k3, gid = z_deserialize(tuple[str, Int64, str, Int64, str, bytes],
                                                 __import__("zenoh").ZBytes(att))
        assert (k1, k2, k3) == ("sequence_number", "source_timestamp", "source_gid")
        assert seq == 3 and abs(ts - time.time_ns()) < 5e9 and len(gid) == 16
        tokens = {str(r.ok.key_expr) for r in b.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok is not None}
        zid = str(a.info.zid())
        assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/teleop_test" in tokens
        assert any(t.startswith(f"@ros2_lv/0/{zid}/0/1/MP/%/%/teleop_test/%hand%joint_command/"
                                f"sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}/") for t in tokens)
        pub.close()
        sub.undeclare()
    finally:
        b.close()
        a.close()


def test_the_bridge_mirrors_what_it_applied_never_a_raw_command(typestore):
    """The ROS 2 mirror sits behind the robot bridge: a ROS 2 driver sees the validated,
    rate-limited targets, so a command out of limits never reaches it and a jump arrives ramped."""
    import threading

    from retarget.robot_hand import RobotHand, RobotHandConfig
    from teleop.command_sender import CommandSender
    from teleop.robot_bridge import RobotBridge, SafetyConfig
    from tracker.paths import REPO_ROOT

    cfg = RobotHandConfig.load(REPO_ROOT / "configs" / "hands" / "default.yaml")
    hand = RobotHand(cfg)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # a long silence timeout: a stall of this machine must not turn the ramp into a slower resume
    bridge = RobotBridge(cfg, BusConfig(listen=[endpoint], session="ros2mirror"),
                         SafetyConfig(max_velocity=4.0, timeout_ms=5000), ros2_topic="/robot/joint_command")
    stop = threading.Event()
    th = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
    th.start()
    b = BusConfig(connect=[endpoint], session="ros2mirror").open()
    got = []
    sub = b.declare_subscriber(topic_key("/robot/joint_command"),
                               lambda s: got.append((time.monotonic(), s.payload.to_bytes())))
    sender = CommandSender(BusConfig(connect=[endpoint], session="ros2mirror"), hand.name, hand.actuated,
                           liveliness=False)
    try:
        t0 = time.monotonic()
        while not sender.robot_ready():
            assert time.monotonic() - t0 < 20
            time.sleep(0.05)
        j = 1  # index_flex1: -0.3 .. 1.6 rad
        q = hand.safe.copy()
        q[j] = -0.2
        bad = q.copy()
        bad[j] = hand.upper[j] + 0.5
        far = q.copy()
        far[j] = 1.5
        ticks0 = bridge._ticks
        for k in range(60):  # 2 s at 30 Hz: settle, one command out of limits, then a 1.7 rad jump
            sender.send(bad if k == 30 else (q if k < 31 else far))
            time.sleep(1 / 30)
        deadline = time.monotonic() + 10  # the ramp's end (1.7 rad at 4 rad/s), on a slow machine too
        while time.monotonic() < deadline:
            if got and abs(typestore.deserialize_cdr(got[-1][1], "sensor_msgs/msg/JointState").position[j] - 1.5) < 0.01:
                break
            time.sleep(0.05)
        ticks = bridge._ticks - ticks0
        msgs = [(t, typestore.deserialize_cdr(p, "sensor_msgs/msg/JointState")) for t, p in got]
        assert len(msgs) >= 0.9 * ticks - 5 and ticks > 100  # every servo tick while commanded
        pos = np.array([m.position for _, m in msgs])
        assert msgs[-1][1].name == hand.actuated
        assert pos[:, j].max() <= hand.upper[j] + 1e-9  # the out-of-limits command never came out
        assert abs(pos[-1, j] - 1.5) < 0.05  # the jump was applied, ramped
        stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in msgs])
        v = np.abs(np.diff(pos[:, j])) / np.maximum(np.diff(stamps), 1e-6)
        assert v.max() <= 4.0 * 1.05, v.max()  # the bridge's clock: never faster than its limit
        assert bridge.info()["rejected"].get("out_of_limits") == 1
    finally:
        sender.close()
        sub.undeclare()
        b.close()
        stop.set()
        th.join(timeout=5)
