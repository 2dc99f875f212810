"""Latency tests on recordings, and replays of recorded sessions.

``latency_test`` plays a recording's frames (from a camera-like process, at the recorded timing or
faster) through tracker → retargeter → Zenoh → a robot bridge in its own process, and reports each
stage and end to end as p50 / p95 / p99 / max in ms, next to the latencies recorded live.
``retrack`` runs recorded frames through the current tracker and retargeter and compares the result
with what was recorded; ``republish`` sends the recorded commands to a robot bridge with their
original timing.
"""
from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from .bus import BusConfig
from .pipeline import BridgeProcess, await_delivery, commands_received, run_pipeline, wait_for_robot
from .robot_bridge import _percentiles

log = logging.getLogger(__name__)

STAGES = ("track", "retarget", "publish", "total")


def percentiles(values) -> dict:
    """{"p50", "p95", "p99", "max"} in the values' unit (empty: all None)."""
    p = _percentiles(list(values))
    return {k: p.get(k) for k in ("p50", "p95", "p99", "max")}


def paced(frames: Iterable, rate: float = 1.0) -> Iterator:
    """Frames released at their recorded times (``t_ns``) sped up by ``rate``; ``rate <= 0``: as
    fast as they come. Sleeps to about 2 ms before each release and spins the rest."""
    t0_rec = t0_wall = None
    for fr in frames:
        if rate > 0:
            if t0_rec is None:
                t0_rec, t0_wall = fr.t_ns, time.monotonic()
            due = t0_wall + (fr.t_ns - t0_rec) / 1e9 / rate
            delay = due - time.monotonic() - 0.002
            if delay > 0:
                time.sleep(delay)
            while time.monotonic() < due:
                pass
        yield fr


def recorded_latencies(path: str | Path) -> dict:
    """The latencies measured live while the session was recorded: per-stage times from
    /pipeline/timing, the robot's end-to-end figures (metadata ``robot_info``) and the per-status
    samples of /robot/status."""
    from .messages import RobotStatus, StageTimings
    from .replay import recorded_messages, recorded_metadata

    msgs = recorded_messages(path, {"/pipeline/timing", "/robot/status"})
    stages: dict[str, list] = {k: [] for k in STAGES}
    status_lat = []
    for m in msgs:
        if m.topic == "/pipeline/timing":
            t = StageTimings.FromString(m.data)
            for k in STAGES:
                stages[k].append(getattr(t, f"{k}_ms"))
        else:
            st = RobotStatus.FromString(m.data)
            if st.last_latency_ms > 0:
                status_lat.append(st.last_latency_ms)
    robot = recorded_metadata(path).get("robot_info", {})
    lat = robot.get("latency_ms", {}) if isinstance(robot, dict) else {}
    return {"frames": len(stages["total"]),
            "stages": {k: percentiles(v) for k, v in stages.items() if v},
            "e2e_ms": {k: lat.get(k) for k in ("p50", "p95", "p99", "max")},
            "e2e_status_samples_ms": percentiles(status_lat),
            "samples": status_lat}


