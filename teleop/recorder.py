"""The session recorder: MCAP written on a background thread fed by a bounded queue.

The per-frame path only enqueues references (``frame``, ``status``, ``add_metadata``) after the
command is out; all encoding, compression and file I/O happen on the recorder's thread, which wakes
at once and so works between frames (its cost to the caller: ``handoff_ms`` in
benchmarks/recorder.py). When the queue is full (the disk cannot keep up) an item is dropped and
counted, never waited for.

Crash safety: each frame's messages are closed into chunks of their own (the colour image in a
second one, with its own compression) and handed to the OS at once (``Writer.flush``), and a queue
that stays quiet for ``flush_s`` flushes what it holds; so a ``kill -9`` loses at most the frame
being written and about ``flush_s`` of the low-rate topics.
``teleop recover`` gets the complete chunks back into a finished file.

Rollover: with ``rollover_mb`` or ``rollover_s`` the recording continues in ``NAME_001.mcap``,
``NAME_002.mcap``, ...; each file is complete on its own (schemas, metadata, calibration, the robot's
URDF).

The robot hand (docs/foxglove.md): with a robot (``robot=``, or the ``robot_hand`` metadata's
config), each file starts with ``/robot_description`` (the URDF) and each frame with a command adds
``/robot/transforms``, the robot's links in the commanded posture beside the human hand
(teleop.robot_transforms); the live view gets the URDF again every ``LIVE_DESCRIPTION_EVERY_S``, so
a Foxglove client that connects later still draws the robot.
"""
from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from tracker.errors import InputError
from tracker.model.hand_model import BONE_NAMES

from .mcap_schema import (COMPRESSIONS, TOPIC_CLASSES, calibration_message, compression_type, encode_raw_image,
                          hand_state_message, point_cloud_message, schema_of, transforms_message)
from .messages import StageTimings

log = logging.getLogger(__name__)

#: the live view re-sends ``/robot_description`` this often (a client connecting later needs it)
LIVE_DESCRIPTION_EVERY_S = 2.0


@dataclass
class RecorderConfig:
    """``compression``: lz4 (default: the least CPU at 30 Hz, see benchmarks/recorder.py), zstd
    (smaller files, about twice the CPU) or none. ``color_compression``: the colour images' own
    chunks (default none: camera colour compresses only 1.5x with lz4, for 2.8 ms a frame). ``chunk_size`` bytes (uncompressed) before a chunk
    closes even within a frame. ``rollover_mb`` / ``rollover_s``: start a new file after this much
    (0: never). ``queue_items``: frames the queue holds before it drops (3 s at 30 Hz).
    ``flush_s``: a quiet queue flushes after this long. ``images``: record depth and colour."""

    compression: str = "lz4"
    color_compression: str = "none"
    chunk_size: int = 4 * 1024 * 1024
    rollover_mb: float = 0.0
    rollover_s: float = 0.0
    queue_items: int = 90
    flush_s: float = 0.5
    images: bool = True

    def __post_init__(self) -> None:
        for name in ("compression", "color_compression"):
            if getattr(self, name) not in COMPRESSIONS:
                raise InputError(f"recorder: {name} must be one of {', '.join(COMPRESSIONS)}, "
                                 f"got '{getattr(self, name)}'")


@dataclass
class RecorderStats:
    frames: int = 0
    messages: int = 0
    dropped: dict = field(default_factory=dict)
    bytes: int = 0
    cpu_s: float = 0.0
    wall_s: float = 0.0
    files: list = field(default_factory=list)
    max_queue: int = 0

    def to_json(self) -> dict:
        d = asdict(self)
        d["cpu_fraction_of_core"] = round(self.cpu_s / self.wall_s, 4) if self.wall_s > 0 else None
        return d


def rollover_path(path: Path, k: int) -> Path:
    return path if k == 0 else path.with_name(f"{path.stem}_{k:03d}{path.suffix}")


def _metadata_strings(data: dict) -> dict[str, str]:
    # MCAP metadata holds strings only: nested values become JSON
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}


