"""What a frame source holds (``teleop frames info``): counts, resolution, depth range, colour,
ground truth, and how often the segmentation finds a hand (with the reasons when it does not)."""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from tracker.fit.segmentation import HandSegmenter
from tracker.frame import Frame


def survey(frames: Iterable[Frame], preview: str | Path | None = None, progress: Callable | None = None) -> dict:
    """One pass over the frames; ``preview``: a PNG of the first frame and its segmentation."""
    seg = HandSegmenter()
    n = hand_frames = with_color = with_gt = 0
    hand_pixels: list[int] = []
    valid_fraction: list[float] = []
    no_hand: dict[str, int] = {}
    depth_min, depth_max = np.inf, 0.0
    res = None
    for fr in frames:
        v = fr.depth[fr.depth > 0]
        n += 1
        if v.size:
            depth_min, depth_max = min(depth_min, float(v.min())), max(depth_max, float(v.max()))
        valid_fraction.append(v.size / fr.depth.size)
        with_color += fr.color is not None
        with_gt += fr.groundtruth is not None
        s = seg(fr, far=True)  # as the tracker's search for a hand looks
        if s.status == "hand":
            hand_frames += 1
            hand_pixels.append(s.pixel_count)
        else:
            no_hand[s.reason] = no_hand.get(s.reason, 0) + 1
        if preview and n == 1:
            from tracker.preview import frame_preview, save_png

            save_png(preview, frame_preview(fr, s))
        res = fr.intrinsics
        if progress:
            progress()
    return {
        "frames": n, "resolution": [res.width, res.height] if res else None,
        "depth_range_m": [round(depth_min, 4), round(depth_max, 4)] if depth_max else None,
        "valid_depth_fraction": round(float(np.mean(valid_fraction)), 4) if n else 0.0,
        "frames_with_color": with_color, "frames_with_groundtruth": with_gt, "hand_frames": hand_frames,
        "hand_pixels": ({"mean": round(float(np.mean(hand_pixels)), 1), "min": int(min(hand_pixels)),
                         "max": int(max(hand_pixels))} if hand_pixels else None),
        "no_hand_reasons": no_hand,
    }