def latency_run(path: str | Path, hand: str | Path, mode: str = "hierarchical", rate: float = 1.0,
                frames: int | None = None, progress=None) -> dict:
    """One replay of the recording's frames through the whole pipeline to a robot bridge process."""
    from itertools import islice

    from retarget.retargeter import Retargeter
    from tracker.frames import SourceProcess
    from tracker.tracker import HandTracker, TrackerConfig

    from .command_sender import CommandSender

    bus = BusConfig(session=f"latency{os.getpid()}{mode}")
    bridge = BridgeProcess(hand, bus)
    try:
        tracker = HandTracker(config=TrackerConfig(mode=mode, defer_verify=True))
        retargeter = Retargeter(hand)
        sender = CommandSender(bridge.client_bus(bus), retargeter.robot.name, retargeter.robot.actuated,
                               name="latency")
        try:
            wait_for_robot(sender, bridge)
            src: Iterable = SourceProcess(str(path))
            if frames:
                src = islice(src, frames)
            stats = run_pipeline(paced(src, rate), tracker, retargeter, sender,
                                 on_frame=(lambda *a: progress()) if progress else None)
            info = await_delivery(sender, stats.commands_sent, samples=True)
        finally:
            sender.close()
    finally:
        bridge.stop()
    samples = info.get("latency_samples_ms", [])
    stages = {k: percentiles(v) for k, v in stats.stage_ms.items()}
    stages["transport"] = {k: info.get("transport_ms", {}).get(k) for k in ("p50", "p95", "p99", "max")}
    return {"mode": mode, "frames": stats.frames, "rate_hz": round(stats.fps(), 2), "stages": stages,
            "e2e_ms": percentiles(samples), "tracking_fraction": round(stats.tracking / max(stats.visible, 1), 4),
            "commands_sent": stats.commands_sent, "commands_received": commands_received(info),
            "commands_rejected": info.get("rejected", {}), "commands_missed": info.get("missed", 0),
            "samples": samples}


def latency_test(path: str | Path, hand: str | Path, modes=("hierarchical",), rate: float = 1.0,
                 frames: int | None = None, plot: str | Path | None = None, progress=None) -> dict:
    """The latency contract: the first mode's figures at the top level, every mode under ``modes``
    when several ran, and the live-recorded figures under ``recorded``."""
    runs = {m: latency_run(path, hand, m, rate, frames, progress) for m in modes}
    recorded = recorded_latencies(path)
    if plot:
        from .plots import plot_latency

        plot_latency({m: r["samples"] for m, r in runs.items()}, recorded["samples"], plot)
    first = runs[modes[0]]
    out = {k: v for k, v in first.items() if k != "samples"}
    out["recording"] = str(path)
    out["recorded"] = {k: v for k, v in recorded.items() if k != "samples"}
    if len(modes) > 1:
        out["modes"] = {m: {k: v for k, v in r.items() if k != "samples"} for m, r in runs.items()}
    return out


# ----------------------------------------------------------------------------- replay
def retrack(path: str | Path, mode: str = "hierarchical", hand: str | Path | None = None, rate: float = 0.0,
            frames: int | None = None, progress=None) -> dict:
    """Recorded frames through the current tracker (and retargeter): how far the new estimates and
    commands lie from the recorded ones, and from ground truth where it was recorded."""
    from itertools import islice

    from tracker.tracker import HandTracker, TrackerConfig

    from .messages import HandState, JointCommand
    from .replay import McapSource, recorded_messages

    old_states, old_cmds = {}, {}
    for m in recorded_messages(path, {"/hand/state", "/robot/command"}):
        if m.topic == "/hand/state":
            old_states[m.sequence] = HandState.FromString(m.data)
        else:
            c = JointCommand.FromString(m.data)
            # the time the live retargeter stepped with: replaying it makes its filter exact
            t_sample = c.joints.timestamp.seconds + c.joints.timestamp.nanos * 1e-9
            old_cmds[m.sequence] = (np.array([j.position for j in c.joints.joints]), t_sample)
    tracker = HandTracker(config=TrackerConfig(mode=mode))
    retargeter = None
    if hand is not None:
        from retarget.retargeter import Retargeter

        retargeter = Retargeter(hand)
    kp_diff, q_diff, gt_new, gt_old, ms = [], [], [], [], []
    n = tracking = agree = compared = 0
    src = McapSource(path)
    for fr in paced(islice(src, frames) if frames else src, rate):
        t = time.perf_counter()
        hs = tracker.step(fr)
        t_step = old_cmds[fr.index][1] if fr.index in old_cmds else fr.t_ns / 1e9
        rr = retargeter.step(hs.theta if hs.status != "lost" else None, hs.alpha, t=t_step) if retargeter else None
        ms.append((time.perf_counter() - t) * 1000)
        n += 1
        tracking += hs.status == "tracking"
        old = old_states.get(fr.index)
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
        if rr is not None and fr.index in old_cmds and len(old_cmds[fr.index][0]) == len(rr.q):
            q_diff.append(np.abs(old_cmds[fr.index][0] - rr.q).max())
        if progress:
            progress()

    def stat(v, scale=1.0):
        return {"mean": round(float(np.mean(v)) * scale, 3), "p95": round(float(np.percentile(v, 95)) * scale, 3)} \
            if v else None

    out = {"frames": n, "mode": mode, "tracking_fraction": round(tracking / max(n, 1), 4),
           "status_agreement": round(agree / compared, 4) if compared else None,
           "keypoint_change_mm": stat(kp_diff, 1000), "command_change_rad_max": stat(q_diff),
           "ms_per_frame": {"median": round(float(np.median(ms)), 3), "p95": round(float(np.percentile(ms, 95)), 3)}
           if ms else None}
    if gt_new:
        out["keypoint_error_mm"] = {"recorded": stat(gt_old, 1000), "retracked": stat(gt_new, 1000)}
    if src.problems:
        out["problems"] = src.problems
    return out