class _NoFile:
    """The writer of a live-only session (``--foxglove`` without ``--record``): nothing is written."""

    def register_schema(self, **_) -> int:
        return 0

    def register_channel(self, **_) -> int:
        return 0

    def add_message(self, *_, **__) -> None:
        pass

    def add_metadata(self, *_) -> None:
        pass

    def flush(self) -> None:
        pass

    def finish(self) -> None:
        pass


class _Sink:
    """One open MCAP file (and, with --foxglove, the live server's channels); ``path`` None: the
    live server's channels only."""

    def __init__(self, path: Path | None, config: RecorderConfig, live) -> None:
        from mcap.writer import Writer

        self.path = path
        self.channels: dict[str, int] = {}
        self.live = live
        self.t_open = time.monotonic()
        self.t_description = 0.0  # when /robot_description last went out
        if path is None:
            self.stream, self.writer = None, _NoFile()
            return
        try:
            self.stream = open(path, "wb")
        except OSError as e:
            raise InputError(f"recorder: cannot write '{path}': {e.strerror}") from e
        self.writer = Writer(self.stream, chunk_size=config.chunk_size,
                             compression=compression_type(config.compression))
        self.writer.start(profile="", library="teleop-recorder")

    def channel(self, topic: str) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            name, data = schema_of(topic)
            sid = self.writer.register_schema(name=name, encoding="protobuf", data=data)
            cid = self.writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
            self.channels[topic] = cid
        return cid

    def write(self, topic: str, payload: bytes, t_ns: int, seq: int) -> None:
        self.writer.add_message(self.channel(topic), log_time=int(t_ns), data=payload, publish_time=int(t_ns),
                                sequence=int(seq) & 0xFFFFFFFF)
        if self.live is not None:
            self.live.log(topic, payload, t_ns)
        if topic == "/robot_description":
            self.t_description = time.monotonic()

    def refresh_live(self, topic: str, payload: bytes, t_ns: int) -> None:
        """A message to the live view alone (not the file), e.g. the URDF again for a late client."""
        if self.live is not None:
            self.live.log(topic, payload, t_ns)
            self.t_description = time.monotonic()

    def flush_chunk(self, compression: str) -> None:
        """Close the chunk in progress with ``compression`` instead of the file's default. (The
        mcap writer reads its compression when it closes a chunk; it has no public setter, so this
        sets that attribute for one chunk; tests/test_recording.py checks the chunks' compression.)"""
        attr = "_Writer__compression"
        default = getattr(self.writer, attr, None)
        if default is None:
            self.writer.flush()
            return
        setattr(self.writer, attr, compression_type(compression))
        try:
            self.writer.flush()
        finally:
            setattr(self.writer, attr, default)

    def size(self) -> int:
        return self.stream.tell() if self.stream is not None else 0

    def close(self) -> None:
        self.writer.finish()
        if self.stream is not None:
            self.stream.close()


