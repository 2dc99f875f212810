"""A teleoperation session (``teleop run`` / ``teleop demo``): frame source → tracker → retargeter →
Zenoh → a robot bridge, with the bridge's life cycle, Ctrl-C, the CPU latency request and the
session recorder (with its metadata) around the pipeline."""
from __future__ import annotations

import hashlib
import logging
import os
import signal
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from tracker.errors import InputError

from .bus import BusConfig

log = logging.getLogger(__name__)

#: when this process started the teleop command line (``teleop.cli`` imports this module first
#: thing): the start-up figure counts from here
started_at = time.monotonic()


@dataclass
class RecordOptions:
    """``--record`` / ``--foxglove`` and the recorder's settings (docs/configuration.md)."""

    path: str | None = None  # FILE.mcap; None: no file (the live view alone, when ``foxglove``)
    foxglove: bool = False
    foxglove_port: int = 8765
    compression: str = "lz4"
    color_compression: str = "none"
    rollover_mb: float = 0.0
    rollover_s: float = 0.0


@dataclass
class SessionOptions:
    source: str  # frame source spec (tracker.sources.open_source)
    hand: str  # robot hand config (YAML)
    seconds: float = 0.0  # 0: the whole source (or until Ctrl-C)
    rate: float = 30.0  # Hz; 0: as fast as possible
    mode: str = "hierarchical"
    bus: BusConfig | None = None  # None: a private loopback session with a bridge of its own
    start_bridge: bool = True  # False: send to the bridge the bus config connects to
    source_process: bool = False  # run the source in its own process (a camera driver's place)
    ros2_topic: str | None = None  # the bridge this session starts mirrors what it applies (ROS 2 JointState)
    ros2_domain: int = 0
    record: RecordOptions | None = None
    cpu_latency_us: int | None = 0  # PM QoS request while running; None: leave the CPUs alone
    takeover: bool = False  # become the robot's active sender even while another is live


def demo_source(seconds: float, rate: float, seed: int = 0) -> str:
    """The demo's synthetic source spec: long enough for ``seconds`` at ``rate`` (0: practically endless)."""
    n = int(seconds * rate) + 5 if seconds else 100000
    return f"synthetic:frames={n},seed={seed},motion=mixed,exit_every=300"


def session_recorder(opts: RecordOptions, hand_config: str, tracker, retargeter):
    """The session recorder (and the live Foxglove server) with the session's metadata: the tracker's
    config, the robot hand's config and URDF digest, the synergy basis' provenance."""
    from .recorder import LiveServer, Recorder, RecorderConfig, session_metadata

    live = LiveServer(port=opts.foxglove_port) if opts.foxglove else None
    cfg = RecorderConfig(compression=opts.compression, color_compression=opts.color_compression,
                         rollover_mb=opts.rollover_mb, rollover_s=opts.rollover_s)
    robot = retargeter.robot
    hand_cfg = Path(hand_config)
    urdf = Path(robot.config.urdf)
    md = {"session": session_metadata(),
          "tracker": {k: (v if isinstance(v, (int, float, str, bool, type(None), list, tuple)) else str(v))
                      for k, v in asdict(tracker.config).items()},
          "robot_hand": {"name": robot.name, "config": str(hand_cfg), "config_yaml": hand_cfg.read_text(),
                         "urdf": str(urdf), "urdf_sha256": hashlib.sha256(urdf.read_bytes()).hexdigest(),
                         "joints": list(robot.actuated), "filter_lag_ms": retargeter.lag_ms}}
    if tracker.basis is not None:
        b = tracker.basis
        md["synergies"] = {"pcs": int(b.pcs), "eigenvalues": [float(x) for x in b.eigenvalues],
                           "provenance": b.provenance, "file": str(tracker.config.synergies or "default")}
    if opts.path:
        log.info("recording to %s", opts.path)
    return Recorder(opts.path or None, cfg, md, live, robot=retargeter.robot)  # the URDF loaded once


