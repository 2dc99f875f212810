"""What a session recording holds: topics, their schemas, and the encoders for the big messages.

Every channel is protobuf (``message_encoding="protobuf"``, schema = a FileDescriptorSet), Foxglove's
own schemas where one fits so that Foxglove shows the topic as what it is:

====================== ============================ ==========================================
topic                  schema                       what
====================== ============================ ==========================================
/camera/disparity      foxglove.RawImage (16UC1)    Kinect 11-bit raw disparity (2047 = none);
                                                    depth = 1 / (a·d + b), a, b in ``camera``
/camera/depth          foxglove.RawImage (32FC1)    depth in metres (sources without raw data)
/camera/color          foxglove.RawImage (rgb8)     colour registered to depth
/camera/calibration    foxglove.CameraCalibration   pinhole intrinsics (every frame: tiny)
/hand/points           foxglove.PointCloud          the segmented hand points the tracker fitted
/hand/transforms       foxglove.FrameTransforms     the hand model's 17 bone frames
/robot_description     teleop.RobotDescription      the robot hand's URDF (``data``), once per file
                                                    (Foxglove's 3D panel reads ``data`` of this topic)
/robot/transforms      foxglove.FrameTransforms     the robot's links (URDF parent → child link) in
                                                    the posture commanded, beside the human hand
/hand/state            teleop.HandState             the tracker's estimate
/groundtruth/hand      teleop.HandState             ground truth (synthetic sources)
/robot/command         teleop.JointCommand          the bytes sent over Zenoh
/robot/status          teleop.RobotStatus           the robot bridge's status as received
/pipeline/timing       teleop.StageTimings          per-frame stage times
====================== ============================ ==========================================

Each message's ``sequence`` is the frame index it belongs to (status: its receive count), and its
log time the frame's capture time in ns (so a replay keeps the original timing).
"""
from __future__ import annotations

import struct

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from .messages import HandState, JointCommand, RobotStatus, StageTimings, schema_set

CAMERA_FRAME = "camera"


def _robot_description_class():
    """``teleop.RobotDescription {string data = 1; string name = 2;}``: the URDF text in ``data``, as
    ROS's std_msgs/String carries it, which is what Foxglove's 3D panel reads from a
    ``/robot_description`` topic of any encoding (protobuf has no std_msgs)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    F = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(name="teleop/robot_description.proto", package="teleop",
                                             syntax="proto3")
    m = fdp.message_type.add(name="RobotDescription")
    m.field.add(name="data", number=1, type=F.TYPE_STRING, label=F.LABEL_OPTIONAL)
    m.field.add(name="name", number=2, type=F.TYPE_STRING, label=F.LABEL_OPTIONAL)
    pool = descriptor_pool.Default()
    try:
        pool.Add(fdp)
    except TypeError:  # already added (module reloaded)
        pass
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("teleop.RobotDescription"))


RobotDescription = _robot_description_class()

TOPIC_CLASSES = {
    "/camera/disparity": RawImage,
    "/camera/depth": RawImage,
    "/camera/color": RawImage,
    "/camera/calibration": CameraCalibration,
    "/hand/points": PointCloud,
    "/hand/transforms": FrameTransforms,
    "/robot_description": RobotDescription,
    "/robot/transforms": FrameTransforms,
    "/hand/state": HandState,
    "/groundtruth/hand": HandState,
    "/robot/command": JointCommand,
    "/robot/status": RobotStatus,
    "/pipeline/timing": StageTimings,
}

#: metadata records: session (versions, command line), camera, tracker, robot_hand, synergies,
#: and at the end robot_info (the bridge's own latency figures) and recorder (its statistics)
METADATA_NAMES = ("session", "camera", "tracker", "robot_hand", "synergies", "robot_info", "recorder")


#: chunk compressions a recording can use, by their command-line names
COMPRESSIONS = ("lz4", "zstd", "none")


def compression_type(name: str):
    """The mcap writer's CompressionType for ``lz4``, ``zstd`` or ``none``."""
    from mcap.writer import CompressionType

    return {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[name]


def schema_of(topic: str) -> tuple[str, bytes]:
    cls = TOPIC_CLASSES[topic]
    return cls.DESCRIPTOR.full_name, schema_set(cls)


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _stamp(msg, t_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(t_ns), 1_000_000_000)


def encode_raw_image(image: np.ndarray, encoding: str, t_ns: int, frame_id: str = CAMERA_FRAME) -> bytes:
    """A serialized foxglove.RawImage with one copy of the pixels: the small fields go through
    protobuf, the pixel bytes (field 6) are appended after them (protobuf allows any field order)."""
    image = np.ascontiguousarray(image)
    h, w = image.shape[:2]
    head = RawImage(width=w, height=h, encoding=encoding, step=image.strides[0], frame_id=frame_id)
    _stamp(head, t_ns)
    data = memoryview(image).cast("B")
    return b"".join((head.SerializeToString(), b"\x32", _varint(data.nbytes), data))


RAW_ENCODINGS = {"16UC1": np.uint16, "32FC1": np.float32, "rgb8": np.uint8}


def decode_raw_image(payload: bytes) -> tuple[np.ndarray, RawImage]:
    """(pixels, message) of a serialized RawImage; the pixels are a copy the caller owns."""
    msg = RawImage.FromString(payload)
    dtype = RAW_ENCODINGS.get(msg.encoding)
    if dtype is None:
        raise ValueError(f"unsupported RawImage encoding '{msg.encoding}'")
    channels = 3 if msg.encoding == "rgb8" else 1
    itemsize = np.dtype(dtype).itemsize
    if msg.step != msg.width * channels * itemsize or len(msg.data) != msg.step * msg.height:
        raise ValueError(f"RawImage {msg.width}x{msg.height} {msg.encoding}: step {msg.step} and "
                         f"{len(msg.data)} bytes do not match")
    a = np.frombuffer(msg.data, dtype=dtype).reshape((msg.height, msg.width, channels) if channels > 1
                                                       else (msg.height, msg.width)).copy()
    return a, msg


def calibration_message(intr, t_ns: int) -> CameraCalibration:
    fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
    m = CameraCalibration(frame_id=CAMERA_FRAME, width=intr.width, height=intr.height, distortion_model="plumb_bob",
                          D=[0.0] * 5, K=[fx, 0, cx, 0, fy, cy, 0, 0, 1], R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
                          P=[fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0])
    _stamp(m, t_ns)
    return m


_XYZ_FIELDS = [PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32) for i, n in enumerate("xyz")]


