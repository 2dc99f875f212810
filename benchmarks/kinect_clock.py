"""Benchmark: Kinect v1 frame times across the camera clock's wrap, through libfreenect + fakenect.

Writes a fakenect dump in the format of ``fakenect-record`` (60 MHz camera ticks in a uint32 that
wraps, here in the middle of the dump; host seconds), replays it through Debian's libfreenect_sync
and fakenect (``KinectSource``), and paces the frames at their own times (``tracker.sources.pacing``).
Prints one JSON line: the frame-time steps (ms; 33.33 expected, also at the wrap), the fraction of
frames with colour paired by camera time, the host-clock mapping's delays (receipt minus mapped
capture), the paced replay rate
overall and across the wrap; beside them, what reading the ticks as µs (the old reading) gives.

Run: .venv/bin/python benchmarks/kinect_clock.py [--frames N]. Needs Debian's libfreenect0.5.
"""
from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time

import numpy as np

from tracker.sources.kinect import _find
from tracker.stats import summary

FRAME_TICKS = 2_000_000
TICK_WRAP = 1 << 32


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=150, help="frames in the dump (the wrap falls in the middle)")
    args = ap.parse_args()
    if _find("libfreenect_sync.so.0.5") is None or _find("libfreenect.so.0.5", "fakenect") is None:
        print(json.dumps({"bench": "kinect.clock", "skipped": "Debian's libfreenect0.5 is not installed"}))
        return
    from tracker.sim.source import SyntheticSource
    from tracker.sources.kinect import KinectSource, write_fakenect_dump
    from tracker.sources.kinect_clock import ticks_to_ns
    from tracker.sources.pacing import paced

    n = args.frames
    wrap_at = n // 2
    base = list(SyntheticSource(frames=24, seed=5, motion="gestures"))
    with tempfile.TemporaryDirectory() as d:
        # The wrap falls between frame wrap_at's depth (20,000 ticks before it) and its colour.
        start = TICK_WRAP - 20_000 - wrap_at * FRAME_TICKS
        write_fakenect_dump([base[i % len(base)] for i in range(n)], d, tail_frames=3, start_ticks=start)
        got = list(KinectSource(fakenect=d, timeout=1.5))
    idx = np.array([((f.meta["timestamp"] - start) % TICK_WRAP) // FRAME_TICKS for f in got])
    rec = [f for f, i in zip(got, idx) if i < n]  # without the tail that pads the dump's end
    t = np.array([f.t_ns for f in got], dtype=np.int64)
    steps = np.diff(t) / 1e6
    raw = np.array([f.meta["timestamp"] for f in got], dtype=np.int64)
    k_wrap = int(np.argmax(np.diff(raw) < 0)) if np.any(np.diff(raw) < 0) else None
    old_steps = np.diff(raw * 1000) / 1e6  # the old reading: ticks taken as µs
    cap = np.array([f.host_capture_ns for f in got], dtype=np.int64)
    recv = np.array([f.meta["host_receive_ns"] for f in got], dtype=np.int64)

    released = []
    for _ in paced(got, rate=1.0):
        released.append(time.monotonic())
    rel = np.array(released) - released[0]
    late_ms = (rel - (t - t[0]) / 1e9) * 1e3
    out = {"bench": "kinect.clock", "frames_dumped": n, "frames_read": len(got), "wrap_after_frame": wrap_at,
           "frame_step_ms": summary(steps, ("median", "min", "max")),
           "frame_step_at_wrap_ms": round(float(steps[k_wrap]), 3) if k_wrap is not None else None,
           "dropped_frames": int(np.rint(steps / (1000 / 30)).sum() - len(steps)),
           "color_paired_fraction": round(sum(f.color is not None for f in rec) / max(1, len(rec)), 4),
           "color_missing_frames": [int(i) for f, i in zip(got, idx) if f.color is None],
           "color_offset_ms": summary([ticks_to_ns((f.meta["color_timestamp"] - f.meta["timestamp"]) % TICK_WRAP) / 1e6
                                       for f in got if "color_timestamp" in f.meta], ("median", "min", "max")),
           "host_delay_ms": summary((recv - cap) / 1e6, ("median", "p95", "max")),
           # fakenect replays slower than recorded (its sleeps leave out its own work): the delay
           # above grows with it; a real Kinect's clock drifts against the host's by ppm only.
           "host_receive_step_ms": summary(np.diff(recv) / 1e6, ("median",)),
           "paced_rate_hz": round((len(rel) - 1) / rel[-1], 3),
           "paced_late_ms": summary(late_ms, ("median", "p95", "max")),
           "machine": platform.processor() or platform.machine()}
    if k_wrap is not None:
        a, b = max(0, k_wrap - 15), min(len(rel) - 1, k_wrap + 16)
        out["paced_rate_across_wrap_hz"] = round((b - a) / (rel[b] - rel[a]), 3)
        out["paced_step_at_wrap_ms"] = round(float(rel[k_wrap + 1] - rel[k_wrap]) * 1e3, 3)
    out["as_microseconds"] = {"frame_step_ms": round(float(np.median(old_steps)), 3),
                              "frame_step_at_wrap_ms": (round(float(old_steps[k_wrap]), 3)
                                                        if k_wrap is not None else None)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
