"""A synthetic session written as a frames directory (``teleop render``): depth, colour and ground
truth of each frame, plus PNG previews of a few frames with their segmentation and true keypoints."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from tracker.fit.segmentation import HandSegmenter
from tracker.preview import frame_preview, save_png
from tracker.sim.source import SyntheticSource
from tracker.sources.frames_dir import write_frames_dir


def render_session(source: SyntheticSource, out: str | Path, previews: int = 5,
                   progress: Callable | None = None) -> int:
    """Write every frame of ``source`` to the frames directory ``out`` (depth in mm) and ``previews``
    evenly spaced previews to ``out/preview``; returns the number of frames."""
    out = Path(out)
    seg = HandSegmenter()
    n = len(source)
    chosen = set(np.linspace(0, n - 1, min(previews, n)).astype(int).tolist()) if previews > 0 else set()

    def frames():
        for fr in source:
            if fr.index in chosen:
                kp = fr.groundtruth.keypoints_m if fr.groundtruth.visible else None
                save_png(out / "preview" / f"{fr.index:06d}.png", frame_preview(fr, seg(fr), kp))
            yield fr

    return write_frames_dir(frames(), out, depth_scale=0.001, progress=progress)
