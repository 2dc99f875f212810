"""Joint commands as ROS 2 ``sensor_msgs/msg/JointState``, published the way rmw_zenoh does, so a
ROS 2 hand driver (running rmw_zenoh_cpp) can subscribe without our robot bridge.

What rmw_zenoh expects, and what this writes:

- key expression ``<domain>/<topic without leading slash>/sensor_msgs::msg::dds_::JointState_/<type hash>``
  with the REP-2011 type hash ``RIHS01_a13e...``;
- payload: the message in CDR, little endian, with the 4-byte encapsulation header ``00 01 00 00``;
- attachment (zenoh-ext serialization): ``"sequence_number"``, int64, ``"source_timestamp"``, int64 ns,
  ``"source_gid"``, 16 bytes;
- liveliness tokens for the graph (``ros2 node list`` / ``ros2 topic list``): a node token
  ``@ros2_lv/<domain>/<zid>/0/0/NN/%/%/<node>`` and a publisher token
  ``@ros2_lv/<domain>/<zid>/0/<entity>/MP/%/%/<node>/<%-mangled topic>/<type>/<hash>/<qos>``.

Checked against the ``rosbags`` library (its own CDR serializer and type hashes) in the tests; not
against a running ROS 2 installation, which this machine does not have.
"""
from __future__ import annotations

import hashlib
import struct
import time

import numpy as np

JOINT_STATE_TYPE = "sensor_msgs::msg::dds_::JointState_"
#: REP 2011 type hash of sensor_msgs/msg/JointState (Jazzy and later)
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
#: rmw_zenoh's QoS field for the default profile (reliable, volatile, keep last 10)
DEFAULT_QOS = "::,10:,:,:,,"


class _CdrWriter:
    """CDR (XCDR1) little endian; alignment counts from the end of the encapsulation header."""

    def __init__(self) -> None:
        self.parts: list[bytes] = [b"\x00\x01\x00\x00"]
        self.n = 0

    def _align(self, k: int) -> None:
        pad = (-self.n) % k
        if pad:
            self.parts.append(b"\x00" * pad)
            self.n += pad

    def u32(self, v: int) -> None:
        self._align(4)
        self.parts.append(struct.pack("<I", v))
        self.n += 4

    def i32(self, v: int) -> None:
        self._align(4)
        self.parts.append(struct.pack("<i", v))
        self.n += 4

    def string(self, s: str) -> None:
        b = s.encode() + b"\x00"
        self.u32(len(b))
        self.parts.append(b)
        self.n += len(b)

    def doubles(self, a) -> None:
        a = np.ascontiguousarray(a, dtype="<f8")
        self.u32(len(a))
        if len(a):
            self._align(8)
            self.parts.append(a.tobytes())
            self.n += 8 * len(a)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def joint_state_cdr(names, positions, stamp_ns: int, velocities=None, efforts=None, frame_id: str = "") -> bytes:
    """A ``sensor_msgs/msg/JointState`` in CDR: header (stamp, frame_id), name, position, velocity, effort."""
    w = _CdrWriter()
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    w.i32(sec)
    w.u32(nsec)
    w.string(frame_id)
    w.u32(len(names))
    for n in names:
        w.string(n)
    w.doubles(positions)
    w.doubles([] if velocities is None else velocities)
    w.doubles([] if efforts is None else efforts)
    return w.bytes()


def topic_key(topic: str, domain: int = 0) -> str:
    return f"{domain}/{topic.strip('/')}/{JOINT_STATE_TYPE}/{JOINT_STATE_HASH}"


def _mangle(name: str) -> str:
    return name.replace("/", "%") if name else "%"


class Ros2JointStatePublisher:
    """Publishes joint positions on a ROS 2 topic through an open Zenoh session."""

    def __init__(self, session, topic: str = "/joint_command", domain: int = 0, node: str = "teleop",
                 frame_id: str = "") -> None:
        import zenoh

        if not topic.startswith("/"):
            topic = "/" + topic
        self.topic, self.domain, self.node, self.frame_id = topic, int(domain), node, frame_id
        self.key = topic_key(topic, domain)
        self.pub = session.declare_publisher(self.key, priority=zenoh.Priority.REAL_TIME,
                                             congestion_control=zenoh.CongestionControl.DROP, express=True)
        zid = str(session.info.zid())
        entity = 1
        self.node_token_key = f"@ros2_lv/{domain}/{zid}/0/0/NN/%/%/{node}"
        self.pub_token_key = (f"@ros2_lv/{domain}/{zid}/0/{entity}/MP/%/%/{node}/{_mangle(topic)}/"
                              f"{JOINT_STATE_TYPE}/{JOINT_STATE_HASH}/{DEFAULT_QOS}")
        self.tokens = [session.liveliness().declare_token(k) for k in (self.node_token_key, self.pub_token_key)]
        self.gid = hashlib.sha256(self.pub_token_key.encode()).digest()[:16]  # as rmw_zenoh: from the entity
        self.seq = 0

    def publish(self, names, positions, stamp_ns: int | None = None, velocities=None) -> None:
        from zenoh.ext import Int64, z_serialize

        now = time.time_ns()
        payload = joint_state_cdr(names, positions, stamp_ns or now, velocities, None, self.frame_id)
        self.seq += 1
        attachment = z_serialize(("sequence_number", Int64(self.seq), "source_timestamp", Int64(now),
                                  "source_gid", self.gid))
        self.pub.put(payload, attachment=attachment)

    def close(self) -> None:
        for t in self.tokens:
            t.undeclare()
        self.pub.undeclare()
