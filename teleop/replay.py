"""Recordings as frame sources and command streams.

``McapSource`` yields the recorded frames (depth exactly as the tracker saw it, colour, intrinsics,
ground truth when recorded) from a recording and the files it rolled over into; ``recorded_commands``
gives the commands as they were sent. Pacing (original rate, ``--rate X``, as fast as possible) is
the caller's, from each frame's ``t_ns``.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np

from tracker.camera import Intrinsics
from tracker.errors import InputError
from tracker.frames import Frame, GroundTruth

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
    """The frames of a recording. The disparity model (a, b) comes from the ``camera`` metadata."""

    def __init__(self, path: str | Path, frames: int | None = None) -> None:
        self.path = check_mcap(path)
        self.files = continuation_files(self.path)
        self.max_frames = frames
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
        for m in rec.messages(FRAME_TOPICS):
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
            from tracker.kinect_noise import KinectNoiseModel

            cam = rec.metadata.get("camera", {})
            ab = cam.get("disparity_ab")
            if ab is None:
                raise InputError(f"{rec.path}: metadata 'camera' lacks 'disparity_ab', needed for /camera/disparity")
            raw, _ = decode_raw_image(msgs["/camera/disparity"].data)
            depth = KinectNoiseModel(a=ab[0], b=ab[1]).raw_to_depth(raw).astype(np.float32)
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
            gt = GroundTruth(np.array(g.theta), np.array(g.keypoints_m).reshape(21, 3), g.status != "lost")
        m = msgs["/camera/calibration"]
        return Frame(int(m.sequence), depth, intr, color, t_ns, gt, meta)


class RecordedCommand(NamedTuple):
    log_time: int
    payload: bytes


def recorded_commands(path: str | Path) -> list[RecordedCommand]:
    out = []
    for p in continuation_files(check_mcap(path)):
        out += [RecordedCommand(m.log_time, m.data) for m in Recording(p).messages({"/robot/command"})]
    return out


def recorded_messages(path: str | Path, topics: set[str]) -> list:
    out = []
    for p in continuation_files(check_mcap(path)):
        out += Recording(p).read_all(topics)
    return out


def recorded_metadata(path: str | Path) -> dict:
    """The metadata records of a recording (the last value of each name over its files)."""
    from mcap.records import Metadata

    from .mcap_read import decode_metadata

    md: dict = {}
    for p in continuation_files(check_mcap(path)):
        for r in Recording(p).records():
            if isinstance(r, Metadata):
                md[r.name] = decode_metadata(r.metadata)
    return md
