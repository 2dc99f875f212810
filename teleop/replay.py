"""Recordings replayed: as frame sources, through the current tracker, to a robot, to Foxglove.

``McapSource`` yields the recorded frames (depth exactly as the tracker saw it, colour, intrinsics,
ground truth when recorded) from a recording and the files it rolled over into;
``tracker.sources.pacing.paced`` releases them at their recorded times (or ``rate`` times faster). ``retrack`` runs them through the current
tracker and retargeter and compares with what was recorded; ``republish`` sends the recorded
commands to a robot bridge with their original timing; ``play`` sends every message to a live
Foxglove server at its recorded time, and the recording's ``/robot_description`` again every
``LIVE_DESCRIPTION_EVERY_S`` (as the live view does: a client that connects later needs the URDF).
"""
from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np

from tracker.camera import Intrinsics
from tracker.errors import InputError
from tracker.sources.pacing import paced
from tracker.stats import summary
from tracker.frame import Frame, GroundTruth
from tracker.hand_state import drives_robot

from .mcap_read import Recording, check_mcap, continuation_files
from .mcap_schema import decode_raw_image

log = logging.getLogger(__name__)

FRAME_TOPICS = {"/camera/disparity", "/camera/depth", "/camera/color", "/camera/calibration", "/groundtruth/hand"}