class LiveServer:
    """The same channels served over the Foxglove WebSocket protocol on loopback (foxglove-sdk)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765) -> None:
        import foxglove

        self._fox = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name="teleop", host=host, port=port, context=self.context)
        self.port = self.server.port
        self.channels: dict = {}
        log.info("Foxglove live view: ws://%s:%d", host, self.port)

    def log(self, topic: str, payload: bytes, t_ns: int) -> None:
        ch = self.channels.get(topic)
        if ch is None:
            name, data = schema_of(topic)
            ch = self._fox.Channel(topic, schema=self._fox.Schema(name=name, encoding="protobuf", data=data),
                                   message_encoding="protobuf", context=self.context)
            self.channels[topic] = ch
        ch.log(bytes(payload), log_time=int(t_ns))

    def close(self) -> None:
        self.server.stop()


class Recorder:
    """Records a session to ``path`` (see the module docstring); use as a context manager or call
    ``close()``. ``metadata``: name → dict, written first in every file."""

    def __init__(self, path: str | Path | None, config: RecorderConfig | None = None, metadata: dict | None = None,
                 live: LiveServer | None = None, robot=None) -> None:
        """``robot``: the robot hand for ``/robot_description`` and ``/robot/transforms`` (a RobotHand,
        a RobotHandConfig, a config path, or a teleop.robot_transforms.RobotTransforms); None: the
        config that ``metadata["robot_hand"]["config"]`` names, if any; False: none."""
        if path is None and live is None:
            raise InputError("recorder: give a file to record to, a live server, or both")
        self.path = Path(path) if path is not None else None
        self.config = config or RecorderConfig()
        self.metadata = dict(metadata or {})
        self.stats = RecorderStats()
        self.live = live
        self.robot_transforms = _robot_transforms(robot, self.metadata)
        self._queue: queue.Queue = queue.Queue(maxsize=self.config.queue_items)
        self._sink: _Sink | None = None
        self._file_index = 0
        self._open_sink()  # fail here, in the caller, if the file cannot be written
        self._error: BaseException | None = None
        self._raw_checked: dict = {}
        self._robot_mismatch_logged = False
        self._status_seq = 0
        self._t0 = time.monotonic()
        self._t_first: float | None = None  # the first frame: the CPU fraction counts from here
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ producer side (cheap)
    def _put(self, kind: str, item) -> None:
        if self._error is not None:  # the writer is dead: nothing will take the item
            self.stats.dropped[kind] = self.stats.dropped.get(kind, 0) + 1
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.stats.dropped[kind] = self.stats.dropped.get(kind, 0) + 1
            if self.stats.dropped[kind] in (1, 10, 100, 1000):
                log.warning("recorder: queue full, %d %s item(s) dropped so far", self.stats.dropped[kind], kind)

    def frame(self, frame, hand_state=None, command: bytes | None = None, timings: dict | None = None,
              points: np.ndarray | None = None, model=None) -> None:
        """One frame and what the pipeline made of it. ``timings``: stage → ms plus ``source_t_ns``
        and ``seq``; ``points``: the tracker's target points; ``model``: the hand model for the bone
        transforms. Arrays are referenced, not copied: the caller must not change them afterwards."""
        if self._t_first is None:
            self._t_first = time.monotonic()
        self._put("frame", ("F", frame, hand_state, command, timings, points, model, time.time_ns()))

    def status(self, payload: bytes, t_ns: int | None = None) -> None:
        """A robot status as received (serialized teleop.RobotStatus)."""
        self._put("status", ("S", payload, int(t_ns or time.time_ns())))

    @property
    def queued(self) -> int:
        """Items waiting for the recorder thread (a producer that must not outrun it can wait on this)."""
        return self._queue.qsize()

    def add_metadata(self, name: str, data: dict) -> None:
        self.metadata[name] = data
        self._put("metadata", ("M", name, data))

    # ------------------------------------------------------------------ recorder thread
    def _open_sink(self) -> None:
        path = rollover_path(self.path, self._file_index) if self.path is not None else None
        self._sink = _Sink(path, self.config, self.live)
        if path is not None:
            self.stats.files.append(str(path))
        for name, data in self.metadata.items():
            self._sink.writer.add_metadata(name, _metadata_strings(data))
        if self.robot_transforms is not None:
            self._sink.write("/robot_description", self.robot_transforms.description, time.time_ns(), 0)

    def _roll_if_due(self) -> None:
        if self.path is None:
            return
        c, s = self.config, self._sink
        due = (c.rollover_mb > 0 and s.size() >= c.rollover_mb * 1e6) or \
              (c.rollover_s > 0 and time.monotonic() - s.t_open >= c.rollover_s)
        if due:
            self.stats.bytes += s.size()
            s.close()
            self._file_index += 1
            self._open_sink()
            log.info("recorder: continuing in %s", self._sink.path)

    def _run(self) -> None:
        cpu0 = time.thread_time()
        pending = False
        try:
            while True:
                try:
                    item = self._queue.get(timeout=self.config.flush_s)
                except queue.Empty:
                    if pending:
                        self._sink.writer.flush()
                        pending = False
                    continue
                self.stats.max_queue = max(self.stats.max_queue, self._queue.qsize() + 1)
                if item is None:
                    break
                if item[0] == "F":
                    self._write_frame(*item[1:])
                    self._sink.writer.flush()  # the frame's chunk is complete and with the OS
                    self.stats.frames += 1  # counted once it would survive a kill -9 of this process
                    pending = False
                    self._roll_if_due()
                elif item[0] == "S":
                    self._sink.write("/robot/status", item[1], item[2], self._status_seq)
                    self._status_seq += 1
                    self.stats.messages += 1
                    pending = True
                elif item[0] == "M":
                    self._sink.writer.add_metadata(item[1], _metadata_strings(item[2]))
                    pending = True
        except BaseException as e:  # noqa: BLE001 - reported by close()
            log.error("recorder stopped: %s: %s", type(e).__name__, e)
            self._error = e
        finally:
            self.stats.cpu_s = time.thread_time() - cpu0

    def _raw_is_exact(self, frame) -> bool:
        """Whether depth is exactly the Kinect model of the frame's raw disparity (checked once per
        model): then the 16-bit raw image is recorded, half the bytes of float depth."""
        ab = frame.meta.get("disparity_ab")
        raw = frame.meta.get("raw")
        if ab is None or raw is None:
            return False
        ok = self._raw_checked.get(tuple(ab))
        if ok is None:
            from tracker.sources.kinect_disparity import DisparityModel

            ok = bool(np.array_equal(DisparityModel(a=ab[0], b=ab[1]).raw_to_depth(raw).astype(np.float32),
                                     frame.depth))
            self._raw_checked[tuple(ab)] = ok
            if not ok:
                log.info("recorder: depth is not the disparity model of the raw image: recording float depth")
        return ok

    def _write_frame(self, fr, hs, command, timings, points, model, t_log: int) -> None:
        """One frame's messages; their log time is when the frame reached the pipeline (wall clock,
        the clock of every topic), the messages' own timestamps the capture time."""
        if "camera" not in self.metadata:
            # before the first image: a reader needs it to turn disparity into depth
            intr = fr.intrinsics
            cam = {"width": intr.width, "height": intr.height, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx,
                   "cy": intr.cy, "depth_unit": "m (32FC1) or Kinect 11-bit disparity (16UC1)"}
            if fr.meta.get("disparity_ab") is not None:
                cam["disparity_ab"] = list(fr.meta["disparity_ab"])
            self.metadata["camera"] = cam
            self._sink.writer.add_metadata("camera", _metadata_strings(cam))
        s = self._sink
        t = int(fr.t_ns)
        if timings is not None and timings.get("source_t_ns"):
            t_log = int(timings["source_t_ns"])
        i = fr.index
        n = 0
        if self.config.images:
            if self._raw_is_exact(fr):
                s.write("/camera/disparity", encode_raw_image(fr.meta["raw"], "16UC1", t), t_log, i)
            else:
                s.write("/camera/depth", encode_raw_image(fr.depth, "32FC1", t), t_log, i)
            n += 1
        s.write("/camera/calibration", calibration_message(fr.intrinsics, t).SerializeToString(), t_log, i)
        n += 1
        gt = fr.groundtruth
        if gt is not None:
            s.write("/groundtruth/hand", hand_state_message(i, t, "tracking" if gt.visible else "lost",
                                                            gt.keypoints_m, gt.theta).SerializeToString(), t_log, i)
            n += 1
        palm = None  # the human palm's pose (camera frame), where the robot hand is drawn beside it
        if hs is not None:
            s.write("/hand/state", hand_state_message(i, t, hs.status, hs.keypoints_m, hs.theta, hs.alpha,
                                                      hs.residual_mm).SerializeToString(), t_log, i)
            n += 1
            if points is not None and len(points):
                s.write("/hand/points", point_cloud_message(points, t).SerializeToString(), t_log, i)
                n += 1
            if model is not None and hs.theta is not None and hs.status != "lost":
                frames = model.forward(hs.theta).frames
                s.write("/hand/transforms", transforms_message(frames, BONE_NAMES, t), t_log, i)
                palm = frames[1]
                n += 1
        if command is not None:
            s.write("/robot/command", command, t_log, i)
            n += 1
            n += self._write_robot(command, palm, t, t_log, i)
        if timings is not None:
            m = StageTimings(frame=i, status=hs.status if hs is not None else "",
                             **{k: v for k, v in timings.items() if k in StageTimings.DESCRIPTOR.fields_by_name})
            s.write("/pipeline/timing", m.SerializeToString(), t_log, i)
            n += 1
        if self.config.images and fr.color is not None:
            # the colour image last, in a chunk of its own with its own compression
            if self.config.color_compression != self.config.compression:
                s.writer.flush()
            s.write("/camera/color", encode_raw_image(fr.color, "rgb8", t), t_log, i)
            s.flush_chunk(self.config.color_compression)
            n += 1
        self.stats.messages += n

    def _write_robot(self, command: bytes, palm, t: int, t_log: int, i: int) -> int:
        """``/robot/transforms`` of the command's posture (and the URDF again to a live view that is
        due for it); the number of messages written."""
        rt = self.robot_transforms
        if rt is None:
            return 0
        q = rt.q_from_command(command)
        if q is None:
            if not self._robot_mismatch_logged:
                log.warning("recorder: the commands do not name the joints of %s: no /robot/transforms",
                            rt.robot.name)
                self._robot_mismatch_logged = True
            return 0
        s = self._sink
        s.write("/robot/transforms", rt.encode(q, t, palm), t_log, i)
        if s.live is not None and time.monotonic() - s.t_description >= LIVE_DESCRIPTION_EVERY_S:
            s.refresh_live("/robot_description", rt.description, t_log)
        return 1

    # ------------------------------------------------------------------ end
    def close(self, timeout_s: float = 10.0) -> RecorderStats:
        """Drain the queue, write the closing metadata, finish the file(s). Bounded in time: a
        writer that died (a full disk, an I/O error) is reported at once, one that does not drain
        within ``timeout_s`` is left behind (the file is then readable with ``teleop recover``);
        both raise InputError naming the file."""
        if self._sink is None:
            return self.stats
        deadline = time.monotonic() + timeout_s
        while self._thread.is_alive():  # a dead writer would never take the end marker
            try:
                self._queue.put(None, timeout=0.1)
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    break
        self._thread.join(timeout=max(deadline - time.monotonic(), 0.0))
        if self._thread.is_alive():
            path = self._sink.path
            self._sink = None
            if self.live is not None:
                self.live.close()
            raise InputError(f"recorder: writing '{path}' did not finish within {timeout_s:g} s; the file "
                             f"lacks its summary: `teleop recover` reads its complete chunks")
        self.stats.wall_s = time.monotonic() - (self._t_first or self._t0)
        s, self._sink = self._sink, None
        try:
            if self._error is None:
                s.writer.add_metadata("recorder", _metadata_strings(self.stats.to_json()))
            self.stats.bytes += s.size()
            s.close()
        finally:
            if self.live is not None:
                self.live.close()
        if self._error is not None:
            raise InputError(f"recorder: writing '{s.path}' failed: {self._error}") from self._error
        log.info("recorder: %d frames, %d messages, %.1f MB in %s", self.stats.frames, self.stats.messages,
                 self.stats.bytes / 1e6, ", ".join(self.stats.files))
        return self.stats

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _robot_transforms(robot, metadata: dict):
    """The recorder's RobotTransforms (see ``Recorder.__init__``); a hand that cannot be loaded is
    logged and recorded without (the session's own checks report the config)."""
    from .robot_transforms import RobotTransforms

    if robot is False:
        return None
    if isinstance(robot, RobotTransforms):
        return robot
    if robot is None:
        robot = (metadata.get("robot_hand") or {}).get("config")
        if not robot:
            return None
    try:
        return RobotTransforms(robot)
    except (InputError, OSError, ValueError) as e:
        log.warning("recorder: no robot hand in the recording (%s)", e)
        return None


def session_metadata(argv: list[str] | None = None) -> dict:
    """Versions and the command line, for the ``session`` metadata record."""
    import platform
    import sys
    from importlib import metadata as md

    versions = {}
    for dist in ("synergy-teleop", "numpy", "pin", "eclipse-zenoh", "mcap", "protobuf", "foxglove-sdk", "numba"):
        try:
            versions[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    return {"command": " ".join(argv if argv is not None else sys.argv), "python": platform.python_version(),
            "platform": platform.platform(), "versions": versions,
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "topics": sorted(TOPIC_CLASSES)}
