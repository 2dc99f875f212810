"""Wire and log messages: protobuf, one encoding for Zenoh and MCAP.

Joint positions travel as Foxglove's ``foxglove.JointStates`` (so Foxglove shows them as they are);
our own schemas (package ``teleop``) wrap them with what teleoperation needs: a sequence number,
the source frame's timestamp (end-to-end latency), the send time, the robot synergy coefficients.
The schemas are built at import from descriptors (no generated code to keep in sync).
"""
from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError

from foxglove_schemas_protobuf import JointStates_pb2
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates  # noqa: F401 - re-exported

_F = descriptor_pb2.FieldDescriptorProto


def _build():
    fdp = descriptor_pb2.FileDescriptorProto(name="teleop/messages.proto", package="teleop", syntax="proto3")
    fdp.dependency.append(JointStates_pb2.DESCRIPTOR.name)

    def msg(name, fields):
        m = fdp.message_type.add(name=name)
        for i, (fname, ftype, extra) in enumerate(fields, 1):
            f = m.field.add(name=fname, number=i, type=ftype,
                            label=_F.LABEL_REPEATED if extra.get("repeated") else _F.LABEL_OPTIONAL)
            if "type_name" in extra:
                f.type_name = extra["type_name"]
        return m

    msg("JointCommand", [
        ("seq", _F.TYPE_UINT64, {}),
        ("source_t_ns", _F.TYPE_INT64, {}),  # capture time of the frame this command comes from
        ("sent_t_ns", _F.TYPE_INT64, {}),
        ("hand", _F.TYPE_STRING, {}),
        ("joints", _F.TYPE_MESSAGE, {"type_name": ".foxglove.JointStates"}),
        ("synergy", _F.TYPE_DOUBLE, {"repeated": True}),
        ("tracking_status", _F.TYPE_STRING, {}),
        ("sender", _F.TYPE_STRING, {}),  # the sender's identity (its name), checked against the active one
        ("epoch", _F.TYPE_UINT64, {}),  # the sender's run: sequence numbers count within (sender, epoch)
        ("takeover", _F.TYPE_BOOL, {}),  # ask to become the active sender while another is still live
    ])
    msg("RobotStatus", [
        ("t_ns", _F.TYPE_INT64, {}),
        ("hand", _F.TYPE_STRING, {}),
        ("state", _F.TYPE_STRING, {}),  # "idle" | "ok" | "stale" | "fault"
        ("reason", _F.TYPE_STRING, {}),
        ("last_seq", _F.TYPE_UINT64, {}),
        ("accepted", _F.TYPE_UINT64, {}),
        ("rejected", _F.TYPE_UINT64, {}),
        ("rejected_reasons", _F.TYPE_STRING, {"repeated": True}),  # "reason=count"
        ("measured", _F.TYPE_MESSAGE, {"type_name": ".foxglove.JointStates"}),
        ("last_latency_ms", _F.TYPE_DOUBLE, {}),  # source frame → command received, for the last command
        ("sender", _F.TYPE_STRING, {}),  # the active sender ("" when none)
        ("applied", _F.TYPE_MESSAGE, {"type_name": ".foxglove.JointStates"}),  # the rate-limited target sent to the driver
    ])
    msg("HandState", [
        ("frame", _F.TYPE_UINT64, {}),
        ("t_ns", _F.TYPE_INT64, {}),
        ("status", _F.TYPE_STRING, {}),
        ("keypoints_m", _F.TYPE_DOUBLE, {"repeated": True}),  # 21 x 3, row-major
        ("theta", _F.TYPE_DOUBLE, {"repeated": True}),
        ("alpha", _F.TYPE_DOUBLE, {"repeated": True}),
        ("residual_mm", _F.TYPE_DOUBLE, {}),
    ])
    msg("StageTimings", [
        ("frame", _F.TYPE_UINT64, {}),
        ("source_t_ns", _F.TYPE_INT64, {}),  # the frame became available to the pipeline
        ("track_ms", _F.TYPE_DOUBLE, {}),
        ("retarget_ms", _F.TYPE_DOUBLE, {}),
        ("publish_ms", _F.TYPE_DOUBLE, {}),
        ("total_ms", _F.TYPE_DOUBLE, {}),  # frame available → command handed to Zenoh
        ("status", _F.TYPE_STRING, {}),
        ("seq", _F.TYPE_UINT64, {}),  # the command this frame produced
    ])
    pool = descriptor_pool.Default()
    try:
        pool.Add(fdp)
    except TypeError:  # already added (module reloaded)
        pass
    get = message_factory.GetMessageClass
    return (get(pool.FindMessageTypeByName("teleop.JointCommand")), get(pool.FindMessageTypeByName("teleop.RobotStatus")),
            get(pool.FindMessageTypeByName("teleop.HandState")), get(pool.FindMessageTypeByName("teleop.StageTimings")),
            fdp)


JointCommand, RobotStatus, HandState, StageTimings, FILE_DESCRIPTOR = _build()


class InvalidMessage(ValueError):
    """Bytes that do not decode as the expected message."""


def decode(cls, payload: bytes):
    """Decode ``payload`` as ``cls``; garbage raises InvalidMessage, never a crash."""
    try:
        return cls.FromString(bytes(payload))
    except (DecodeError, ValueError, TypeError) as e:
        raise InvalidMessage(f"not a {cls.DESCRIPTOR.full_name}: {e}") from e


def joint_states(names, positions, t_ns: int, velocities=None) -> "JointStates":
    js = JointStates()
    js.timestamp.seconds, js.timestamp.nanos = divmod(int(t_ns), 1_000_000_000)
    for i, (n, p) in enumerate(zip(names, positions)):
        j = js.joints.add()
        j.name = n
        j.position = float(p)
        if velocities is not None:
            j.velocity = float(velocities[i])
    return js


def schema_set(message_cls) -> bytes:
    """A serialized FileDescriptorSet with the message's file and its dependencies (for MCAP)."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen = set()

    def add(fd):
        if fd.name in seen:
            return
        for dep in fd.dependencies:
            add(dep)
        seen.add(fd.name)
        p = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(p)
        fds.file.append(p)

    add(message_cls.DESCRIPTOR.file)
    return fds.SerializeToString()
