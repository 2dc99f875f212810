"""Benchmark: synthetic Kinect frames rendered per second, and segmentation time per 640x480 frame.

Run: .venv/bin/python benchmarks/frames.py [--frames N]. Prints one JSON object per line.
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from tracker.sim.source import SyntheticSource
from tracker.paths import REPO_ROOT, shared_path
from tracker.stats import summary
from tracker.fit.segmentation import HandSegmenter


def _stats(ms: list[float]) -> dict:
    return summary(ms, ("median", "p95", "mean"))


def _time_segmentation(seg: HandSegmenter, frames: list, repeats: int = 1) -> tuple[list[float], float]:
    ms, found = [], 0
    for _ in range(repeats):
        for fr in frames:
            t = time.perf_counter()
            s = seg(fr)
            ms.append((time.perf_counter() - t) * 1000)
            found += s.status == "hand"
    return ms, found / len(ms)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=150)
    args = ap.parse_args()
    src = SyntheticSource(frames=args.frames, seed=0, motion="mixed")
    src.frame(0)  # compile the numba kernels and build the mesh before timing
    render_ms, frames = [], []
    for i in range(args.frames):
        t = time.perf_counter()
        frames.append(src.frame(i))
        render_ms.append((time.perf_counter() - t) * 1000)
    print(json.dumps({"bench": "frames.render", "frames": args.frames, "ms_per_frame": _stats(render_ms),
                      "frames_per_second": round(1000.0 / float(np.mean(render_ms)), 1),
                      "machine": platform.processor() or platform.machine()}))
    seg = HandSegmenter()
    seg(frames[0])
    seg_ms, found = _time_segmentation(seg, frames)
    print(json.dumps({"bench": "frames.segmentation", "source": "synthetic", "frames": len(frames),
                      "ms_per_frame": _stats(seg_ms), "hand_found_fraction": round(found, 3)}))
    sr = shared_path("data", "depth", "sr305", "datasets", "custom")
    if sr.is_dir():
        from tracker.sources.frames_dir import FramesDirSource

        cam = REPO_ROOT / "configs" / "cameras" / "sr305.yaml"
        real = [fr for d in sorted(sr.iterdir()) if d.is_dir() for fr in FramesDirSource(d, camera=cam)]
        ms, found = _time_segmentation(seg, real, repeats=5)
        print(json.dumps({"bench": "frames.segmentation", "source": "sr305", "frames": len(real),
                          "ms_per_frame": _stats(ms), "hand_found_fraction": round(found, 3)}))


if __name__ == "__main__":
    main()
