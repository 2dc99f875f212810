"""Latency tests on recordings.

``latency_test`` plays a recording's frames (from a camera-like process, at the recorded timing or
faster) through tracker → retargeter → Zenoh → a robot bridge in its own process, and reports each
stage and end to end as p50 / p95 / p99 / max in ms, next to the latencies recorded live.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Iterable

from tracker.sources.pacing import paced
from tracker.stats import summary

from .bus import BusConfig
from .pipeline import HANDOFF_PAUSE_S, BridgeProcess, await_delivery, delivery, run_pipeline, wait_for_robot


log = logging.getLogger(__name__)

STAGES = ("track", "retarget", "publish", "total")


def percentiles(values) -> dict:
    """{"p50", "p95", "p99", "max"} in the values' unit (empty: all None)."""
    return summary(values, ("p50", "p95", "p99", "max"))


def recorded_latencies(path: str | Path) -> dict:
    """The latencies measured live while the session was recorded: per-stage times from
    /pipeline/timing, the robot's end-to-end figures (metadata ``robot_info``) and the per-status
    samples of /robot/status."""
    from .messages import RobotStatus, StageTimings
    from .replay import read_recording

    contents = read_recording(path, {"/pipeline/timing", "/robot/status"})  # one pass: messages and metadata
    msgs = contents.messages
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
    robot = contents.metadata.get("robot_info", {})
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
    from tracker.sources.process import SourceProcess
    from tracker.fit.tracker import HandTracker, TrackerConfig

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
            # paced by the recording's own timing (not a Pacer): the hand-off pause as in real time
            stats = run_pipeline(paced(src, rate), tracker, retargeter, sender,
                                 on_frame=(lambda fr, hs, rr, st: progress(hs, st, sender.status))
                                 if progress else None,
                                 handoff_pause_s=HANDOFF_PAUSE_S if rate > 0 else 0.0)
            info = await_delivery(sender, stats.commands_sent, samples=True)
        finally:
            sender.close()
    finally:
        bridge.stop()
    samples = info.get("latency_samples_ms", [])
    stages = {k: percentiles(v) for k, v in stats.stage_ms.items()}
    stages["transport"] = {k: info.get("transport_ms", {}).get(k) for k in ("p50", "p95", "p99", "max")}
    return {"mode": mode, "frames": stats.frames, "rate_hz": round(stats.fps(), 2), "stages": stages,
            "e2e_ms": percentiles(samples), "tracking_fraction": stats.tracking_fraction(),
            **delivery(stats.commands_sent, info), "samples": samples}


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


def latency_report(path: str | Path, hand: str | Path, modes=("hierarchical",), rate: float = 1.0,
                   frames: int | None = None, plot: str | Path | None = None, cpu_latency_us: int | None = 0,
                   stall_check_s: float = 2.0, progress=None, phase=None) -> dict:
    """``teleop latency``: the recording checked, the CPU latency request held, a hiccup meter's
    check of this machine first (``stall_check_s``; 0: none: the floor under the p99, reported as
    ``machine_stalls``), then ``latency_test``. ``phase(text)``: what is running now."""
    from .mcap_read import check_mcap
    from .realtime import machine_stalls, request_cpu_latency

    check_mcap(path)
    if stall_check_s < 0:
        raise ValueError(f"stall_check_s must be >= 0, got {stall_check_s}")
    stalls = None
    with request_cpu_latency(cpu_latency_us) as cpu_latency:
        if stall_check_s > 0:
            if phase:
                phase(f"machine check ({stall_check_s:g} s)")
            stalls = machine_stalls(stall_check_s)
            if phase:
                phase("latency")
        out = latency_test(path, hand, modes, rate, frames, plot, progress)
    out["cpu_latency"] = cpu_latency.to_json()
    if stalls is not None:
        out["machine_stalls"] = stalls
    if plot:
        out["plot"] = str(plot)
    return out