def point_cloud_message(points: np.ndarray, t_ns: int) -> PointCloud:
    """The hand's points (N, 3), camera frame, metres, as float32 x, y, z."""
    m = PointCloud(frame_id=CAMERA_FRAME, point_stride=12, fields=_XYZ_FIELDS,
                   data=np.ascontiguousarray(points, dtype=np.float32).tobytes())
    m.pose.orientation.w = 1.0
    _stamp(m, t_ns)
    return m


def _len_prefixed(tag: int, body: bytes) -> bytes:
    return bytes([tag]) + _varint(len(body)) + body


_VEC3 = struct.Struct("<BdBdBd")  # foxglove.Vector3: x, y, z as fields 1-3 (double)
_QUAT = struct.Struct("<BdBdBdBd")  # foxglove.Quaternion: x, y, z, w as fields 1-4 (double)


def transform_prefix(parent: str, child: str) -> bytes:
    """FrameTransform fields 2 (parent_frame_id) and 3 (child_frame_id), encoded once per pair."""
    return _len_prefixed(0x12, parent.encode()) + _len_prefixed(0x1A, child.encode())


def transform_tail(x: float, y: float, z: float, qw: float, qx: float, qy: float, qz: float) -> bytes:
    """FrameTransform fields 4 (translation) and 5 (rotation)."""
    return b"".join((b"\x22\x1b", _VEC3.pack(0x09, x, 0x11, y, 0x19, z),
                     b"\x2a\x24", _QUAT.pack(0x09, qx, 0x11, qy, 0x19, qz, 0x21, qw)))


def transform_stamp(t_ns: int) -> bytes:
    """FrameTransform field 1 (timestamp)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return _len_prefixed(0x0A, b"\x08" + _varint(sec) + b"\x10" + _varint(nsec))


def transform_entry(stamp: bytes, prefix: bytes, tail: bytes) -> bytes:
    """One FrameTransform as FrameTransforms field 1 (repeated): concatenate entries for the message."""
    return _len_prefixed(0x0A, b"".join((stamp, prefix, tail)))


def transforms_payload(prefixes, trans: np.ndarray, quats: np.ndarray, t_ns: int, extra: bytes = b"") -> bytes:
    """A serialized foxglove.FrameTransforms: one transform per (prefix, translation (3,), quaternion
    (w, x, y, z)), all stamped ``t_ns``; ``extra``: entries encoded already, appended."""
    stamp = transform_stamp(t_ns)
    out = [transform_entry(stamp, prefix, transform_tail(x, y, z, qw, qx, qy, qz))
           for prefix, (x, y, z), (qw, qx, qy, qz) in zip(prefixes, trans.tolist(), quats.tolist())]
    if extra:
        out.append(extra)
    return b"".join(out)


def transforms_message(frames: np.ndarray, names, t_ns: int) -> bytes:
    """A serialized foxglove.FrameTransforms of the bone frames (B, 4, 4) in the camera frame, as
    transforms ``camera`` → ``hand/<bone>``. A mirrored (left) hand's frames have det = -1; their x
    axis is flipped to give a rotation. Encoded directly (17 bones per frame, on the recorder's
    thread): field by field through the protobuf classes took 0.6 ms a frame; the tests decode the
    result with those classes."""
    from tracker.model.rotations import quats_from_matrices

    R = frames[:, :3, :3].copy()
    det = np.einsum("ij,ij->i", np.cross(R[:, :, 0], R[:, :, 1]), R[:, :, 2])  # column triple product
    R[det < 0, :, 0] *= -1.0
    prefixes = []
    for name in names:
        prefix = _BONE_PREFIXES.get(name)
        if prefix is None:
            prefix = _BONE_PREFIXES[name] = transform_prefix(CAMERA_FRAME, f"hand/{name}")
        prefixes.append(prefix)
    return transforms_payload(prefixes, frames[:, :3, 3], quats_from_matrices(R), t_ns)


_BONE_PREFIXES: dict[str, bytes] = {}


def hand_state_message(frame: int, t_ns: int, status: str, keypoints, theta, alpha=None,
                       residual_mm: float | None = None) -> HandState:
    m = HandState(frame=frame, t_ns=t_ns, status=status, residual_mm=float(residual_mm or 0.0))
    if keypoints is not None:
        m.keypoints_m.extend(np.asarray(keypoints, dtype=float).ravel().tolist())
    if theta is not None:
        m.theta.extend(np.asarray(theta, dtype=float).tolist())
    if alpha is not None:
        m.alpha.extend(np.asarray(alpha, dtype=float).tolist())
    return m