def _shift_times(payload: bytes, offset_ns: int, sample_offset_ns: int) -> bytes:
    """A recorded command with its source and send times moved by ``offset_ns`` and its posture's
    sample time (the JointStates timestamp) by ``sample_offset_ns``."""
    from .messages import JointCommand

    c = JointCommand.FromString(payload)
    c.source_t_ns += offset_ns
    c.sent_t_ns += offset_ns
    ts = c.joints.timestamp
    t = ts.seconds * 1_000_000_000 + ts.nanos + sample_offset_ns
    ts.seconds, ts.nanos = divmod(t, 1_000_000_000)
    return c.SerializeToString()


def republish(path: str | Path, hand: str | Path | None, bus: BusConfig | None = None, rate: float = 1.0,
              progress=None) -> dict:
    """The recorded commands to a robot bridge with their original timing (sped up by ``rate``):
    to a bridge this starts for ``hand``, or to the one ``bus`` connects to."""
    from retarget.robot_hand import RobotHand, RobotHandConfig
    from tracker.errors import InputError

    from .command_sender import CommandSender
    from .messages import JointCommand
    from .replay import recorded_commands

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
        t0_wall = time.monotonic()
        # sample times keep their recorded spacing: the robot checks joint velocity on the motion as
        # it was recorded, whatever the replay's rate or its sleep jitter
        sample_offset = time.time_ns() - first.sent_t_ns
        for c in cmds:
            sent = JointCommand.FromString(c.payload).sent_t_ns
            if rate > 0:  # each command at its original send time (sped up by ``rate``)
                delay = t0_wall + (sent - first.sent_t_ns) / 1e9 / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            # its times moved to now: the robot then sees the original pipeline delay + transport
            sender.send_raw(_shift_times(c.payload, time.time_ns() - sent, sample_offset))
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


def play(path: str | Path, rate: float = 1.0, live=None, progress=None) -> dict:
    """Every recorded message at its recorded time (sped up by ``rate``), to the live Foxglove
    server when one is given."""
    from .mcap_read import Recording, check_mcap, continuation_files

    n = 0
    t0_rec = t0_wall = None
    frames = 0
    problems = []
    start = time.monotonic()
    for p in continuation_files(check_mcap(path)):
        rec = Recording(p)
        for m in rec.messages():
            if rate > 0:
                if t0_rec is None:
                    t0_rec, t0_wall = m.log_time, time.monotonic()
                delay = t0_wall + (m.log_time - t0_rec) / 1e9 / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if live is not None:
                live.log(m.topic, m.data, time.time_ns())
            n += 1
            if m.topic == "/camera/calibration":
                frames += 1
                if progress:
                    progress()
        if rec.report.problem:
            problems.append(rec.report.problem)
    wall = time.monotonic() - start
    return {"messages": n, "frames": frames, "seconds": round(wall, 3),
            "frames_per_second": round(frames / wall, 2) if wall > 0 else None, "problems": problems}