def run_session(opts: SessionOptions, on_frame: Callable | None = None) -> dict:
    """Run the session to its end (the source's, ``seconds`` or Ctrl-C) and return its summary:
    frames, fps, tracking fraction, commands delivered, e2e latency, stage times, recording.
    ``on_frame(hand_state, stats, robot_status)`` after each frame (a status line)."""
    from retarget.retargeter import Retargeter
    from tracker.fit.tracker import HandTracker, TrackerConfig
    from tracker.sources import open_source
    from tracker.sources.pacing import Pacer
    from tracker.sources.process import SourceProcess

    from .command_sender import CommandSender
    from .pipeline import (HANDOFF_PAUSE_S, BridgeProcess, PipelineStats, await_delivery, delivery, run_pipeline,
                           wait_for_robot)
    from .realtime import request_cpu_latency

    bus = opts.bus or BusConfig(session=f"demo{os.getpid()}")
    if not opts.start_bridge and not bus.connect and not bus.listen:
        raise InputError("--no-bridge needs a bus config (--bus FILE) that connects to the robot's bridge")
    if not opts.start_bridge and opts.ros2_topic:
        raise InputError("--ros2-topic is the robot bridge's mirror of what it applies: with --no-bridge, give "
                         "it to `teleop robot` on the robot's side")
    cpu_latency = request_cpu_latency(opts.cpu_latency_us)  # checked before anything starts
    stop = threading.Event()
    old = signal.signal(signal.SIGINT, lambda *_: stop.set())
    recorder = camera = bridge = frames = None
    try:
        # The camera process first: its start (imports, the scene) is the longest and runs beside
        # the bridge's and the tracker's.
        camera = SourceProcess(opts.source) if opts.source_process else None
        bridge = BridgeProcess(opts.hand, bus, ros2_topic=opts.ros2_topic, ros2_domain=opts.ros2_domain) \
            if opts.start_bridge else None
        tracker = HandTracker(config=TrackerConfig(mode=opts.mode or "hierarchical", defer_verify=True))
        retargeter = Retargeter(opts.hand)
        sender = CommandSender(bus if bridge is None else bridge.client_bus(bus), retargeter.robot.name,
                               retargeter.robot.actuated, name="pipeline", takeover=opts.takeover)
        ready = wait_for_robot(sender, bridge, stop=stop)  # False: Ctrl-C while starting
        frames = camera if camera is not None else open_source(opts.source)
        live = bool(getattr(frames, "live", False))
        if live:  # a live camera paces itself: take frames as they come, the newest when behind
            from tracker.sources.newest import NewestFrames

            frames = NewestFrames(frames, stop)
        if opts.record is not None and (opts.record.path or opts.record.foxglove):
            recorder = session_recorder(opts.record, opts.hand, tracker, retargeter)
        first = []

        def callback(fr, hs, rr, st):
            if not first:
                first.append(time.monotonic())
            if on_frame is not None:
                on_frame(hs, st, sender.status)

        try:
            if ready:
                stats = run_pipeline(frames, tracker, retargeter, sender, Pacer(0 if live else opts.rate),
                                     opts.seconds, callback, stop, recorder,
                                     handoff_pause_s=HANDOFF_PAUSE_S if live else None)
            else:  # Ctrl-C before the robot was ready: the summary of nothing
                stats = PipelineStats()
        except BaseException:
            if recorder is not None:
                try:
                    recorder.close()  # what was recorded so far stays readable
                except InputError as e:  # the original error matters more; this one is logged
                    log.error("%s", e)
            raise
        # nothing was sent before the robot was ready: no need to wait for its count (a bridge
        # still starting would not answer within the wait)
        info = await_delivery(sender, stats.commands_sent) if ready else {}
        rec_stats = None
        if recorder is not None:
            recorder.add_metadata("robot_info", info)
            rec_stats = recorder.close()
        sender.close()
    finally:
        signal.signal(signal.SIGINT, old)
        close = getattr(frames, "close", None)
        if frames is not camera and callable(close):
            close()  # a live source: its reader and driver
        if camera is not None:
            camera.close()
        if bridge is not None:
            bridge.stop()
        cpu_latency.release()
    lat = info.get("latency_ms", {})
    summary = {"frames": stats.frames, "fps": round(stats.fps(), 1),
               "tracking_fraction": stats.tracking_fraction(), **delivery(stats.commands_sent, info),
               "e2e_ms": {"p50": lat.get("p50"), "p99": lat.get("p99")}, "e2e_from": stats.capture_clock,
               "stages_ms": stats.stages(), "frames_skipped": stats.skipped,
               "robot": retargeter.robot.name, "filter_lag_ms": round(retargeter.lag_ms, 1),
               "cpu_latency": cpu_latency.to_json()}
    if rec_stats is not None:
        summary["recording"] = rec_stats.to_json()
    if first:  # from the start of the command line (teleop.cli's import) to the first command out
        summary["first_command_s"] = round(first[0] - started_at, 3)
    if stop.is_set():
        summary["interrupted"] = True
    return summary