def _intrinsics(payload: bytes) -> tuple[Intrinsics, int]:
    """The camera and the frame's capture time (ns) of a CameraCalibration message."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

    c = CameraCalibration.FromString(payload)
    t_ns = c.timestamp.seconds * 1_000_000_000 + c.timestamp.nanos
    return Intrinsics(c.width, c.height, c.K[0], c.K[4], c.K[2], c.K[5]), t_ns


class McapSource:
    """The frames of a recording. The disparity model (a, b) comes from the ``camera`` metadata.
    ``with_topics``: more of each frame's own messages (same sequence number, e.g. ``/hand/state``,
    ``/robot/command``), read in the same pass and attached as ``frame.meta["recorded"]``
    (topic → serialized bytes)."""

    def __init__(self, path: str | Path, frames: int | None = None, with_topics: set[str] | None = None) -> None:
        self.path = check_mcap(path)
        self.files = continuation_files(self.path)
        self.max_frames = frames
        self.with_topics = set(with_topics or ()) - FRAME_TOPICS
        self.problems: list[str] = []
        self.metadata: dict = {}
        self._has_color = False

    def __iter__(self) -> Iterator[Frame]:
        n = 0
        for p in self.files:
            rec = Recording(p)
            for fr in self._frames(rec):
                if self.max_frames is not None and n >= self.max_frames:
                    return
                yield fr
                n += 1
            self.metadata.update(rec.metadata)
            if rec.report.problem:
                self.problems.append(rec.report.problem)
        if n == 0:
            raise InputError(f"{self.path}: the recording holds no camera frames")

    def _frames(self, rec: Recording) -> Iterator[Frame]:
        # a frame's messages are consecutive and share its index as their sequence number
        cur: dict = {}
        seq = None
        for m in rec.messages(FRAME_TOPICS | self.with_topics):
            if seq is not None and m.sequence != seq and cur:
                fr = self._assemble(rec, cur)
                if fr is not None:
                    yield fr
                cur = {}
            seq = m.sequence
            cur[m.topic] = m
        if cur:
            fr = self._assemble(rec, cur)
            if fr is not None:
                yield fr

    def _assemble(self, rec: Recording, msgs: dict) -> Frame | None:
        from .messages import HandState

        cal = msgs.get("/camera/calibration")
        if cal is None or not ("/camera/disparity" in msgs or "/camera/depth" in msgs):
            return None  # a frame cut off by a crash, or a recording without images
        intr, t_ns = _intrinsics(cal.data)
        meta: dict = {}
        if "/camera/disparity" in msgs:
            from tracker.sources.kinect_disparity import DisparityModel

            cam = rec.metadata.get("camera", {})
            ab = cam.get("disparity_ab")
            if ab is None:
                raise InputError(f"{rec.path}: metadata 'camera' lacks 'disparity_ab', needed for /camera/disparity")
            raw, _ = decode_raw_image(msgs["/camera/disparity"].data)
            depth = DisparityModel(a=ab[0], b=ab[1]).raw_to_depth(raw).astype(np.float32)
            meta.update(raw=raw, disparity_ab=tuple(ab))
        else:
            depth, _ = decode_raw_image(msgs["/camera/depth"].data)
        if "/camera/color" in msgs:
            self._has_color = True
            color = decode_raw_image(msgs["/camera/color"].data)[0]
        elif self._has_color:
            return None  # its colour chunk was cut off by a crash: the frame is incomplete
        else:
            color = None
        gt = None
        if "/groundtruth/hand" in msgs:
            g = HandState.FromString(msgs["/groundtruth/hand"].data)
            gt = GroundTruth(np.array(g.theta) if len(g.theta) else None, np.array(g.keypoints_m).reshape(21, 3),
                             g.status != "lost")
        if self.with_topics:
            meta["recorded"] = {t: msgs[t].data for t in self.with_topics if t in msgs}
        m = msgs["/camera/calibration"]
        return Frame(int(m.sequence), depth, intr, color, t_ns, gt, meta)


class RecordedCommand(NamedTuple):
    log_time: int
    payload: bytes


class RecordingContents(NamedTuple):
    """What one pass over a recording (and its rolled-over files) gives."""

    messages: list  # RecordedMessage of the topics asked for, in file order
    metadata: dict  # name → dict (the last value of each name over the files)
    problems: list  # where a file stopped early, and why


def read_recording(path: str | Path, topics: set[str]) -> RecordingContents:
    """The messages of ``topics`` and every metadata record, in one pass over the files."""
    messages: list = []
    metadata: dict = {}
    problems: list = []
    for p in continuation_files(check_mcap(path)):
        rec = Recording(p)
        messages += rec.read_all(topics)
        metadata.update(rec.metadata)
        if rec.report.problem:
            problems.append(rec.report.problem)
    return RecordingContents(messages, metadata, problems)


def recorded_commands(path: str | Path) -> list[RecordedCommand]:
    return [RecordedCommand(m.log_time, m.data) for m in read_recording(path, {"/robot/command"}).messages]


#: the tracker settings a recording's ``tracker`` metadata gives for its retrack: when the checks
#: and the search again ran (a session recorded before the search again was on by default has
#: ``rerace_every`` 0 there, and a retrack on today's default would not reproduce it)
SCHEDULE_FIELDS = ("verify_every", "rerace_every", "rerace_margin", "idle_pieces")


def _recorded_schedule(path: str | Path) -> dict:
    """{field: value} of ``SCHEDULE_FIELDS`` from the recording's ``tracker`` metadata (its first
    file); a field it lacks keeps the tracker's default, and a recording that has none gives {}.
    A value of the wrong type is an InputError naming the file and the field."""

    from tracker.fit.tracker import TrackerConfig

    md = Recording(check_mcap(path)).leading_metadata().get("tracker", {})
    if not isinstance(md, dict):
        return {}
    defaults = TrackerConfig()
    out = {}
    for f in SCHEDULE_FIELDS:
        if f in md:
            v = md[f]
            want = type(getattr(defaults, f))  # int or float, as the config holds it
            if isinstance(v, bool) or not isinstance(v, (int, float)) or (want is int and v != int(v)):
                raise InputError(f"{path}: metadata 'tracker' field {f!r} must be a number, got {v!r}")
            out[f] = want(v)
    return out


def retrack(path: str | Path, mode: str = "hierarchical", hand: str | Path | None = None, rate: float = 0.0,
            frames: int | None = None, progress=None) -> dict:
    """Recorded frames through the current tracker (and retargeter): how far the new estimates and
    commands lie from the recorded ones, and from ground truth where it was recorded."""
    from itertools import islice

    from tracker.fit.tracker import HandTracker, TrackerConfig

    from .messages import HandState, JointCommand

    # the live session's tracker (teleop.session): its whole-frame checks and its search again
    # deferred to idle(), called after each frame as the pipeline does, on the session's schedule
    tracker = HandTracker(config=TrackerConfig(mode=mode, defer_verify=True, **_recorded_schedule(path)))
    retargeter = None
    if hand is not None:
        from retarget.retargeter import Retargeter

        retargeter = Retargeter(hand)
    kp_diff, q_diff, gt_new, gt_old, ms = [], [], [], [], []
    n = tracking = agree = compared = 0
    # one pass: each frame brings its recorded hand state and command along
    src = McapSource(path, with_topics={"/hand/state", "/robot/command"})
    for fr in paced(islice(src, frames) if frames else src, rate):
        recorded = fr.meta.get("recorded", {})
        old = HandState.FromString(recorded["/hand/state"]) if "/hand/state" in recorded else None
        old_cmd = None
        if "/robot/command" in recorded:
            c = JointCommand.FromString(recorded["/robot/command"])
            # the time the live retargeter stepped with: replaying it makes its filter exact
            old_cmd = (np.array([j.position for j in c.joints.joints]),
                       c.joints.timestamp.seconds + c.joints.timestamp.nanos * 1e-9)
        t = time.perf_counter()
        hs = tracker.step(fr)
        t_step = old_cmd[1] if old_cmd is not None else fr.t_ns / 1e9
        rr = retargeter.step(hs.theta if drives_robot(hs.status) else None, hs.alpha, t=t_step) if retargeter else None
        ms.append((time.perf_counter() - t) * 1000)
        tracker.idle()
        n += 1
        tracking += hs.status == "tracking"
        if old is not None:
            compared += 1
            agree += old.status == hs.status
            if hs.keypoints_m is not None and len(old.keypoints_m) == 63:
                kp_diff.append(np.linalg.norm(np.reshape(old.keypoints_m, (21, 3)) - hs.keypoints_m, axis=1).mean())
            if fr.groundtruth is not None and fr.groundtruth.visible and len(old.keypoints_m) == 63:
                gt_old.append(np.linalg.norm(np.reshape(old.keypoints_m, (21, 3)) - fr.groundtruth.keypoints_m,
                                             axis=1).mean())
        if fr.groundtruth is not None and fr.groundtruth.visible and hs.keypoints_m is not None:
            gt_new.append(np.linalg.norm(hs.keypoints_m - fr.groundtruth.keypoints_m, axis=1).mean())
        if rr is not None and old_cmd is not None and len(old_cmd[0]) == len(rr.q):
            q_diff.append(np.abs(old_cmd[0] - rr.q).max())
        if progress:
            progress()

    def stat(v, scale=1.0):
        return summary(np.multiply(v, scale), ("mean", "p95")) if v else None

    out = {"frames": n, "mode": mode, "tracking_fraction": round(tracking / max(n, 1), 4),
           "status_agreement": round(agree / compared, 4) if compared else None,
           "keypoint_change_mm": stat(kp_diff, 1000), "command_change_rad_max": stat(q_diff),
           "ms_per_frame": summary(ms, ("median", "p95")) if ms else None}
    if gt_new:
        out["keypoint_error_mm"] = {"recorded": stat(gt_old, 1000), "retracked": stat(gt_new, 1000)}
    if src.problems:
        out["problems"] = src.problems
    return out


def _shift_times(payload: bytes, offset_ns: int, sample_offset_ns: int, sender=None) -> bytes:
    """A recorded command with its source and send times moved by ``offset_ns``, its posture's
    sample time (the JointStates timestamp) by ``sample_offset_ns``, and (``sender``) the identity
    of the sender that republishes it (the bridge counts sequences per sender run)."""
    from .messages import JointCommand

    c = JointCommand.FromString(payload)
    if sender is not None:
        c.sender, c.epoch = sender.name, sender.epoch
    c.source_t_ns += offset_ns
    c.sent_t_ns += offset_ns
    ts = c.joints.timestamp
    t = ts.seconds * 1_000_000_000 + ts.nanos + sample_offset_ns
    ts.seconds, ts.nanos = divmod(t, 1_000_000_000)
    return c.SerializeToString()


def republish(path: str | Path, hand: str | Path | None, bus=None, rate: float = 1.0,
              progress=None) -> dict:
    """The recorded commands to a robot bridge with their original timing (sped up by ``rate``):
    to a bridge this starts for ``hand``, or to the one ``bus`` connects to."""
    from retarget.robot_hand import RobotHand, RobotHandConfig

    from .bus import BusConfig
    from .command_sender import CommandSender
    from .messages import JointCommand
    from .pipeline import BridgeProcess, await_delivery, commands_received, wait_for_robot

    cmds = recorded_commands(path)
    if not cmds:
        raise InputError(f"{path}: the recording holds no /robot/command messages")
    first = JointCommand.FromString(cmds[0].payload)
    names = [j.name for j in first.joints.joints]
    if hand is not None:
        robot = RobotHand(RobotHandConfig.load(hand))
        if list(robot.actuated) != names:
            raise InputError(f"{path}: recorded commands are for joints {names[:3]}..., not those of '{hand}'")
    bridge = None
    if bus is None:
        bus = BusConfig(session=f"republish{os.getpid()}")
        bridge = BridgeProcess(hand, bus)
        bus = bridge.client_bus(bus)
    sender = CommandSender(bus, first.hand, names, name="republish")
    try:
        wait_for_robot(sender, bridge)
        # sample times keep their recorded spacing (logs and latency figures read them; the robot
        # judges speed on its own clock)
        sample_offset = time.time_ns() - first.sent_t_ns
        timed = ((JointCommand.FromString(c.payload).sent_t_ns, c) for c in cmds)
        # each command at its original send time (sped up by ``rate``)
        for sent, c in paced(timed, rate, time_ns=lambda item: item[0]):
            # its times moved to now: the robot then sees the original pipeline delay + transport
            sender.send_raw(_shift_times(c.payload, time.time_ns() - sent, sample_offset, sender))
            if progress:
                progress()
        info = await_delivery(sender, len(cmds))
    finally:
        sender.close()
        if bridge is not None:
            bridge.stop()
    return {"commands_sent": len(cmds), "commands_received": commands_received(info),
            "accepted": info.get("accepted"), "rejected": info.get("rejected", {}), "missed": info.get("missed", 0),
            "first_seq": first.seq,
            "e2e_ms": {k: info.get("latency_ms", {}).get(k) for k in ("p50", "p95", "p99", "max")},
            "robot_state": info.get("state")}


def play(path: str | Path, rate: float = 1.0, foxglove_port: int | None = None, progress=None) -> dict:
    """Every recorded message at its recorded time (sped up by ``rate``), to a live Foxglove
    server on ``foxglove_port`` (None: none; 0: any free port) while it plays."""
    live = None
    if foxglove_port is not None:
        from .recorder import LiveServer

        live = LiveServer(port=foxglove_port)
    try:
        return _play(path, rate, live, progress)
    finally:
        if live is not None:
            live.close()


def _play(path, rate: float, live, progress) -> dict:
    def messages(problems: list):
        for p in continuation_files(check_mcap(path)):
            rec = Recording(p)
            yield from rec.messages()
            if rec.report.problem:
                problems.append(rec.report.problem)

    from .recorder import LIVE_DESCRIPTION_EVERY_S

    n = frames = 0
    problems: list = []
    start = time.monotonic()
    description, t_description = None, 0.0  # the recording's URDF: once per file, again for late clients
    for m in paced(messages(problems), rate, time_ns=lambda m: m.log_time):
        if live is not None:
            now = time.monotonic()
            if m.topic == "/robot_description":
                description, t_description = m.data, now
            elif description is not None and now - t_description >= LIVE_DESCRIPTION_EVERY_S:
                live.log("/robot_description", description, time.time_ns())  # as the live view does
                t_description = now
            live.log(m.topic, m.data, time.time_ns())
        n += 1
        if m.topic == "/camera/calibration":
            frames += 1
            if progress:
                progress()
    wall = time.monotonic() - start
    return {"messages": n, "frames": frames, "seconds": round(wall, 3),
            "frames_per_second": round(frames / wall, 2) if wall > 0 else None, "problems": problems}
