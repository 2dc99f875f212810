"""Benchmark: milliseconds per rendered frame of each held-out suite (tracker.sim.heldout), and PNG
previews for a person to judge the renders.

Run: .venv/bin/python benchmarks/heldout_render.py [--split dev] [--sequences N] [--frames N]
Prints one JSON object per suite (the ``motion`` suite is skipped when the shared MediaPipe
motion is absent) and writes out/heldout/<suite>_<split>_s<sequence>_f<frame>.png: the depth
colour-mapped around the hand (black = no data) beside the registered colour image with the
ground-truth keypoints and skeleton drawn (white; none where the hand is not visible).
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from tracker.paths import REPO_ROOT
from tracker.preview import depth_to_rgb, draw_keypoints, save_png
from tracker.sim.heldout import MOTION_PATH, SUITES, HeldoutSource
from tracker.sim.keypoint_render import LABEL_HAND
from tracker.stats import summary

OUT = REPO_ROOT / "out" / "heldout"


def preview(fr) -> np.ndarray:
    """Depth (colour-mapped from just in front of the hand to 0.6 m behind it) | colour + keypoints."""
    d = fr.depth
    hand = (fr.meta["label"] == LABEL_HAND) & (d > 0)
    near = float(d[hand].min()) - 0.03 if hand.any() else float(np.percentile(d[d > 0], 1)) if (d > 0).any() else 0.4
    left = depth_to_rgb(d, near, near + 0.6)
    right = fr.color
    gt = fr.groundtruth
    if gt is not None and gt.visible:
        right = draw_keypoints(right, gt.keypoints_m, fr.intrinsics, (255, 255, 255), radius=2)
    return np.concatenate([left, right], axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--split", default="dev", choices=("dev", "test"))
    ap.add_argument("--sequences", type=int, default=0, help="per suite (0: the suite's default)")
    ap.add_argument("--frames", type=int, default=0, help="per sequence (0: the suite's default)")
    ap.add_argument("--previews", type=int, default=4, help="sequences per suite to write a PNG of")
    args = ap.parse_args()
    for suite in SUITES:
        if suite == "motion" and not MOTION_PATH.is_file():
            print(json.dumps({"bench": "heldout.render", "suite": suite, "skipped": f"missing {MOTION_PATH}"}))
            continue
        t = time.perf_counter()
        src = HeldoutSource(suite, args.split, sequences=args.sequences, frames=args.frames)
        plan_ms = (time.perf_counter() - t) * 1000
        src.frame(0)  # compile the numba kernels (cached on disk after the first run)
        ms, pixels, written, vis = [], [], [], []
        for i in range(len(src)):
            t = time.perf_counter()
            fr = src.frame(i)
            ms.append((time.perf_counter() - t) * 1000)
            k, j = divmod(i, src.frames)
            vis.append(fr.groundtruth.visible)
            if fr.groundtruth.visible:
                pixels.append(int(np.count_nonzero((fr.meta["label"] == LABEL_HAND) & (fr.depth > 0))))
            # the last frame of the first sequences, and one frame while the hand enters
            entering = k == 0 and j == int(np.argmax(src.plans[0].entering)) + 2
            if k < args.previews and (j == src.frames - 1 or entering):
                path = save_png(OUT / f"{suite}_{args.split}_s{k}_f{j}.png", preview(fr))
                written.append(str(path.relative_to(REPO_ROOT)))
        print(json.dumps({"bench": "heldout.render", "suite": suite, "split": args.split, "sequences": src.sequences,
                          "frames": len(src), "ms_per_frame": summary(ms, ("median", "p95", "mean")),
                          "plan_ms": round(plan_ms, 1), "visible_fraction": round(float(np.mean(vis)), 3),
                          "hand_depth_pixels": summary(pixels, ("median", "min", "max")),
                          "sequence_seeds": [src.sequence_seeds[0], src.sequence_seeds[-1]],
                          "previews": written, "machine": platform.processor() or platform.machine()}))


if __name__ == "__main__":
    main()
